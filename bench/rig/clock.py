"""Clocks: wall time for hardware, lockstep simulated time for the virtual bench.

Each declares ``realtime`` (``drivers.interfaces.Clock``): drivers pick what depends
on the kind of time (the turntable's heartbeat: ``send_periodic`` or polled) from it.

The lockstep clock is the SITL pattern (PX4, ArduPilot): ``sleep(s)`` advances
the simulated world tick by tick and, after each tick, runs the bench's
service callbacks (drain the drivers, feed the navigation), so code written
for real time — a driver waiting for an acknowledgement, a controller timing a
dwell — runs unchanged and as fast as the CPU allows.
"""
from __future__ import annotations

import math
import time
from typing import Callable


class RealTimeClock:
    """Wall clock whose sleep keeps servicing the devices (the hardware bench's clock)."""

    realtime = True

    def __init__(self, service_period_s: float = 0.001):
        self.service_period_s = service_period_s
        self.on_tick: list[Callable[[float], None]] = []

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        deadline = time.monotonic() + max(0.0, seconds)
        while True:
            for callback in self.on_tick:
                callback(time.monotonic())
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            time.sleep(min(self.service_period_s, remaining))


STEP_MODES = ("tick", "event")


class _AsOf:
    """``LockstepClock.as_of``'s context: the clock reads ``t`` inside, its own time again after."""

    __slots__ = ("clock", "t", "saved")

    def __init__(self, clock: "LockstepClock", t: float):
        self.clock, self.t = clock, t

    def __enter__(self) -> None:
        self.saved = self.clock._t
        self.clock._t = self.t

    def __exit__(self, *exc_info) -> None:
        self.clock._t = self.saved


class LockstepClock:
    """``step="tick"``: every step of the tick grid is a world step, followed by the
    callbacks (the reference). ``step="event"``: the same grid, but a step is only taken
    where one of ``step_at`` (callables of the grid time) says something happens at it (a
    sensor batch is due, a fault window is open, a progress line is due, ...) and at the
    sleep's end; the steps in between are merged into the next one taken. Whoever leaves a
    step out vouches that a merged step changes nothing a caller sees: the world's emulators
    give the same frames however their steps are cut, and nobody looks at the drivers before
    the sleep returns."""

    realtime = False  # simulated time: only sleep() moves it

    def __init__(self, step_world: Callable[[float], None], tick_s: float = 0.1, step: str = "tick"):
        if not tick_s > 0:
            raise ValueError("tick_s: must be > 0")
        if step not in STEP_MODES:
            raise ValueError(f"step: must be one of {', '.join(STEP_MODES)}, not {step!r}")
        self.tick_s = tick_s
        self.step_mode = step
        self.step_at: list[Callable[[float], bool]] = []  # event stepping: a step at grid time t if any says so
        self._step_world = step_world
        self._t = 0.0
        self._steps = 0
        self.on_tick: list[Callable[[float], None]] = []

    def now(self) -> float:
        return self._t

    def as_of(self, t: float) -> "_AsOf":
        """``now()`` reads ``t`` (an earlier step's time) inside: work a step left for later (the
        virtual bench's deferred IMU reads) is done as it would have been at that step, so whatever
        it stamps with the clock (a GPS fix's arrival) is stamped as then. Nothing sleeps inside.
        (A plain context manager object: it runs per sensor batch, and a generator-based one cost
        three times as much.)"""
        return _AsOf(self, t)

    @property
    def steps(self) -> int:
        """World steps taken so far (a sleep shorter than a tick is a step too, so this is not
        ``now / tick_s``)."""
        return self._steps

    def sleep(self, seconds: float) -> None:
        """Advance simulated time by ``seconds``, one world step (+ callbacks) per tick at most
        (with event stepping, per step of the grid that ``step_at`` keeps, and at the end).

        A step never spans more than ``tick_s``. A sleep that fits in one tick
        is one step (a 0.1 s sleep starting off the grid is not cut in two);
        longer sleeps step on the grid k * tick_s, and the last step ends at
        the target. The world's emulators stamp every frame with its exact
        time, so what they send does not depend on how the steps are cut.
        """
        if not seconds > 0 or not math.isfinite(seconds):
            return
        tick = self.tick_s
        target = self._t + seconds
        step_world, callbacks = self._step_world, self.on_tick
        merge = self.step_mode == "event"
        step_at = self.step_at
        while self._t < target - 1e-12:
            t = self._t
            while True:  # the tick grid's next step; with event stepping, the next one taken
                if target - t <= tick + 1e-12:
                    t = target
                    break
                t = (math.floor(t / tick + 1e-9) + 1) * tick  # the next grid point
                if not merge:
                    break
                # (a plain loop, not any() over a generator: this runs at every grid point merged)
                for wants in step_at:
                    if wants(t):
                        break
                else:
                    continue
                break
            self._t = t
            self._steps += 1
            step_world(t)
            for callback in callbacks:
                callback(t)
