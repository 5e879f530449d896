"""Speed of `bench view --save` and `bench report` on a 72 h, 200 Hz leg log.

Writes a synthetic leg through ``RunLogWriter`` (IMU blocks of 1 s at 200 Hz,
table status and its CAN frames at 100 Hz, nav 10 Hz, GPS 1 Hz, an event per
hour; raw serial off as on the virtual bench). Its horizontal position error is
a known ramp + Schuler + Earth-rate oscillation, so the report's fit can be
checked too. Then times each command in a fresh process: wall time, CPU time
(all threads: the reader decompresses and decodes on a second one) and peak
memory of the child. Goals: view ≤ 60 s, report ≤ 30 s, ≤ 2 GB.

    .venv/bin/python benchmarks/view_report.py [--hours 72] [--log PATH] [--runs N] [--keep] [--json]

``--log PATH`` reuses (or, if missing, writes and keeps) the log at PATH: writing
the 72 h log takes ~4 min, so write it once while iterating. ``--runs N``: the
median of N runs of each command.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench.log import RunLogWriter  # noqa: E402
from drivers.interfaces import IMU_SAMPLE_DTYPE, FixQuality, GpsFix, ImuBlock, TableMode
from nav.solution import NavStatus
from nav.earth import NMI_M, OMEGA_IE as EARTH_RATE_RAD_S, SCHULER_PERIOD_S  # noqa: E402
from nav.paper import HARBIN_LON_DEG  # noqa: E402

EARTH_PERIOD_S = 86164.1  # sidereal day
LAT_RAD = math.radians(45.0)  # synthetic leg: near, not at, the Harbin site
LON_RAD = math.radians(HARBIN_LON_DEG)
GOALS = {"view_s": 60.0, "report_s": 30.0, "memory_bytes": 2e9}


def write_synthetic_leg(path, duration_s: float, *, imu_rate_hz: int = 200, table_rate_hz: int = 100,
                        nav_rate_hz: int = 10, ramp_nmi_per_h: float = 0.3, offset_nmi: float = 1.0,
                        schuler_amplitude_nmi: float = 0.4, schuler_period_s: float = SCHULER_PERIOD_S,
                        earth_amplitude_nmi: float = 0.8, earth_period_s: float = EARTH_PERIOD_S,
                        noise_m: float = 20.0, gyro_spike_at_s: float | None = None, raw_can: bool = True,
                        rate_dps: float = 21.6, accel_dps2: float = 10.0, seed: int = 1, block_s: int = 1,
                        flush_every_block: bool = False) -> dict:
    """A leg log whose north position error is ``offset + ramp t + A_s sin(2π t/P_s) +
    A_e sin(2π t/P_e)`` (+ noise; east 0), so the horizontal error is that too.
    ``gyro_spike_at_s``: one IMU sample with a large x rate (a peak decimation must keep).
    ``block_s``: seconds per IMU block / write call (1 as the real driver; more is faster
    to write, for tests that only need the nav stream). ``flush_every_block``: flush
    after every block, as the writer's wall-clock flusher does in a real-time run (a
    bulky and a review chunk per second of log; written as fast as possible, a flush
    holds ~2 min).
    Returns the true parameters."""
    rng = np.random.default_rng(seed)
    rate_rad_s = math.radians(rate_dps)
    truth = dict(ramp_nmi_per_h=ramp_nmi_per_h, offset_nmi=offset_nmi, schuler_amplitude_nmi=schuler_amplitude_nmi,
                 schuler_period_s=schuler_period_s, earth_amplitude_nmi=earth_amplitude_nmi,
                 earth_period_s=earth_period_s, duration_s=duration_s)

    def north_error_m(t_s):
        return NMI_M * (offset_nmi + ramp_nmi_per_h * t_s / 3600
                        + schuler_amplitude_nmi * np.sin(2 * np.pi * t_s / schuler_period_s)
                        + earth_amplitude_nmi * np.sin(2 * np.pi * t_s / earth_period_s))

    def north_rate_mps(t_s):
        return NMI_M * (ramp_nmi_per_h / 3600
                        + schuler_amplitude_nmi * 2 * np.pi / schuler_period_s
                        * np.cos(2 * np.pi * t_s / schuler_period_s)
                        + earth_amplitude_nmi * 2 * np.pi / earth_period_s * np.cos(2 * np.pi * t_s / earth_period_s))

    log = RunLogWriter(path, raw_serial=False, raw_can=raw_can,
                       metadata={"leg": "1", "rate_dps": repr(rate_dps), "accel_dps2": repr(accel_dps2),
                                 "synthetic": "true"})
    seconds = int(math.ceil(duration_s))
    imu_dt_s = 1.0 / imu_rate_hz
    imu_rate_hz, table_rate_hz, nav_rate_hz = imu_rate_hz * block_s, table_rate_hz * block_s, nav_rate_hz * block_s
    for block in range(0, seconds, block_s):
        second = block
        # IMU: Earth rate + gravity + noise, 1 s blocks.
        index = second * imu_rate_hz // block_s + np.arange(imu_rate_hz)
        samples = np.zeros(imu_rate_hz, IMU_SAMPLE_DTYPE)
        samples["device_time_s"] = index * imu_dt_s
        samples["dtheta_rad"] = (np.array([0.0, EARTH_RATE_RAD_S * math.cos(LAT_RAD), EARTH_RATE_RAD_S
                                           * math.sin(LAT_RAD) + rate_rad_s]) * imu_dt_s
                                 + rng.normal(0.0, 1e-7, (imu_rate_hz, 3)))
        samples["dv_mps"] = np.array([0.0, 0.0, 9.80665]) * imu_dt_s + rng.normal(0.0, 1e-5, (imu_rate_hz, 3))
        if gyro_spike_at_s is not None and second <= gyro_spike_at_s < second + block_s:
            samples["dtheta_rad"][int((gyro_spike_at_s - second) / imu_dt_s), 0] = math.radians(5.0) * imu_dt_s
        samples["sequence"] = index % 128
        samples["status"] = 0x77
        samples["temperature_c"] = 25.0
        log.write_imu_block(ImuBlock(samples))
        # Table: constant rate, its status and CAN frame at 100 Hz.
        table_time_s = second + np.arange(table_rate_hz) * (block_s / table_rate_hz)
        angle_rad = (rate_rad_s * table_time_s) % (2 * math.pi)
        log.write_table_status_columns(time_s=table_time_s, angle_rad=angle_rad,
                                       rate_rad_s=np.full(table_rate_hz, rate_rad_s),
                                       mode=[int(TableMode.RATE)] * table_rate_hz, ack_counter=[7] * table_rate_hz)
        if raw_can:
            angle_counts = (angle_rad * 1e6).astype(np.int64)
            payloads = [int(a).to_bytes(4, "little") + int(rate_rad_s * 1e6).to_bytes(4, "little")
                        for a in angle_counts]
            log.write_can_frame_columns(time_s=table_time_s, id=[0x181] * table_rate_hz, data=payloads, bus="can0")
        # Nav: north error as above, its rate as north velocity error (GPS velocity is 0).
        nav_time_s = second + np.arange(nav_rate_hz) * (block_s / nav_rate_hz)
        error_n_m = north_error_m(nav_time_s) + rng.normal(0.0, noise_m, nav_rate_hz)
        n = nav_rate_hz
        log.write_nav_solution_columns(
            time_s=nav_time_s, lat_rad=LAT_RAD + error_n_m / 6.37e6, lon_rad=np.full(n, LON_RAD),
            height_m=np.full(n, 30.0), vel_east_mps=rng.normal(0, 0.01, n), vel_north_mps=north_rate_mps(nav_time_s),
            vel_up_mps=np.zeros(n), roll_rad=np.zeros(n), pitch_rad=np.zeros(n),
            heading_rad=np.full(n, math.radians(30.0)) + rng.normal(0, 1e-4, n),
            position_error_north_m=error_n_m, position_error_east_m=np.zeros(n),
            status=[int(NavStatus.NAVIGATING)] * n, table_angle_rad=angle_rad[::table_rate_hz // nav_rate_hz])
        log.write_gps_fixes(GpsFix(float(second), LAT_RAD, LON_RAD, 30.0, (0.0, 0.0, 0.0), FixQuality.GPS, 9, 0.9,
                                   1.2, second + 0.05))
        if second % 3600 < block_s:
            log.write_event(float(second), f"hour {second // 3600}", name="campaign")
        if flush_every_block:
            log.flush()
    log.close()
    return truth


def _timed(command: list[str]) -> dict:
    """Run ``command``; wall time, CPU time (user + system, all its threads) and peak
    resident memory of the child. ru_maxrss of RUSAGE_CHILDREN is the max over all
    children so far, so it is only known when this child set a new max; the child
    reports its own (``_PEAK_RSS``) to be sure."""
    started = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run(command, capture_output=True, text=True)
    wall_s = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    stdout, _, peak_kib = done.stdout.strip().rpartition(_PEAK_RSS)
    return {"wall_s": round(wall_s, 1), "cpu_s": round(cpu_s, 1), "peak_memory_bytes": int(peak_kib) * 1024,
            "stdout": stdout.strip()}


_PEAK_RSS = "peak_rss_kib="
# Run a bench command's main in this child and print its own peak RSS last.
_CHILD = ("import resource, sys; from bench.cli import main; code = main(['{verb}', *sys.argv[1:]]); "
          "print('" + _PEAK_RSS + "' + str(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)); sys.exit(code)")


def _median_run(command: list[str], runs: int) -> dict:
    """``runs`` runs of ``command``: the median wall and CPU time, the largest peak memory."""
    results = [_timed(command) for _ in range(runs)]
    out = dict(results[0])
    for key in ("wall_s", "cpu_s"):
        values = sorted(r[key] for r in results)
        out[key] = values[len(values) // 2]
        out[key + "_all"] = [r[key] for r in results]
    out["peak_memory_bytes"] = max(r["peak_memory_bytes"] for r in results)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=72.0)
    parser.add_argument("--log", type=Path, help="reuse this log (written there if missing)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary directory")
    parser.add_argument("--runs", type=int, default=1, help="runs of each command (median reported)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="view_report_"))
    log_path = args.log or tmp / "leg1.mcap"
    results: dict = {"hours": args.hours}
    if not log_path.exists():
        started = time.perf_counter()
        write_synthetic_leg(log_path, args.hours * 3600)
        results["write_s"] = round(time.perf_counter() - started, 1)
    results["log_bytes"] = log_path.stat().st_size
    python = sys.executable
    # Each in its own process, so ru_maxrss is that command's peak alone (view first: the larger).
    # Each in its own process, so its peak memory is that command's alone.
    view_cmd = [python, "-c", _CHILD.format(verb="view"), str(log_path), "--save", str(tmp / "leg1.rrd")]
    report_cmd = [python, "-c", _CHILD.format(verb="report"), str(log_path), "-o", str(tmp / "report")]
    started_load = os.getloadavg()
    results["view"] = _median_run(view_cmd, args.runs)
    results["view"]["rrd_bytes"] = (tmp / "leg1.rrd").stat().st_size
    results["report"] = _median_run(report_cmd, args.runs)
    results["load_average_start_end"] = [round(started_load[0], 2), round(os.getloadavg()[0], 2)]
    for name, goal_s in (("view", GOALS["view_s"]), ("report", GOALS["report_s"])):
        r = results[name]
        r["goal_s"] = goal_s
        r["ok"] = r["wall_s"] <= goal_s and (r["peak_memory_bytes"] or 0) <= GOALS["memory_bytes"]
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(f"log: {args.hours:g} h at 200 Hz, {results['log_bytes'] / 1e9:.2f} GB"
              + (f" (written in {results['write_s']} s)" if "write_s" in results else ""))
        for name in ("view", "report"):
            r = results[name]
            memory = f"{r['peak_memory_bytes'] / 1e9:.2f} GB" if r["peak_memory_bytes"] else "n/a"
            print(f"bench {name:6s}: {r['wall_s']:6.1f} s (goal {r['goal_s']:.0f} s; CPU {r['cpu_s']:.1f} s), "
                  f"peak memory {memory} (goal 2 GB) -> {'ok' if r['ok'] else 'OVER'}")
        print(f"load average (1 min) at start / end: {results['load_average_start_end']} on {os.cpu_count()} cores")
        print(results["view"]["stdout"])
        print(results["report"]["stdout"])
    if args.keep or args.log:
        print(f"kept: {tmp}")
    else:
        import shutil
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if all(results[n]["ok"] for n in ("view", "report")) else 1


if __name__ == "__main__":
    raise SystemExit(main())
