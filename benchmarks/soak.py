"""Real-time soak (issue 8): standalone emulators in another process, the bench here.

``bench devices emulate`` runs as a subprocess (turntable behind an slcan
adapter on a pty, IMU and GPS on ptys, in real time). This process is the
bench exactly as on hardware: the real drivers (Turntable920E over slcan,
FogImu, NmeaGps) serviced by ``HardwareBench`` through a ``RealTimeClock``,
feeding the ``NavLoop``. The table turns at 7 deg/s for the whole run.

Goals (a run fails, exit status 1, when any is missed):
  * zero frames lost: no IMU sequence gap / missing frame / CRC error, no bad
    NMEA sentence, no turntable frame dropped (status gaps <= 3 periods);
  * RSS growth < 20 MB (from the end of the warm-up to the end);
  * CPU of the bench process < 50 % of one core (user + system, whole process);
  * nav latency p99 <= 5 ms (frame arrival -> nav state updated, HardwareBench's bound).

    .venv/bin/python benchmarks/soak.py --minutes 30            # full soak (make soak)
    .venv/bin/python benchmarks/soak.py --minutes 2 --json      # CI
    .venv/bin/python benchmarks/soak.py --seconds 25 --warmup-s 8 --max-cpu-percent 90 ...  (tests)

Rates: IMU 1000 Hz (``--imu-rate``), table status 100 Hz (fixed by the DBC /
emulator), GPS 10 Hz (``--gps-rate``).

Both processes run at SCHED_FIFO priority 20 (``--realtime-priority``, 0 = off),
as ``bench run --hardware`` does with ``[devices.host]``: the emulators stand in
for devices that keep their own time, however busy the host is.

Prints one JSON object (progress lines go to stderr).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from bench.rig import realtime  # noqa: E402
from bench.rig.hardware import HardwareBench, RealTimeClock, warm_up_kernels  # noqa: E402
from drivers.fog_imu.driver import FogImu  # noqa: E402
from drivers.gps_nmea.driver import NmeaGps  # noqa: E402
from drivers.turntable_920e.driver import Turntable920E  # noqa: E402
from nav.loop import NavLoop, NavLoopConfig  # noqa: E402
from nav.paper import HARBIN_LAT_DEG, HARBIN_LON_DEG  # noqa: E402

LAT_DEG, LON_DEG = HARBIN_LAT_DEG, HARBIN_LON_DEG  # the emulator's default site (WorldConfig)
TABLE_STATUS_HZ = 100.0
GOALS = {"frames_lost": 0, "rss_growth_mb": 20.0, "cpu_percent": 50.0, "latency_p99_ms": 5.0}

_EMULATOR = "import sys; from bench.cli import main; sys.exit(main(sys.argv[1:]))"


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


class Emulator:
    """``bench devices emulate`` as a child process with its links in a private directory."""

    def __init__(self, link_dir: Path, imu_rate_hz: float, gps_rate_hz: float, duration_s: float, seed: int,
                 realtime_priority: int = 0):
        self.links = {"can": link_dir / "turntable-can", "imu": link_dir / "imu", "gps": link_dir / "gps"}
        self.gps_rate_hz = gps_rate_hz
        args = ["devices", "emulate", "--imu-rate", f"{imu_rate_hz:g}", "--can-link", str(self.links["can"]),
                "--imu-link", str(self.links["imu"]), "--gps-link", str(self.links["gps"]),
                "--duration", f"{duration_s:.0f}s", "--seed", str(seed), "--gps-rate", f"{gps_rate_hz:g}",
                "--realtime-priority", str(realtime_priority)]
        self.log_path = link_dir / "emulator.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-c", _EMULATOR, *args], cwd=REPO, stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    def wait_ready(self, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"emulator exited ({self.proc.returncode}): {self.output()[-2000:]}")
            if all(p.exists() for p in self.links.values()) and "use them:" in self.output():
                return
            time.sleep(0.05)
        raise RuntimeError(f"emulator not ready after {timeout_s:g} s: {self.output()[-2000:]}")

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()
        return self.proc.returncode


def run(duration_s: float, warmup_s: float, imu_rate_hz: float, gps_rate_hz: float, seed: int,
        progress: bool, realtime_priority: int = 20) -> dict:
    with tempfile.TemporaryDirectory(prefix="rsins-soak-") as tmp:
        emu = Emulator(Path(tmp), imu_rate_hz, gps_rate_hz, duration_s + warmup_s + 60.0, seed, realtime_priority)
        table = imu = gps = bench = None
        try:
            emu.wait_ready()
            lat, lon = math.radians(LAT_DEG), math.radians(LON_DEG)
            nav = NavLoop(NavLoopConfig(lat, lon, imu_rate_hz=imu_rate_hz,
                                        align_s=min(600.0, max(30.0, duration_s / 4)),
                                        coarse_align_s=min(60.0, max(10.0, duration_s / 8))))
            warm_up_kernels(nav.cfg)  # as open_hardware_bench does for `bench run --hardware`
            clock = RealTimeClock(service_period_s=0.001)
            table = Turntable920E(interface="slcan", channel=str(emu.links["can"]), bitrate=1_000_000,
                                  sleep_after_open=0, clock=clock)
            imu = FogImu(str(emu.links["imu"]), rate_hz=imu_rate_hz, read_timeout_s=0.0)
            gps = NmeaGps(str(emu.links["gps"]))
            imu.open()
            gps.open()
            bench = HardwareBench(table, imu, gps, nav, clock, realtime.enter(realtime_priority))

            # table status: every frame's device time, to find gaps (a lost frame = a 2-period gap)
            status_times: list[float] = []
            fixes = [0]
            original_poll = table.poll

            def poll_and_keep():
                records = original_poll()
                status_times.extend(r.time_s for r in records)
                return records

            table.poll = poll_and_keep
            original_read_fixes = gps.read_fixes

            def read_fixes_and_count():
                got = original_read_fixes()
                fixes[0] += len(got)
                return got

            gps.read_fixes = read_fixes_and_count

            table.enable()
            table.rate_mode(math.radians(7.0), math.radians(0.7))
            clock.sleep(warmup_s)  # JIT, alignment start, first pages touched
            # discard what the warm-up saw: the goals apply to the steady state
            c0 = imu.counters
            base = dict(frames=c0.frames, missing=c0.missing_frames, gaps=c0.sequence_gaps, crc=c0.crc_errors,
                        discarded=c0.discarded_bytes, gps_bad=gps.counters.bad_checksums,
                        gps_unparsed=gps.counters.unparsed, fixes=fixes[0], status=len(status_times),
                        tt=dict(vars(table.counters)))
            bench.latency = type(bench.latency)()
            rss0 = rss_mb()
            cpu0 = time.process_time()
            wall0 = time.monotonic()
            rss_samples = [rss0]
            next_report = wall0 + 10.0
            while (elapsed := time.monotonic() - wall0) < duration_s:
                clock.sleep(min(1.0, duration_s - elapsed))
                rss_samples.append(rss_mb())
                if len(status_times) > 200_000:  # keep memory flat: check and drop old times
                    del status_times[: len(status_times) - 1000]
                if progress and time.monotonic() >= next_report:
                    next_report += 10.0
                    print(f"soak {time.monotonic() - wall0:7.1f}/{duration_s:.0f} s  imu {imu.counters.frames} "
                          f"missing {imu.counters.missing_frames}  rss {rss_samples[-1]:.1f} MB  "
                          f"p99 {bench.latency.percentiles_ms()['p99']}", file=sys.stderr, flush=True)
            wall = time.monotonic() - wall0
            cpu = time.process_time() - cpu0
            rss1 = rss_mb()
            c = imu.counters
            status_dt = np.diff(np.asarray(status_times[base["status"]:] if len(status_times) > base["status"]
                                           else status_times))
            latency = bench.latency.percentiles_ms()
            imu_frames = c.frames - base["frames"]
            tt_now = vars(table.counters)
            tt_delta = {k: tt_now[k] - base["tt"].get(k, 0) for k in tt_now}
            lost = {
                "imu_missing_frames": c.missing_frames - base["missing"],
                "imu_sequence_gaps": c.sequence_gaps - base["gaps"],
                "imu_crc_errors": c.crc_errors - base["crc"],
                "gps_bad_checksums": gps.counters.bad_checksums - base["gps_bad"],
                "gps_unparsed": gps.counters.unparsed - base["gps_unparsed"],
                "table_status_gaps": int((status_dt > 2.5 / TABLE_STATUS_HZ).sum()) if status_dt.size else 0,
                "table_bad_frames": tt_delta["bad_dlc"] + tt_delta["decode_errors"] + tt_delta["out_of_range"]
                                    + tt_delta["bus_errors"] + tt_delta["garbled_frames"],
            }
            table.stop()
            result = {
                "minutes": round(duration_s / 60.0, 3),
                "warmup_s": warmup_s,
                "wall_s": round(wall, 2),
                "rates_hz": {
                    "imu": imu_rate_hz, "imu_measured": round(imu_frames / wall, 1),
                    "table_status_measured": round((len(status_times) - base["status"]) / wall, 1)
                    if len(status_times) >= base["status"] else None,
                    "gps": emu.gps_rate_hz,
                    "gps_fixes_measured": round((fixes[0] - base["fixes"]) / wall, 2),
                },
                "imu_frames": imu_frames,
                "imu_discarded_bytes": c.discarded_bytes - base["discarded"],
                "lost": lost,
                "frames_lost": sum(lost.values()),
                "rss_mb": {"start": round(rss0, 1), "end": round(rss1, 1), "max": round(max(rss_samples), 1),
                           "growth": round(rss1 - rss0, 2)},
                "cpu_percent": round(100.0 * cpu / wall, 1),
                "realtime": bench.realtime.describe(),
                "latency_ms": latency,
                "nav": {"samples": nav.stats.samples, "blocks": nav.stats.blocks,
                        "max_block_samples": nav.stats.max_block_samples,
                        "max_block_wall_ms": round(nav.stats.max_block_wall_s * 1e3, 3)},
                "table_counters": tt_delta,
            }
            return result
        finally:
            for dev in (table, imu, gps):
                if dev is not None:
                    try:
                        dev.close()
                    except Exception:  # noqa: BLE001 - closing after a failure: report the first error
                        pass
            if bench is not None:
                bench.realtime.leave()
            rc = emu.stop()
            if progress:
                print(f"emulator exit {rc}: {emu.output().strip().splitlines()[-1:]}", file=sys.stderr)


def check(result: dict, goals: dict) -> dict:
    p99 = result["latency_ms"].get("p99")
    verdict = {
        "frames_lost": result["frames_lost"] <= goals["frames_lost"],
        "rss_growth_mb": result["rss_mb"]["growth"] < goals["rss_growth_mb"],
        "cpu_percent": result["cpu_percent"] < goals["cpu_percent"],
        "latency_p99_ms": p99 is not None and p99 <= goals["latency_p99_ms"],
        "imu_flowing": result["imu_frames"] > 0.9 * result["rates_hz"]["imu"] * result["wall_s"],
    }
    return verdict


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=2.0, help="measured duration (30 = full soak, 2 = CI)")
    ap.add_argument("--seconds", type=float, help="measured duration in seconds (overrides --minutes)")
    ap.add_argument("--warmup-s", type=float, default=20.0, help="not measured: JIT, first pages, alignment start")
    ap.add_argument("--imu-rate", type=float, default=1000.0)
    ap.add_argument("--gps-rate", type=float, default=10.0, help="GPS fix rate of the emulator, Hz")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-rss-growth-mb", type=float, default=GOALS["rss_growth_mb"])
    ap.add_argument("--max-cpu-percent", type=float, default=GOALS["cpu_percent"])
    ap.add_argument("--max-latency-p99-ms", type=float, default=GOALS["latency_p99_ms"])
    ap.add_argument("--max-frames-lost", type=int, default=GOALS["frames_lost"])
    ap.add_argument("--realtime-priority", type=int, default=20,
                    help="SCHED_FIFO priority of this process, as [devices.host] sets it for --hardware (0 = off)")
    ap.add_argument("--json", action="store_true", help="compact JSON (no progress lines)")
    opts = ap.parse_args(argv)
    duration_s = opts.seconds if opts.seconds is not None else opts.minutes * 60.0
    goals = {"frames_lost": opts.max_frames_lost, "rss_growth_mb": opts.max_rss_growth_mb,
             "cpu_percent": opts.max_cpu_percent, "latency_p99_ms": opts.max_latency_p99_ms}
    result = run(duration_s, opts.warmup_s, opts.imu_rate, opts.gps_rate, opts.seed, progress=not opts.json,
                 realtime_priority=opts.realtime_priority)
    verdict = check(result, goals)
    result["goals"] = goals
    result["verdict"] = verdict
    result["pass"] = all(verdict.values())
    print(json.dumps(result, indent=None if opts.json else 2))
    return 0 if result["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
