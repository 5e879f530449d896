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


class StationaryBase:
    """The IMU's base at rest on the Earth: fixed position and ship attitude."""

    def __init__(self, lat_rad: float, lon_rad: float, height_m: float = 0.0,
                 heading_rad: float = 0.0, roll_rad: float = 0.0, pitch_rad: float = 0.0):
        self.lat_rad, self.lon_rad, self.height_m = lat_rad, lon_rad, height_m
        self.C_b_n = body_to_nav_dcm(roll_rad, pitch_rad, heading_rad)
        omega_ie_n = np.array([0.0, earth.OMEGA_IE * math.cos(lat_rad), earth.OMEGA_IE * math.sin(lat_rad)])
        f_n = np.array([0.0, 0.0, earth.gravity(lat_rad, height_m)])
        self.omega_ib_b = self.C_b_n.T @ omega_ie_n
        self.f_b = self.C_b_n.T @ f_n

    def increments(self, segments: np.ndarray, k0: int, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        dtheta = np.empty((n, 3))
        dv = np.empty((n, 3))
        stationary_increments(segments, k0, dt, self.omega_ib_b, self.f_b, dtheta, dv)
        return dtheta, dv
