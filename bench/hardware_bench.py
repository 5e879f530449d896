"""The bench in real time: real (or real-time emulated) devices, the same drivers and nav loop.

One thread does everything, like the lockstep bench: the controller's waits
go through ``RealTimeClock.sleep``, which services the drivers every
``service_period_s`` (1 ms) — drain the table status, the IMU port and the GPS
port into the nav loop — and sleeps in between. Whatever arrived since the
last service is processed as one block, so when the loop falls behind it
processes larger blocks; nothing is queued without bound and nothing is
dropped. Latency and block sizes are measured and exposed.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from drivers.interfaces import GnssReceiver, InertialSensor, Turntable
from nav.loop import NavLoop


class RealTimeClock:
    """Wall clock whose sleep keeps servicing the devices."""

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


@dataclass
class LatencyStats:
    """Upper bound of frame arrival -> nav state updated, per processed IMU block.

    A frame read now was not there when the previous read started, so
    (state updated) - (start of the previous read) bounds its latency.
    Kept in a bounded ring so a 72 h run does not grow.
    """

    capacity: int = 100_000
    values_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    count: int = 0
    max_block_samples: int = 0

    def __post_init__(self):
        self.values_s = np.zeros(self.capacity)

    def add(self, latency_s: float, samples: int) -> None:
        self.values_s[self.count % self.capacity] = latency_s
        self.count += 1
        self.max_block_samples = max(self.max_block_samples, samples)

    def percentiles_ms(self) -> dict:
        v = self.values_s[: min(self.count, self.capacity)]
        if not len(v):
            return {"p50": None, "p99": None, "max": None, "blocks": 0}
        return {"p50": float(np.percentile(v, 50) * 1e3), "p99": float(np.percentile(v, 99) * 1e3),
                "max": float(v.max() * 1e3), "blocks": self.count, "max_block_samples": self.max_block_samples}


class HardwareBench:
    def __init__(self, table: Turntable, imu: InertialSensor, gps: GnssReceiver, nav: NavLoop,
                 clock: RealTimeClock):
        self.table, self.imu, self.gps, self.nav, self.clock = table, imu, gps, nav, clock
        self.latency = LatencyStats()
        self._previous_read = time.monotonic()
        clock.on_tick.append(self.service)

    def service(self, now: float) -> None:
        self.nav.on_table(self.table.poll())
        read_start = time.monotonic()
        block = self.imu.read_block()
        if len(block):
            self.nav.on_imu(block)
            self.latency.add(time.monotonic() - self._previous_read, len(block))
        self._previous_read = read_start
        self.nav.on_gps(self.gps.read_fixes())
