"""Throughput of the navigation loop fed from memory (no transports).

Goal (issue 4): >= 1,000,000 IMU samples/s on one core. The streams are
produced up front so only the loop is timed; 10 Hz solutions are built and
delivered to a subscriber as in a run. Each figure is the median of
``--repeat`` passes over the same blocks, as wall-clock and as CPU time of
the process (the fair figure on a shared machine).

    python benchmarks/nav_loop.py [--hours H] [--block-s S] [--repeat N] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

from bench.rig.hardware import warm_up_kernels
from nav.loop import NavLoop, NavLoopConfig
from nav.imu_spec import load_imu_spec
from sim_backends.memory_feed import MemoryFeed
from sim_backends.motion import RotationScheme
from sim_backends.fast_path import SimulationConfig


def _one_pass(cfg, blocks, align_s: float) -> dict:
    loop = NavLoop(NavLoopConfig(cfg.lat_rad, cfg.lon_rad, imu_rate_hz=200.0, align_s=align_s))
    if not align_s:
        loop.start_from(MemoryFeed(cfg).true_state(), 0.0)
    received = [0]
    loop.subscribe(lambda sols: received.__setitem__(0, received[0] + len(sols)))  # count, keep nothing
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for b in blocks:
        loop.on_table(b.table)
        loop.on_imu(b.imu)
        loop.on_gps(b.gps)
    return {"wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0, "solutions": received[0],
            "max_block_wall_ms": loop.stats.max_block_wall_s * 1e3}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--block-s", type=float, default=1.0, help="IMU block length (1 s = 200 samples at 200 Hz)")
    ap.add_argument("--repeat", type=int, default=3, help="timed passes per figure (median reported)")
    ap.add_argument("--json", action="store_true")
    opts = ap.parse_args()
    if opts.repeat < 1:
        ap.error("--repeat: must be >= 1")
    cfg = SimulationConfig(load_imu_spec("harbin-fog"), RotationScheme("eight-sequence", math.radians(7), math.radians(0.7)),
                           duration_s=opts.hours * 3600, imu_rate_hz=200.0, align_s=600.0, seed=1)
    blocks = list(MemoryFeed(cfg, block_s=opts.block_s))
    samples = sum(len(b.imu) for b in blocks)
    # warm-up: load the compiled kernels (navigation and both alignment phases) outside the timing
    warm_up_kernels(NavLoopConfig(cfg.lat_rad, cfg.lon_rad, imu_rate_hz=200.0))
    results = {}
    for label, align in (("align+navigate", 600.0), ("navigate", 0.0)):
        passes = [_one_pass(cfg, blocks, align) for _ in range(opts.repeat)]
        wall = statistics.median(p["wall_s"] for p in passes)
        cpu = statistics.median(p["cpu_s"] for p in passes)
        results[label] = {"samples": samples, "wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
                          "samples_per_s": round(samples / wall), "samples_per_cpu_s": round(samples / cpu),
                          "passes": opts.repeat, "solutions": passes[0]["solutions"],
                          "max_block_wall_ms": round(max(p["max_block_wall_ms"] for p in passes), 3)}
    if opts.json:
        print(json.dumps(results, indent=2))
    else:
        for label, r in results.items():
            print(f"{label:16s} {r['samples_per_s']:>12,} samples/s wall, {r['samples_per_cpu_s']:>12,} samples/s CPU  "
                  f"({r['samples']:,} samples in {r['wall_s']} s wall / {r['cpu_s']} s CPU, median of {r['passes']}; "
                  f"{r['solutions']:,} solutions, max block {r['max_block_wall_ms']} ms)")
        print(f"blocks of {opts.block_s:g} s; goal >= 1,000,000 samples/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
