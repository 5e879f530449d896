"""The navigation computer's output: one solution per output interval, with what made it (status)."""
from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class NavStatus(enum.IntFlag):
    NONE = 0
    ALIGNING = 1
    NAVIGATING = 2
    INVALID = 4  # an IMU gap beyond the limit: the solution is no longer trusted
    TABLE_EXTRAPOLATED = 8
    TABLE_STALE = 16
    GPS_MISSING = 32
    IMU_GAP_BRIDGED = 64


@dataclass(frozen=True)
class NavSolution:
    time_s: float
    lat_rad: float
    lon_rad: float
    height_m: float
    vel_enu_mps: tuple[float, float, float]
    roll_rad: float  # ship (b frame) attitude
    pitch_rad: float
    heading_rad: float  # clockwise from north
    position_error_north_m: float = float("nan")
    position_error_east_m: float = float("nan")
    status: NavStatus = NavStatus.NONE
    table_angle_rad: float = float("nan")  # the table angle used for the ship attitude
    # heading_rad minus a dual-antenna GNSS heading, (-pi, pi], on the first solution after each such fix;
    # None otherwise (not NaN: solutions without one compare equal)
    ship_heading_error_rad: float | None = None

    @property
    def position_error_horizontal_m(self) -> float:
        return float(np.hypot(self.position_error_north_m, self.position_error_east_m))
