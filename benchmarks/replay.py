"""Throughput and memory of `bench replay` on a leg's log (issue 16: >= 1 M IMU samples/s from the log).

Per log, each as wall and CPU time (``time.process_time``, every thread: the fair figure on a shared
machine), the median of ``--repeat`` passes, in one process after a first replay has loaded the numba
kernels and the imports:

* ``stream``: read and navigate only (``stream_replay`` without an output log);
* ``verb``: the whole verb in process (``cmd_replay``: read, navigate, write the new log);
* ``fresh``: ``bench replay LOG -o OUT --json`` in a new process, once: CPU time and peak RSS of that
  process (its own getrusage), start-up (imports, kernel cache loads) included;
* ``--from-raw``: also the verb with ``--from-raw`` (the drivers' decoders; needs a log with raw serial);
* ``--breakdown``: one more pass of the verb with each part's CPU time (``time.thread_time`` of the thread
  that runs it, exclusive of the parts it calls): where the CPU goes, threads included.

With two logs or more, the marginal rate between the shortest and the longest: (samples_b - samples_a) /
(CPU_b - CPU_a), the start-up and other fixed costs cancelled.

    python benchmarks/replay.py LOG.mcap [LOG.mcap ...] [--repeat N] [--from-raw] [--breakdown] [--json]

Make a log with ``bench run CAMPAIGN --legs 2 --duration-override 2h -o RUN`` (and 24h).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.log import RunLogReader
from bench.log import reader as log_reader
from bench.log import writer as log_writer
from bench.review import replay

REPO = Path(__file__).resolve().parents[1]


def _timed(fn):
    wall0, cpu0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall0, time.process_time() - cpu0


def _verb(path: Path, from_raw: bool = False) -> dict:
    out = Path(tempfile.mkdtemp(prefix="replay-bench-")) / "out"
    args = argparse.Namespace(log=str(path), output=str(out), calibration=None, alignment_duration=None,
                              align_method=None, export_imu=None, json=False, from_raw=from_raw)
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # its one-line summary: not in this script's output
            replay.cmd_replay(args)
        return json.loads((out / "summary.json").read_text())
    finally:
        shutil.rmtree(out.parent, ignore_errors=True)


# the verb's parts timed by --breakdown: (owner, method, label); the label says which thread runs it
_PARTS = (
    (log_reader._ChunkDecoder, "unpack_group", "read: decompress, CRC, walk (2 unpack threads)"),
    (log_reader._ChunkDecoder, "chunk", "read: decode the wanted fields (decode thread)"),
    (replay.Feeder, "pump", "navigate: feeder + nav loop (main)"),
    (replay.SolutionSink, "flush", "write: encode solutions, take the copies (main)"),
    (log_writer.RunLogWriter, "write_encoded", "write: messages into mcap (main; chunks compressed when full)"),
    (log_writer.RunLogWriter, "flush", "write: periodic flush (flusher thread)"),
    (log_writer.RunLogWriter, "close", "write: close, summary, fsync (main)"),
)


@contextlib.contextmanager
def part_clock(parts=_PARTS):
    """Wrap the ``parts``' methods so each adds its thread's CPU time, less that of the wrapped parts it calls,
    to ``totals[label]``; restored on exit."""
    totals: dict[str, float] = {}
    local = threading.local()
    saved = []

    def wrap(fn, label):
        def timed(*args, **kwargs):
            stack = local.__dict__.setdefault("stack", [])
            frame = [time.thread_time(), 0.0]
            stack.append(frame)
            try:
                return fn(*args, **kwargs)
            finally:
                stack.pop()
                spent = time.thread_time() - frame[0]
                totals[label] = totals.get(label, 0.0) + spent - frame[1]
                if stack:
                    stack[-1][1] += spent
        return timed

    for owner, name, label in parts:
        raw = owner.__dict__[name]
        saved.append((owner, name, raw))
        fn = raw.__func__ if isinstance(raw, staticmethod) else raw
        setattr(owner, name, staticmethod(wrap(fn, label)) if isinstance(raw, staticmethod) else wrap(fn, label))
    try:
        yield totals
    finally:
        for owner, name, raw in saved:
            setattr(owner, name, raw)


def breakdown(path: Path) -> dict:
    """One pass of the verb (warm) with the CPU time of each part; ``main, other``: the main thread's time
    outside the parts (set-up, the reads' hand-out, the summary)."""
    with part_clock() as totals:
        main0, wall0, cpu0 = time.thread_time(), time.perf_counter(), time.process_time()
        _verb(path)
        main, wall, cpu = time.thread_time() - main0, time.perf_counter() - wall0, time.process_time() - cpu0
    main_parts = sum(v for k, v in totals.items() if "(main" in k)
    parts = {k: round(v, 3) for k, v in totals.items()}
    parts["main, other"] = round(main - main_parts, 3)
    parts["threads, other (not timed)"] = round(cpu - main - sum(v for k, v in totals.items() if "(main" not in k), 3)
    return {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "main_thread_cpu_s": round(main, 3), "parts_cpu_s": parts}


# the verb in a new process, which reports its own CPU time and peak RSS on its last stderr line
_CHILD = ("import json, resource, sys\n"
          "from bench.cli import main\n"
          "rc = main(sys.argv[1:])\n"
          "u = resource.getrusage(resource.RUSAGE_SELF)\n"
          "print(json.dumps({'cpu_s': u.ru_utime + u.ru_stime, 'max_rss_kb': u.ru_maxrss}), file=sys.stderr)\n"
          "sys.exit(rc)\n")


def fresh_process(path: Path) -> dict:
    """The verb in a new process: its wall and CPU time and peak RSS (start-up included)."""
    out = Path(tempfile.mkdtemp(prefix="replay-bench-")) / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    try:
        wall0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _CHILD, "replay", str(path), "-o", str(out), "--json"],
                              capture_output=True, text=True, env=env, cwd=REPO, timeout=3600)
        wall = time.perf_counter() - wall0
    finally:
        shutil.rmtree(out.parent, ignore_errors=True)
    lines = proc.stderr.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"bench replay {path}: exit {proc.returncode}: {proc.stderr.strip()[-300:]}")
    usage = json.loads(lines[-1])
    return {"wall_s": round(wall, 3), "cpu_s": round(usage["cpu_s"], 3), "max_rss_mb": round(usage["max_rss_kb"] / 1024),
            "max_position_error_m": json.loads(proc.stdout)["max_position_error_m"]}


def bench_log(path: Path, repeat: int, from_raw: bool, parts: bool = False) -> dict:
    reader = RunLogReader(path)
    cfg, _ = replay.leg_config(reader)
    summary = _verb(path)  # warm: kernels, imports and page cache
    figures = {"stream": [], "verb": []}
    if from_raw:
        figures["verb_from_raw"] = []
    for _ in range(repeat):
        _, wall, cpu = _timed(lambda: replay.stream_replay(RunLogReader(path), cfg, None, on_columns=lambda c: None))
        figures["stream"].append((wall, cpu))
        _, wall, cpu = _timed(lambda: _verb(path))
        figures["verb"].append((wall, cpu))
        if from_raw:
            _, wall, cpu = _timed(lambda: _verb(path, from_raw=True))
            figures["verb_from_raw"].append((wall, cpu))
    n = summary["samples"]
    result = {"log": str(path), "log_bytes": path.stat().st_size, "samples": n, "blocks": summary["blocks"],
              "passes": repeat, "max_position_error_m": summary["max_position_error_m"]}
    for name, passes in figures.items():
        wall = statistics.median(p[0] for p in passes)
        cpu = statistics.median(p[1] for p in passes)
        result[name] = {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "samples_per_s": round(n / wall),
                        "samples_per_cpu_s": round(n / cpu)}
    if parts:
        result["breakdown"] = breakdown(path)
    fresh = fresh_process(path)
    if fresh["cpu_s"]:
        fresh["samples_per_cpu_s"] = round(n / fresh["cpu_s"])
    fresh["samples_per_s"] = round(n / fresh["wall_s"])
    result["fresh"] = fresh
    return result


def marginal(results: list[dict]) -> dict | None:
    """(samples_b - samples_a) / (CPU_b - CPU_a) between the shortest and the longest log."""
    if len(results) < 2:
        return None
    a, b = min(results, key=lambda r: r["samples"]), max(results, key=lambda r: r["samples"])
    out = {"from": a["log"], "to": b["log"]}
    for name in ("verb", "fresh"):
        ca, cb = a[name].get("cpu_s"), b[name].get("cpu_s")
        if ca is not None and cb is not None and cb > ca:
            out[f"{name}_samples_per_cpu_s"] = round((b["samples"] - a["samples"]) / (cb - ca))
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("logs", nargs="+", metavar="LOG.mcap")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--from-raw", action="store_true", help="also time the verb with --from-raw")
    ap.add_argument("--breakdown", action="store_true", help="also one pass with each part's CPU time")
    ap.add_argument("--json", action="store_true")
    opts = ap.parse_args()
    if opts.repeat < 1:
        ap.error("--repeat: must be >= 1")
    results = [bench_log(Path(p), opts.repeat, opts.from_raw, opts.breakdown) for p in opts.logs]
    doc = {"logs": results, "marginal": marginal(results), "load_average": list(os.getloadavg())}
    if opts.json:
        print(json.dumps(doc, indent=2))
        return 0
    for r in results:
        print(f"{r['log']}: {r['samples']:,} samples, {r['blocks']:,} blocks, {r['log_bytes'] / 1e6:,.0f} MB "
              f"(median of {r['passes']})")
        for name in ("stream", "verb", "verb_from_raw", "fresh"):
            if name in r:
                f = r[name]
                cpu = f"{f['samples_per_cpu_s']:>11,} samples/s CPU ({f['cpu_s']} s)" if f.get("cpu_s") else ""
                print(f"  {name:13s} {f['samples_per_s']:>11,} samples/s wall ({f['wall_s']} s), {cpu}"
                      + (f"; peak RSS {f['max_rss_mb']:,} MB" if f.get("max_rss_mb") else ""))
        if "breakdown" in r:
            b = r["breakdown"]
            print(f"  breakdown     {b['cpu_s']} s CPU ({b['main_thread_cpu_s']} s main thread), {b['wall_s']} s wall:")
            for label, spent in sorted(b["parts_cpu_s"].items(), key=lambda kv: -kv[1]):
                print(f"    {spent:8.3f} s  {label}")
    if doc["marginal"]:
        print(f"marginal: {doc['marginal']}")
    print("goal: >= 1,000,000 samples/s for the verb")
    return 0


if __name__ == "__main__":
    sys.exit(main())
