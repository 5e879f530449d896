"""`bench run`: a campaign's legs on the virtual bench (lockstep) or on hardware (real time).

Per leg: device check, table to 0°, alignment while the scheme already runs,
free-inertial navigation for the leg's duration, controlled stop, leg summary.
A RUN_DIR holds one log per leg and ``summary.json`` (rewritten after every
leg, so ``--resume`` knows what is finished). SIGINT/SIGTERM stop the table
in a controlled way and mark the leg ``aborted``; a second SIGINT forces an
emergency stop.
"""
from __future__ import annotations

import hashlib
import logging
import math
import os
import signal
import socket
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass
from typing import Callable
from pathlib import Path

from bench.run.campaign import Campaign, Leg
from bench.run.health import DeviceHealth
from bench.run.record import (
    RecordError,
    claim_new_run_dir,
    identity_differences,
    LegRecord,
    judge_leg,
    new_log_path,
    read_summary,
    write_summary,
)
from bench.run.scheme_executor import SchemeExecutor
from drivers.interfaces import TableMode, TurntableError
from nav.solution import NavSolution, NavStatus
from nav import earth
from nav.loop import NavLoop, NavLoopConfig
from sim_backends.motion import RotationScheme

@dataclass
class LegStats:
    """Streaming summary of a leg's solutions (nothing per sample is kept)."""

    truth_at: "Callable[[float], tuple[float, float]] | None" = None  # (lat, lon) at a time: virtual bench only
    nav_start_s: float | None = None
    solutions: int = 0
    max_error_m: float = 0.0
    final_error_m: float = math.nan
    max_truth_error_m: float = 0.0
    final_truth_error_m: float = math.nan
    last_time_s: float = math.nan
    invalid: bool = False
    end_s: float = math.inf  # the navigation's end (alignment end + duration): the stop's seconds do not count
    # INS ship heading minus a dual-antenna GNSS heading, where the receiver gives one
    heading_errors: int = 0
    max_heading_error_rad: float = 0.0
    final_heading_error_rad: float = math.nan
    heading_error_sum_sq: float = 0.0

    def heading_summary(self) -> dict | None:
        """The ship-heading error against the GNSS heading, degrees; None without a heading receiver."""
        if not self.heading_errors:
            return None
        return {"max_abs_deg": math.degrees(self.max_heading_error_rad),
                "final_deg": math.degrees(self.final_heading_error_rad),
                "rms_deg": math.degrees(math.sqrt(self.heading_error_sum_sq / self.heading_errors)),
                "solutions": self.heading_errors}

    def add(self, sols: list[NavSolution]) -> None:
        if not sols:
            return
        if self.nav_start_s is None:
            self.nav_start_s = sols[0].time_s
        self.last_time_s = sols[-1].time_s
        if sols[0].time_s > self.end_s + 1e-9:
            return
        if sols[-1].time_s > self.end_s + 1e-9:
            sols = [s for s in sols if s.time_s <= self.end_s + 1e-9]
        for s in sols:
            err = math.hypot(s.position_error_north_m, s.position_error_east_m)
            if math.isfinite(err):
                self.max_error_m = max(self.max_error_m, err)
                self.final_error_m = err
            heading_err = s.ship_heading_error_rad
            if heading_err is not None:  # this solution carries a GNSS heading's comparison
                self.heading_errors += 1
                self.max_heading_error_rad = max(self.max_heading_error_rad, abs(heading_err))
                self.final_heading_error_rad = heading_err
                self.heading_error_sum_sq += heading_err * heading_err
        last = sols[-1]
        self.invalid = self.invalid or bool(last.status & NavStatus.INVALID)
        self.solutions += len(sols)
        if self.truth_at is not None:
            # truth errors at the block's last solution (errors change over minutes, not samples)
            n, e = earth.position_error_ne_m(last.lat_rad, last.lon_rad, *self.truth_at(last.time_s))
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
    force: bool = False  # resume a run made with another campaign file, seed, duration or faults
    faults: str | None = None  # bench.devices fault spec, injected into the virtual bench
    tick_s: float = 0.1  # lockstep tick; the table watchdog (0.5 s) needs a heartbeat every tick
    progress: bool = True  # the live line on stderr
    live: "Callable | None" = None  # `--live`: a tap per leg (see run_leg)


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
        # only flags here: the controller acts on them at its next check (within 0.25 s of wall time
        # on hardware; on the lockstep clock up to 5 s of simulated time, a few ms of wall time), so
        # no command is sent from inside a half-finished one
        self.count += 1
        self.reason = signal.Signals(signum).name

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


# The virtual bench's IMU stepped and read in 3 s batches, delivered as 1 s ones (VirtualBench's imu_batch_s;
# 3 s = 24 kB at 200 Hz). 6 s measured no better (paired marginal 1.05-1.09 ms against 1.01 ms per simulated s).
IMU_BATCH_S = 3.0


class Progress:
    """The operator's status line: leg, phase, simulated / wall time, real-time factor, ETA, table, counters.

    On a terminal one line redrawn in place at most 5 times a wall second; otherwise (piped, a log
    file) a plain line every 10 % of the leg, never a carriage return. ``tick`` runs on every clock
    tick (14 a simulated second; every millisecond on hardware): when no line is due it reads the
    wall clock and compares two numbers, nothing else. ``status`` (the table and the counters) is
    called only when a line is drawn. The ETA comes from the rate measured over the last
    ``ETA_WINDOW_S`` of wall time, and shows "—" until it means something (5 s of wall time or 2 %
    of the leg, and a window of 1 s at least), so a slow first second never makes a wild guess.

    Phases: homing (until ``homed``: the table's first arrival at 0°, where the scheme's time
    starts), alignment (until ``aligned``), navigation, stop (from ``stopping``: the controlled stop).
    The leg ends ``total_s`` after the homing; before it, at least ``total_s`` from now.

    While a line is drawn on a terminal, a warning logged through ``logging`` (a driver's, or one of
    the ``warnings`` module's) would be glued onto it: from the first redraw to ``done`` the root
    logger gets a handler that blanks the line, prints the record on a line of its own and draws the
    line again, unless the application configured handlers of its own."""

    TTY_PERIOD_S = 0.2  # at most 5 redraws a second
    SAMPLE_PERIOD_S = 0.2  # the rate's samples, piped or not
    ETA_WINDOW_S = 30.0
    ETA_AFTER_WALL_S = 5.0
    ETA_AFTER_FRACTION = 0.02
    ETA_MIN_SPAN_S = 1.0

    def __init__(self, label: str, total_s: float, stream=sys.stderr, wall: Callable[[], float] = time.perf_counter,
                 status: "Callable[[], str] | None" = None):
        self.label, self.total_s, self.stream = label, total_s, stream
        self.tty = stream is not None and bool(getattr(stream, "isatty", lambda: False)())
        self._wall_clock = wall
        self._status = status
        self.wall0 = wall()
        self.homed_s: float | None = None
        self.is_aligned = False
        self.is_stopping = False
        self.closed = stream is None
        self._samples: deque[tuple[float, float]] = deque()  # (wall, sim), the last ETA_WINDOW_S
        self._next_sample_wall = -math.inf if not self.closed else math.inf
        self._next_draw_wall = -math.inf
        self._next_line_sim = -math.inf if not (self.closed or self.tty) else math.inf  # piped: the next 10 %
        self._last_decile = -1
        self._drawn = 0  # the length of the line on the terminal (to blank what a shorter one leaves)
        self._sim_s = 0.0
        self.width = self._terminal_width() if self.tty else 0
        self._log_handler: "logging.Handler | bool | None" = None  # None: not yet decided (see _hold_logging)
        self._captured_warnings = False

    def _terminal_width(self) -> int:
        try:
            return os.get_terminal_size(self.stream.fileno()).columns
        except (AttributeError, OSError, ValueError):
            return 0  # unknown: no truncation

    # -- the hot path ---------------------------------------------------------------------------
    def tick(self, sim_s: float) -> None:
        """Called on every clock tick with the leg's clock time; O(1), cheap unless a line is due."""
        wall = self._wall_clock()
        if wall >= self._next_sample_wall:
            self._sample(wall, sim_s)
        if sim_s >= self._next_line_sim:
            self._line(wall, sim_s)

    # -- what the runner tells it ---------------------------------------------------------------
    def line_due(self, sim_s: float) -> bool:
        """A piped line is due at ``sim_s`` (for a clock that steps only where something happens)."""
        return sim_s >= self._next_line_sim

    def homed(self, sim_s: float) -> None:
        if self.homed_s is None:
            self.homed_s = sim_s
            self._plan_next_line()
            self._phase_changed(sim_s)

    def aligned(self) -> None:
        if not self.is_aligned:
            self.is_aligned = True
            self._phase_changed(self._sim_s)

    def stopping(self) -> None:
        if not self.is_stopping:
            self.is_stopping = True
            self._phase_changed(self._sim_s)

    def _phase_changed(self, sim_s: float) -> None:
        # drawn at once on a terminal: at ~800x an alignment can pass between two of the 5-a-second redraws
        if self.tty and not self.closed:
            self._sim_s = max(self._sim_s, sim_s)
            self._redraw(self._wall_clock(), self._sim_s)

    def done(self, sim_s: float | None = None) -> None:
        """The last state, then the line ends: whatever is printed next starts on a line of its own.
        After it ``tick`` draws nothing."""
        if self.closed:
            return
        wall = self._wall_clock()
        if sim_s is not None:
            self._sim_s = sim_s
        if self.tty:
            self._redraw(wall, self._sim_s)
            self.stream.write("\n")
            self.stream.flush()
            self._release_logging()
        elif self._last_decile < 10:  # a leg cut short: where it ended
            self.stream.write(self.text(wall, self._sim_s) + "\n")
            self.stream.flush()
        self.closed = True
        self._next_sample_wall = self._next_line_sim = math.inf

    # -- what it shows --------------------------------------------------------------------------
    @property
    def phase(self) -> str:
        if self.is_stopping:
            return "stop"
        if self.homed_s is None:
            return "homing"
        return "navigation" if self.is_aligned else "alignment"

    def end_s(self, sim_s: float) -> float:
        """The leg's planned end on its clock: ``total_s`` from the homing (at least from now before it)."""
        return (sim_s if self.homed_s is None else self.homed_s) + self.total_s

    def fraction(self, sim_s: float) -> float:
        end = self.end_s(sim_s)
        return min(1.0, max(0.0, sim_s / end)) if end > 0 else 1.0

    def eta_s(self, wall: float, sim_s: float) -> float | None:
        """Wall seconds to the leg's end at the rate of the last ``ETA_WINDOW_S``; None while not meaningful."""
        if self.is_stopping:
            return 0.0
        if not self._samples:
            return None
        elapsed = wall - self.wall0
        if elapsed < self.ETA_AFTER_WALL_S and self.fraction(sim_s) < self.ETA_AFTER_FRACTION:
            return None
        w0, s0 = self._samples[0]
        if wall - w0 < self.ETA_MIN_SPAN_S or sim_s <= s0:
            return None
        rate = (sim_s - s0) / (wall - w0)
        return max(0.0, self.end_s(sim_s) - sim_s) / rate

    def text(self, wall: float, sim_s: float) -> str:
        elapsed = wall - self.wall0
        rtf = sim_s / elapsed if elapsed > 0 else 0.0
        eta = self.eta_s(wall, sim_s)
        line = (f"{self.label}: {self.phase:<10} {self.fraction(sim_s) * 100:5.1f}%  "
                f"sim {_hms(sim_s)} / wall {_hms(elapsed)}  x{rtf:.0f}  ETA {'—' if eta is None else _hms(eta)}")
        if self._status is not None:
            try:
                line += "  " + self._status()
            except Exception as exc:  # noqa: BLE001 - a display never ends a leg
                line += f"  (status: {type(exc).__name__})"
        return line

    # -- drawing ----------------------------------------------------------------------------------
    def _sample(self, wall: float, sim_s: float) -> None:
        self._sim_s = sim_s
        samples = self._samples
        samples.append((wall, sim_s))
        while wall - samples[0][0] > self.ETA_WINDOW_S:
            samples.popleft()
        self._next_sample_wall = wall + self.SAMPLE_PERIOD_S
        if self.tty and wall >= self._next_draw_wall:
            self._redraw(wall, sim_s)

    def _redraw(self, wall: float, sim_s: float) -> None:
        line = self.text(wall, sim_s)
        if self.width:
            line = line[:self.width - 1]  # a wrapped line cannot be redrawn in place
        self.stream.write("\r" + line.ljust(self._drawn))
        self.stream.flush()
        self._drawn = len(line)
        self._next_draw_wall = wall + self.TTY_PERIOD_S
        if self._log_handler is None:
            self._hold_logging()

    def print_above(self, text: str) -> None:
        """``text`` on a line of its own above the status line, which is drawn again under it."""
        if self.closed or not self.tty or not self._drawn:
            if self.stream is not None:
                self.stream.write(text + "\n")
                self.stream.flush()
            return
        self.stream.write("\r" + " " * self._drawn + "\r" + text + "\n")
        self._drawn = 0
        self._redraw(self._wall_clock(), self._sim_s)

    def _hold_logging(self) -> None:
        root = logging.getLogger()
        if root.handlers:  # the application's own logging: not ours to reroute
            self._log_handler = False
            return
        self._log_handler = _AboveStatusLine(self)
        root.addHandler(self._log_handler)
        self._captured_warnings = not logging.getLogger("py.warnings").handlers
        logging.captureWarnings(True)

    def _release_logging(self) -> None:
        if self._log_handler:
            logging.getLogger().removeHandler(self._log_handler)
            if self._captured_warnings:
                logging.captureWarnings(False)
        self._log_handler = None

    def _line(self, wall: float, sim_s: float) -> None:
        self._sim_s = sim_s
        decile = int(self.fraction(sim_s) * 10)
        if decile != self._last_decile:
            self._last_decile = decile
            self.stream.write(self.text(wall, sim_s) + "\n")
            self.stream.flush()
        self._plan_next_line()

    def _plan_next_line(self) -> None:
        if self.tty or self.closed:
            return
        # the clock time of the next 10 %, so a tick between two of them only compares
        k = self._last_decile + 1
        if k > 10:
            self._next_line_sim = math.inf
        elif self.homed_s is None:  # the fraction is sim / (sim + total): the next tenth's clock time
            self._next_line_sim = k * self.total_s / (10 - k) if k < 10 else math.inf
        else:
            self._next_line_sim = k / 10 * self.end_s(0.0)


class _AboveStatusLine(logging.Handler):
    """What Python's last-resort handler would print (warnings and worse, the bare message), above the line."""

    def __init__(self, progress: Progress):
        super().__init__(logging.WARNING)
        self.progress = progress

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.progress.print_above(self.format(record))
        except Exception:  # noqa: BLE001 - logging never raises into the leg
            self.handleError(record)


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "—"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class _LegExecutor(SchemeExecutor):
    """The leg's scheme executor; ``on_homed`` hears of the homing's arrival at 0° (the status line's phase)."""

    on_homed: "Callable[[float], None] | None" = None

    def home(self, angle_rad: float = 0.0, timeout_s: float = 600.0) -> bool:
        arrived = super().home(angle_rad, timeout_s)
        if arrived and self.on_homed is not None:
            self.on_homed(self.clock.now())
        return arrived


def _status_text(bench, health: DeviceHealth, stats: LegStats) -> str:
    """The status line's table and counters: read from the drivers only when the line is drawn."""
    imu, gps, table = bench.imu.counters, bench.gps.counters, bench.table.counters
    gps_bad = getattr(gps, "bad_checksums", 0) + getattr(gps, "unparsed", 0)
    error = f"  error {stats.final_error_m:.1f} m" if stats.solutions and math.isfinite(stats.final_error_m) else ""
    return (f"table {_table_text(bench.table.status())}  imu gaps {getattr(imu, 'sequence_gaps', 0)} "
            f"crc {getattr(imu, 'crc_errors', 0)}  gps bad {gps_bad}  "
            f"table faults {health.table_events.get('fault_raised', 0)} retries {getattr(table, 'retries', 0)}{error}")


def _leg_scheme(leg: Leg) -> RotationScheme:
    return RotationScheme(leg.scheme, math.radians(leg.rate_dps), math.radians(leg.accel_dps2), leg.dwell_s)


def run_leg(campaign: Campaign, leg: Leg, duration_s: float, seed: int, log_path: Path,
            stop: StopRequest, tick_s: float, faults_spec: str | None = None, hardware: bool = False,
            progress_stream=sys.stderr, live=None,
            motion: "Callable[[SchemeExecutor, float], None] | None" = None) -> dict:
    """One leg on the virtual bench (lockstep) or, with ``hardware``, on the campaign's devices in real time.
    ``live``: (log path, leg seconds, IMU rate) -> a tap with ``attach(bench, log)`` and
    ``finish(end_log_s, write_event) -> dict`` (``bench.review.live``; run cannot import review).
    ``motion(executor, total_s)`` replaces the scheme (``executor.execute``) for steps that are not
    a rotation scheme (a characterization's position holds and constant rates): the same devices,
    log, stop and record around another table programme."""
    # the virtual ship starts where its route or track starts; a real one where [site] says
    lat, lon = (math.radians(x) for x in (campaign.start_deg() if not hardware else (campaign.lat_deg, campaign.lon_deg)))
    nav_cfg = NavLoopConfig(lat, lon, campaign.height_m, campaign.imu_rate_hz, align_s=campaign.alignment_s,
                            coarse_align_s=min(60.0, campaign.alignment_s / 2), calibration=campaign.calibration,
                            align_method=campaign.align_method, antenna_lever_arm_m=campaign.antenna_lever_arm_m)
    wall0 = time.perf_counter()
    bench, faults = _open_bench(campaign, leg, nav_cfg, seed, tick_s, faults_spec, hardware,
                                until_s=campaign.alignment_s + duration_s + 3600.0)  # the stop's margin
    clock_start = bench.clock.now()
    # the virtual world knows the truth; the true position of a real ship is unknown: GPS is the reference
    truth = None if hardware else bench.world.truth_position
    stats = LegStats(truth_at=truth)
    bench.nav.subscribe(stats.add)
    bench.nav.subscribe_events(lambda ev: ev.kind == "alignment" and setattr(stats, "end_s", ev.time_s + duration_s))
    log = _open_log(log_path, campaign, leg, seed)
    if hardware:
        log.write_event(0.0, bench.realtime.describe(), name="host",
                        level="warning" if bench.realtime.refused else "info")
    guard = log_bench(bench, log, clock_start, campaign.raw_serial_log)
    tap = None
    if live is not None:  # `bench run --live`: a tap on the bench's hooks; it writes nothing into the log until the end
        tap = live(log_path, campaign.alignment_s + duration_s, campaign.imu_rate_hz)
        tap.attach(bench, log)
    health = DeviceHealth(campaign.imu_rate_hz, log_time=bench.log_time, start_s=None if hardware else 0.0,
                          on_event=guard.wrap(lambda t, message, **kw: log.write_event(t, message, **kw)))
    health.attach(bench)
    if faults is not None and faults.summary:
        log.write_event(0.0, "faults injected: " + ", ".join(faults.summary), level="warning", name="faults",
                        data={"spec": faults_spec})
        bench.on_fault_injected.append(guard.wrap(
            lambda action: log.write_event(action.time_s, f"fault injected: {action.description}", level="warning",
                                           name="faults.injected")))
    total_s = campaign.alignment_s + duration_s
    progress = Progress(leg.label, total_s, progress_stream, status=lambda: _status_text(bench, health, stats))
    bench.nav.subscribe_events(lambda ev: ev.kind == "alignment" and progress.aligned())
    # every tick (14 a simulated second; every millisecond on hardware): O(1) unless a line is due
    on_tick = lambda now: progress.tick(now - clock_start)  # noqa: E731
    bench.clock.on_tick.append(on_tick)
    # the virtual bench's event stepping: a clock step where a progress line is due, so it says 30.0 %
    step_at = getattr(bench.clock, "step_at", [])
    line_due = lambda now: progress.line_due(now - clock_start)  # noqa: E731
    step_at.append(line_due)
    status, cause = "ok", ""
    scheme = _leg_scheme(leg)
    executor = _LegExecutor(bench.table, bench.clock, scheme.moves_rad, scheme.rate_rad_s, scheme.accel_rad_s2,
                            scheme.dwell_s, should_stop=stop, quiet_sleep_end=getattr(bench, "quiet_sleep_end", None))
    executor.on_homed = lambda now: progress.homed(now - clock_start)
    executor.on_event = guard.wrap(lambda ev: log.write_event(bench.log_time(ev.time_s), f"scheme {ev.kind}: {ev.message}",
                                                              level="info" if ev.kind == "arrived" else "warning",
                                                              name=f"scheme.{ev.kind}", data=ev.data))
    try:
        if motion is not None:
            motion(executor, total_s)
        else:
            executor.execute(total_s)  # enable, home to 0° through bus-offs as the scheme does, run
        if stop():
            status, cause = "aborted", f"{stop.reason} at {bench.clock.now() - clock_start:.1f} s"
    except TurntableError as exc:
        status, cause = "failed", f"turntable: {exc}"
    except OSError as exc:  # the log's disk: stop the leg cleanly and say why
        status, cause = "failed", f"log: {exc.strerror or exc}"
    except Exception as exc:  # noqa: BLE001 - a device library's surprise or a bug: the record still tells it
        status, cause = "failed", _unexpected(exc, bench, log, guard)
    finally:
        progress.stopping()
        try:
            # the table comes to rest whatever ended the leg; a second SIGINT meanwhile is an emergency stop
            try:
                stop_problem = _bring_to_rest(bench, stop, pace_wall=not hardware and stop(),
                                              on_event=guard.wrap(lambda t, m: log.write_event(
                                                  bench.log_time(t), m, level="warning", name="stop")))
            except Exception as exc:  # noqa: BLE001
                stop_problem = "stop: " + _unexpected(exc, bench, log, guard)
            if stop_problem and status == "ok":
                status, cause = "failed", f"turntable: {stop_problem}"
            elif stop_problem:
                cause += f"; {stop_problem}"
            if stop.emergency:
                cause += f"; {stop.reason} again: emergency stop"
            try:
                _deliver_everything(bench)  # the final statuses and samples reach the nav loop and the log
            except Exception as exc:  # noqa: BLE001
                problem = "final read: " + _unexpected(exc, bench, log, guard)
                status, cause = ("failed", problem) if status == "ok" else (status, f"{cause}; {problem}")
        finally:
            # the line ends here, whatever happened: the next leg's line or the summary table starts on its own
            bench.clock.on_tick.remove(on_tick)
            step_at.remove(line_due)
            progress.done(bench.clock.now() - clock_start)
        sim_s = bench.clock.now() - clock_start
        nav_start = bench.nav.nav_start_time_s  # on the IMU's time line, as every datum the health monitor sees
        nav_window = None if nav_start is None else (nav_start, nav_start + duration_s)
        end_log_s = bench.log_time(bench.clock.now())
        health.finish(end_log_s)
        counters = bench.counters()
        final_status = bench.table.status()
        alignment = bench.nav.alignment
        nav_events = bench.nav.events
        try:
            bench.close()  # stops the table first, whatever happened to the log
        except Exception as exc:  # noqa: BLE001 - devices that died cannot be closed cleanly; said, not raised
            problem = "close: " + _unexpected(exc, bench, log, guard)  # an event; a leg already at rest stays as it was
            cause += f"; {problem}" if status != "ok" else ""
    wall = time.perf_counter() - wall0
    align = {}
    if alignment is not None:
        # against the truth at the alignment's end (virtual), or the site's stated heading (hardware)
        true_heading_deg = (campaign.heading_deg if hardware or nav_start is None else
                            math.degrees(bench.world.truth_heading(nav_start)))
        align = {"method": alignment.method, "status": alignment.status,
                 "heading_deg": math.degrees(alignment.heading_rad),
                 "heading_sigma_deg": math.degrees(alignment.heading_sigma_rad),
                 "heading_error_deg": (math.degrees(alignment.heading_rad) - true_heading_deg + 180.0) % 360.0 - 180.0}
    # navigated: from the end of alignment to the leg's end (the stop's seconds do not count)
    nav_s = 0.0
    if stats.solutions and nav_window is not None:
        nav_s = max(0.0, min(stats.last_time_s, nav_window[1]) - nav_window[0])
    lost_s = 0.0 if nav_window is None else health.lost_s("imu", longer_than_s=nav_cfg.max_gap_s, window=nav_window)
    if nav_window is None and status == "ok":
        status, cause = "degraded", "never navigated: the alignment did not complete"
    status, cause = judge_leg(status, cause, duration_s, nav_s, lost_s, stats.invalid,
                              tolerance_s=2.0 / campaign.imu_rate_hz + 1e-6,
                              heading_sigma_deg=align.get("heading_sigma_deg"),
                              max_heading_sigma_deg=campaign.max_heading_sigma_deg)
    live_record = None if tap is None else tap.finish(end_log_s, guard.wrap(log.write_event))
    try:
        if guard.error is None:
            log.write_event(end_log_s, f"leg {leg.index + 1} {status}" + (f": {cause}" if cause else ""),
                            level="info" if status == "ok" else "error", name="leg")
        log.close()
    except OSError as exc:  # the log's disk is full: the summary says why
        status, cause = "failed", cause or f"log: {exc.strerror or exc}"
        try:
            log.close()
        except OSError:
            pass
    if guard.error is not None and status in ("ok", "degraded"):
        status, cause = "failed", f"log: {guard.error.strerror or guard.error}"
    record = LegRecord(
        leg=leg.index + 1, rate_dps=leg.rate_dps, accel_dps2=leg.accel_dps2, dwell_s=leg.dwell_s, scheme=leg.scheme,
        imu_spec=leg.imu.name, seed=seed, faults=faults_spec, duration_s=duration_s,
        nav_start_s=None if nav_window is None else nav_window[0],
        navigated_s=round(nav_s, 6), lost_s=round(lost_s, 6),
        max_position_error_nmi=stats.max_error_m / earth.NMI_M if stats.solutions else None,
        final_position_error_nmi=stats.final_error_m / earth.NMI_M,
        max_position_error_m=stats.max_error_m if stats.solutions else None,
        truth=None if truth is None else {
            "max_position_error_m": stats.max_truth_error_m if stats.solutions else None,
            "final_position_error_m": stats.final_truth_error_m},
        ship_heading_error=stats.heading_summary(),
        alignment=align, solution_invalid=stats.invalid,
        table_final_mode=final_status.mode.name if final_status else None,
        table_final_rate_dps=math.degrees(final_status.rate_rad_s) if final_status else None,
        nav_events=_kinds(nav_events),
        scheme_events={"moves": executor.moves_done, "recoveries": executor.recoveries, **_kinds(executor.events)},
        counters=_counters(counters, health),
        wall_s=round(wall, 2), simulated_s=sim_s, real_time_factor=round(sim_s / wall, 1) if wall > 0 else None,
        latency_ms=bench.latency.percentiles_ms() if hardware else None,
        status=status, cause=cause, log=str(log_path),
    ).as_dict()
    if live_record is not None:
        record["live"] = live_record
    return record


def _open_bench(campaign: Campaign, leg: Leg, nav_cfg: NavLoopConfig, seed: int, tick_s: float,
                faults_spec: str | None, hardware: bool, until_s: float):
    """(the bench, the faults it injects): the campaign's devices in real time, or the virtual world."""
    if hardware:
        from bench.rig.device_config import load_devices
        from bench.rig.hardware import open_hardware_bench

        devices = load_devices(campaign.devices, source=campaign.path)
        return open_hardware_bench(devices, NavLoop(nav_cfg), campaign.imu_rate_hz), None
    from bench.rig.faults import parse_faults
    from bench.rig.virtual import VirtualBench
    from sim_backends.world import WorldConfig

    faults = parse_faults(faults_spec, default_seed=seed) if faults_spec else None
    heading = math.radians(campaign.heading_deg)
    ship = None if campaign.ship is None else campaign.ship.trajectory(
        nav_cfg.lat_rad, nav_cfg.lon_rad, campaign.height_m, heading, moored_s=campaign.alignment_s)
    world_cfg = WorldConfig(leg.imu, nav_cfg.lat_rad, nav_cfg.lon_rad, campaign.height_m, heading,
                            campaign.imu_rate_hz, seed=seed,
                            imu_faults=faults.imu if faults else None, gps_faults=faults.gps if faults else None,
                            ship=ship, ship_until_s=until_s, antenna_lever_arm_m=campaign.antenna_lever_arm_m,
                            gps_heading_sentences=campaign.gps_heading_sentences)
    bench = VirtualBench(world_cfg, nav_cfg, tick_s=tick_s, keep_solutions=False, faults=faults, imu_batch_s=IMU_BATCH_S)
    return bench, faults


def _kinds(events) -> dict[str, int]:
    """How many events of each kind, in kind order."""
    kinds = [e.kind for e in events]
    return {kind: kinds.count(kind) for kind in sorted(set(kinds))}


def _counters(counters, health: DeviceHealth) -> dict:
    """The leg's fault, gap, retry and reconnect counters: the drivers' and the health monitor's."""
    return {
        "crc_errors": counters.imu.get("crc_errors", 0),
        "imu_gaps": counters.imu.get("sequence_gaps", 0),
        "imu_missing_frames": counters.imu.get("missing_frames", 0),
        "resyncs": counters.imu.get("resyncs", 0),
        "gps_bad_sentences": counters.gps.get("bad_checksums", 0) + counters.gps.get("unparsed", 0),
        "gps_headings_without_fix": counters.gps.get("headings_without_fix", 0),
        "table_faults": health.table_events.get("fault_raised", 0),
        "ack_retries": counters.table.get("retries", 0),
        "ack_timeouts": counters.table.get("ack_timeouts", 0),
        **health.counters(),
    }


def _unexpected(exc: Exception, bench, log, guard) -> str:
    """One line for the summary; the traceback goes into the leg's log for whoever debugs it."""
    line = f"{type(exc).__name__}: {exc}".splitlines()[0]
    guard.wrap(log.write_event)(bench.log_time(bench.clock.now()), f"unexpected error: {line}", level="error",
                                name="bench.error", data={"traceback": traceback.format_exc()})
    return line


TABLE_SILENT_S = 5.0  # no status at all for this long: the table (or its bus) is gone
STOP_SETTLE_S = 0.3  # at rest this long before the leg ends, so the log ends on the final state
STOP_GRACE_WALL_S = 2.0  # after a SIGINT the virtual bench's stop runs in real time this long (a second press)


def _bring_to_rest(bench, stop: StopRequest, pace_wall: bool, on_event) -> str:
    """Stop the table and wait until a fresh status shows it at rest; returns "" or what went wrong.

    A stop command the bus loses is sent again; a second SIGINT at any moment of this is an
    emergency stop. After a SIGINT the virtual bench runs this in real time for a moment (even
    with the table already at rest), so an operator's second Ctrl-C lands while the stop is
    still under way, as it would on the rig."""
    table, clock = bench.table, bench.clock
    emergency_sent = False
    last_command_s = -math.inf
    commanded_status = None
    failures = 0
    deadline = clock.now() + 60.0
    wall0 = time.perf_counter()
    last_seen, last_seen_s = table.status(), clock.now()
    rest_since_s = None
    while clock.now() < deadline:
        if table.status() is not last_seen:
            last_seen, last_seen_s = table.status(), clock.now()
        elif clock.now() - last_seen_s > TABLE_SILENT_S:
            return f"table silent for {TABLE_SILENT_S:g} s: its stop cannot be confirmed"
        want_emergency = stop.emergency and not emergency_sent
        if want_emergency or (commanded_status is None and clock.now() - last_command_s >= 1.0):
            last_command_s = clock.now()
            try:
                table.emergency_stop() if stop.emergency else table.stop()
                emergency_sent = stop.emergency
                commanded_status = table.status() or _NO_STATUS
            except TurntableError as exc:
                failures += 1
                on_event(clock.now(), f"stop command failed ({exc}); sending it again")
        st = table.status()
        in_grace = pace_wall and not emergency_sent and time.perf_counter() - wall0 < STOP_GRACE_WALL_S
        at_rest = (commanded_status is not None and st is not None and st is not commanded_status
                   and abs(st.rate_rad_s) < AT_REST_RAD_S and st.mode in (TableMode.STOP, TableMode.ESTOP, TableMode.OFF))
        if not at_rest:
            if rest_since_s is not None:  # it moved again (a runaway drive): stop it again
                on_event(clock.now(), f"table moving again after it came to rest ({_table_text(st)})")
                commanded_status, last_command_s = None, -math.inf
            rest_since_s = None
        elif rest_since_s is None:
            rest_since_s = clock.now()
        elif clock.now() - rest_since_s >= STOP_SETTLE_S and not in_grace:
            return ""  # at rest for a while: the log ends on the table's final state
        clock.sleep(0.02)
        if in_grace:
            time.sleep(0.02)
    st = table.status()
    return (f"table not at rest 60 s after the stop ({failures} stop commands lost; "
            f"last status {_table_text(st)} at {math.degrees(st.rate_rad_s) if st else math.nan:.4f} °/s)")


AT_REST_RAD_S = math.radians(1e-3)
_NO_STATUS = object()


def _deliver_everything(bench) -> None:
    """Whatever the devices sent up to now reaches the nav loop and the log's callbacks."""
    sync = getattr(bench, "sync_sensors", None)  # the virtual bench batches the sensors
    if sync is not None:
        sync()
    else:
        bench.service(bench.clock.now())


def log_bench(bench, log, clock_start: float = 0.0, raw_serial: bool = False) -> "_LogGuard":
    """Everything ``bench`` (a DeviceBench) delivers into ``log`` (a RunLogWriter): nav solutions and
    events, IMU blocks, table statuses, GPS fixes, raw CAN and, with ``raw_serial``, the serial bytes.
    Raw traffic is stamped with the leg's clock (simulated time; on hardware, host time since
    ``clock_start``). Returns the guard that holds the first write error."""
    guard = _LogGuard()
    # as columns: the same rows as write_nav_solutions makes of the NavSolution objects, without reading them back
    bench.nav.subscribe_columns(guard.wrap(lambda columns: log.write_nav_solution_columns(**columns)))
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
        def guarded(*args, **kwargs):
            if self.error is not None:
                return
            try:
                write(*args, **kwargs)
            except OSError as exc:
                self.error = exc
                raise
        return guarded


def _open_log(path: Path, campaign: Campaign, leg: Leg, seed: int):
    from bench.log import RunLogWriter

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


def format_table(legs: list[dict]) -> str:
    """The result table, then one line per leg that is not ok saying why."""
    lines = ["rate °/s | accel °/s² | duration | max pos. error (nmi) | final pos. error (nmi) | status",
             "---------|------------|----------|----------------------|------------------------|--------"]
    for leg in legs:
        lines.append(f"{leg['rate_dps']:8g} | {leg['accel_dps2']:10g} | {leg['duration_s'] / 3600:7.2f}h | "
                     f"{_number(leg.get('max_position_error_nmi'), 20)} | "
                     f"{_number(leg.get('final_position_error_nmi'), 22)} | {leg['status']}")
    for leg in legs:
        if leg["status"] != "ok":  # one line each, whatever the cause holds
            cause = " ".join(str(leg.get("cause") or "no cause recorded").split())
            lines.append(f"leg {leg['leg']} {leg['status']}: {cause}")
    return "\n".join(lines)


def _number(value, width: int) -> str:
    if value is None or not math.isfinite(value):
        return f"{'—':>{width}}"
    return f"{value:{width}.3f}"


def run_identity(campaign: Campaign, opts: "RunOptions") -> dict:
    """What makes a run this run; the campaign's hash covers the files it names (IMU specs, calibration)."""
    digest = hashlib.sha256(campaign.text.encode())
    for path in _named_files(campaign):
        digest.update(path.read_bytes())
    return {"campaign_sha256": digest.hexdigest(),
            "mode": "virtual" if opts.virtual else "hardware", "seed": opts.seed,
            "duration_override_s": opts.duration_override_s, "faults": opts.faults}


def _named_files(campaign: Campaign) -> list[Path]:
    """The .toml files a campaign names ([imu] spec and calibration, each leg's imu_spec), existing ones."""
    import tomllib

    try:
        doc = tomllib.loads(campaign.text)
    except tomllib.TOMLDecodeError:
        return []
    imu = doc.get("imu", {}) if isinstance(doc.get("imu"), dict) else {}
    names = [imu.get("spec"), imu.get("calibration")]
    names += [leg.get("imu_spec") for leg in doc.get("legs", []) if isinstance(leg, dict)]
    base = Path(campaign.path).parent
    paths = []
    for name in names:
        if isinstance(name, str) and name.endswith(".toml"):
            path = Path(name) if Path(name).is_absolute() else base / name
            if path.is_file() and path not in paths:
                paths.append(path)
    return paths


def run_campaign(campaign: Campaign, opts: RunOptions) -> dict:
    """Run the selected legs into ``opts.run_dir``. A new run claims an empty directory; a resume
    keeps every leg already ok (its entry and its log untouched) and runs the rest, each attempt
    into a log of its own. summary.json is rewritten atomically at every change of a leg."""
    run_dir = Path(opts.run_dir)
    identity = run_identity(campaign, opts)
    previous: dict[int, dict] = {}
    history: list[dict] = []
    if opts.resume:
        old = read_summary(run_dir)
        differences = identity_differences(old.get("identity", {}), identity)
        if differences and not opts.force:
            raise RecordError(f"resume: {run_dir} is another run ({'; '.join(differences)}); "
                              "use --force to resume it anyway")
        history = list(old.get("history", []))
        history.append({"resumed_utc": _utc_now(), "forced_differences": differences})
        previous = {leg["leg"]: leg for leg in old["legs"] if isinstance(leg, dict) and "leg" in leg}
        summary = {**old, "identity": old.get("identity", identity) if not differences else identity}
    else:
        claim_new_run_dir(run_dir)
        summary = {"campaign": campaign.name, "campaign_file": campaign.path,
                   "mode": identity["mode"], "seed": opts.seed, "duration_override_s": opts.duration_override_s,
                   "host": socket.gethostname(), "identity": identity, "legs": []}
    summary["history"] = history
    summary["status"] = "running"
    # entries of legs this run will not touch stay as they were, in leg order
    entries: dict[int, dict] = dict(previous)
    selected = [leg for leg in campaign.legs if opts.legs is None or leg.index in opts.legs]

    def publish(status: str | None = None) -> None:
        if status is not None:
            summary["status"] = status
        summary["legs"] = [entries[k] for k in sorted(entries)]
        write_summary(run_dir, summary)

    publish()  # from the start: a crash in leg 1 still leaves a run to --resume
    stop = StopRequest()
    stop.install()
    final = "complete"
    try:
        for leg in selected:
            number = leg.index + 1
            done = previous.get(number)
            if done is not None and done.get("status") == "ok":
                continue  # never redone, never rewritten
            if stop():
                final = "aborted"
                break
            attempts = list(done.get("attempts", [])) if done else []
            if done is not None:  # a leg that failed, or was cut by a kill ("running" when it died)
                attempts.append({k: done.get(k) for k in ("status", "cause", "log")}
                                | ({"status": "interrupted", "cause": "the process ended during the leg"}
                                   if done.get("status") == "running" else {}))
            duration = opts.duration_override_s or leg.duration_s
            tries = 1 + (campaign.retries if campaign.on_fault == "retry" else 0)
            for attempt in range(tries):
                log_path = new_log_path(run_dir, number)
                entries[number] = {"leg": number, "rate_dps": leg.rate_dps, "accel_dps2": leg.accel_dps2,
                                   "duration_s": duration, "status": "running", "cause": "", "log": str(log_path),
                                   "attempts": attempts}
                publish()
                result = run_leg(campaign, leg, duration, opts.seed * 1000 + leg.index, log_path, stop,
                                 opts.tick_s, opts.faults, hardware=not opts.virtual,
                                 progress_stream=sys.stderr if opts.progress else None, live=opts.live)
                result["attempts"] = attempts
                entries[number] = result
                publish()
                if result["status"] != "failed" or stop():
                    break
                attempts = attempts + [{k: result[k] for k in ("status", "cause", "log")}]
            if result["status"] == "aborted" or (result["status"] == "failed" and campaign.on_fault == "abort"):
                final = result["status"]
                break
    finally:
        stop.restore()
        publish(final if all(e["status"] != "running" for e in entries.values()) else "interrupted")
    return summary


def _utc_now() -> str:
    from datetime import datetime, timezone
    return datetime.now(timezone.utc).isoformat(timespec="seconds")
