"""The virtual bench: emulated devices, the real drivers, the nav loop, one lockstep clock.

Everything right of the wire is the code a river trial runs: the turntable
driver on a python-can bus, the IMU and GPS drivers on serial ports (pty
pairs here), the navigation loop fed only through the driver interfaces.
``VirtualBench.run_scheme`` executes a rotation scheme on the table while
the nav loop aligns and navigates.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import can

from bench.clock import LockstepClock
from bench.scheme_executor import SchemeExecutor
from drivers.fog_imu.driver import FogImu
from drivers.gps_nmea.driver import NmeaGps
from drivers.interfaces import NavSolution
from drivers.turntable_920e.driver import Turntable920E
from nav.loop import NavLoop, NavLoopConfig
from sim_backends.motion import RotationScheme
from sim_backends.world import VirtualWorld, WorldConfig


@dataclass
class BenchCounters:
    imu: dict = field(default_factory=dict)
    gps: dict = field(default_factory=dict)
    table: dict = field(default_factory=dict)


class VirtualBench:
    def __init__(self, world_cfg: WorldConfig, nav_cfg: NavLoopConfig, tick_s: float = 0.1):
        self.world = VirtualWorld(world_cfg)
        self.clock = LockstepClock(self.world.step, tick_s)
        self.table = Turntable920E(bus=can.Bus(interface="virtual", channel=self.world.can_channel), clock=self.clock,
                                   heartbeat="poll", poll_interval_s=0.02)
        self.imu = FogImu(self.world.imu_port, rate_hz=world_cfg.imu_rate_hz, read_timeout_s=0.0, clock=self.clock)
        self.gps = NmeaGps(self.world.gps_port, clock=self.clock)
        self.imu.open()
        self.gps.open()
        self.nav = NavLoop(nav_cfg)
        self.solutions: list[NavSolution] = []
        self.nav.subscribe(self.solutions.extend)
        self.clock.on_tick.append(self.service)
        self.wall_s = 0.0

    def service(self, now: float) -> None:
        """Drain every driver into the nav loop (runs after each world tick)."""
        self.nav.on_table(self.table.poll())
        for _ in range(64):  # the emulator's outbox may exceed what the pty holds at once
            block = self.imu.read_block()
            self.nav.on_imu(block)
            if not self.world.imu.outbox_bytes:
                if len(block) == 0:
                    break
            else:
                self.world.imu.flush()
        self.nav.on_gps(self.gps.read_fixes())

    def run_scheme(self, scheme: RotationScheme, duration_s: float) -> None:
        """Enable the table, run the scheme for duration_s of clock time, stop the table."""
        wall0 = time.perf_counter()
        self.table.enable()
        executor = SchemeExecutor(self.table, self.clock, scheme.moves_rad, scheme.rate_rad_s, scheme.accel_rad_s2,
                                  scheme.dwell_s)
        executor.run(self.clock.now() + duration_s)
        self.executor = executor
        self.wall_s += time.perf_counter() - wall0

    def counters(self) -> BenchCounters:
        return BenchCounters(imu=vars(self.imu.counters).copy(), gps=vars(self.gps.counters).copy(),
                             table=vars(self.table.counters).copy())

    def close(self) -> None:
        try:
            self.table.stop()
        except Exception:  # noqa: BLE001 - closing must not raise over a stop that failed
            pass
        self.table.close()
        self.imu.close()
        self.gps.close()
        self.world.close()


def heading_error_deg(measured_rad: float, true_rad: float) -> float:
    return (math.degrees(measured_rad - true_rad) + 180.0) % 360.0 - 180.0
