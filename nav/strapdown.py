"""Strapdown mechanization on delta-angle / delta-velocity increments, WGS-84, n = ENU.

Per IMU sample k (increments dtheta_k, dv_k over dt, sensor frame s):

* attitude: rotation vector phi = dtheta_k + (1/12) dtheta_{k-1} x dtheta_k
  (two-sample coning correction), q_s_n <- q(-zeta) * q_s_n * q(phi) with
  zeta = omega_in^n dt the rotation of the navigation frame
  (Savage, "Strapdown Analytics" ch. 7; Groves §5.5);
* velocity: dv_sf^s = dv_k + 1/2 dtheta_k x dv_k (rotation)
  + 1/12 (dtheta_{k-1} x dv_k + dv_{k-1} x dtheta_k) (sculling),
  dv^n = (I - 1/2 [zeta x]) C_s_n dv_sf^s, then gravity and Coriolis
  (g^n - (2 omega_ie^n + omega_en^n) x v^n) dt;
* position: latitude/longitude by the trapezoid of the velocities on the
  WGS-84 radii.

Vertical channel: free-inertial height is unstable (the gravity gradient
feeds back positively, time constant ~ sqrt(R/2g) = 9.5 min), so — as a
marine INS does — the height is held to a reference height (sea level or
the trial site) and the vertical velocity to zero. Only the horizontal
channels navigate freely.

The state is a flat float64 array (layout below) so a block of samples runs
in one compiled call and a 72 h run streams block by block.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from nav import earth
from nav.rotation import rotvec_quat

# state layout
Q0, V0, LAT, LON, H, PREV_DTH, PREV_DV, HAS_PREV, H_REF = 0, 4, 7, 8, 9, 10, 13, 16, 17
STATE_SIZE = 18

# decimated output columns
OUT_T, OUT_LAT, OUT_LON, OUT_VE, OUT_VN, OUT_VU, OUT_QW, OUT_QX, OUT_QY, OUT_QZ = range(10)
OUT_COLUMNS = 10


def new_state(q_s_n, vel_enu_mps, lat_rad, lon_rad, height_m) -> np.ndarray:
    """State array from an initial attitude quaternion (s->n), velocity and position."""
    state = np.zeros(STATE_SIZE)
    state[Q0 : Q0 + 4] = np.asarray(q_s_n, dtype=float) / np.linalg.norm(q_s_n)
    state[V0 : V0 + 3] = vel_enu_mps
    state[V0 + 2] = 0.0
    state[LAT], state[LON], state[H] = lat_rad, lon_rad, height_m
    state[H_REF] = height_m
    return state


@nb.njit(cache=True, fastmath=False)
def strapdown_block(state, dtheta, dv, dt, t0, out_every, out_phase, out):
    """Run the mechanization over a block of increments, in place on ``state``.

    dtheta, dv: (N, 3) increments in s. dt: sample interval. t0: time at the
    start of the block (end of sample -1). Every ``out_every`` samples, counted
    from ``out_phase`` (samples since the last output before this block), one
    row of ``out`` (OUT_COLUMNS wide) is written with the time of the end of
    that sample. Returns (rows written, new phase).
    """
    qw, qx, qy, qz = state[Q0], state[Q0 + 1], state[Q0 + 2], state[Q0 + 3]
    ve, vn = state[V0], state[V0 + 1]
    lat, lon, h = state[LAT], state[LON], state[H_REF]
    pdx, pdy, pdz = state[PREV_DTH], state[PREV_DTH + 1], state[PREV_DTH + 2]
    pvx, pvy, pvz = state[PREV_DV], state[PREV_DV + 1], state[PREV_DV + 2]
    if state[HAS_PREV] == 0.0:
        # first sample: no history; assume the previous increment equal to this one
        pdx, pdy, pdz = dtheta[0, 0], dtheta[0, 1], dtheta[0, 2]
        pvx, pvy, pvz = dv[0, 0], dv[0, 1], dv[0, 2]
    n = dtheta.shape[0]
    rows = 0
    phase = out_phase
    for k in range(n):
        dx, dy, dz = dtheta[k, 0], dtheta[k, 1], dtheta[k, 2]
        ax, ay, az = dv[k, 0], dv[k, 1], dv[k, 2]

        # Earth model at the start of the interval
        sl = math.sin(lat)
        cl = math.cos(lat)
        w2 = 1.0 - earth.E2 * sl * sl
        w = math.sqrt(w2)
        r_n = earth.A / w + h
        r_m = earth.A * (1.0 - earth.E2) / (w2 * w) + h
        wie_n = earth.OMEGA_IE * cl
        wie_u = earth.OMEGA_IE * sl
        wen_e = -vn / r_m
        wen_n = ve / r_n
        wen_u = ve * sl / (cl * r_n)
        # zeta = omega_in^n dt
        ze = wen_e * dt
        zn = (wie_n + wen_n) * dt
        zu = (wie_u + wen_u) * dt

        # velocity: rotation + sculling compensation in s
        sx = ax + 0.5 * (dy * az - dz * ay) + (pdy * az - pdz * ay + pvy * dz - pvz * dy) / 12.0
        sy = ay + 0.5 * (dz * ax - dx * az) + (pdz * ax - pdx * az + pvz * dx - pvx * dz) / 12.0
        sz = az + 0.5 * (dx * ay - dy * ax) + (pdx * ay - pdy * ax + pvx * dy - pvy * dx) / 12.0
        # C_s_n(k-1) * dv_sf
        ne = (qw * qw + qx * qx - qy * qy - qz * qz) * sx + 2.0 * (qx * qy - qw * qz) * sy + 2.0 * (qx * qz + qw * qy) * sz
        nn = 2.0 * (qx * qy + qw * qz) * sx + (qw * qw - qx * qx + qy * qy - qz * qz) * sy + 2.0 * (qy * qz - qw * qx) * sz
        nu = 2.0 * (qx * qz - qw * qy) * sx + 2.0 * (qy * qz + qw * qx) * sy + (qw * qw - qx * qx - qy * qy + qz * qz) * sz
        # (I - 1/2 [zeta x]) : half-interval rotation of n
        fe = ne - 0.5 * (zn * nu - zu * nn)
        fn = nn - 0.5 * (zu * ne - ze * nu)
        # gravity has no horizontal component in n; Coriolis with v_U = 0 (held channel)
        ce = (2.0 * wie_u + wen_u) * vn
        cn = -(2.0 * wie_u + wen_u) * ve
        ve_new = ve + fe + ce * dt
        vn_new = vn + fn + cn * dt

        # position: trapezoid of velocities
        lat += 0.5 * (vn + vn_new) / r_m * dt
        lon += 0.5 * (ve + ve_new) / (r_n * cl) * dt
        ve, vn = ve_new, vn_new

        # attitude: q <- q(-zeta) * q * q(phi), scalar form (no per-sample allocation)
        px = dx + (pdy * dz - pdz * dy) / 12.0
        py = dy + (pdz * dx - pdx * dz) / 12.0
        pz = dz + (pdx * dy - pdy * dx) / 12.0
        bw, bx, by, bz = rotvec_quat(px, py, pz)
        tw = qw * bw - qx * bx - qy * by - qz * bz
        tx = qw * bx + qx * bw + qy * bz - qz * by
        ty = qw * by - qx * bz + qy * bw + qz * bx
        tz = qw * bz + qx * by - qy * bx + qz * bw
        # rotation of n by zeta (|zeta| < 1e-6 rad): second order is exact to 1e-19
        z2 = ze * ze + zn * zn + zu * zu
        nw = 1.0 - z2 / 8.0
        nx, ny, nz = -0.5 * ze, -0.5 * zn, -0.5 * zu
        qw = nw * tw - nx * tx - ny * ty - nz * tz
        qx = nw * tx + nx * tw + ny * tz - nz * ty
        qy = nw * ty - nx * tz + ny * tw + nz * tx
        qz = nw * tz + nx * ty - ny * tx + nz * tw
        # renormalise every sample: cheap, and the result does not depend on how samples are blocked
        inv = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw * inv, qx * inv, qy * inv, qz * inv

        pdx, pdy, pdz = dx, dy, dz
        pvx, pvy, pvz = ax, ay, az

        phase += 1
        if phase >= out_every:
            phase = 0
            out[rows, OUT_T] = t0 + (k + 1) * dt
            out[rows, OUT_LAT] = lat
            out[rows, OUT_LON] = lon
            out[rows, OUT_VE] = ve
            out[rows, OUT_VN] = vn
            out[rows, OUT_VU] = 0.0
            out[rows, OUT_QW] = qw
            out[rows, OUT_QX] = qx
            out[rows, OUT_QY] = qy
            out[rows, OUT_QZ] = qz
            rows += 1

    state[Q0], state[Q0 + 1], state[Q0 + 2], state[Q0 + 3] = qw, qx, qy, qz
    state[V0], state[V0 + 1], state[V0 + 2] = ve, vn, 0.0
    state[LAT], state[LON], state[H] = lat, lon, h
    state[PREV_DTH], state[PREV_DTH + 1], state[PREV_DTH + 2] = pdx, pdy, pdz
    state[PREV_DV], state[PREV_DV + 1], state[PREV_DV + 2] = pvx, pvy, pvz
    state[HAS_PREV] = 1.0
    return rows, phase
