"""Initial alignment of a stationary (moored) RSINS while the table turns.

Coarse: analytic levelling and gyrocompassing (Titterton & Weston §10.2;
Groves §5.6.2) from increments de-rotated into the ship frame b with the
table angle and averaged: the mean specific force gives the up axis in b,
the mean angular rate minus its vertical part gives north.

Fine: a 10-state error Kalman filter with zero-velocity updates, run on the
s-frame navigation while the rotation scheme runs (the rotation makes the
horizontal gyro and accelerometer biases observable). Textbook misalignment
phi (C_nav = (I - [phi x]) C_true):

    phi'  = -omega_in^n x phi - C_s_n eps
    dv'   = f^n x phi + C_s_n nabla - (2 omega_ie^n + omega_en^n) x dv
    x     = [phi_E, phi_N, phi_U, dv_E, dv_N, eps_x, eps_y, eps_z, nabla_x, nabla_y]

Closed loop: after each update the attitude and velocity errors are fed back
into the navigation state and reset; the bias estimates stay in the filter
(they describe the uncompensated sensor, which keeps driving phi and dv) and
are reported, not applied to the free-inertial navigation that follows — as
in the paper's trials, modulation alone deals with the biases.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nav import earth, strapdown
from nav.rotation import body_euler, dcm_to_quat, euler_from_body_to_nav, quat_mul, quat_to_dcm, rotvec_quat


def coarse_alignment(dtheta_b_sum: np.ndarray, dv_b_sum: np.ndarray) -> np.ndarray:
    """C_b_n from summed b-frame increments over a stationary interval.

    Up is along the mean specific force; north is the mean angular rate with
    its up component removed (Earth rate is [0, Omega cos L, Omega sin L] in n).
    """
    f = np.asarray(dv_b_sum, dtype=float)
    w = np.asarray(dtheta_b_sum, dtype=float)
    up = f / np.linalg.norm(f)
    north = w - np.dot(w, up) * up
    north /= np.linalg.norm(north)
    east = np.cross(north, up)
    return np.vstack([east, north, up])  # rows: n axes in b, i.e. C_b_n


@dataclass(frozen=True)
class AlignmentResult:
    heading_rad: float  # ship (b frame), clockwise from north
    roll_rad: float
    pitch_rad: float
    heading_sigma_rad: float
    tilt_sigma_rad: float  # 1 sigma of the east/north misalignment
    duration_s: float
    gyro_bias_estimate_radps: tuple[float, float, float]
    accel_bias_estimate_mps2: tuple[float, float]
    coarse_heading_rad: float

    def as_dict(self) -> dict:
        return {
            "heading_deg": math.degrees(self.heading_rad),
            "roll_deg": math.degrees(self.roll_rad),
            "pitch_deg": math.degrees(self.pitch_rad),
            "heading_sigma_deg": math.degrees(self.heading_sigma_rad),
            "tilt_sigma_deg": math.degrees(self.tilt_sigma_rad),
            "duration_s": self.duration_s,
            "coarse_heading_deg": math.degrees(self.coarse_heading_rad),
            "gyro_bias_estimate_dph": [b / (math.radians(1) / 3600) for b in self.gyro_bias_estimate_radps],
            "accel_bias_estimate_ug": [b / 9.80665e-6 for b in self.accel_bias_estimate_mps2],
        }


@dataclass(frozen=True)
class FineAlignmentConfig:
    update_interval_s: float = 0.1
    velocity_sigma_mps: float = 0.005  # zero-velocity measurement noise (table micro-motion, vibration)
    initial_tilt_sigma_rad: float = math.radians(0.05)
    initial_heading_sigma_rad: float = math.radians(1.0)
    initial_velocity_sigma_mps: float = 0.01
    gyro_bias_sigma_radps: float = math.radians(0.01) / 3600
    accel_bias_sigma_mps2: float = 100 * 9.80665e-6
    arw_radpsqrts: float = math.radians(0.001) / 60
    vrw_mpspsqrts: float = 10 * 9.80665e-6


class FineAlignment:
    """Zero-velocity Kalman filter over the strapdown state (nav.strapdown layout)."""

    N = 10

    def __init__(self, cfg: FineAlignmentConfig = FineAlignmentConfig()):
        self.cfg = cfg
        self.x = np.zeros(self.N)
        s = np.array([cfg.initial_tilt_sigma_rad, cfg.initial_tilt_sigma_rad, cfg.initial_heading_sigma_rad,
                      cfg.initial_velocity_sigma_mps, cfg.initial_velocity_sigma_mps,
                      cfg.gyro_bias_sigma_radps, cfg.gyro_bias_sigma_radps, cfg.gyro_bias_sigma_radps,
                      cfg.accel_bias_sigma_mps2, cfg.accel_bias_sigma_mps2])
        self.P = np.diag(s**2)
        self.H = np.zeros((2, self.N))
        self.H[0, 3] = self.H[1, 4] = 1.0
        self.R = np.eye(2) * cfg.velocity_sigma_mps**2
        self.elapsed_s = 0.0

    def propagate(self, state: np.ndarray, f_n: np.ndarray, interval_s: float) -> None:
        lat = state[strapdown.LAT]
        C = quat_to_dcm(state[strapdown.Q0 : strapdown.Q0 + 4])  # C_s_n
        w_ie = earth.OMEGA_IE * np.array([0.0, math.cos(lat), math.sin(lat)])
        F = np.zeros((self.N, self.N))
        F[0:3, 0:3] = -_skew(w_ie)
        F[0:3, 5:8] = -C
        F[3:5, 0:3] = _skew(f_n)[0:2, :]  # f^n x phi
        F[3:5, 8:10] = C[0:2, 0:2]
        cor = _skew(2.0 * w_ie)
        F[3:5, 3:5] = -cor[0:2, 0:2]
        Phi = np.eye(self.N) + F * interval_s + 0.5 * (F @ F) * interval_s**2
        Q = np.zeros(self.N)
        Q[0:3] = self.cfg.arw_radpsqrts**2 * interval_s
        Q[3:5] = self.cfg.vrw_mpspsqrts**2 * interval_s
        self.x = Phi @ self.x
        self.P = Phi @ self.P @ Phi.T + np.diag(Q)
        self.elapsed_s += interval_s

    def update_zero_velocity(self, state: np.ndarray) -> None:
        z = np.array([state[strapdown.V0], state[strapdown.V0 + 1]]) - self.x[3:5]
        S = self.H @ self.P @ self.H.T + self.R
        K = self.P @ self.H.T @ np.linalg.inv(S)
        self.x = self.x + K @ z
        I_KH = np.eye(self.N) - K @ self.H
        self.P = I_KH @ self.P @ I_KH.T + K @ self.R @ K.T  # Joseph form: stays symmetric positive
        self._feed_back(state)

    def _feed_back(self, state: np.ndarray) -> None:
        """true = (I + [phi x]) nav: rotate the nav attitude by +phi in n; subtract dv; reset both."""
        phi = self.x[0:3]
        qw, qx, qy, qz = rotvec_quat(phi[0], phi[1], phi[2])
        q = state[strapdown.Q0 : strapdown.Q0 + 4]
        state[strapdown.Q0 : strapdown.Q0 + 4] = quat_mul(np.array([qw, qx, qy, qz]), q)
        state[strapdown.V0] -= self.x[3]
        state[strapdown.V0 + 1] -= self.x[4]
        self.x[0:5] = 0.0


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _rotate_z(x: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rows of x (N, 3) rotated by Rz(angle): s-frame vectors into b (C_s_b = Rz(theta))."""
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * x[:, 0] - s * x[:, 1], s * x[:, 0] + c * x[:, 1], x[:, 2]])


class Aligner:
    """Coarse then fine alignment over a stream of IMU blocks with the table angle per sample.

    ``feed`` consumes samples until the alignment time is reached and returns how many
    it used; afterwards ``state`` is the aligned strapdown state and ``result`` the report.
    """

    def __init__(self, lat_rad: float, lon_rad: float, height_m: float, dt: float,
                 duration_s: float = 600.0, coarse_s: float = 60.0,
                 cfg: FineAlignmentConfig = FineAlignmentConfig()):
        if not 0 < coarse_s < duration_s:
            raise ValueError("alignment: coarse time must be > 0 and shorter than the alignment time")
        self.lat, self.lon, self.h, self.dt = lat_rad, lon_rad, height_m, dt
        self.n_coarse = int(round(coarse_s / dt))
        self.n_total = int(round(duration_s / dt))
        self.n_kf = max(1, int(round(cfg.update_interval_s / dt)))
        self.kf = FineAlignment(cfg)
        self.count = 0
        self._sum_w = np.zeros(3)
        self._sum_f = np.zeros(3)
        self.state: np.ndarray | None = None
        self.result: AlignmentResult | None = None
        self._coarse_heading = math.nan
        self._pending = None  # samples of an unfinished KF interval
        self._out = np.empty((1, strapdown.OUT_COLUMNS))
        self._last_angle = 0.0

    @property
    def done(self) -> bool:
        return self.result is not None

    def feed(self, dtheta: np.ndarray, dv: np.ndarray, table_angle_rad: np.ndarray) -> int:
        used = 0
        n = len(dtheta)
        while used < n and not self.done:
            if self.count < self.n_coarse:
                k = min(n - used, self.n_coarse - self.count)
                sl = slice(used, used + k)
                # the table's own rotation is in the z gyro: remove it, and de-rotate each
                # increment with the angle at the middle of its sample
                angle = table_angle_rad[sl]
                d_table = np.diff(angle, prepend=self._last_angle if self.count else angle[0])
                d_table = (d_table + math.pi) % (2.0 * math.pi) - math.pi
                w = dtheta[sl].copy()
                w[:, 2] -= d_table
                mid = angle - 0.5 * d_table
                self._sum_w += _rotate_z(w, mid).sum(axis=0)
                self._sum_f += _rotate_z(dv[sl], mid).sum(axis=0)
                self._last_angle = angle[-1]
                self.count += k
                used += k
                if self.count == self.n_coarse:
                    self._start_fine(table_angle_rad[used - 1])
                continue
            # fine: one KF interval at a time (a partial one waits for the next block)
            need = self.n_kf - (0 if self._pending is None else len(self._pending[0]))
            k = min(n - used, need, self.n_total - self.count)
            chunk_th, chunk_dv = dtheta[used : used + k], dv[used : used + k]
            if self._pending is not None:
                chunk_th = np.vstack([self._pending[0], chunk_th])
                chunk_dv = np.vstack([self._pending[1], chunk_dv])
            used += k
            self.count += k
            self._last_angle = table_angle_rad[used - 1]
            if len(chunk_th) < self.n_kf and self.count < self.n_total:
                self._pending = (chunk_th, chunk_dv)
                continue
            self._pending = None
            self._fine_step(chunk_th, chunk_dv)
            if self.count >= self.n_total:
                self._finish()
        return used

    def _start_fine(self, table_angle: float) -> None:
        C_b_n = coarse_alignment(self._sum_w, self._sum_f)
        self._coarse_heading = euler_from_body_to_nav(C_b_n)[2]
        c, s = math.cos(table_angle), math.sin(table_angle)
        C_s_n = C_b_n @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self.state = strapdown.new_state(dcm_to_quat(C_s_n), (0.0, 0.0, 0.0), self.lat, self.lon, self.h)

    def _fine_step(self, dtheta: np.ndarray, dv: np.ndarray) -> None:
        interval = len(dtheta) * self.dt
        C = quat_to_dcm(self.state[strapdown.Q0 : strapdown.Q0 + 4])
        f_n = C @ (dv.sum(axis=0) / interval)
        strapdown.strapdown_block(self.state, dtheta, dv, self.dt, 0.0, 1 << 62, 0, self._out)
        self.kf.propagate(self.state, f_n, interval)
        self.kf.update_zero_velocity(self.state)
        # position does not move while moored: hold it (zero-velocity alignment)
        self.state[strapdown.LAT], self.state[strapdown.LON] = self.lat, self.lon

    def _finish(self) -> None:
        roll, pitch, heading = body_euler(self.state[strapdown.Q0 : strapdown.Q0 + 4], self._last_angle)
        P = self.kf.P
        self.result = AlignmentResult(
            heading_rad=heading, roll_rad=roll, pitch_rad=pitch,
            heading_sigma_rad=math.sqrt(P[2, 2]), tilt_sigma_rad=math.sqrt(0.5 * (P[0, 0] + P[1, 1])),
            duration_s=self.count * self.dt,
            gyro_bias_estimate_radps=tuple(float(b) for b in self.kf.x[5:8]),
            accel_bias_estimate_mps2=tuple(float(b) for b in self.kf.x[8:10]),
            coarse_heading_rad=self._coarse_heading,
        )
