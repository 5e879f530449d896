"""IMU error model: each term against its defining formula (module docstring of
sim_backends.imu_errors; paper eqs. 4 and 7-8; IEEE Std 952 for ARW)."""
import math

import numpy as np
import pytest

from nav.imu_spec import imu_errors_from_dict
from sim_backends.imu_errors import ImuErrorModel

DT = 0.005
DPH = math.radians(1) / 3600


def corrupt(doc, dtheta, dv, seed=1, dt=DT):
    model = ImuErrorModel(imu_errors_from_dict(doc), dt, seed)
    dtheta, dv = dtheta.copy(), dv.copy()
    model.apply(dtheta, dv)
    return dtheta, dv


def test_constant_bias_adds_bias_times_dt():
    zero = np.zeros((10, 3))
    dth, dv = corrupt({"gyro": {"bias_dph": [0.01, -0.02, 0.03]}, "accel": {"bias_ug": 100}}, zero, zero)
    assert np.allclose(dth, np.array([0.01, -0.02, 0.03]) * DPH * DT, rtol=1e-12)
    assert np.allclose(dv, 100 * 9.80665e-6 * DT, rtol=1e-12)


def test_symmetric_and_asymmetric_scale_factor():
    dth = np.array([[1e-3, -1e-3, 2e-3]])
    out, _ = corrupt({"gyro": {"scale_factor_ppm": 5, "scale_factor_asym_ppm": 2}}, dth, np.zeros((1, 3)))
    # (1 + K + Ka sign(w)) w
    assert np.allclose(out[0], [1e-3 * (1 + 7e-6), -1e-3 * (1 + 3e-6), 2e-3 * (1 + 7e-6)], rtol=1e-14)


def test_installation_error_follows_paper_eq_8():
    # paper eq. (8): eps_x = d_xy w_z - d_xz w_y, eps_y = d_yz w_x - d_yx w_z, eps_z = d_zx w_y - d_zy w_x
    d = {"xy": 10.0, "xz": 20.0, "yx": 30.0, "yz": 40.0, "zx": 50.0, "zy": 60.0}
    w = np.array([[1e-3, 2e-3, 3e-3]])
    out, _ = corrupt({"gyro": {"installation_arcsec": d}}, w, np.zeros((1, 3)))
    a = math.radians(1 / 3600)
    wx, wy, wz = w[0]
    expected = w[0] + a * np.array([d["xy"] * wz - d["xz"] * wy, d["yz"] * wx - d["yx"] * wz, d["zx"] * wy - d["zy"] * wx])
    assert np.allclose(out[0], expected, rtol=1e-14, atol=0)


def test_angle_random_walk_grows_with_the_square_root_of_time():
    # ARW N (rad/sqrt(s)): the angle error after T has variance N^2 T, whatever the sample rate
    arw_dpsh = 0.01
    n_arw = arw_dpsh * math.radians(1) / 60
    for rate_hz in (100.0, 1000.0):
        dt = 1.0 / rate_hz
        n = int(100 * rate_hz)
        runs = 200
        model = ImuErrorModel(imu_errors_from_dict({"gyro": {"arw_dpsh": arw_dpsh}}), dt, seed=7)
        ends = []
        for _ in range(runs):
            dth = np.zeros((n, 3))
            model.apply(dth, np.zeros((n, 3)))
            ends.append(dth.sum(axis=0))
        std = np.std(np.array(ends))
        # 600 independent draws: the sample std is within 4 sigma (~11 %) of the truth
        assert std == pytest.approx(n_arw * math.sqrt(100.0), rel=0.12)


def test_bias_instability_is_gauss_markov_independent_of_rate():
    sigma_dph, tau = 0.05, 20.0
    for rate_hz in (100.0, 1000.0):
        dt = 1.0 / rate_hz
        model = ImuErrorModel(imu_errors_from_dict(
            {"gyro": {"bias_instability_dph": sigma_dph, "bias_instability_tau_s": tau}}), dt, seed=3)
        n = int(4000 * rate_hz)
        dth = np.zeros((n, 3))
        model.apply(dth, np.zeros((n, 3)))
        bias = dth[:, 0] / dt / DPH  # the GM state per sample, °/h
        assert np.std(bias) == pytest.approx(sigma_dph, rel=0.15)
        lag = int(tau * rate_hz)
        rho = np.corrcoef(bias[:-lag], bias[lag:])[0, 1]
        assert rho == pytest.approx(math.exp(-1), abs=0.1)  # autocorrelation e^(-|lag|/tau)


def test_quantization_never_accumulates():
    q_urad = 1.0
    rng = np.random.default_rng(0)
    dth = rng.uniform(0, 3e-6, (10000, 3))
    out, _ = corrupt({"gyro": {"quantization_urad": q_urad}}, dth, np.zeros_like(dth))
    assert np.allclose(np.round(out / 1e-6), out / 1e-6, atol=1e-6)
    assert np.max(np.abs(np.cumsum(out, axis=0) - np.cumsum(dth, axis=0))) <= 0.5e-6 + 1e-15


def test_same_seed_same_noise_and_other_seed_other_noise():
    doc = {"gyro": {"arw_dpsh": 0.01}, "accel": {"vrw_ugpsqrthz": 10}}
    z = np.zeros((1000, 3))
    a1, b1 = corrupt(doc, z, z, seed=5)
    a2, b2 = corrupt(doc, z, z, seed=5)
    a3, _ = corrupt(doc, z, z, seed=6)
    assert np.array_equal(a1, a2) and np.array_equal(b1, b2)
    assert not np.array_equal(a1, a3)
