"""Ideal increments against independent adaptive quadrature of the defining integrals.

A stationary base at latitude L: omega_ie^n = Omega [0, cos L, sin L], f^n = [0, 0, g];
with the table angle theta(t) about up, omega^s = Rz(-theta) omega^b + [0, 0, theta'],
f^s = Rz(-theta) f^b (Titterton & Weston §3; paper eq. 4-5).
"""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from nav import earth
from sim_backends.imu_truth import StationaryBase
from sim_backends.motion import RotationScheme, angle_rate_at

DEG = math.pi / 180


def reference_increments(scheme, base, t_a, t_b):
    seg = scheme.segments(t_a - 1.0, t_b + 1.0)

    def theta(t):
        return angle_rate_at(seg, np.array([t]))[0][0]

    def rate(t):
        return angle_rate_at(seg, np.array([t]))[1][0]

    breaks = [p for p in seg[:, 0] if t_a < p < t_b]
    w, f = base.omega_ib_b, base.f_b

    def integ(fun):
        return quad(fun, t_a, t_b, points=breaks or None, epsabs=1e-16, epsrel=1e-13, limit=200)[0]

    dth = [integ(lambda t: math.cos(theta(t)) * w[0] + math.sin(theta(t)) * w[1]),
           integ(lambda t: -math.sin(theta(t)) * w[0] + math.cos(theta(t)) * w[1]),
           integ(lambda t: w[2] + rate(t))]
    dv = [integ(lambda t: math.cos(theta(t)) * f[0] + math.sin(theta(t)) * f[1]),
          integ(lambda t: -math.sin(theta(t)) * f[0] + math.cos(theta(t)) * f[1]),
          f[2] * (t_b - t_a)]
    return np.array(dth), np.array(dv)


@pytest.mark.parametrize("accel_dps2", [math.inf, 5.6, 0.1])
def test_increments_match_quadrature_during_moves_and_rate_steps(accel_dps2):
    # a tilted, turned base so every axis carries Earth rate and gravity
    base = StationaryBase(math.radians(45.7), math.radians(126.6), 0.0, math.radians(30.0),
                          math.radians(2.0), math.radians(-3.0))
    scheme = RotationScheme("eight-sequence", 20 * DEG, accel_dps2 * DEG, 45.0)
    dt = 0.01
    pieces, _ = scheme.cycle()
    # samples straddling the start of the first move and inside it
    k_start = int(45.0 / dt) - 3
    dtheta, dv = base.increments(scheme.segments(0, 200), k_start, dt, 400)
    for i in (0, 2, 3, 4, 150, 399):
        ref_th, ref_dv = reference_increments(scheme, base, (k_start + i) * dt, (k_start + i + 1) * dt)
        assert np.allclose(dtheta[i], ref_th, rtol=1e-9, atol=1e-16)
        assert np.allclose(dv[i], ref_dv, rtol=1e-9, atol=1e-13)


def test_a_full_revolution_averages_the_horizontal_earth_rate_to_zero():
    # at constant rate, one revolution integrates cos/sin of theta to zero (paper eq. 2)
    lat = math.radians(45.7)
    base = StationaryBase(lat, 0.0)
    rate = 10 * DEG
    scheme = RotationScheme("continuous", rate, math.inf, 45.0)
    n = int(round(36.0 / 0.005))
    dtheta, dv = base.increments(scheme.segments(0, 40), 0, 0.005, n)
    total = dtheta.sum(axis=0)
    assert abs(total[0]) < 1e-15 and abs(total[1]) < 1e-15
    assert total[2] == pytest.approx(2 * math.pi + earth.OMEGA_IE * math.sin(lat) * 36.0, rel=1e-13)
    assert np.allclose(dv[:, 2], earth.gravity(lat, 0.0) * 0.005, rtol=1e-15)
