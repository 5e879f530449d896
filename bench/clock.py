"""Clocks: wall time for hardware, lockstep simulated time for the virtual bench.

The lockstep clock is the SITL pattern (PX4, ArduPilot): ``sleep(s)`` advances
the simulated world tick by tick and, after each tick, runs the bench's
service callbacks (drain the drivers, feed the navigation), so code written
for real time — a driver waiting for an acknowledgement, a controller timing a
dwell — runs unchanged and as fast as the CPU allows.
"""
from __future__ import annotations

import math
from typing import Callable

from drivers.interfaces import MonotonicClock

WallClock = MonotonicClock


class LockstepClock:
    def __init__(self, step_world: Callable[[float], None], tick_s: float = 0.1):
        if not tick_s > 0:
            raise ValueError("tick_s: must be > 0")
        self.tick_s = tick_s
        self._step_world = step_world
        self._t = 0.0
        self._ticks = 0
        self.on_tick: list[Callable[[float], None]] = []

    def now(self) -> float:
        return self._t

    def sleep(self, seconds: float) -> None:
        if not seconds > 0 or not math.isfinite(seconds):
            return
        target = self._t + seconds
        while self._t < target - 1e-12:
            # ticks land on the grid k * tick_s so runs do not depend on how sleeps are cut
            next_grid = (self._ticks + 1) * self.tick_s
            self._t = min(target, next_grid)
            if self._t >= next_grid - 1e-12:
                self._t = next_grid
                self._ticks += 1
            self._step_world(self._t)
            for callback in self.on_tick:
                callback(self._t)
