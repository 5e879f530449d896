"""CPU of the GPS driver's port read on a pty (issue 18): the emulator's epoch written to a pty's
master, the driver's ``read_fixes`` on the slave, one epoch a call as the virtual bench does it;
the driver's descriptor read (``NmeaGps._read_fd``) against pyserial's ``read``, alternating in one
process so the machine's load falls on both alike.

    python benchmarks/gps_read_path.py [--epochs 3000] [--repeats 5] [--json]

Figures: µs of CPU (time.process_time) and wall per epoch (= per simulated second at 1 Hz), the
median of ``--repeats``, for the write and the read together (the write is the same on both).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.gps_nmea.driver import NmeaGps  # noqa: E402
from sim_backends.gps_emulator import BytesCollector, GpsEmulator, stationary_truth  # noqa: E402
from sim_backends.pty_link import open_pty  # noqa: E402


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


def _epochs(n: int) -> list[bytes]:
    sink, out = BytesCollector(), []
    emulator = GpsEmulator(stationary_truth(45.7, 126.6, 150.0), sink, rate_hz=1.0, seed=1)
    for k in range(n):
        emulator.step(k + 0.5)
        out.append(bytes(sink.buffer))
        sink.buffer.clear()
    return out


class _PyserialRead(NmeaGps):
    """The driver with the descriptor read off: pyserial's ``read``, as on a URL port."""

    _fd = property(lambda self: None)


def _run(epochs: list[bytes], pyserial: bool) -> tuple[float, float, int]:
    link = open_pty()
    clock = _Clock()
    driver = (_PyserialRead if pyserial else NmeaGps)(link.slave_path, clock=clock)
    driver.open()
    assert (driver._fd is None) == pyserial
    fixes = 0
    try:
        c0, w0 = time.process_time(), time.perf_counter()
        for data in epochs:
            link.write(data)
            clock.t += 1.0
            fixes += len(driver.read_fixes())
        c1, w1 = time.process_time(), time.perf_counter()
    finally:
        driver.close()
        link.close()
    return (c1 - c0) / len(epochs) * 1e6, (w1 - w0) / len(epochs) * 1e6, fixes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--epochs", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    epochs = _epochs(args.epochs)
    _run(epochs[:50], False), _run(epochs[:50], True)  # warm: the scanner's compile, the first opens
    results = {"descriptor": [], "pyserial": []}
    fixes = set()
    for _ in range(args.repeats):
        for name, pyserial in (("descriptor", False), ("pyserial", True)):
            cpu, wall, n = _run(epochs, pyserial)
            results[name].append((cpu, wall))
            fixes.add(n)
    assert len(fixes) == 1, f"the two reads gave different fix counts: {fixes}"
    out = {name: {"cpu_us_per_epoch": statistics.median(c for c, _ in r),
                  "wall_us_per_epoch": statistics.median(w for _, w in r)} for name, r in results.items()}
    out["fixes"] = fixes.pop()
    if args.json:
        print(json.dumps(out, indent=2))
        return
    for name in ("pyserial", "descriptor"):
        print(f"{name:>10}: {out[name]['cpu_us_per_epoch']:6.1f} µs CPU, {out[name]['wall_us_per_epoch']:6.1f} µs wall "
              f"an epoch (write + read_fixes, median of {args.repeats})")
    print(f"fixes: {out['fixes']} of {args.epochs} epochs, the same on both")


if __name__ == "__main__":
    main()
