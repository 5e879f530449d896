"""nav.rotation: the one ship-attitude kernel (C_b_n = C_s_n Rz(theta)^T) against the matrix product."""
import math

import numpy as np
import pytest

from nav.rotation import (body_euler, body_euler_rows, body_euler_wxyz, body_to_nav_dcm, dcm_to_quat,
                          euler_from_body_to_nav, quat_to_dcm)


def _random_cases(n, seed=5):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        roll, pitch = rng.uniform(-0.5, 0.5, 2)
        heading, theta = rng.uniform(0, 2 * math.pi, 2)
        C_b_n = body_to_nav_dcm(roll, pitch, heading)
        c, s = math.cos(theta), math.sin(theta)
        yield dcm_to_quat(C_b_n @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])), theta


def test_body_euler_matches_the_matrix_product_it_replaced():
    for q, theta in _random_cases(500):
        c, s = math.cos(theta), math.sin(theta)
        expected = euler_from_body_to_nav(quat_to_dcm(q) @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]))
        got = body_euler(q, theta)
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-14)
        assert 0.0 <= got[2] < 2 * math.pi


def test_rows_and_scalar_kernel_are_the_same_numbers():
    cases = list(_random_cases(300, seed=8))
    q = np.array([c[0] for c in cases])
    theta = np.array([c[1] for c in cases])
    roll, pitch, heading = body_euler_rows(q, theta)
    for i in range(len(cases)):
        assert (roll[i], pitch[i], heading[i]) == body_euler_wxyz(*q[i], theta[i])  # bit for bit
        assert -math.pi < heading[i] <= math.pi
        assert body_euler(q[i], theta[i]) == (roll[i], pitch[i], heading[i] % (2 * math.pi))
