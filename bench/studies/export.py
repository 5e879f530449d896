"""IMU data for other tools (`bench simulate --export-imu FILE`): the increments a run fed the
navigation, true and with the IMU's errors, the table angle and the truth trajectory, in a form
another INS package reads without our code: ``.npz`` (numpy) or ``.csv`` (text), the frame and
the units in a header.

``FILE.npz``: ``samples`` (N × 14, the columns below), ``trajectory`` (M × 4: t_s, lat_rad, lon_rad,
table_angle_rad at the output rate) and ``header`` (this text as a string). ``FILE.csv``: the samples,
``#`` header lines first; ``FILE.trajectory.csv`` beside it. Written as the run goes (a 72 h run at
200 Hz is 52 M rows, 5.8 GB as npz): nothing is held in memory.
"""
from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

SAMPLE_COLUMNS = ("t_s", "table_angle_rad",
                  "true_dtheta_x_rad", "true_dtheta_y_rad", "true_dtheta_z_rad",
                  "true_dv_x_mps", "true_dv_y_mps", "true_dv_z_mps",
                  "dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad",
                  "dv_x_mps", "dv_y_mps", "dv_z_mps")
TRAJECTORY_COLUMNS = ("t_s", "lat_rad", "lon_rad", "table_angle_rad")


def header_text(imu_name: str, imu_rate_hz: float, lat_deg: float, lon_deg: float, align_s: float) -> str:
    return "\n".join([
        "RSINS bench IMU export",
        f"imu: {imu_name}, {imu_rate_hz:g} Hz; site/start {lat_deg:.6f} deg N, {lon_deg:.6f} deg E; "
        f"alignment {align_s:g} s (included: t_s counts from the run's first sample)",
        "frames: s = sensor, on the table (x right, y forward, z up; s = ship frame b at table angle 0, a "
        "positive table angle turns s right-handed about up); n = east-north-up",
        "samples: increments over each sample interval ending at t_s; dtheta in rad (integral of the angular "
        "rate of s w.r.t. inertial space, in s), dv in m/s (integral of the specific force, in s); true_* = "
        "an error-free IMU on the same motion, the others = the IMU's output with its spec's errors (before "
        "any calibration); table_angle_rad = the table's true angle at t_s",
        "trajectory: the table axis point at the output rate, WGS-84 lat/lon in rad, the table angle in rad",
        "columns: " + ", ".join(SAMPLE_COLUMNS),
    ])


class ImuExport:
    """The writer: ``add(t_s, angle, true_dtheta, true_dv, dtheta, dv)`` per block, ``close(trajectory)``."""

    def __init__(self, path: str | Path, n_samples: int, header: str):
        self.path, self.n_samples, self.header, self.written = Path(path), n_samples, header, 0
        if self.path.suffix == ".npz":
            self._zip = zipfile.ZipFile(self.path, "w", compression=zipfile.ZIP_STORED, allowZip64=True)
            self._out = self._zip.open("samples.npy", "w", force_zip64=True)
            np.lib.format.write_array_header_2_0(self._out, {"descr": "<f8", "fortran_order": False,
                                                             "shape": (n_samples, len(SAMPLE_COLUMNS))})
        else:
            self._zip = None
            self._out = open(self.path, "w", encoding="utf-8")
            self._out.write("".join(f"# {line}\n" for line in header.splitlines()))
            self._out.write(",".join(SAMPLE_COLUMNS) + "\n")

    def add(self, t_s, angle, true_dtheta, true_dv, dtheta, dv) -> None:
        block = np.column_stack([t_s, angle, true_dtheta, true_dv, dtheta, dv]).astype("<f8")
        if self._zip is not None:
            self._out.write(block.tobytes())
        else:
            np.savetxt(self._out, block, delimiter=",", fmt="%.17g")
        self.written += len(block)

    def close(self, trajectory: np.ndarray) -> None:
        if self.written != self.n_samples:
            raise ValueError(f"export-imu: {self.written} samples written, {self.n_samples} announced")
        self._out.close()
        if self._zip is not None:
            for name, array in (("trajectory", trajectory), ("header", np.array(self.header))):
                buffer = io.BytesIO()
                np.lib.format.write_array(buffer, np.asarray(array))
                self._zip.writestr(f"{name}.npy", buffer.getvalue())
            self._zip.close()
        else:
            side = self.path.with_suffix(".trajectory.csv")
            np.savetxt(side, trajectory, delimiter=",", fmt="%.17g", header=",".join(TRAJECTORY_COLUMNS),
                       comments="")
