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

import numba as nb
import numpy as np

from nav import earth, strapdown
from nav.rotation import body_euler, dcm_to_quat, euler_from_body_to_nav, quat_to_dcm, rotvec_quat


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
    """Zero-velocity Kalman filter over the strapdown state (nav.strapdown layout).

    The filter arithmetic is in compiled kernels (10x10 numpy products cost more in
    call overhead than in arithmetic); these methods are one step each.
    """

    N = 10

    def __init__(self, cfg: FineAlignmentConfig = FineAlignmentConfig()):
        self.cfg = cfg
        self.x = np.zeros(self.N)
        s = np.array([cfg.initial_tilt_sigma_rad, cfg.initial_tilt_sigma_rad, cfg.initial_heading_sigma_rad,
                      cfg.initial_velocity_sigma_mps, cfg.initial_velocity_sigma_mps,
                      cfg.gyro_bias_sigma_radps, cfg.gyro_bias_sigma_radps, cfg.gyro_bias_sigma_radps,
                      cfg.accel_bias_sigma_mps2, cfg.accel_bias_sigma_mps2])
        self.P = np.diag(s**2)
        self.arw_var = cfg.arw_radpsqrts**2  # per second of interval
        self.vrw_var = cfg.vrw_mpspsqrts**2
        self.velocity_var = cfg.velocity_sigma_mps**2
        self.elapsed_s = 0.0

    def propagate(self, state: np.ndarray, f_n: np.ndarray, interval_s: float) -> None:
        _kf_propagate(self.x, self.P, state, np.asarray(f_n, dtype=float), interval_s, self.arw_var, self.vrw_var)
        self.elapsed_s += interval_s

    def update_zero_velocity(self, state: np.ndarray) -> None:
        _kf_update_zero_velocity(self.x, self.P, state, self.velocity_var)


@nb.njit(cache=True, fastmath=False)
def _kf_propagate(x, P, state, f_n, interval_s, arw_var, vrw_var):
    """x <- Phi x, P <- Phi P Phi^T + Q, Phi = I + F T + (F T)^2 / 2 of the error model above."""
    n = x.shape[0]
    C = quat_to_dcm(state[strapdown.Q0 : strapdown.Q0 + 4])  # C_s_n
    lat = state[strapdown.LAT]
    wn, wu = earth.OMEGA_IE * math.cos(lat), earth.OMEGA_IE * math.sin(lat)  # omega_ie^n = [0, wn, wu]
    F = np.zeros((n, n))
    # phi' = -omega_ie x phi - C eps
    F[0, 1], F[0, 2] = wu, -wn
    F[1, 0] = -wu
    F[2, 0] = wn
    for i in range(3):
        for j in range(3):
            F[i, 5 + j] = -C[i, j]
    # dv' = f^n x phi + C nabla - 2 omega_ie x dv (horizontal rows)
    F[3, 1], F[3, 2] = -f_n[2], f_n[1]
    F[4, 0], F[4, 2] = f_n[2], -f_n[0]
    F[3, 8], F[3, 9], F[4, 8], F[4, 9] = C[0, 0], C[0, 1], C[1, 0], C[1, 1]
    F[3, 4] = 2.0 * wu
    F[4, 3] = -2.0 * wu
    T2 = interval_s * interval_s
    Phi = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            ff = 0.0
            for k in range(n):
                ff += F[i, k] * F[k, j]
            Phi[i, j] = (1.0 if i == j else 0.0) + F[i, j] * interval_s + 0.5 * ff * T2
    x_new = np.empty(n)
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += Phi[i, k] * x[k]
        x_new[i] = acc
    x[:] = x_new
    PhiP = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += Phi[i, k] * P[k, j]
            PhiP[i, j] = acc
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += PhiP[i, k] * Phi[j, k]
            P[i, j] = acc
    for i in range(3):
        P[i, i] += arw_var * interval_s
    for i in range(3, 5):
        P[i, i] += vrw_var * interval_s


@nb.njit(cache=True, fastmath=False)
def _kf_update_zero_velocity(x, P, state, velocity_var):
    """Zero-velocity update (H picks dv_E, dv_N), Joseph form, then closed-loop feedback of phi and dv."""
    n = x.shape[0]
    z0 = state[strapdown.V0] - x[3]
    z1 = state[strapdown.V0 + 1] - x[4]
    # S = H P H^T + R, 2 x 2, and its inverse
    s00, s01 = P[3, 3] + velocity_var, P[3, 4]
    s10, s11 = P[4, 3], P[4, 4] + velocity_var
    det = s00 * s11 - s01 * s10
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
    K = np.empty((n, 2))  # P H^T S^-1
    for i in range(n):
        K[i, 0] = P[i, 3] * i00 + P[i, 4] * i10
        K[i, 1] = P[i, 3] * i01 + P[i, 4] * i11
    for i in range(n):
        x[i] += K[i, 0] * z0 + K[i, 1] * z1
    # P <- (I - K H) P (I - K H)^T + K R K^T ; (I - K H) differs from I in columns 3 and 4 only
    A = np.empty((n, n))  # (I - K H) P
    for i in range(n):
        for j in range(n):
            A[i, j] = P[i, j] - K[i, 0] * P[3, j] - K[i, 1] * P[4, j]
    for i in range(n):
        for j in range(n):
            P[i, j] = (A[i, j] - A[i, 3] * K[j, 0] - A[i, 4] * K[j, 1]
                       + velocity_var * (K[i, 0] * K[j, 0] + K[i, 1] * K[j, 1]))
    # feedback: true = (I + [phi x]) nav -> rotate the nav attitude by +phi in n; subtract dv; reset both
    bw, bx, by, bz = rotvec_quat(x[0], x[1], x[2])
    qw, qx, qy, qz = state[strapdown.Q0], state[strapdown.Q0 + 1], state[strapdown.Q0 + 2], state[strapdown.Q0 + 3]
    state[strapdown.Q0] = bw * qw - bx * qx - by * qy - bz * qz
    state[strapdown.Q0 + 1] = bw * qx + bx * qw + by * qz - bz * qy
    state[strapdown.Q0 + 2] = bw * qy - bx * qz + by * qw + bz * qx
    state[strapdown.Q0 + 3] = bw * qz + bx * qy - by * qx + bz * qw
    state[strapdown.V0] -= x[3]
    state[strapdown.V0 + 1] -= x[4]
    for i in range(5):
        x[i] = 0.0


@nb.njit(cache=True, fastmath=False)
def _kf_interval(x, P, state, q_start, dv, interval_s, arw_var, vrw_var, velocity_var, lat, lon):
    """The KF work of one interval after its strapdown: propagate with the mean specific force in n
    (resolved with the attitude ``q_start`` at the interval's start), zero-velocity update, and the
    position held (moored)."""
    fx, fy, fz = 0.0, 0.0, 0.0
    for k in range(dv.shape[0]):
        fx += dv[k, 0]
        fy += dv[k, 1]
        fz += dv[k, 2]
    fx, fy, fz = fx / interval_s, fy / interval_s, fz / interval_s
    C = quat_to_dcm(q_start)
    f_n = np.empty(3)
    for i in range(3):
        f_n[i] = C[i, 0] * fx + C[i, 1] * fy + C[i, 2] * fz
    _kf_propagate(x, P, state, f_n, interval_s, arw_var, vrw_var)
    _kf_update_zero_velocity(x, P, state, velocity_var)
    state[strapdown.LAT], state[strapdown.LON] = lat, lon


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
            # fine: whole KF intervals straight from the block; a partial
            # interval at the block's end waits for the next block (the alignment's last may be short)
            if self._pending is not None:
                need = self.n_kf - len(self._pending[0])
                k = min(n - used, need, self.n_total - self.count)
                chunk_th = np.vstack([self._pending[0], dtheta[used : used + k]])
                chunk_dv = np.vstack([self._pending[1], dv[used : used + k]])
            else:
                k = min(n - used, self.n_total - self.count)
                if self.count + k < self.n_total:
                    k -= k % self.n_kf
                if k == 0:
                    k = n - used  # less than one interval left in this block
                chunk_th, chunk_dv = dtheta[used : used + k], dv[used : used + k]
            used += k
            self.count += k
            self._last_angle = table_angle_rad[used - 1]
            if len(chunk_th) < self.n_kf and self.count < self.n_total:
                self._pending = (chunk_th.copy(), chunk_dv.copy())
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
        """KF intervals of n_kf samples over these increments (the last may be shorter).

        The strapdown is called from here, not from inside the KF kernel: numba's cache does not
        notice edits to a compiled function in another file, so a kernel calling it could run a stale copy.
        """
        kf, state, q = self.kf, self.state, self.state[strapdown.Q0 : strapdown.Q0 + 4]
        for k0 in range(0, len(dtheta), self.n_kf):
            th, v = dtheta[k0 : k0 + self.n_kf], dv[k0 : k0 + self.n_kf]
            interval = len(th) * self.dt
            q_start = q.copy()
            strapdown.strapdown_block(state, th, v, self.dt, 0.0, 1 << 62, 0, self._out)
            _kf_interval(kf.x, kf.P, state, q_start, v, interval, kf.arw_var, kf.vrw_var, kf.velocity_var,
                         self.lat, self.lon)
            kf.elapsed_s += interval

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
