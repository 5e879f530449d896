"""Throughput and memory of the fast path (truth + IMU errors + strapdown).

Goal (issue 2): >= 3,000,000 IMU samples/s on one core; a 72 h, 1000 Hz run
with peak RSS <= 500 MB. Runs each case in a fresh process so the compile
cache, start-up and memory are measured as a user sees them.

    python benchmarks/simulate_fast_path.py [--quick] [--json]
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

CASES = [
    # (label, bench simulate arguments)
    ("paper-group1 21.6 °/s 72 h 200 Hz", ["--imu", "paper-group1", "--rate", "21.6", "--duration", "72h"]),
    ("harbin-fog 7 °/s 72 h 200 Hz (noise on)", ["--imu", "harbin-fog", "--rate", "7", "--accel", "0.7", "--duration", "72h"]),
    ("harbin-fog 7 °/s 72 h 1000 Hz (memory)", ["--imu", "harbin-fog", "--rate", "7", "--accel", "0.7", "--duration", "72h",
                                                "--imu-rate", "1000"]),
]


def run_case(args: list[str]) -> dict:
    code = ("import json,resource,sys;from bench.cli import main;"
            "rc=main(sys.argv[1:]);"
            "print(json.dumps({'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss/1024}), file=sys.stderr)")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, "simulate", *args, "--json"], capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    result = json.loads(proc.stdout)
    result.update(json.loads(proc.stderr.strip().splitlines()[-1]))
    result["process_wall_s"] = round(wall, 2)
    return result


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="2 h instead of 72 h")
    ap.add_argument("--json", action="store_true")
    opts = ap.parse_args()
    rows = []
    for label, args in CASES:
        if opts.quick:
            args = [a if a != "72h" else "2h" for a in args]
        r = run_case(args)
        rows.append({"case": label, "samples": r["samples"], "samples_per_s": r["samples_per_s"],
                     "kernel_wall_s": r["wall_s"], "process_wall_s": r["process_wall_s"],
                     "peak_rss_mb": round(r["peak_rss_mb"], 1),
                     "max_position_error_nmi": round(r["max_position_error_nmi"], 3)})
    if opts.json:
        print(json.dumps(rows, indent=2))
    else:
        print(f"{'case':45s} {'samples/s':>12s} {'wall s':>8s} {'RSS MB':>8s}")
        for r in rows:
            print(f"{r['case']:45s} {r['samples_per_s']:>12,} {r['process_wall_s']:>8.1f} {r['peak_rss_mb']:>8.1f}")
        print("goal: >= 3,000,000 samples/s on one core; peak RSS <= 500 MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
