"""CPU of the GPS path per simulated second, each side alone (issue 18): the emulator formatting an
epoch into memory, and the driver parsing it, fed one epoch a call as the virtual bench reads it.

    python benchmarks/gps_path.py [--epochs 3000] [--repeats 3] [--heading] [--json]

Figures: µs of CPU (time.process_time) per epoch (= per simulated second at 1 Hz), wall beside it,
the median of ``--repeats``; the driver with ``parser="compiled"`` (the scanner) and ``"table"``
(the codec's per-line walk, the reference), the emulator with ``formatter="compiled"``, ``"template"`` and
``"pynmeagps"``. No pty and no serial port: the pty write and pyserial's read are outside (the
virtual bench's ``--cpu-breakdown`` has them).
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.gps_nmea.driver import NmeaGps  # noqa: E402
from sim_backends.gps_emulator import HEADING_SENTENCE_TYPES, BytesCollector, GpsEmulator, stationary_truth  # noqa: E402


def _epochs(n: int, heading: bool, formatter: str = "template") -> tuple[list[bytes], float, float]:
    """The emulator's n epochs, one bytes a call to step, and the (CPU, wall) s they took."""
    sink = BytesCollector()
    truth = stationary_truth()
    if heading:
        lat_lon_h = truth(0.0)[:3]

        def truth(t_s: float, _base=lat_lon_h):  # noqa: F811 - a truth with a heading
            return (*_base, (0.0, 0.0, 0.0), 0.3, 0.0, 0.0)
    emulator = GpsEmulator(truth, sink, seed=1, formatter=formatter,
                           heading_sentences=HEADING_SENTENCE_TYPES if heading else ())
    chunks = []
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for k in range(n):
        emulator.step(float(k))
        chunks.append(bytes(sink.buffer))
        sink.buffer.clear()
    return chunks, time.process_time() - cpu0, time.perf_counter() - wall0


def _driver(chunks: list[bytes], parser: str) -> tuple[float, float, int]:
    gps = NmeaGps("loop://", parser=parser)
    fixes = 0
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for k, chunk in enumerate(chunks):
        fixes += len(gps.feed(chunk, float(k)))
    return time.process_time() - cpu0, time.perf_counter() - wall0, fixes


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--heading", action="store_true", help="a dual antenna's HDT, THS and PASHR too")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    n = args.epochs
    _epochs(5, args.heading)  # warm-up: numba kernels loaded
    _driver(_epochs(5, args.heading)[0], "compiled")
    results: dict[str, list[tuple[float, float]]] = {}
    for _ in range(args.repeats):
        for formatter in ("compiled", "template", "pynmeagps"):
            chunks, cpu, wall = _epochs(n, args.heading, formatter)
            results.setdefault(f"emulator {formatter}", []).append((cpu, wall))
        for parser in ("compiled", "table"):
            cpu, wall, fixes = _driver(chunks, parser)
            assert fixes >= n - 1, fixes
            results.setdefault(f"driver {parser}", []).append((cpu, wall))
    summary = {name: {"cpu_us_per_epoch": statistics.median(c for c, _ in runs) / n * 1e6,
                      "wall_us_per_epoch": statistics.median(w for _, w in runs) / n * 1e6}
               for name, runs in results.items()}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{n} epochs, {'with' if args.heading else 'without'} heading sentences, medians of {args.repeats}:")
        for name, figures in summary.items():
            print(f"  {name:22s} {figures['cpu_us_per_epoch']:8.1f} us CPU / epoch   "
                  f"{figures['wall_us_per_epoch']:8.1f} us wall")
    return 0 if all(math.isfinite(f["cpu_us_per_epoch"]) for f in summary.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
