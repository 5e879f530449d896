"""Real-time nav loop latency at 1000 Hz: emulators in real time on one thread, the bench on another.

Goal (issue 4): frame arrival -> state updated p99 <= 5 ms, no unbounded queue.
The emulators (VirtualWorld stepped against the wall clock) write to their pty
and CAN links; the bench reads them through the real drivers, as on hardware.

    python benchmarks/nav_latency.py [--seconds 30] [--imu-rate 1000] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import threading
import time

import can

from bench.hardware_bench import HardwareBench, RealTimeClock
from drivers.fog_imu.driver import FogImu
from drivers.gps_nmea.driver import NmeaGps
from drivers.turntable_920e.driver import Turntable920E
from nav.loop import NavLoop, NavLoopConfig
from sim_backends.imu_errors import load_imu_spec
from sim_backends.world import VirtualWorld, WorldConfig


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--imu-rate", type=float, default=1000.0)
    ap.add_argument("--json", action="store_true")
    opts = ap.parse_args()
    lat, lon = math.radians(45.7), math.radians(126.6)
    world = VirtualWorld(WorldConfig(load_imu_spec("harbin-fog"), lat, lon, imu_rate_hz=opts.imu_rate, gps_rate_hz=10.0))
    stop = threading.Event()
    t0 = time.monotonic()

    def emulate():  # the devices, in real time
        while not stop.is_set():
            world.step(time.monotonic() - t0)
            time.sleep(0.0005)

    emulator = threading.Thread(target=emulate, daemon=True)
    emulator.start()
    clock = RealTimeClock(service_period_s=0.001)
    table = Turntable920E(bus=can.Bus(interface="virtual", channel=world.can_channel), clock=clock)
    imu = FogImu(world.imu_port, rate_hz=opts.imu_rate, read_timeout_s=0.0)
    gps = NmeaGps(world.gps_port)
    imu.open()
    gps.open()
    nav = NavLoop(NavLoopConfig(lat, lon, imu_rate_hz=opts.imu_rate, align_s=min(600.0, opts.seconds / 2),
                                coarse_align_s=min(60.0, opts.seconds / 4)))
    bench = HardwareBench(table, imu, gps, nav, clock)
    cpu0 = time.process_time()
    wall0 = time.monotonic()
    table.enable()
    table.rate_mode(math.radians(7.0), math.radians(0.7))
    clock.sleep(opts.seconds)
    wall = time.monotonic() - wall0
    cpu = time.process_time() - cpu0
    table.stop()  # while the table emulator still runs, so the stop is acknowledged
    stop.set()
    emulator.join(timeout=2.0)
    result = {
        "imu_rate_hz": opts.imu_rate, "seconds": round(wall, 2),
        "latency_ms": bench.latency.percentiles_ms(),
        "frames": imu.counters.frames, "crc_errors": imu.counters.crc_errors,
        "missing_frames": imu.counters.missing_frames,
        "cpu_percent_both_threads": round(100 * cpu / wall, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
    table.close(), imu.close(), gps.close(), world.close()
    print(json.dumps(result, indent=None if opts.json else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
