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


def euler_from_body_to_nav(C_b_n: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, heading) of C_b_n, inverse of ``body_to_nav_dcm``."""
    pitch = math.asin(max(-1.0, min(1.0, C_b_n[2, 1])))
    roll = math.atan2(-C_b_n[2, 0], C_b_n[2, 2])
    heading = math.atan2(C_b_n[0, 1], C_b_n[1, 1]) % (2.0 * math.pi)
    return roll, pitch, heading


def body_euler(q_s_n, table_angle_rad: float) -> tuple[float, float, float]:
    """Ship (b) roll, pitch, heading from the IMU attitude and the table angle: C_b_n = C_s_n C_b_s(theta)."""
    c, s = math.cos(table_angle_rad), math.sin(table_angle_rad)
    C_b_s = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # Rz(theta)^T
    return euler_from_body_to_nav(quat_to_dcm(np.asarray(q_s_n, dtype=float)) @ C_b_s)
