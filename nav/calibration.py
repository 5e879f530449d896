"""Compensation of calibrated deterministic IMU errors (bias, scale factor, axis misalignment).

A calibration is written in the same TOML form as an IMU error spec
(``nav.imu_spec``: ``[gyro] bias_dph, scale_factor_ppm, installation_arcsec``,
``[accel] bias_ug, scale_factor_ppm, misalignment_arcsec``); compensation
inverts the error model of ``sim_backends.imu_errors``:

    dtheta_c = (1 + K)^-1 (I + D)^-1 (dtheta~ - b dt)

Noise terms of a spec are ignored here; they cannot be compensated.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nav.imu_spec import ImuErrors, imu_errors_from_dict, read_toml


@dataclass(frozen=True)
class ImuCalibration:
    errors: ImuErrors

    @classmethod
    def from_toml(cls, path: str | Path) -> "ImuCalibration":
        _, doc = read_toml(path, "calibration")  # a campaign's [imu] calibration comes through here
        return cls(imu_errors_from_dict(doc, name=Path(path).stem))

    def compensate(self, dtheta: np.ndarray, dv: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        e = self.errors
        g_inv = np.linalg.inv(np.eye(3) + e.gyro_installation)
        a_inv = np.linalg.inv(np.eye(3) + e.accel_misalignment)
        th = ((dtheta - e.gyro_bias * dt) @ g_inv.T) / (1.0 + e.gyro_scale_factor)
        v = ((dv - e.accel_bias * dt) @ a_inv.T) / (1.0 + e.accel_scale_factor)
        return np.ascontiguousarray(th), np.ascontiguousarray(v)
