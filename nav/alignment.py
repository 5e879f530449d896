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

ALIGN_METHODS = ("zero-velocity", "gnss-velocity")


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
    method: str = "zero-velocity"
    status: str = "aligned"  # "aligned" | "not converged" | "failed" (gnss-velocity: no usable fixes)
    gnss_fixes: int = 0  # fixes the filter used (gnss-velocity)

    @property
    def ok(self) -> bool:
        return self.status == "aligned"

    def as_dict(self) -> dict:
        return {
            "method": self.method,
            "status": self.status,
            "gnss_fixes": self.gnss_fixes,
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
    # GNSS-velocity alignment only (GnssAligner; the zero-velocity filter never reads these)
    gnss_velocity_sigma_mps: float = 0.05  # per horizontal axis, a code receiver's Doppler velocity
    gnss_initial_tilt_sigma_rad: float = math.radians(0.1)  # after the inertial-frame coarse phase
    gnss_initial_heading_sigma_rad: float = math.radians(5.0)
    gnss_initial_velocity_sigma_mps: float = 0.1
    converged_heading_sigma_rad: float = math.radians(0.5)  # above this at the end: "not converged"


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
    """Zero-velocity update: the velocity-matching update with the INS's own velocity as the residual
    (the base is at rest), then the closed-loop feedback of phi and dv."""
    _kf_update_velocity(x, P, state, state[strapdown.V0], state[strapdown.V0 + 1], velocity_var)


@nb.njit(cache=True, fastmath=False)
def _kf_interval(x, P, state, q_start, dv, interval_s, arw_var, vrw_var, velocity_var, lat, lon):
    """The KF work of one interval after its strapdown: propagate with the mean specific force in n
    (resolved with the attitude ``q_start`` at the interval's start), zero-velocity update, and the
    position held (moored)."""
    _kf_propagate_interval(x, P, state, q_start, dv, interval_s, arw_var, vrw_var)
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

    def feed(self, dtheta: np.ndarray, dv: np.ndarray, table_angle_rad: np.ndarray, t: np.ndarray | None = None) -> int:
        """``t`` (sample times) is not needed here: the zero-velocity filter counts samples."""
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


# ---------------------------------------------------------------------------------------------------------------
# GNSS-velocity-aided (in-motion) alignment
#
# Coarse, in the inertial frame (Wu & Pan 2013, "Optimization-based alignment for inertial navigation systems",
# Aerospace Sci. Technol. 29; Silson 2011, IEEE TAES 47(2); Groves 2013 §14.2.2 on in-motion alignment): the
# gyros give the attitude of s relative to s0 (s frozen in inertial space at the start), C_s^s0(t); the
# specific force integrated in s0, V^s0(t) = int C_s^s0 f^s, must equal the same integral in n0 (n frozen at the
# start), built from the GNSS velocity:
#     V^n0(t) = [C_n^n0 v^n]_ta^t + int_ta^t C_n^n0 (omega_ie^n x v^n - g^n) dtau,   C_n^n0 = exp((t - t0)[omega_in^n x])
# so C_s0^n0 is the rotation that best maps the V^s0 onto the V^n0 at the fix times, both taken about their
# centroids so that a constant error (the first fix's noise) drops out (Wahba's problem, SVD, Markley 1988). The rocking of a moored ship and the ship's own motion are in both sides, so neither needs
# to average out; heading comes from the rotation of gravity in inertial space (the Earth rate), i.e.
# gyrocompassing that tolerates motion. The antenna's lever-arm velocity is moved to the IMU side in s0:
# C_b^n (omega_nb^b x l^b) = C_s^n (omega_ib^s x l^s) + O(omega_in |l|), l^s = Rz(-theta) l^b.
#
# Fine: the zero-velocity filter's 10 states and propagation (_kf_propagate), with the measurement
#     z = v_INS^n + C_b^n (omega_nb^b x l^b) - v_GNSS^n     (horizontal; H picks dv_E, dv_N)
# (Groves 2013 §14.2.3 velocity matching, §14.3 lever arm; Titterton & Weston 2004 §10.4 in-flight/at-sea
# alignment). Heading is observable through f^n x phi: with horizontal specific force (acceleration: turns,
# speed changes) phi_U enters dv directly; without it only through the Earth rate, as in gyrocompassing.
# The lever-arm term's dependence on phi is left out of H (|C (omega x l)| < 1 m/s, times phi < 1e-2 rad).
# Position follows the GNSS fixes (less the lever arm), so the position error states are not needed.
# ---------------------------------------------------------------------------------------------------------------

HEADING_SIGMA_UNKNOWN_RAD = math.pi / math.sqrt(3.0)  # a heading uniform on the circle: what "failed" reports


@nb.njit(cache=True, fastmath=False)
def _inertial_block(q, vel, prev, dtheta, dv, angle, prev_angle, dt, lever_b, out):
    """C_s^s0 (quaternion q) and V^s0 (vel) over a block, in place; ``prev`` = [dtheta_{k-1}, dv_{k-1}, has].

    Per sample: two-sample coning / sculling as nav.strapdown (no navigation-frame rotation: s0 is inertial),
    out[k] = V^s0 + C_s^s0 (omega_ib^s x l^s) at the sample's end (the lever-arm velocity moved to the IMU side).
    """
    n = dtheta.shape[0]
    two_pi = 2.0 * math.pi
    a_prev = prev_angle
    for k in range(n):
        t0, t1, t2 = dtheta[k, 0], dtheta[k, 1], dtheta[k, 2]
        v0, v1, v2 = dv[k, 0], dv[k, 1], dv[k, 2]
        p0, p1, p2 = t0, t1, t2
        s0, s1, s2 = v0 + 0.5 * (t1 * v2 - t2 * v1), v1 + 0.5 * (t2 * v0 - t0 * v2), v2 + 0.5 * (t0 * v1 - t1 * v0)
        if prev[6] != 0.0:
            a0, a1, a2 = prev[0], prev[1], prev[2]
            b0, b1, b2 = prev[3], prev[4], prev[5]
            p0 += (a1 * t2 - a2 * t1) / 12.0
            p1 += (a2 * t0 - a0 * t2) / 12.0
            p2 += (a0 * t1 - a1 * t0) / 12.0
            s0 += ((a1 * v2 - a2 * v1) + (b1 * t2 - b2 * t1)) / 12.0
            s1 += ((a2 * v0 - a0 * v2) + (b2 * t0 - b0 * t2)) / 12.0
            s2 += ((a0 * v1 - a1 * v0) + (b0 * t1 - b1 * t0)) / 12.0
        C = quat_to_dcm(q)  # at the sample's start
        for i in range(3):
            vel[i] += C[i, 0] * s0 + C[i, 1] * s1 + C[i, 2] * s2
        bw, bx, by, bz = rotvec_quat(p0, p1, p2)
        qw, qx, qy, qz = q[0], q[1], q[2], q[3]
        q[0] = qw * bw - qx * bx - qy * by - qz * bz
        q[1] = qw * bx + qx * bw + qy * bz - qz * by
        q[2] = qw * by - qx * bz + qy * bw + qz * bx
        q[3] = qw * bz + qx * by - qy * bx + qz * bw
        prev[0], prev[1], prev[2], prev[3], prev[4], prev[5], prev[6] = t0, t1, t2, v0, v1, v2, 1.0
        # lever arm: omega_ib^s = omega_is^s - theta' z, l^s = Rz(-theta) l^b
        a = angle[k]
        d = (a - a_prev + math.pi) % two_pi - math.pi
        a_prev = a
        w0, w1, w2 = t0 / dt, t1 / dt, (t2 - d) / dt
        c, s = math.cos(a), math.sin(a)
        l0 = c * lever_b[0] + s * lever_b[1]
        l1 = -s * lever_b[0] + c * lever_b[1]
        l2 = lever_b[2]
        u0, u1, u2 = w1 * l2 - w2 * l1, w2 * l0 - w0 * l2, w0 * l1 - w1 * l0
        C = quat_to_dcm(q)
        for i in range(3):
            out[k, i] = vel[i] + C[i, 0] * u0 + C[i, 1] * u1 + C[i, 2] * u2
    return a_prev


@nb.njit(cache=True, fastmath=False)
def _kf_propagate_interval(x, P, state, q_start, dv, interval_s, arw_var, vrw_var):
    """The propagation of an interval: the mean specific force resolved in n with the attitude at the
    interval's start. (_kf_interval adds the zero-velocity update and the held position.)"""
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


@nb.njit(cache=True, fastmath=False)
def _kf_update_velocity(x, P, state, m_e, m_n, velocity_var):
    """Velocity-matching update: measured residual m = v_INS,antenna - v_GNSS (horizontal), H picks dv_E, dv_N;
    Joseph form, then the same closed-loop feedback of phi and dv as the zero-velocity update."""
    n = x.shape[0]
    z0 = m_e - x[3]
    z1 = m_n - x[4]
    s00, s01 = P[3, 3] + velocity_var, P[3, 4]
    s10, s11 = P[4, 3], P[4, 4] + velocity_var
    det = s00 * s11 - s01 * s10
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
    K = np.empty((n, 2))
    for i in range(n):
        K[i, 0] = P[i, 3] * i00 + P[i, 4] * i10
        K[i, 1] = P[i, 3] * i01 + P[i, 4] * i11
    for i in range(n):
        x[i] += K[i, 0] * z0 + K[i, 1] * z1
    A = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            A[i, j] = P[i, j] - K[i, 0] * P[3, j] - K[i, 1] * P[4, j]
    for i in range(n):
        for j in range(n):
            P[i, j] = (A[i, j] - A[i, 3] * K[j, 0] - A[i, 4] * K[j, 1]
                       + velocity_var * (K[i, 0] * K[j, 0] + K[i, 1] * K[j, 1]))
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


def _wahba(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation C minimising sum |a_k - C b_k|^2 (rows a_k, b_k), by SVD (Markley 1988)."""
    U, _, Vt = np.linalg.svd(a.T @ b)
    d = np.linalg.det(U) * np.linalg.det(Vt)
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def _rotvec_dcm(r: np.ndarray) -> np.ndarray:
    return quat_to_dcm(np.array(rotvec_quat(float(r[0]), float(r[1]), float(r[2]))))


@dataclass(frozen=True)
class GnssFixInput:
    """One GNSS fix as the aligner needs it: time on the IMU clock, antenna velocity (ENU) and position."""
    time_s: float
    vel_e_mps: float
    vel_n_mps: float
    lat_rad: float
    lon_rad: float


class GnssAligner:
    """GNSS-velocity-aided alignment: inertial-frame coarse, then the velocity-matching Kalman filter.

    The same stream interface as ``Aligner`` (``feed`` returns the samples used; then ``state`` and
    ``result``), plus ``add_fix``: fixes may arrive before or after the samples of their time (the
    filter keeps a short history of its velocity to match them; a late fix corrects the current
    error, which changes little in a second). Without usable fixes the alignment still ends, with
    ``result.status == "failed"`` and ``heading_sigma_rad`` of a heading uniform on the circle.
    """

    def __init__(self, lat_rad: float, lon_rad: float, height_m: float, dt: float,
                 duration_s: float = 600.0, coarse_s: float = 60.0,
                 cfg: FineAlignmentConfig = FineAlignmentConfig(), lever_arm_b_m=(0.0, 0.0, 0.0)):
        if not 0 < coarse_s < duration_s:
            raise ValueError("alignment: coarse time must be > 0 and shorter than the alignment time")
        self.cfg = cfg
        self.lat, self.lon, self.h, self.dt = lat_rad, lon_rad, height_m, dt
        self.lever = np.array(lever_arm_b_m, dtype=float)
        self.n_coarse = int(round(coarse_s / dt))
        self.n_total = int(round(duration_s / dt))
        self.n_kf = max(1, int(round(cfg.update_interval_s / dt)))
        self.kf = FineAlignment(cfg)
        self.count = 0
        self.state: np.ndarray | None = None
        self.result: AlignmentResult | None = None
        self.fixes: list[GnssFixInput] = []  # not yet used
        self.fixes_used = 0
        self._coarse_fixes: list[GnssFixInput] = []
        self._coarse_heading = math.nan
        self._coarse_ok = False
        # coarse: C_s^s0, V^s0 and its samples (time, V^s0 + lever term)
        self._q = np.array([1.0, 0.0, 0.0, 0.0])
        self._vel = np.zeros(3)
        self._prev = np.zeros(7)
        self._t_hist: list[np.ndarray] = []
        self._v_hist: list[np.ndarray] = []
        self._last_angle = math.nan
        self._t_last = math.nan
        self._t0 = math.nan
        # fine: pending samples of an unfinished KF interval, and the recent (time, v_E, v_N) history
        self._pending: tuple[np.ndarray, ...] | None = None
        self._hist = np.full((64, 6), math.nan)  # rows: t_end, v_E, v_N, t_mid, lever v_E, lever v_N
        self._hist_n = 0
        self._out = np.empty((1, strapdown.OUT_COLUMNS))

    @property
    def done(self) -> bool:
        return self.result is not None

    def add_fix(self, time_s: float, vel_enu_mps, lat_rad: float, lon_rad: float) -> None:
        ve, vn = float(vel_enu_mps[0]), float(vel_enu_mps[1])
        if self.done or not all(math.isfinite(v) for v in (time_s, ve, vn, lat_rad, lon_rad)):
            return
        self.fixes.append(GnssFixInput(float(time_s), ve, vn, float(lat_rad), float(lon_rad)))

    def feed(self, dtheta: np.ndarray, dv: np.ndarray, table_angle_rad: np.ndarray, t: np.ndarray) -> int:
        used, n = 0, len(dtheta)
        t = np.asarray(t, dtype=float)
        while used < n and not self.done:
            if self.count < self.n_coarse:
                k = min(n - used, self.n_coarse - self.count)
                sl = slice(used, used + k)
                if self.count == 0:
                    self._t0 = float(t[0]) - self.dt
                    self._last_angle = float(table_angle_rad[0])
                out = np.empty((k, 3))
                self._last_angle = _inertial_block(self._q, self._vel, self._prev, np.ascontiguousarray(dtheta[sl]),
                                                   np.ascontiguousarray(dv[sl]), np.asarray(table_angle_rad[sl], float),
                                                   self._last_angle, self.dt, self.lever, out)
                self._t_hist.append(t[sl].copy())
                self._v_hist.append(out)
                m = min(k, self.n_kf)  # the last samples' rates: the lever-arm velocity at the coarse end
                self._tail = (dtheta[used + k - m : used + k].copy(),
                              np.asarray(table_angle_rad[max(used + k - m - 1, 0) : used + k], float).copy())
                self.count += k
                used += k
                self._t_last = float(t[used - 1])
                if self.count == self.n_coarse:
                    self._start_fine()
                continue
            # fine: KF intervals of n_kf samples (a partial one waits for the next block)
            if self._pending is not None:
                need = self.n_kf - len(self._pending[0])
                k = min(n - used, need, self.n_total - self.count)
                th = np.vstack([self._pending[0], dtheta[used : used + k]])
                v = np.vstack([self._pending[1], dv[used : used + k]])
                an = np.concatenate([self._pending[2], table_angle_rad[used : used + k]])
                tt = np.concatenate([self._pending[3], t[used : used + k]])
            else:
                k = min(n - used, self.n_kf, self.n_total - self.count)
                th, v, an, tt = dtheta[used : used + k], dv[used : used + k], table_angle_rad[used : used + k], t[used : used + k]
            used += k
            self.count += k
            if len(th) < self.n_kf and self.count < self.n_total:
                self._pending = (th.copy(), v.copy(), np.array(an, float), tt.copy())
                continue
            self._pending = None
            self._fine_interval(np.ascontiguousarray(th), np.ascontiguousarray(v), np.asarray(an, float), tt)
            if self.count >= self.n_total:
                self._finish()
        return used

    # ---------------------------------------------------------------- coarse
    def _omega_in(self, ve: float, vn: float) -> np.ndarray:
        return earth.earth_rate_n(self.lat) + earth.transport_rate_n(self.lat, self.h, ve, vn)

    def _start_fine(self) -> None:
        t_s = np.concatenate(self._t_hist)
        v_s0 = np.vstack(self._v_hist)
        self._t_hist, self._v_hist = [], []
        t_lo, t_hi = float(t_s[0]), float(t_s[-1])
        fixes = sorted((f for f in self.fixes if t_lo <= f.time_s <= t_hi), key=lambda f: f.time_s)
        self.fixes = [f for f in self.fixes if f.time_s > t_hi]
        C_s_s0 = quat_to_dcm(self._q)
        g = earth.gravity(self.lat, self.h)
        C_s_n = None
        if len(fixes) >= 3 and fixes[-1].time_s - fixes[0].time_s >= 10.0:
            tf = np.array([f.time_s for f in fixes])
            vf = np.array([[f.vel_e_mps, f.vel_n_mps, 0.0] for f in fixes])
            w_in = self._omega_in(float(vf[:, 0].mean()), float(vf[:, 1].mean()))
            w_ie = earth.earth_rate_n(self.lat)
            C_n_n0 = np.array([_rotvec_dcm(w_in * (tk - self._t0)) for tk in tf])
            cv = np.einsum("kij,kj->ki", C_n_n0, vf)
            integrand = np.einsum("kij,kj->ki", C_n_n0, np.cross(w_ie, vf) + np.array([0.0, 0.0, g]))
            steps = 0.5 * (integrand[1:] + integrand[:-1]) * np.diff(tf)[:, None]
            V_n0 = cv[1:] - cv[0] + np.cumsum(steps, axis=0)
            V_s = np.column_stack([np.interp(tf, t_s, v_s0[:, i]) for i in range(3)])
            V_s0 = V_s[1:] - V_s[0]
            # both sides relative to their centroids: the first fix's velocity noise is common to every
            # V^n0 and would bias the heading (its horizontal signal is only g Omega cos L t^2 / 2, 0.9 m/s
            # after 60 s), the centred fit (Kabsch) leaves it out and averages the per-fix noise
            A = np.vstack([np.zeros(3), V_n0])
            B = np.vstack([np.zeros(3), V_s0])
            C_s0_n0 = _wahba(A - A.mean(axis=0), B - B.mean(axis=0))
            C_n0_n = _rotvec_dcm(w_in * (t_hi - self._t0)).T
            C_s_n = C_n0_n @ C_s0_n0 @ C_s_s0
            self._coarse_ok = True
            self._coarse_fixes = fixes
        if C_s_n is None:
            # no heading without fixes: level with the mean specific force (in s0), heading left where it falls
            up = v_s0[-1] / np.linalg.norm(v_s0[-1])  # in s0
            east = np.cross([0.0, 1.0, 0.0], up)
            east /= np.linalg.norm(east)
            C_s0_n = np.vstack([east, np.cross(up, east), up])
            C_s_n = C_s0_n @ C_s_s0
        self._coarse_heading = body_euler(dcm_to_quat(C_s_n), self._last_angle)[2]
        ve = vn = 0.0
        lat, lon = self.lat, self.lon
        if self._coarse_ok:
            last = self._coarse_fixes[-1]
            lat, lon = last.lat_rad, last.lon_rad
            th, an = self._tail
            w_ib_s = th.sum(axis=0) / (len(th) * self.dt)
            if len(an) > 1:
                d = np.diff(an)
                w_ib_s[2] -= float(((d + math.pi) % (2.0 * math.pi) - math.pi).sum()) / ((len(an) - 1) * self.dt)
            lever_n = self._lever_velocity_n(C_s_n, w_ib_s, self._last_angle)
            ve, vn = last.vel_e_mps - lever_n[0], last.vel_n_mps - lever_n[1]
        self.state = strapdown.new_state(dcm_to_quat(C_s_n), (ve, vn, 0.0), lat, lon, self.h)
        if self._coarse_ok:
            self._set_position(self._coarse_fixes[-1], t_hi)
        cfg = self.cfg
        P = self.kf.P
        tilt = cfg.gnss_initial_tilt_sigma_rad
        heading = max(cfg.gnss_initial_heading_sigma_rad, self._coarse_heading_sigma()) if self._coarse_ok \
            else HEADING_SIGMA_UNKNOWN_RAD
        for i, s in enumerate((tilt, tilt, heading, cfg.gnss_initial_velocity_sigma_mps,
                               cfg.gnss_initial_velocity_sigma_mps)):
            P[i, i] = s * s
        self.kf.velocity_var = cfg.gnss_velocity_sigma_mps ** 2
        self.fixes_used = len(fixes)

    def _coarse_heading_sigma(self) -> float:
        """What the GNSS noise leaves of the coarse heading: its signal is the horizontal, quadratic part of
        V^n0, g Omega cos L T^2 / 2 at the window's end T; a least-squares quadratic over N fixes of white
        noise sigma_v has an end-point amplitude sigma of sigma_v sqrt(180 / N)."""
        f = self._coarse_fixes
        T = f[-1].time_s - f[0].time_s
        signal = earth.gravity(self.lat, self.h) * earth.OMEGA_IE * math.cos(self.lat) * T * T / 2.0
        return min(self.cfg.gnss_velocity_sigma_mps * math.sqrt(180.0 / len(f)) / signal, HEADING_SIGMA_UNKNOWN_RAD)

    # ---------------------------------------------------------------- fine
    def _lever_velocity_n(self, C_s_n: np.ndarray, w_ib_s: np.ndarray, angle: float) -> np.ndarray:
        """C_b^n (omega_nb^b x l^b) = C_s^n (omega_nb^s x l^s), l^s = Rz(-theta) l^b."""
        if not self.lever.any():
            return np.zeros(3)
        c, s = math.cos(angle), math.sin(angle)
        l_s = np.array([c * self.lever[0] + s * self.lever[1], -s * self.lever[0] + c * self.lever[1], self.lever[2]])
        w_nb_s = w_ib_s - C_s_n.T @ self._omega_in(float(self.state[strapdown.V0]) if self.state is not None else 0.0,
                                                    float(self.state[strapdown.V0 + 1]) if self.state is not None else 0.0)
        return C_s_n @ np.cross(w_nb_s, l_s)

    def _set_position(self, fix: GnssFixInput, t_now: float) -> None:
        """Position from the fix: less the lever arm, moved on by the INS velocity to now."""
        st = self.state
        C_s_n = quat_to_dcm(st[strapdown.Q0 : strapdown.Q0 + 4])
        c, s = math.cos(self._last_angle), math.sin(self._last_angle)
        l_s = np.array([c * self.lever[0] + s * self.lever[1], -s * self.lever[0] + c * self.lever[1], self.lever[2]])
        l_n = C_s_n @ l_s
        r_m, r_n = earth.radii(fix.lat_rad)
        age = t_now - fix.time_s
        st[strapdown.LAT] = fix.lat_rad + (st[strapdown.V0 + 1] * age - l_n[1]) / (r_m + self.h)
        st[strapdown.LON] = fix.lon_rad + (st[strapdown.V0] * age - l_n[0]) / ((r_n + self.h) * math.cos(fix.lat_rad))

    def _fine_interval(self, th: np.ndarray, v: np.ndarray, angle: np.ndarray, t: np.ndarray) -> None:
        kf, state = self.kf, self.state
        interval = len(th) * self.dt
        q_start = state[strapdown.Q0 : strapdown.Q0 + 4].copy()
        strapdown.strapdown_block(state, th, v, self.dt, 0.0, 1 << 62, 0, self._out)
        _kf_propagate_interval(kf.x, kf.P, state, q_start, v, interval, kf.arw_var, kf.vrw_var)
        kf.elapsed_s += interval
        t_end = float(t[-1])
        # lever-arm velocity at the interval's middle, from its mean rates
        d = np.diff(np.concatenate([[self._last_angle], angle]))
        d_table = float(((d + math.pi) % (2.0 * math.pi) - math.pi).sum())
        w_ib_s = th.sum(axis=0) / interval
        w_ib_s[2] -= d_table / interval
        mid_angle = self._last_angle + 0.5 * d_table
        self._last_angle = float(angle[-1])
        self._t_last = t_end
        lever_n = self._lever_velocity_n(quat_to_dcm(state[strapdown.Q0 : strapdown.Q0 + 4]), w_ib_s, mid_angle)
        row = (t_end, state[strapdown.V0], state[strapdown.V0 + 1], t_end - 0.5 * interval, lever_n[0], lever_n[1])
        if self._hist_n < len(self._hist):
            self._hist[self._hist_n] = row
            self._hist_n += 1
        else:
            self._hist[:-1] = self._hist[1:]
            self._hist[-1] = row
        due = [f for f in self.fixes if f.time_s <= t_end]
        if not due:
            return
        self.fixes = [f for f in self.fixes if f.time_s > t_end]
        if not self._coarse_ok:
            return  # no heading to refine: a linear filter cannot start from an unknown heading
        h = self._hist[: self._hist_n]
        for fix in sorted(due, key=lambda f: f.time_s):
            if fix.time_s < h[0, 0] - self.dt:
                continue  # older than the history: stale
            # the INS velocity at the fix time (interpolated; a late fix also sees the feedback since: the
            # corrections of the last second are small against the GNSS noise)
            ve = np.interp(fix.time_s, h[:, 0], h[:, 1])
            vn = np.interp(fix.time_s, h[:, 0], h[:, 2])
            le = np.interp(fix.time_s, h[:, 3], h[:, 4])
            ln = np.interp(fix.time_s, h[:, 3], h[:, 5])
            _kf_update_velocity(kf.x, kf.P, state, ve + le - fix.vel_e_mps, vn + ln - fix.vel_n_mps, kf.velocity_var)
            # the history moves with the feedback (it is the same navigation, corrected)
            dve = state[strapdown.V0] - h[-1, 1]
            dvn = state[strapdown.V0 + 1] - h[-1, 2]
            h[:, 1] += dve
            h[:, 2] += dvn
            self.fixes_used += 1
            self._set_position(fix, t_end)

    def _finish(self) -> None:
        roll, pitch, heading = body_euler(self.state[strapdown.Q0 : strapdown.Q0 + 4], self._last_angle)
        P = self.kf.P
        heading_sigma = math.sqrt(P[2, 2])
        if not self._coarse_ok:
            status = "failed"
            heading_sigma = max(heading_sigma, HEADING_SIGMA_UNKNOWN_RAD)
        elif heading_sigma > self.cfg.converged_heading_sigma_rad:
            status = "not converged"
        else:
            status = "aligned"
        self.result = AlignmentResult(
            heading_rad=heading, roll_rad=roll, pitch_rad=pitch,
            heading_sigma_rad=heading_sigma, tilt_sigma_rad=math.sqrt(0.5 * (P[0, 0] + P[1, 1])),
            duration_s=self.count * self.dt,
            gyro_bias_estimate_radps=tuple(float(b) for b in self.kf.x[5:8]),
            accel_bias_estimate_mps2=tuple(float(b) for b in self.kf.x[8:10]),
            coarse_heading_rad=self._coarse_heading,
            method="gnss-velocity", status=status, gnss_fixes=self.fixes_used,
        )
