"""Throughput of the navigation loop fed from memory (no transports).

Goal (issue 4): >= 1,000,000 IMU samples/s on one core. The streams are
produced up front so only the loop is timed; 10 Hz solutions are built and
delivered to a subscriber as in a run.

    python benchmarks/nav_loop.py [--hours H] [--block-s S] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

from nav.loop import NavLoop, NavLoopConfig
from sim_backends.imu_errors import load_imu_spec
from sim_backends.memory_feed import MemoryFeed
from sim_backends.motion import RotationScheme
from sim_backends.simulation import SimulationConfig


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--block-s", type=float, default=1.0, help="IMU block length (1 s = 200 samples at 200 Hz)")
    ap.add_argument("--json", action="store_true")
    opts = ap.parse_args()
    cfg = SimulationConfig(load_imu_spec("harbin-fog"), RotationScheme("eight-sequence", math.radians(7), math.radians(0.7)),
                           duration_s=opts.hours * 3600, imu_rate_hz=200.0, align_s=600.0, seed=1)
    blocks = list(MemoryFeed(cfg, block_s=opts.block_s))
    results = {}
    for label, align in (("align+navigate", 600.0), ("navigate", 0.0)):
        loop = NavLoop(NavLoopConfig(cfg.lat_rad, cfg.lon_rad, imu_rate_hz=200.0, align_s=align))
        if not align:
            loop.start_from(MemoryFeed(cfg).true_state(), 0.0)
        received = [0]
        loop.subscribe(lambda sols: received.__setitem__(0, received[0] + len(sols)))  # count, keep nothing
        # warm-up: load the compiled kernels outside the timing
        warm = NavLoop(NavLoopConfig(cfg.lat_rad, cfg.lon_rad, imu_rate_hz=200.0, align_s=0.0))
        warm.start_from(MemoryFeed(cfg).true_state(), 0.0)
        for b in blocks[:3]:
            warm.on_table(b.table)
            warm.on_imu(b.imu)
        t0 = time.perf_counter()
        for b in blocks:
            loop.on_table(b.table)
            loop.on_imu(b.imu)
            loop.on_gps(b.gps)
        wall = time.perf_counter() - t0
        samples = sum(len(b.imu) for b in blocks)
        results[label] = {"samples": samples, "wall_s": round(wall, 3), "samples_per_s": round(samples / wall),
                          "solutions": received[0], "max_block_wall_ms": round(loop.stats.max_block_wall_s * 1e3, 3)}
    if opts.json:
        print(json.dumps(results, indent=2))
    else:
        for label, r in results.items():
            print(f"{label:16s} {r['samples_per_s']:>12,} samples/s  ({r['samples']:,} samples in {r['wall_s']} s, "
                  f"{r['solutions']:,} solutions, max block {r['max_block_wall_ms']} ms)")
        print(f"blocks of {opts.block_s:g} s; goal >= 1,000,000 samples/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
