"""Throughput of a Monte Carlo of 72 h legs (bench study montecarlo), in runs per core-minute.

    .venv/bin/python benchmarks/montecarlo.py                 # 8 runs (short default)
    .venv/bin/python benchmarks/montecarlo.py --runs 1000     # the full figure
    .venv/bin/python benchmarks/montecarlo.py --scheduler tcp://127.0.0.1:8786

Each run: one Group-1-class sensor drawn from the spec as 1σ, a 72 h leg, back-and-forth
scheme at 21.6 °/s, dwell 45 s, instantaneous rate steps, stationary at 45.7° N.
Two figures are printed: runs / (wall minutes × workers) — what a user gets, pool start-up
and the first numba load in each worker included — and runs / (sum of per-run simulate()
seconds / 60) — the pure per-core speed.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from bench.studies import study  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--imu", default="paper-group1")
    ap.add_argument("--rate", default="21.6", help="°/s")
    ap.add_argument("--duration", default="72h")
    ap.add_argument("--imu-rate", default="100", help="Hz (default 100, the study default)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    doc = study.run_montecarlo(a.imu, a.runs, a.rate, a.duration, seed=0, workers=a.workers, scheduler=a.scheduler,
                               imu_rate=a.imu_rate)
    wall = time.perf_counter() - t0
    t = doc["timing_s"]
    workers = t["workers"]
    per_core_min_wall = a.runs / (wall / 60.0 * workers)
    out = {
        "runs": a.runs, "imu": a.imu, "rate_dps": float(a.rate), "duration": a.duration, "imu_rate_hz": float(a.imu_rate),
        "workers": workers, "engine": t["engine"], "wall_s": round(wall, 2),
        "runs_per_core_minute_wall": round(per_core_min_wall, 2),
        "runs_per_core_minute_simulate": t["runs_per_core_minute"],
        "seconds_per_run_simulate": round(t["run_seconds_sum"] / a.runs, 2),
        "samples_per_s_per_core": t["samples_per_s_per_run"],
        "envelope": doc["envelope"],
        "load_average": os.getloadavg(),
    }
    if a.json:
        print(json.dumps(out))
    else:
        e = doc["envelope"][0]
        print(f"{a.runs} runs x {a.duration} ({a.imu}, {a.rate} °/s back-and-forth, {a.imu_rate} Hz) "
              f"in {wall:.1f} s on {workers} workers ({t['engine']})")
        print(f"  {per_core_min_wall:.2f} runs per core-minute (wall x workers); "
              f"{t['runs_per_core_minute']:.2f} runs per core-minute (simulate() time only, "
              f"{out['seconds_per_run_simulate']:.2f} s/run, {t['samples_per_s_per_run']:,} samples/s)")
        print(f"  max position error: median {e['median_nmi']:.2f} nmi, 95 % {e['p95_nmi']:.2f} nmi "
              f"(load average {out['load_average'][0]:.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
