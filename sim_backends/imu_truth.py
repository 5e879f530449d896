"""Ideal IMU increments for the truth motion, integrated exactly inside each sample.

An integrating gyro outputs dtheta = integral of omega_is^s dt over the sample,
an accelerometer dv = integral of f^s dt. With the IMU on the table (s turned
by the table angle theta about b's up axis) on a base of fixed attitude C_b_n:

  omega_is^s = Rz(-theta) omega_ib^b + [0, 0, dtheta/dt],
  f^s        = Rz(-theta) f^b,
  omega_ib^b = C_n_b omega_ie^n,  f^b = C_n_b [0, 0, g(L, h)].

theta(t) is piecewise quadratic (sim_backends.motion), so the integrals of
sin(theta) and cos(theta) over each piece are evaluated exactly:
closed form for constant rate (sin(mid) * dt * sinc(half-angle)), and
three-point Gauss-Legendre for accelerating pieces, whose error there is
~(w dt)^6 dt / 2e6 — below 1e-18 rad at 200 Hz. Pieces are split at every
piece boundary inside a sample, so rate steps (accel = inf) are exact too.
The table's own angle enters the z increment as an exact difference.

Lever arm (the size effect): with the IMU centre at r (sensor frame) off the
rotation axis, the accelerometers sense, on top of f^s, the acceleration of a
point fixed in a rotating body (Titterton & Weston 2004 §3.4 / eq. 11.12;
Savage, Strapdown Analytics §6.1.1):

  f_r^s = omega x (omega x r) + omega_dot x r,   omega = u + theta' z,
  u = Rz(-theta) omega_ib^b (the Earth rate in s, turning at -theta').

Expanded (a x (b x c) = b (a.c) - c (a.b)), with u_z = w_z constant:

  f_r^s = -theta'^2 [r_x, r_y, 0] + theta'' [-r_y, r_x, 0]               (centripetal, tangential)
          + 2 theta' ( z (u.r) - w_z r )                                  (table rate x Earth rate)
          + u x (u x r)                                                   (Omega^2 r < 1e-9 m/s^2: left out)

Over a piece theta' = w0 + a tau is linear, so each term integrates exactly:
int theta'^2 = L (w_a^2 + w_a w_b + w_b^2) / 3, int theta'' = w(t_b) - w(t_a) (rate steps included),
int theta' cos(theta) = sin(theta_b) - sin(theta_a), int theta' sin(theta) = cos(theta_a) - cos(theta_b).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from nav import earth
from nav.rotation import body_to_nav_dcm

_GL_X = np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
_GL_W = np.array([5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0])


@nb.njit(cache=True, inline="always")
def _sinc(x):
    x2 = x * x
    if x2 < 1e-4:
        return 1.0 - x2 / 6.0 + x2 * x2 / 120.0 - x2 * x2 * x2 / 5040.0
    return math.sin(x) / x


@nb.njit(cache=True)
def _piece_integrals(angle0, rate0, accel, tau_a, tau_b):
    """Integrals of sin(theta), cos(theta) and the angle change over [tau_a, tau_b] of one piece."""
    length = tau_b - tau_a
    if accel == 0.0:
        mid = angle0 + rate0 * 0.5 * (tau_a + tau_b)
        k = length * _sinc(0.5 * rate0 * length)
        return math.sin(mid) * k, math.cos(mid) * k, rate0 * length
    s = 0.0
    c = 0.0
    half = 0.5 * length
    centre = 0.5 * (tau_a + tau_b)
    for j in range(3):
        tau = centre + half * _GL_X[j]
        th = angle0 + rate0 * tau + 0.5 * accel * tau * tau
        s += _GL_W[j] * math.sin(th)
        c += _GL_W[j] * math.cos(th)
    d_angle = rate0 * length + 0.5 * accel * (tau_b * tau_b - tau_a * tau_a)
    return s * half, c * half, d_angle


@nb.njit(cache=True)
def stationary_increments(segments, k0, dt, omega_b, f_b, dtheta, dv):
    """Fill dtheta, dv (N, 3) for samples k0 .. k0+N-1 (sample k spans [k dt, (k+1) dt]).

    ``segments`` are table-motion pieces covering the whole block (first piece
    starting at or before k0*dt). Returns the index of the piece active at the
    block's end, for the caller's bookkeeping.
    """
    n = dtheta.shape[0]
    n_seg = segments.shape[0]
    j = 0
    ta = k0 * dt
    while j + 1 < n_seg and segments[j + 1, 0] <= ta:
        j += 1
    wx, wy, wz = omega_b[0], omega_b[1], omega_b[2]
    fx, fy, fz = f_b[0], f_b[1], f_b[2]
    for k in range(n):
        ta = (k0 + k) * dt
        tb = (k0 + k + 1) * dt
        s_int = 0.0
        c_int = 0.0
        d_table = 0.0
        t = ta
        while True:
            t_end = tb
            if j + 1 < n_seg and segments[j + 1, 0] < tb:
                t_end = segments[j + 1, 0]
            t_piece = segments[j, 0]
            si, ci, di = _piece_integrals(segments[j, 1], segments[j, 2], segments[j, 3], t - t_piece, t_end - t_piece)
            s_int += si
            c_int += ci
            d_table += di
            if t_end >= tb:
                break
            t = t_end
            j += 1
        dtheta[k, 0] = wx * c_int + wy * s_int
        dtheta[k, 1] = -wx * s_int + wy * c_int
        dtheta[k, 2] = wz * (tb - ta) + d_table
        dv[k, 0] = fx * c_int + fy * s_int
        dv[k, 1] = -fx * s_int + fy * c_int
        dv[k, 2] = fz * (tb - ta)
    return j


@nb.njit(cache=True, inline="always")
def _lever_piece(angle0, rate0, accel, tau_a, tau_b):
    """Exact integrals of theta'^2, theta'', theta' cos(theta), theta' sin(theta), theta' over one piece."""
    length = tau_b - tau_a
    w_a = rate0 + accel * tau_a
    w_b = rate0 + accel * tau_b
    th_a = angle0 + rate0 * tau_a + 0.5 * accel * tau_a * tau_a
    th_b = angle0 + rate0 * tau_b + 0.5 * accel * tau_b * tau_b
    half = 0.5 * (th_b - th_a)
    mid = 0.5 * (th_a + th_b)
    # difference forms: no cancellation when the sample turns the table by a tiny angle
    i_wc = 2.0 * math.cos(mid) * math.sin(half)
    i_ws = 2.0 * math.sin(mid) * math.sin(half)
    return length * (w_a * w_a + w_a * w_b + w_b * w_b) / 3.0, w_b - w_a, i_wc, i_ws, th_b - th_a


@nb.njit(cache=True, inline="always")
def _rate_after(segments, j, t):
    """Rate just after time t (right limit): piece j+1 if it starts exactly at t, else piece j."""
    if j + 1 < segments.shape[0] and segments[j + 1, 0] == t:
        j += 1
    return segments[j, 2] + segments[j, 3] * (t - segments[j, 0])


@nb.njit(cache=True)
def lever_arm_increments(segments, k0, dt, omega_b, r, dv):
    """Add the size-effect velocity increments of a lever arm r (sensor frame, m) to dv (N, 3).

    Same sampling and piece bookkeeping as ``stationary_increments``. The tangential term
    integrates to the rate change over the sample, w(tb+) - w(ta+), so the rate steps of
    instantaneous moves (accel = inf) give their velocity impulse w r too; a step exactly at a
    sample boundary belongs to the sample it ends, and the table is at rest before t = 0.
    """
    n = dv.shape[0]
    n_seg = segments.shape[0]
    j = 0
    ta = k0 * dt
    while j + 1 < n_seg and segments[j + 1, 0] <= ta:
        j += 1
    w_prev = 0.0 if k0 == 0 else _rate_after(segments, j, ta)
    wx, wy, wz = omega_b[0], omega_b[1], omega_b[2]
    rx, ry = r[0], r[1]
    cz = rx * wx + ry * wy  # u.r = cos(theta) cz + sin(theta) sz + w_z r_z
    sz = rx * wy - ry * wx
    for k in range(n):
        ta = (k0 + k) * dt
        tb = (k0 + k + 1) * dt
        i_w2 = 0.0
        i_wc = 0.0
        i_ws = 0.0
        i_w = 0.0
        t = ta
        while True:
            t_end = tb
            if j + 1 < n_seg and segments[j + 1, 0] < tb:
                t_end = segments[j + 1, 0]
            t_piece = segments[j, 0]
            a, _, c, d, e = _lever_piece(segments[j, 1], segments[j, 2], segments[j, 3], t - t_piece, t_end - t_piece)
            i_w2 += a
            i_wc += c
            i_ws += d
            i_w += e
            if t_end >= tb:
                break
            t = t_end
            j += 1
        w_next = _rate_after(segments, j, tb)
        i_acc = w_next - w_prev
        w_prev = w_next
        # the r_z u_z part of u.r cancels against -w_z r_z in the z row
        dv[k, 0] += -rx * i_w2 - ry * i_acc - 2.0 * wz * rx * i_w
        dv[k, 1] += -ry * i_w2 + rx * i_acc - 2.0 * wz * ry * i_w
        dv[k, 2] += 2.0 * (cz * i_wc + sz * i_ws)
    return j


class StationaryBase:
    """The IMU's base at rest on the Earth: fixed position and ship attitude."""

    def __init__(self, lat_rad: float, lon_rad: float, height_m: float = 0.0,
                 heading_rad: float = 0.0, roll_rad: float = 0.0, pitch_rad: float = 0.0,
                 lever_arm_m=None):
        self.lat_rad, self.lon_rad, self.height_m = lat_rad, lon_rad, height_m
        self.lever_arm_m = np.zeros(3) if lever_arm_m is None else np.asarray(lever_arm_m, dtype=float).copy()
        self.C_b_n = body_to_nav_dcm(roll_rad, pitch_rad, heading_rad)
        omega_ie_n = np.array([0.0, earth.OMEGA_IE * math.cos(lat_rad), earth.OMEGA_IE * math.sin(lat_rad)])
        f_n = np.array([0.0, 0.0, earth.gravity(lat_rad, height_m)])
        self.omega_ib_b = self.C_b_n.T @ omega_ie_n
        self.f_b = self.C_b_n.T @ f_n

    def increments(self, segments: np.ndarray, k0: int, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        dtheta = np.empty((n, 3))
        dv = np.empty((n, 3))
        stationary_increments(segments, k0, dt, self.omega_ib_b, self.f_b, dtheta, dv)
        if np.any(self.lever_arm_m):
            lever_arm_increments(segments, k0, dt, self.omega_ib_b, self.lever_arm_m, dv)
        return dtheta, dv
