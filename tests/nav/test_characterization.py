"""nav.characterization: the four-position solution, the rate-ladder fit and the spec writer,
on synthetic data made independently of the formulas under test.

The readings are built from the physics, not from the module's regression model: the Earth
rate and gravity resolved in the sensor frame by the rotation matrix of a turn about up
(docs/physics.md: s from n by the heading and the table angle), and the gyro output from the
simulator's own error model (sim_backends.imu_errors.ImuErrorModel, the model the spec's
scale_factor_asym_ppm is defined by)."""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from nav import characterization as ch
from nav import earth
from nav.imu_spec import ARCSEC, DEG_PER_H, UG, ImuErrors, imu_errors_from_dict
from sim_backends.imu_errors import ImuErrorModel

LAT = math.radians(45.7)


def _rot_up(angle: float) -> np.ndarray:
    """C_n_s for s turned right-handed about up by ``angle`` from n: v_s = C v_n."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _exact(v: float) -> ch.Measured:
    return ch.Measured(v, 1e-15, math.inf)


def test_four_positions_recover_biases_heading_and_earth_rate():
    heading = math.radians(30.0)  # clockwise from north: s = n turned by −heading about up at θ = 0
    bias = np.array([0.02, -0.015]) * DEG_PER_H
    w_n = np.array([0.0, earth.OMEGA_IE * math.cos(LAT), earth.OMEGA_IE * math.sin(LAT)])
    thetas = np.radians([0.0, 90.0, 180.0, 270.0]) + np.radians([1e-4, -2e-4, 0.0, 3e-4])  # settling errors
    x, y = [], []
    for th in thetas:
        w_s = _rot_up(th - heading) @ w_n
        x.append(_exact(w_s[0] + bias[0]))
        y.append(_exact(w_s[1] + bias[1]))
    sol = ch.multi_position(thetas, x, y)
    assert sol.bias_x.value == pytest.approx(bias[0], abs=1e-15)
    assert sol.bias_y.value == pytest.approx(bias[1], abs=1e-15)
    assert sol.horizontal.value == pytest.approx(earth.OMEGA_IE * math.cos(LAT), rel=1e-12)
    assert sol.heading_deg == pytest.approx(30.0, abs=1e-9)


def test_four_position_intervals_cover_white_noise():
    """Coverage over 400 synthetic campaigns: white noise, batch means per position."""
    rng = np.random.default_rng(7)
    dt, n, sigma = 0.005, 4000, 1e-4  # per-sample rate noise, rad/s
    bias = 3e-6
    thetas = np.radians([0.0, 90.0, 180.0, 270.0])
    hits = 0
    for _ in range(400):
        x, y = [], []
        for th in thetas:
            w_s = _rot_up(th) @ np.array([0.0, 5e-5, 5e-5])
            x.append(ch.step_mean((w_s[0] + bias + sigma * rng.standard_normal(n)) * dt, dt))
            y.append(ch.step_mean((w_s[1] + sigma * rng.standard_normal(n)) * dt, dt))
        hits += ch.multi_position(thetas, x, y).bias_x.holds(bias)
    assert 0.91 <= hits / 400 <= 0.99


def _ladder(spec: ImuErrors, rates_dps, seconds: float = 2.0, rate_hz: float = 200.0, seed: int = 0):
    """Mean z-gyro rates from the simulator's error model at ±w + Ω sin L, and the static Earth rate."""
    dt = 1.0 / rate_hz
    n = int(seconds * rate_hz)
    up = earth.OMEGA_IE * math.sin(LAT)
    true, meas = [], []
    for k, w in enumerate([math.radians(r) * s for r in rates_dps for s in (1, -1)] + [0.0]):
        model = ImuErrorModel(spec, dt, seed=seed + k)
        dth = np.zeros((n, 3))
        dth[:, 2] = (w + up) * dt
        model.apply(dth, np.zeros((n, 3)))
        true.append(w + up)
        meas.append(ch.step_mean(dth[:, 2], dt))
    return true, meas


def test_rate_fit_recovers_the_error_models_scale_factor_asymmetry_and_bias():
    spec = ImuErrors(gyro_bias=np.array([0.0, 0.0, 0.05 * DEG_PER_H]), gyro_scale_factor=np.full(3, 5e-6),
                     gyro_scale_factor_asym=np.full(3, 2e-6))
    true, meas = _ladder(spec, [1, 10, 100])
    fit = ch.rate_fit(true, meas, math.radians(100.0))
    assert fit.scale_factor.value == pytest.approx(5e-6, abs=1e-9)
    assert fit.asymmetry.value == pytest.approx(2e-6, abs=1e-9)
    assert fit.bias.value / DEG_PER_H == pytest.approx(0.05, abs=1e-4)
    assert fit.nonlinearity_ppm_fs < 1e-3  # the model is linear: the residuals are rounding


def test_rate_fit_intervals_cover_with_noise_and_hold_zero_asymmetry():
    spec = ImuErrors(gyro_scale_factor=np.full(3, 5e-6), gyro_arw=math.radians(0.05) / 60.0)
    hits_k = hits_a = 0
    trials = 120
    for t in range(trials):
        true, meas = _ladder(spec, [1, 10, 100], seconds=1.0, seed=100 * t)
        fit = ch.rate_fit(true, meas, math.radians(100.0))
        hits_k += fit.scale_factor.holds(5e-6)
        hits_a += fit.asymmetry.holds(0.0)
    assert 0.88 <= hits_k / trials <= 1.0
    assert 0.88 <= hits_a / trials <= 1.0


def test_common_resolution_is_not_averaged_down():
    """Four readings rounded alike: their mean is no better than one of them (GUM, correlated inputs)."""
    m = ch.Measured(1.0, 0.1, math.inf, u_common=0.1)
    mean = ch.mean_of([m, m, m, m])
    assert mean.u == pytest.approx(0.1)
    independent = ch.mean_of([ch.Measured(1.0, 0.1)] * 4)
    assert independent.u == pytest.approx(0.05)


def test_step_mean_resolution_floor_of_a_steady_float32_input():
    dt = 0.005
    inc = np.full(1000, np.float32(9.8 * dt), dtype=np.float32).astype(float)
    m = ch.step_mean(inc, dt)
    ulp = float(np.spacing(np.float32(9.8 * dt)))
    assert m.u == pytest.approx(ulp / math.sqrt(12) / dt)
    assert m.holds(9.8)  # the float32 rounding of 9.8·dt is inside the floor's interval


def test_spec_toml_loads_in_the_schema_with_comments():
    text = ch.spec_toml('x "quoted"\nname', "line one\nline two", {
        "bias_dph": [0.01, -0.02, 0.003], "scale_factor_ppm": [0.0, 0.0, 5.0],
        "installation_arcsec": {"xy": 0.5, "yx": -0.25}, "arw_dpsh": 0.0005},
        {"bias_ug": [10.0, 10.0, 10.0]}, {"gyro.bias_dph": "measured # with a hash", "accel.bias_ug": "x"})
    doc = tomllib.loads(text)
    assert doc["name"] == 'x "quoted"\nname'
    spec = imu_errors_from_dict(doc)
    assert spec.gyro_bias[1] == pytest.approx(-0.02 * DEG_PER_H)
    assert spec.gyro_installation[0, 2] == pytest.approx(0.5 * ARCSEC)  # δxy: D[0, 2]
    assert spec.gyro_installation[1, 2] == pytest.approx(0.25 * ARCSEC)  # −δyx: D[1, 2]
    assert spec.accel_bias[2] == pytest.approx(10.0 * UG)


def test_dithered_float32_rounding_adds_no_common_floor():
    """A high rate with sensor noise of several ulps per sample: the float32 rounding is an independent
    uniform error per sample (Widrow's quantization theorem), inside the batch scatter; a floor common to
    the steps (ulp/√12 per step, not averaged) would overstate u by ~1.5× at 100 °/s. The intervals of
    the batch-means u hold the true mean rate ~95 % of the time."""
    dt, rate, sigma = 0.005, math.radians(100.0), 2e-8  # per-sample noise, rad: ~20 ulps at 8.7e-3 rad
    ulp = float(np.spacing(np.float32(rate * dt)))
    assert sigma > 10 * ulp
    hits, trials = 0, 300
    for seed in range(trials):
        rng = np.random.default_rng(seed)
        inc = (rate * dt + sigma * rng.standard_normal(2000)).astype(np.float32).astype(float)
        m = ch.step_mean(inc, dt)
        assert m.u_common == 0.0 and m.dof == 9
        hits += m.holds(rate)
    assert 0.92 <= hits / trials <= 0.98


def test_residual_uncertainty_is_the_leverage_formula():
    """u(r_i)² = s² u_i² (1 − h_ii) (Draper & Smith, Applied Regression Analysis, §2.1: Var(e) = σ²(I − H)):
    the mean of u(r_i)² over trials equals the scatter of r_i, point by point."""
    x = np.array([1.0, -1.0, 10.0, -10.0, 100.0, -100.0, 0.01])
    X = np.column_stack([x, np.abs(x), np.ones_like(x)])
    u = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2])
    rng = np.random.default_rng(4)
    r, ru2 = [], []
    for _ in range(4000):
        fit = ch.residual_fit(X, 3.0 * x + u * rng.standard_normal(len(x)), u)
        r.append(fit.residuals)
        ru2.append(fit.residual_u ** 2)
    np.testing.assert_allclose(np.mean(ru2, axis=0), np.var(r, axis=0), rtol=0.08)
