"""Run-log size per hour of a 200 Hz leg, with and without raw serial logging.

Writes a simulated leg through ``RunLogWriter`` with the rates of a real run:
IMU blocks of 1 s (200 samples, decoded from real 40-byte frames so the values
carry the device's float32 resolution), table status 100 Hz (each status also
as its CAN frame), GPS 1 Hz (with its NMEA bytes), nav 10 Hz. Chunks are flushed
every 0.5 s of log time, as the writer's wall-clock flusher does in a real-time
run. Prints bytes/hour measured on ``--duration`` seconds and extrapolated.

    .venv/bin/python benchmarks/log_size.py [--duration 600] [--json]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.log import RunLogWriter  # noqa: E402
from drivers.fog_imu.codec import decode_frames, encode_frames  # noqa: E402
from drivers.interfaces import FixQuality, GpsFix, TableMode, TableStatus
from nav.solution import NavSolution, NavStatus
from nav import earth  # noqa: E402
from nav.paper import HARBIN_LON_DEG  # noqa: E402

IMU_RATE_HZ = 200
TABLE_RATE_HZ = 100
NAV_RATE_HZ = 10
FLUSH_EVERY_S = 0.5  # the writer's default wall-clock flush interval
EARTH_RATE_RAD_S = earth.OMEGA_IE
LAT_RAD = math.radians(45.0)  # synthetic data: near, not at, the Harbin site
LON_RAD = math.radians(HARBIN_LON_DEG)


class _CanFrame:  # the python-can Message attributes the writer reads
    def __init__(self, arbitration_id, data, timestamp):
        self.arbitration_id, self.data, self.timestamp = arbitration_id, data, timestamp
        self.is_extended_id = self.is_remote_frame = self.is_error_frame = self.is_fd = False
        self.is_rx = True
        self.channel = "can0"


def write_leg(path: Path, duration_s: int, raw_serial: bool, seed: int = 1) -> dict:
    rng = np.random.default_rng(seed)
    dt_s = 1.0 / IMU_RATE_HZ
    table_rate_rad_s = math.radians(21.6)
    wall_start_s = time.perf_counter()
    with RunLogWriter(path, raw_serial=raw_serial, flush_interval_s=1.0) as log:
        for second in range(duration_s):
            # IMU: earth rate + gravity + noise, through the real frame codec.
            n = IMU_RATE_HZ
            index = second * n + np.arange(n)
            dtheta = (np.array([0.0, EARTH_RATE_RAD_S * math.cos(LAT_RAD), EARTH_RATE_RAD_S * math.sin(LAT_RAD)])
                      * dt_s + rng.normal(0.0, 1e-7, (n, 3)))
            dv = np.array([0.0, 0.0, 9.80665]) * dt_s + rng.normal(0.0, 1e-5, (n, 3))
            frames = encode_frames(dtheta, dv, index % 128, np.rint(index * dt_s * 1e6).astype(np.int64),
                                   temperature_c=25.0 + 0.1 * math.sin(second / 600))
            block, _ = decode_frames(frames)
            block.samples["device_time_s"] = index * dt_s  # unwrapped, as the driver reports
            log.write_imu_block(block)
            # The flusher would fire twice in this second of a real-time run.
            log.write_serial_chunk("imu", frames[: len(frames) // 2], second + 0.5 - 1e-3)
            log.flush()
            log.write_serial_chunk("imu", frames[len(frames) // 2:], second + 1.0 - 1e-3)

            statuses = []
            for k in range(TABLE_RATE_HZ):
                t_s = second + k / TABLE_RATE_HZ
                angle_rad = (table_rate_rad_s * t_s) % (2 * math.pi)
                statuses.append(TableStatus(t_s, angle_rad, table_rate_rad_s, TableMode.RATE, False,
                                            ack_counter=7))
                log.write_can_frame(_CanFrame(0x181, int(angle_rad * 1e6).to_bytes(4, "little")
                                              + int(table_rate_rad_s * 1e6).to_bytes(4, "little"), t_s))
            log.write_table_status(statuses)

            t_gps_s = float(second)
            fix = GpsFix(t_gps_s, LAT_RAD + rng.normal(0, 1e-7), LON_RAD + rng.normal(0, 1e-7),
                         30.0 + rng.normal(0, 1.0), (0.0, 0.0, 0.0), FixQuality.GPS, 9, 0.9, 1.2, t_gps_s + 0.05)
            log.write_gps_fixes(fix)
            nmea = (b"$GPGGA,123519,4500.000,N,12636.000,E,1,09,0.9,30.0,M,-5.0,M,,*47\r\n"
                    b"$GPRMC,123519,A,4500.000,N,12636.000,E,000.0,000.0,230394,,,A*6A\r\n"
                    b"$GPGST,123519,1.2,1.1,1.0,0.0,1.2,1.2,2.0*5B\r\n")
            log.write_serial_chunk("gps", nmea, t_gps_s + 0.05)

            solutions = [NavSolution(second + k / NAV_RATE_HZ, LAT_RAD + 1e-7 * second, LON_RAD,
                                     30.0 - 1e-3 * second, tuple(rng.normal(0, 0.1, 3)), 1e-5, -2e-5,
                                     rng.normal(0.3, 1e-4), rng.normal(0, 10), rng.normal(0, 10),
                                     NavStatus.NAVIGATING, (table_rate_rad_s * second) % (2 * math.pi))
                         for k in range(NAV_RATE_HZ)]
            log.write_nav_solutions(solutions)
            if second % 60 == 0:
                log.write_event(float(second), f"minute {second // 60}", name="campaign")
            log.flush()
    wall_s = time.perf_counter() - wall_start_s
    size_bytes = path.stat().st_size
    return {"raw_serial": raw_serial, "duration_s": duration_s, "bytes": size_bytes,
            "bytes_per_hour": size_bytes * 3600 / duration_s, "write_wall_s": round(wall_s, 2),
            "real_time_factor": round(duration_s / wall_s, 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=int, default=600, help="simulated seconds per log (default 600)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for raw_serial in (True, False):
            results.append(write_leg(Path(tmp) / f"leg_raw{int(raw_serial)}.mcap", args.duration, raw_serial))
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for r in results:
            print(f"raw serial {'on ' if r['raw_serial'] else 'off'}: {r['bytes_per_hour'] / 1e6:7.1f} MB/h "
                  f"({r['bytes_per_hour'] * 72 / 1e9:.2f} GB per 72 h; measured on {r['duration_s']} s, "
                  f"written {r['real_time_factor']}x real time)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
