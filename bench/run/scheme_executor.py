"""Runs a rotation scheme (sim_backends.motion.RotationScheme moves) on a turntable through its interface.

Each move is commanded as a RELATIVE move from the table's actual angle to the
ideal target (start angle + the scheme's cumulative moves), so settling
errors never accumulate and the direction of a 180° move is the scheme's.
Arrival is confirmed from the table status (InPosition, within 3″ of the
target). The dwell is timed from the arrival — the end of the move's planned
trapezoid when the confirmation follows within one state period (the table
reports InPosition at 10 Hz), else the confirmation itself — so the schedule
does not drift by the polling granularity. Deviations become events.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from drivers.interfaces import AckTimeout, Clock, TableFault, TableFaultError, Turntable, TurntableError
from sim_backends.motion import move_duration_s

ARRIVAL_TOLERANCE_RAD = math.radians(3.0 / 3600.0)
CONFIRMATION_WINDOW_S = 0.25  # TT_State period (0.1 s) with margin
SLEEP_PIECE_S = 0.25  # a long sleep is checked (stop request, table faults) at least this often ...
MAX_QUIET_PIECES = 20  # ... or every 20 pieces, where the bench vouches the pieces between change nothing
RECOVERY_TIMEOUT_S = 10.0  # a table that stays unreachable longer than this ends the leg (its watchdog
# stopped it within 0.5 s; a longer wait only delays telling the operator, who can --resume)


def recoverable(exc: TurntableError) -> bool:
    """The table lost the controller for a while (a bus-off, a stalled bus): a watchdog trip, or a
    command whose acknowledgement never came. Any other fault needs a person."""
    if isinstance(exc, TableFaultError):
        return exc.faults == TableFault.WATCHDOG
    return isinstance(exc, AckTimeout)


@dataclass
class SchemeEvent:
    time_s: float
    kind: str  # "arrived", "late", "off_target", "fault"
    message: str
    data: dict = field(default_factory=dict)


def wrap_pi(x: float) -> float:
    return (x + math.pi) % (2.0 * math.pi) - math.pi


class SchemeExecutor:
    """Drive the scheme until ``end_time_s`` (clock time) or until ``should_stop()`` says so."""

    def __init__(self, table: Turntable, clock: Clock, moves_rad: tuple[float, ...], rate_rad_s: float,
                 accel_rad_s2: float, dwell_s: float, on_event: Callable[[SchemeEvent], None] | None = None,
                 check_interval_s: float = 0.02, should_stop: Callable[[], bool] = lambda: False,
                 quiet_sleep_end: Callable[[float, float, float, int], float] | None = None):
        self.table, self.clock = table, clock
        self.moves = moves_rad
        self.rate, self.accel, self.dwell_s = rate_rad_s, accel_rad_s2, dwell_s
        self.on_event = on_event
        self.check_interval_s = check_interval_s
        self.should_stop = should_stop
        self.quiet_sleep_end = quiet_sleep_end
        self.stopped = False
        self.recoveries = 0
        self.max_recoveries = 10
        self.events: list[SchemeEvent] = []
        self.moves_done = 0

    def _event(self, kind: str, message: str, **data) -> None:
        ev = SchemeEvent(self.clock.now(), kind, message, data)
        self.events.append(ev)
        if self.on_event:
            self.on_event(ev)

    def _sleep_until(self, t_end: float) -> None:
        while self.clock.now() < t_end - 1e-9 and not self._stop_requested():
            # long sleeps in pieces: a stop request is seen within 0.25 s (of simulated time, on a
            # lockstep clock, up to MAX_QUIET_PIECES of them where the bench says so)
            now = self.clock.now()
            self.clock.sleep(self._piece_end(now, t_end) - now)

    def _piece_end(self, now: float, t_end: float) -> float:
        """The end of the next 0.25 s piece or, with ``quiet_sleep_end`` (a lockstep bench's
        ``VirtualBench.quiet_sleep_end``) on a clock that is not real time, of the last of the
        next pieces it vouches can be slept as one: nothing can be seen at the checks between, and
        the clock's steps and what they catch up come out the same."""
        if self.quiet_sleep_end is None or getattr(self.clock, "realtime", True):
            return now + min(SLEEP_PIECE_S, t_end - now)
        return self.quiet_sleep_end(now, t_end, SLEEP_PIECE_S, MAX_QUIET_PIECES)

    def _stop_requested(self) -> bool:
        if not self.stopped and self.should_stop():
            self.stopped = True
        st = self.table.status()
        if st is not None and st.faults != TableFault.NONE:
            # the table has stopped itself (interlock, watchdog, overspeed, ...): the scheme cannot go on
            self._event("fault", f"table fault {st.faults!r}", faults=int(st.faults))
            raise TableFaultError(st.faults)
        return self.stopped

    def home(self, angle_rad: float = 0.0, timeout_s: float = 600.0) -> bool:
        """Bring the table to ``angle_rad`` (the scheme's reference position), through the same
        recoveries as the scheme; True when in position, False when a stop was requested."""
        deadline = self.clock.now() + timeout_s
        while True:
            try:
                self.table.move_absolute(angle_rad, self.rate, self.accel)
                while True:
                    st = self.table.status()
                    if st is not None and st.in_position and abs(wrap_pi(st.angle_rad - angle_rad)) <= ARRIVAL_TOLERANCE_RAD:
                        return True
                    if self._stop_requested():
                        return False
                    if self.clock.now() >= deadline:
                        raise TurntableError(f"homing: not in position at {math.degrees(angle_rad):g}° "
                                             f"within {timeout_s:g} s")
                    self.clock.sleep(self.check_interval_s)
            except TurntableError as exc:
                if not recoverable(exc) or self.recoveries >= self.max_recoveries:
                    raise
                self._recover(exc)

    def execute(self, duration_s: float, home_timeout_s: float = 600.0) -> None:
        """The controller's one sequence, a leg's and every test's: enable the table, bring it to
        0° (the scheme's reference position), then run the scheme for ``duration_s`` from arrival."""
        self.table.enable()
        if self.home(0.0, timeout_s=home_timeout_s):
            self.run(self.clock.now() + duration_s)

    def run(self, end_time_s: float, arrived_at_s: float | None = None) -> None:
        """``arrived_at_s``: when the table came to rest at its start position (default: now).

        A watchdog fault alone, or a lost acknowledgement, means the table lost the controller
        for a while (a bus-off, a stalled bus): the executor resets it, waits for the table to
        settle, and moves on to the same target — the move is never counted or commanded twice
        (it is commanded from the actual angle). Any other fault (interlock, overspeed,
        encoder, amplifier) ends the run with TableFaultError.
        """
        status = self.table.status()
        target = status.angle_rad if status else 0.0
        start = self.clock.now() if arrived_at_s is None else arrived_at_s
        if not self.moves:  # a hold: the whole run is the dwell (one that ends a hair short must not look for a move)
            self._dwell_until(end_time_s)
            return
        self._dwell_until(min(end_time_s, start + self.dwell_s))
        i = 0
        while self.clock.now() < end_time_s and not self._stop_requested():
            if i == self.moves_done:  # a new move (after a recovery the target stays)
                target = target + self.moves[i % len(self.moves)]
            try:
                arrival = self._move_to(target, i, end_time_s)
            except TurntableError as exc:
                if not recoverable(exc) or self.recoveries >= self.max_recoveries:
                    raise
                self._recover(exc)
                continue
            if arrival is None:
                return
            self.moves_done += 1
            i += 1
            self._dwell_until(min(end_time_s, arrival + self.dwell_s))

    def _dwell_until(self, t_end: float) -> None:
        """Rest at the position until ``t_end``; a watchdog trip meanwhile is reset (the table was
        at rest, so the dwell goes on from where it is)."""
        try:
            self._sleep_until(t_end)
        except TurntableError as exc:
            if not recoverable(exc) or self.recoveries >= self.max_recoveries:
                raise
            self._recover(exc)

    def _move_to(self, target: float, i: int, end_time_s: float) -> float | None:
        """Command the move to ``target`` and wait for it; returns the arrival time (None: run over)."""
        st = self.table.status()
        delta_ideal = self.moves[i % len(self.moves)]
        delta = delta_ideal + wrap_pi(target - (st.angle_rad if st else 0.0) - delta_ideal)
        # the table starts the move when the command arrives, before its acknowledgement comes back
        t_cmd = self.clock.now()
        self.table.move_relative(delta, self.rate, self.accel)
        expected = move_duration_s(delta, self.rate, self.accel)  # the trapezoid the table runs (as emulated)
        planned_arrival = t_cmd + expected
        self._sleep_until(min(end_time_s, planned_arrival))
        arrived = self._wait_arrival(target, min(end_time_s, t_cmd + 2.0 * expected + 5.0))
        if self.clock.now() >= end_time_s or self._stop_requested():
            return None
        if not arrived:
            st = self.table.status()
            self._event("late", f"move {i + 1} not in position {2 * expected + 5:.1f} s after the command",
                        angle_deg=math.degrees(st.angle_rad) if st else None)
        confirmed = self.clock.now()
        on_time = confirmed - planned_arrival <= CONFIRMATION_WINDOW_S
        if arrived and not on_time:
            self._event("late", f"move {i + 1} confirmed {confirmed - planned_arrival:.2f} s after its planned end")
        return planned_arrival if on_time else confirmed

    def _recover(self, exc: TurntableError) -> None:
        self.recoveries += 1
        faults = getattr(exc, "faults", TableFault.NONE)
        self._event("recovery", f"table {exc}: resetting and continuing the scheme", faults=int(faults))
        deadline = self.clock.now() + RECOVERY_TIMEOUT_S
        while True:  # the bus may still be off: keep resetting until the table answers
            try:
                self.table.enable()  # clears the latched watchdog once heartbeats are heard again
                break
            except TurntableError as again:
                if not recoverable(again) or self.clock.now() >= deadline:
                    raise
                self.clock.sleep(0.1)
        while self.clock.now() < deadline:  # let the table come to rest before the next command
            st = self.table.status()
            if st is not None and abs(st.rate_rad_s) < 1e-6:
                break
            self.clock.sleep(self.check_interval_s)

    def _wait_arrival(self, target: float, deadline: float) -> bool:
        while True:
            st = self.table.status()
            if st is not None and st.in_position:
                error = wrap_pi(st.angle_rad - target)
                if abs(error) > ARRIVAL_TOLERANCE_RAD:
                    self._event("off_target", f"in position {math.degrees(error) * 3600:+.2f}″ from the demand",
                                error_arcsec=math.degrees(error) * 3600)
                return True
            if self.clock.now() >= deadline or self._stop_requested():
                return False
            self.clock.sleep(self.check_interval_s)


def run_scheme(bench, scheme, duration_s: float, **options) -> SchemeExecutor:
    """``scheme`` (a ``sim_backends.motion.RotationScheme``) on a bench's table for ``duration_s``
    after homing, as a leg runs it but without the record; on a virtual bench every sensor frame
    up to the end has reached the nav loop when it returns."""
    options.setdefault("quiet_sleep_end", getattr(bench, "quiet_sleep_end", None))
    executor = SchemeExecutor(bench.table, bench.clock, scheme.moves_rad, scheme.rate_rad_s, scheme.accel_rad_s2,
                              scheme.dwell_s, **options)
    executor.execute(duration_s)
    if hasattr(bench, "sync_sensors"):
        bench.sync_sensors()
    return executor
