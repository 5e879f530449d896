"""The virtual bench's world: truth, IMU error model and the three device emulators, in lockstep.

One ``step(until_s)`` advances the table emulator first (its motion is the
truth the IMU sees), then the IMU emulator (increments of that motion + the
error model, framed onto its serial line), then the GPS emulator (fixes of the
truth position, NMEA on its serial line). Drivers on the other ends of the
links read what was written; nothing else connects them.

Transports: the table on a python-can ``virtual`` bus (one process) or as an
slcan adapter on a pty (another process); the IMU and GPS on pty pairs whose
slave paths the drivers open like ``/dev/ttyUSB0``.
"""
from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field

import can
import numpy as np

from nav.imu_spec import ImuErrors
from sim_backends.fog_imu_emulator import FogImuEmulator, ImuFaults
from sim_backends.gps_emulator import GpsEmulator, GpsFaults
from sim_backends.imu_errors import ImuErrorModel
from sim_backends.imu_truth import StationaryBase
from sim_backends.pty_link import open_pty
from sim_backends.turntable_emulator import TurntableEmulator

_channels = itertools.count()


@dataclass(frozen=True)
class WorldConfig:
    imu: ImuErrors
    lat_rad: float = math.radians(45.7)
    lon_rad: float = math.radians(126.6)
    height_m: float = 0.0
    heading_rad: float = 0.0
    imu_rate_hz: float = 200.0
    table_status_rate_hz: float = 100.0
    gps_rate_hz: float = 1.0
    seed: int = 0
    can_channel: str | None = None  # python-can virtual channel; None: a fresh private one
    imu_link: str | None = None  # symlink to create for the IMU pty
    gps_link: str | None = None
    imu_faults: ImuFaults | None = None
    gps_faults: GpsFaults | None = None
    turntable_options: dict = field(default_factory=dict)


class VirtualWorld:
    def __init__(self, cfg: WorldConfig, table_bus: can.BusABC | None = None):
        self.cfg = cfg
        self.dt = 1.0 / cfg.imu_rate_hz
        self.base = StationaryBase(cfg.lat_rad, cfg.lon_rad, cfg.height_m, cfg.heading_rad)
        self.errors = None if cfg.imu.is_ideal else ImuErrorModel(cfg.imu, self.dt, cfg.seed)
        self.can_channel = cfg.can_channel or f"rsins-world-{os.getpid()}-{next(_channels)}"
        self._own_bus = table_bus is None
        self.table_bus = table_bus or can.Bus(interface="virtual", channel=self.can_channel)
        self.turntable = TurntableEmulator(self.table_bus, seed=cfg.seed, status_rate_hz=cfg.table_status_rate_hz,
                                           **cfg.turntable_options)
        self.imu_link = open_pty(cfg.imu_link)
        self.gps_link = open_pty(cfg.gps_link)
        self.imu = FogImuEmulator(self._imu_source, self.imu_link, rate_hz=cfg.imu_rate_hz, faults=cfg.imu_faults)
        self.gps = GpsEmulator(self._gps_truth, self.gps_link, rate_hz=cfg.gps_rate_hz, seed=cfg.seed,
                               faults=cfg.gps_faults)
        self._samples = 0
        self.time_s = 0.0

    @property
    def imu_port(self) -> str:
        return self.cfg.imu_link or self.imu_link.slave_path

    @property
    def gps_port(self) -> str:
        return self.cfg.gps_link or self.gps_link.slave_path

    def _imu_source(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        k0 = self._samples
        # the IMU's frame times (k dt) and the table's stepped time may differ by rounding: clamp
        t1 = min((k0 + n) * self.dt, max(self.turntable.time_s, (k0 + n) * self.dt - 1e-6))
        segments = self.turntable.motion_segments(k0 * self.dt, t1)
        dtheta, dv = self.base.increments(segments, k0, self.dt, n)
        if self.errors is not None:
            self.errors.apply(dtheta, dv)
        self._samples += n
        return dtheta, dv

    def _gps_truth(self, t_s: float):
        return self.cfg.lat_rad, self.cfg.lon_rad, self.cfg.height_m, (0.0, 0.0, 0.0)

    def step(self, until_s: float) -> None:
        if until_s <= self.time_s:
            return
        self.turntable.step(until_s)
        self.imu.step(until_s)
        self.gps.step(until_s)
        self.time_s = until_s

    def true_heading_rad(self) -> float:
        return self.cfg.heading_rad

    def true_position(self) -> tuple[float, float]:
        return self.cfg.lat_rad, self.cfg.lon_rad

    def close(self) -> None:
        self.imu_link.close()
        self.gps_link.close()
        if self._own_bus:
            self.table_bus.shutdown()
