"""Quaternion and rotation helpers (numba scalar kernels).

Quaternions are [w, x, y, z], Hamilton product, and ``q_a_b`` rotates vectors
from frame a to frame b: v_b = q_a_b * v_a * conj(q_a_b), matching C_a_b.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def quat_mul(p, q):
    pw, px, py, pz = p[0], p[1], p[2], p[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


@nb.njit(cache=True, inline="always")
def rotvec_quat(rx, ry, rz):
    """Quaternion (w, x, y, z) of the rotation vector (rx, ry, rz), as a tuple.

    Below 0.05 rad (every strapdown step) a 4-term series of cos(x/2) and
    sin(x/2)/x avoids sqrt and trig; its truncation error is below 1e-17.
    """
    x2 = rx * rx + ry * ry + rz * rz
    if x2 < 2.5e-3:
        c = 1.0 - x2 / 8.0 + x2 * x2 / 384.0 - x2 * x2 * x2 / 46080.0
        s = 0.5 - x2 / 48.0 + x2 * x2 / 3840.0 - x2 * x2 * x2 / 645120.0
    else:
        x = math.sqrt(x2)
        c = math.cos(0.5 * x)
        s = math.sin(0.5 * x) / x
    return c, s * rx, s * ry, s * rz


@nb.njit(cache=True)
def quat_to_dcm(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return np.array(
        [
            [w * w + x * x - y * y - z * z, 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), w * w - x * x - y * y + z * z],
        ]
    )


def dcm_z(angle_rad: float) -> np.ndarray:
    """Right-handed rotation about z: maps a frame turned by +angle back to the original."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def dcm_to_quat(C: np.ndarray) -> np.ndarray:
    """Quaternion of a direction cosine matrix (Shepperd's method)."""
    tr = np.trace(C)
    choices = [tr, C[0, 0], C[1, 1], C[2, 2]]
    i = int(np.argmax(choices))
    if i == 0:
        w = 0.5 * math.sqrt(1.0 + tr)
        return np.array([w, (C[2, 1] - C[1, 2]) / (4 * w), (C[0, 2] - C[2, 0]) / (4 * w), (C[1, 0] - C[0, 1]) / (4 * w)])
    if i == 1:
        x = 0.5 * math.sqrt(1.0 + 2 * C[0, 0] - tr)
        return np.array([(C[2, 1] - C[1, 2]) / (4 * x), x, (C[0, 1] + C[1, 0]) / (4 * x), (C[0, 2] + C[2, 0]) / (4 * x)])
    if i == 2:
        y = 0.5 * math.sqrt(1.0 + 2 * C[1, 1] - tr)
        return np.array([(C[0, 2] - C[2, 0]) / (4 * y), (C[0, 1] + C[1, 0]) / (4 * y), y, (C[1, 2] + C[2, 1]) / (4 * y)])
    z = 0.5 * math.sqrt(1.0 + 2 * C[2, 2] - tr)
    return np.array([(C[1, 0] - C[0, 1]) / (4 * z), (C[0, 2] + C[2, 0]) / (4 * z), (C[1, 2] + C[2, 1]) / (4 * z), z])


def body_to_nav_dcm(roll_rad: float, pitch_rad: float, heading_rad: float) -> np.ndarray:
    """C_b_n for b = right-forward-up, n = east-north-up, heading clockwise from north.

    C_b_n = Rz(-heading) Rx(pitch) Ry(roll): heading about -up, pitch about the
    right axis (nose up positive), roll about the forward axis (right wing down positive).
    """
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    ry = np.array([[cr, 0.0, sr], [0.0, 1.0, 0.0], [-sr, 0.0, cr]])
    return dcm_z(-heading_rad) @ rx @ ry


@nb.njit(cache=True, fastmath=False, inline="always")
def body_to_nav_vector(roll, pitch, heading, x, y, z):
    """C_b_n (x, y, z) as (east, north, up), without the matrix: ``body_to_nav_dcm`` applied to a vector."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    ch, sh = math.cos(heading), math.sin(heading)
    a0, a2 = cr * x + sr * z, -sr * x + cr * z  # Ry(roll)
    b1, b2 = cp * y - sp * a2, sp * y + cp * a2  # Rx(pitch)
    return ch * a0 + sh * b1, -sh * a0 + ch * b1, b2  # Rz(-heading)


def euler_from_body_to_nav(C_b_n: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, heading) of C_b_n, inverse of ``body_to_nav_dcm``."""
    pitch = math.asin(max(-1.0, min(1.0, C_b_n[2, 1])))
    roll = math.atan2(-C_b_n[2, 0], C_b_n[2, 2])
    heading = math.atan2(C_b_n[0, 1], C_b_n[1, 1]) % (2.0 * math.pi)
    return roll, pitch, heading


@nb.njit(cache=True, fastmath=False, inline="always")
def body_euler_wxyz(w, x, y, z, table_angle_rad):
    """Ship (b) roll, pitch, heading from the IMU attitude q_s_n = (w, x, y, z) and the table angle.

    C_b_n = C_s_n C_b_s(theta) = C_s_n Rz(theta)^T, then the angles of ``euler_from_body_to_nav``;
    only the five elements of C_b_n the angles need are formed. The heading is atan2's, in
    (-pi, pi]: ``body_euler`` wraps it to [0, 2 pi); a heading *difference* is more precise unwrapped.
    The one implementation of the ship attitude: the nav loop's solutions, the fast path's ship
    heading and the alignment's report all come through here (a numba scalar kernel, inlined
    into the compiled loops that call it).
    """
    c, s = math.cos(table_angle_rad), math.sin(table_angle_rad)
    # columns 0 and 1 of C_s_n, and row 2; C_b_n = C_s_n Rz(-theta) mixes columns 0 and 1 only
    c00, c10, c20 = w * w + x * x - y * y - z * z, 2 * (x * y + w * z), 2 * (x * z - w * y)
    c01, c11, c21 = 2 * (x * y - w * z), w * w - x * x + y * y - z * z, 2 * (y * z + w * x)
    c22 = w * w - x * x - y * y + z * z
    b01, b11, b21 = s * c00 + c * c01, s * c10 + c * c11, s * c20 + c * c21
    b20 = c * c20 - s * c21
    pitch = math.asin(min(max(b21, -1.0), 1.0))
    roll = math.atan2(-b20, c22)
    heading = math.atan2(b01, b11)
    return roll, pitch, heading


@nb.njit(cache=True, fastmath=False)
def _body_euler_rows_kernel(q, table_angle, out):
    for i in range(q.shape[0]):
        out[0, i], out[1, i], out[2, i] = body_euler_wxyz(q[i, 0], q[i, 1], q[i, 2], q[i, 3], table_angle[i])


def body_euler_rows(q_s_n: np.ndarray, table_angle_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``body_euler_wxyz`` over rows of quaternions (s->n) and table angles: roll, pitch, heading arrays.

    The heading is left in (-pi, pi], as ``body_euler_wxyz`` gives it.
    """
    angle = np.ascontiguousarray(table_angle_rad, dtype=float)
    out = np.empty((3, len(angle)))
    _body_euler_rows_kernel(np.ascontiguousarray(q_s_n, dtype=float).reshape(-1, 4), angle, out)
    return out[0], out[1], out[2]


def body_euler(q_s_n, table_angle_rad: float) -> tuple[float, float, float]:
    """Ship (b) roll, pitch, heading in [0, 2 pi) from the IMU attitude and the table angle: C_b_n = C_s_n C_b_s(theta)."""
    w, x, y, z = (float(v) for v in q_s_n)
    roll, pitch, heading = body_euler_wxyz(w, x, y, z, float(table_angle_rad))
    return roll, pitch, heading % (2.0 * math.pi)
