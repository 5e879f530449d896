"""The device streams of a stationary virtual bench, produced in memory (no wire, no emulator).

Yields what the three drivers would deliver — IMU blocks, table statuses,
GPS fixes — from the same truth and error model as the fast path, so the
navigation loop can be tested and benchmarked on its own and compared with
``sim_backends.fast_path`` sample for sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from drivers.interfaces import IMU_SAMPLE_DTYPE, FixQuality, GpsFix, ImuBlock, TableMode, TableStatus
from nav import strapdown
from nav.rotation import dcm_to_quat
from sim_backends.imu_errors import ImuErrorModel
from sim_backends.imu_truth import StationaryBase
from sim_backends.motion import angle_rate_at
from sim_backends.fast_path import SimulationConfig


@dataclass
class FeedBlock:
    imu: ImuBlock
    table: list[TableStatus]
    gps: list[GpsFix]


class MemoryFeed:
    def __init__(self, cfg: SimulationConfig, block_s: float = 1.0, table_rate_hz: float = 100.0,
                 gps_rate_hz: float = 1.0):
        if cfg.ship is not None:
            raise ValueError("ship: the memory feed models a moored bench only")
        self.cfg = cfg
        self.dt = 1.0 / cfg.imu_rate_hz
        self.block = max(1, int(round(block_s * cfg.imu_rate_hz)))
        self.table_dt = 1.0 / table_rate_hz
        self.gps_dt = 1.0 / gps_rate_hz
        self.base = StationaryBase(cfg.lat_rad, cfg.lon_rad, cfg.height_m, cfg.heading_rad, lever_arm_m=cfg.imu.lever_arm)
        self.errors = None if cfg.imu.is_ideal else ImuErrorModel(cfg.imu, self.dt, cfg.seed)
        self.n_total = int(round((cfg.align_s + cfg.duration_s) * cfg.imu_rate_hz))

    def true_state(self) -> np.ndarray:
        """The strapdown state at t = 0 (table at 0)."""
        return strapdown.new_state(dcm_to_quat(self.base.C_b_n), (0.0, 0.0, 0.0), self.cfg.lat_rad,
                                   self.cfg.lon_rad, self.cfg.height_m)

    def __iter__(self) -> Iterator[FeedBlock]:
        cfg, dt = self.cfg, self.dt
        next_table = 0.0
        next_gps = 0.0
        for k0 in range(0, self.n_total, self.block):
            n = min(self.block, self.n_total - k0)
            t0, t1 = k0 * dt, (k0 + n) * dt
            seg = cfg.scheme.segments(t0, t1)
            dtheta, dv = self.base.increments(seg, k0, dt, n)
            if self.errors is not None:
                self.errors.apply(dtheta, dv)
            samples = np.zeros(n, IMU_SAMPLE_DTYPE)
            samples["device_time_s"] = (k0 + 1 + np.arange(n)) * dt
            samples["dtheta_rad"], samples["dv_mps"] = dtheta, dv
            samples["sequence"] = (k0 + np.arange(n)) % 128
            samples["status"] = 0x77
            n_tab = int(math.floor((t1 - next_table) / self.table_dt + 1e-9)) + 1
            t_tab = next_table + self.table_dt * np.arange(max(n_tab, 0))
            t_tab = t_tab[t_tab <= t1 + 1e-12]
            next_table = (t_tab[-1] + self.table_dt) if len(t_tab) else next_table
            angle, rate = angle_rate_at(seg, t_tab)
            table = [TableStatus(float(t), float(a), float(r), TableMode.POSITION) for t, a, r in zip(t_tab, angle, rate)]
            gps = []
            while next_gps <= t1 + 1e-12:
                gps.append(GpsFix(next_gps, cfg.lat_rad, cfg.lon_rad, cfg.height_m, (0.0, 0.0, 0.0), FixQuality.GPS, 10))
                next_gps += self.gps_dt
            yield FeedBlock(ImuBlock(samples), table, gps)
