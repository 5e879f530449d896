"""`bench run`: a campaign's legs on the virtual bench (lockstep) or on hardware (real time).

Per leg: device check, table to 0°, alignment while the scheme already runs,
free-inertial navigation for the leg's duration, controlled stop, leg summary.
A RUN_DIR holds one log per leg and ``summary.json`` (rewritten after every
leg, so ``--resume`` knows what is finished). SIGINT/SIGTERM stop the table
in a controlled way and mark the leg ``aborted``; a second SIGINT forces an
emergency stop.
"""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from bench.campaign import Campaign, Leg
from bench.scheme_executor import SchemeExecutor
from drivers.interfaces import NavSolution, NavStatus, TurntableError
from nav import earth
from nav.loop import NavLoop, NavLoopConfig
from sim_backends.motion import RotationScheme

SUMMARY = "summary.json"


@dataclass
class LegStats:
    """Streaming summary of a leg's solutions (nothing per sample is kept)."""

    site_lat_rad: float | None = None  # truth (virtual bench only)
    site_lon_rad: float | None = None
    nav_start_s: float | None = None
    solutions: int = 0
    max_error_m: float = 0.0
    final_error_m: float = math.nan
    max_truth_error_m: float = 0.0
    final_truth_error_m: float = math.nan
    last_time_s: float = math.nan
    invalid: bool = False

    def add(self, sols: list[NavSolution]) -> None:
        if not sols:
            return
        if self.nav_start_s is None:
            self.nav_start_s = sols[0].time_s
        for s in sols:
            err = math.hypot(s.position_error_north_m, s.position_error_east_m)
            if math.isfinite(err):
                self.max_error_m = max(self.max_error_m, err)
                self.final_error_m = err
        last = sols[-1]
        self.invalid = self.invalid or bool(last.status & NavStatus.INVALID)
        self.last_time_s = last.time_s
        self.solutions += len(sols)
        if self.site_lat_rad is not None:
            # truth errors at the block's last solution (errors change over minutes, not samples)
            n, e = earth.position_error_ne_m(last.lat_rad, last.lon_rad, self.site_lat_rad, self.site_lon_rad)
            err = float(math.hypot(n, e))
            self.max_truth_error_m = max(self.max_truth_error_m, err)
            self.final_truth_error_m = err


@dataclass
class RunOptions:
    virtual: bool = True
    legs: tuple[int, ...] | None = None  # 0-based indices
    duration_override_s: float | None = None
    seed: int = 0
    run_dir: Path = Path("runs/latest")
    resume: bool = False
    faults: str | None = None  # bench.devices fault spec, injected into the virtual bench
    tick_s: float = 0.1  # lockstep tick; the table watchdog (0.5 s) needs a heartbeat every tick


class StopRequest:
    """SIGINT/SIGTERM once: controlled stop. SIGINT twice: emergency stop, now."""

    def __init__(self):
        self.count = 0
        self.reason = ""
        self._old = {}

    def __call__(self) -> bool:
        return self.count > 0

    @property
    def emergency(self) -> bool:
        return self.count >= 2

    def _handler(self, signum, frame):
        # only flags here: the controller acts on them at its next check (within 0.25 s of clock
        # time), so no command is sent from inside a half-finished one
        self.count += 1
        self.reason = signal.Signals(signum).name

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


class Progress:
    """A live line on a terminal; a plain line every 10 % otherwise."""

    def __init__(self, label: str, total_s: float, stream=sys.stderr):
        self.label, self.total_s, self.stream = label, total_s, stream
        self.tty = stream.isatty()
        self.wall0 = time.perf_counter()
        self._last_wall = 0.0
        self._last_decile = -1

    def due(self, sim_s: float) -> bool:
        """Whether ``update`` would write now (so a caller can skip building its arguments)."""
        frac = min(1.0, sim_s / self.total_s) if self.total_s else 1.0
        if self.tty:
            return time.perf_counter() - self.wall0 - self._last_wall >= 0.2 or frac >= 1.0
        return int(frac * 10) != self._last_decile

    def update(self, sim_s: float, table: str, error_m: float) -> None:
        wall = time.perf_counter() - self.wall0
        frac = min(1.0, sim_s / self.total_s) if self.total_s else 1.0
        rtf = sim_s / wall if wall > 0 else 0.0
        eta = (self.total_s - sim_s) / rtf if rtf > 0 else math.inf
        line = (f"{self.label}: {frac * 100:5.1f}%  sim {sim_s / 3600:6.2f} h  wall {wall:6.1f} s  "
                f"ETA {eta:5.0f} s  x{rtf:5.0f}  table {table}  error {error_m:8.1f} m")
        if self.tty:
            if wall - self._last_wall >= 0.2 or frac >= 1.0:
                self.stream.write("\r" + line)
                self.stream.flush()
                self._last_wall = wall
        elif int(frac * 10) != self._last_decile:
            self._last_decile = int(frac * 10)
            self.stream.write(line + "\n")
            self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")


def _leg_scheme(leg: Leg) -> RotationScheme:
    return RotationScheme(leg.scheme, math.radians(leg.rate_dps), math.radians(leg.accel_dps2), leg.dwell_s)


def run_leg(campaign: Campaign, leg: Leg, duration_s: float, seed: int, log_path: Path,
            stop: StopRequest, tick_s: float, faults_spec: str | None = None, hardware: bool = False) -> dict:
    """One leg on the virtual bench (lockstep) or, with ``hardware``, on the campaign's devices in real time."""
    lat, lon = math.radians(campaign.lat_deg), math.radians(campaign.lon_deg)
    heading = math.radians(campaign.heading_deg)
    nav_cfg = NavLoopConfig(lat, lon, campaign.height_m, campaign.imu_rate_hz, align_s=campaign.alignment_s,
                            coarse_align_s=min(60.0, campaign.alignment_s / 2))
    wall0 = time.perf_counter()
    if hardware:
        from bench.device_config import load_devices
        from bench.hardware_bench import open_hardware_bench

        bench = open_hardware_bench(load_devices(campaign.devices, source=campaign.path), NavLoop(nav_cfg),
                                    campaign.imu_rate_hz)
        clock_start = bench.clock.now()
        truth = (None, None)  # the true position of a real ship is unknown: GPS is the reference
    else:
        from bench.devices import parse_faults
        from bench.virtual_bench import VirtualBench
        from sim_backends.world import WorldConfig

        faults = parse_faults(faults_spec, default_seed=seed) if faults_spec else None
        world_cfg = WorldConfig(leg.imu, lat, lon, campaign.height_m, heading, campaign.imu_rate_hz, seed=seed,
                                imu_faults=faults.imu if faults else None, gps_faults=faults.gps if faults else None)
        bench = VirtualBench(world_cfg, nav_cfg, tick_s=tick_s, keep_solutions=False, faults=faults)
        clock_start = 0.0
        truth = (lat, lon)
    stats = LegStats(site_lat_rad=truth[0], site_lon_rad=truth[1])
    bench.nav.subscribe(stats.add)
    log = _open_log(log_path, campaign, leg, seed)
    if hardware:
        log.write_event(0.0, bench.realtime.describe(), name="host",
                        level="warning" if bench.realtime.refused else "info")
    guard = log_bench(bench, log, clock_start, campaign.raw_serial_log)
    total_s = campaign.alignment_s + duration_s
    progress = Progress(leg.label, total_s)
    # every tick (14 a simulated second): the line is built only when it will be written
    bench.clock.on_tick.append(lambda now: progress.due(now - clock_start) and progress.update(
        now - clock_start, _table_text(bench.table.status()), stats.final_error_m if stats.solutions else math.nan))
    status, cause = "ok", ""
    try:
        scheme = _leg_scheme(leg)
        table = bench.table
        table.enable()
        # table to 0° before the leg (the scheme's reference position)
        table.move_absolute(0.0, scheme.rate_rad_s, scheme.accel_rad_s2)
        table.wait_in_position(timeout_s=600.0)
        executor = SchemeExecutor(table, bench.clock, scheme.moves_rad, scheme.rate_rad_s, scheme.accel_rad_s2,
                                  scheme.dwell_s, should_stop=stop)
        executor.run(bench.clock.now() + total_s)
        if stop():
            status, cause = "aborted", f"{stop.reason} at {bench.clock.now():.1f} s"
            if stop.emergency:
                cause += f"; {stop.reason} again: emergency stop"
    except TurntableError as exc:
        status, cause = "failed", f"turntable: {exc}"
    except OSError as exc:  # the log's disk: stop the leg cleanly and say why
        status, cause = "failed", f"log: {exc.strerror or exc}"
    finally:
        progress.done()
        # the table comes to rest whatever ended the leg (an emergency stop on a second SIGINT)
        try:
            bench.table.emergency_stop() if stop.emergency else bench.table.stop()
            bench.clock.sleep(0.5)
        except TurntableError as exc:
            cause = cause or f"turntable: stop failed: {exc}"
        counters = bench.counters()
        bench.table.poll()
        final_status = bench.table.status()
        alignment = bench.nav.alignment
        nav_events = bench.nav.events
        sim_s = bench.clock.now() - clock_start
        bench.close()  # stops the table first, whatever happened to the log
        try:
            if guard.error is None:
                log.write_event(sim_s, f"leg {leg.index + 1} {status}" + (f": {cause}" if cause else ""),
                                level="info" if status == "ok" else "error")
            log.close()
        except OSError as exc:  # the log's disk is full: the summary says why
            status, cause = "failed", cause or f"log: {exc.strerror or exc}"
            try:
                log.close()
            except OSError:
                pass
    wall = time.perf_counter() - wall0
    align = {}
    if alignment is not None:
        align = {"heading_deg": math.degrees(alignment.heading_rad),
                 "heading_sigma_deg": math.degrees(alignment.heading_sigma_rad),
                 "heading_error_deg": (math.degrees(alignment.heading_rad) - campaign.heading_deg + 180.0) % 360.0 - 180.0}
    nav_s = 0.0 if stats.nav_start_s is None else stats.last_time_s - stats.nav_start_s
    return {
        "leg": leg.index + 1,
        "rate_dps": leg.rate_dps,
        "accel_dps2": leg.accel_dps2,
        "dwell_s": leg.dwell_s,
        "scheme": leg.scheme,
        "imu_spec": leg.imu.name,
        "duration_s": duration_s,
        "navigated_s": nav_s,
        "max_position_error_nmi": stats.max_error_m / earth.NMI_M,
        "final_position_error_nmi": stats.final_error_m / earth.NMI_M,
        "max_position_error_m": stats.max_error_m,
        "truth": None if truth[0] is None else {"max_position_error_m": stats.max_truth_error_m,
                                                "final_position_error_m": stats.final_truth_error_m},
        "alignment": align,
        "solution_invalid": stats.invalid,
        "table_final_mode": final_status.mode.name if final_status else None,
        "nav_events": {kind: sum(e.kind == kind for e in nav_events) for kind in sorted({e.kind for e in nav_events})},
        "counters": {
            "crc_errors": counters.imu.get("crc_errors", 0),
            "imu_gaps": counters.imu.get("sequence_gaps", 0),
            "resyncs": counters.imu.get("resyncs", 0),
            "gps_bad_sentences": counters.gps.get("bad_checksums", 0) + counters.gps.get("unparsed", 0),
            "table_faults": len([e for e in getattr(bench.table, "events", []) if e.kind == "fault_raised"]),
            "ack_retries": counters.table.get("retries", 0),
        },
        "wall_s": round(wall, 2),
        "simulated_s": sim_s,  # clock time of the leg (wall time on hardware)
        "real_time_factor": round(sim_s / wall, 1) if wall > 0 else None,
        # hardware: frame arrival -> nav state updated, and the largest block the nav loop caught up with
        "latency_ms": bench.latency.percentiles_ms() if hardware else None,
        "status": status,
        "cause": cause,
        "log": str(log_path),
    }


def log_bench(bench, log, clock_start: float = 0.0, raw_serial: bool = False) -> "_LogGuard":
    """Everything ``bench`` (a DeviceBench) delivers into ``log`` (a RunLogWriter): nav solutions and
    events, IMU blocks, table statuses, GPS fixes, raw CAN and, with ``raw_serial``, the serial bytes.
    Raw traffic is stamped with the leg's clock (simulated time; on hardware, host time since
    ``clock_start``). Returns the guard that holds the first write error."""
    guard = _LogGuard()
    bench.nav.subscribe(guard.wrap(log.write_nav_solutions))
    bench.nav.subscribe_events(guard.wrap(log.write_nav_event))
    bench.on_imu_block.append(guard.wrap(log.write_imu_block))
    bench.on_table_statuses.append(guard.wrap(log.write_table_status))
    bench.on_gps_fixes.append(guard.wrap(log.write_gps_fixes))
    bench.table.on_frame.append(guard.wrap(
        lambda frame, t, sent: log.write_can_frame(frame, time_s=max(0.0, t - clock_start), bus="turntable", tx=sent)))
    if raw_serial:
        for port, driver in (("imu", bench.imu), ("gps", bench.gps)):
            driver.on_bytes.append(guard.wrap(
                lambda data, t, port=port: log.write_serial_chunk(port, data, max(0.0, t - clock_start))))
    return guard


class _LogGuard:
    """The first write error (a full disk) ends the leg once; after it, logging is off so stopping
    the table — which keeps the drivers and their callbacks running — cannot fail on it again."""

    def __init__(self):
        self.error: OSError | None = None

    def wrap(self, write):
        def guarded(*args):
            if self.error is not None:
                return
            try:
                write(*args)
            except OSError as exc:
                self.error = exc
                raise
        return guarded


def _open_log(path: Path, campaign: Campaign, leg: Leg, seed: int):
    from bench.mcap_log import RunLogWriter

    log = RunLogWriter(path, campaign_file=campaign.path if campaign.path and Path(campaign.path).exists() else None,
                       imu_spec=_spec_summary(leg), raw_serial=campaign.raw_serial_log,
                       metadata={"leg": str(leg.index + 1), "rate_dps": str(leg.rate_dps),
                                 "accel_dps2": str(leg.accel_dps2), "seed": str(seed), "campaign": campaign.name})
    log.write_event(0.0, f"{leg.label}: {leg.scheme}, {leg.rate_dps:g} °/s, {leg.accel_dps2:g} °/s², dwell "
                    f"{leg.dwell_s:g} s, alignment {campaign.alignment_s:g} s")
    return log


def _spec_summary(leg: Leg) -> dict:
    spec = leg.imu
    return {"name": spec.name, "description": spec.description,
            "gyro_bias_radps": spec.gyro_bias.tolist(), "gyro_scale_factor": spec.gyro_scale_factor.tolist(),
            "gyro_arw_radpsqrts": spec.gyro_arw, "accel_bias_mps2": spec.accel_bias.tolist(),
            "accel_vrw_mpspsqrts": spec.accel_vrw}


def _table_text(status) -> str:
    if status is None:
        return "—"
    return f"{status.mode.name} {math.degrees(status.angle_rad):6.2f}°"


SUMMARY_RESERVE_BYTES = 64 * 1024


def _write_summary(run_dir: Path, summary: dict) -> None:
    """Atomically (write + rename); if the disk is full, in place over the space reserved before.

    The file is padded with whitespace (still valid JSON) to a fixed size, so rewriting it in
    place needs no new disk blocks: a full disk can still be told why the run stopped.
    """
    text = json.dumps(summary, indent=2)
    text += " " * max(0, SUMMARY_RESERVE_BYTES - len(text) - 1) + "\n"
    path, tmp = run_dir / SUMMARY, run_dir / (SUMMARY + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)  # a crash never leaves half a summary
    except OSError:
        tmp.unlink(missing_ok=True)
        with open(path, "r+") as f:
            f.write(text)
            f.truncate()


def format_table(legs: list[dict]) -> str:
    lines = ["rate °/s | accel °/s² | duration | max pos. error (nmi) | final pos. error (nmi) | status",
             "---------|------------|----------|----------------------|------------------------|--------"]
    for leg in legs:
        lines.append(f"{leg['rate_dps']:8g} | {leg['accel_dps2']:10g} | {leg['duration_s'] / 3600:7.2f}h | "
                     f"{leg['max_position_error_nmi']:20.3f} | {leg['final_position_error_nmi']:22.3f} | {leg['status']}")
    return "\n".join(lines)


def run_campaign(campaign: Campaign, opts: RunOptions) -> dict:
    run_dir = Path(opts.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    previous = {}
    if opts.resume and (run_dir / SUMMARY).exists():
        previous = {leg["leg"]: leg for leg in json.loads((run_dir / SUMMARY).read_text()).get("legs", [])}
    selected = [leg for leg in campaign.legs if opts.legs is None or leg.index in opts.legs]
    summary = {"campaign": campaign.name, "campaign_file": campaign.path, "mode": "virtual" if opts.virtual else "hardware",
               "seed": opts.seed, "duration_override_s": opts.duration_override_s, "host": socket.gethostname(),
               "legs": []}
    _write_summary(run_dir, summary)  # from the start: a crash in leg 1 still leaves a run to --resume
    stop = StopRequest()
    stop.install()
    try:
        for leg in selected:
            done = previous.get(leg.index + 1)
            if done is not None and done.get("status") == "ok":
                summary["legs"].append(done)
                continue
            duration = opts.duration_override_s or leg.duration_s
            log_path = run_dir / f"leg{leg.index + 1}.mcap"
            attempts = 1 + (campaign.retries if campaign.on_fault == "retry" else 0)
            for attempt in range(attempts):
                result = run_leg(campaign, leg, duration, opts.seed * 1000 + leg.index, log_path, stop,
                                 opts.tick_s, opts.faults, hardware=not opts.virtual)
                if result["status"] != "failed":
                    break
            summary["legs"].append(result)
            _write_summary(run_dir, summary)
            if result["status"] == "aborted" or (result["status"] == "failed" and campaign.on_fault == "abort"):
                break
    finally:
        stop.restore()
    _write_summary(run_dir, summary)
    return summary
