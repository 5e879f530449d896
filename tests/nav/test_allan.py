"""Allan deviation and the IEEE 952 noise terms (nav/allan.py), checked against allantools, the
NIST SP 1065 tables, the Gauss-Markov spectrum and records made by the simulator's own error model."""
import math

import numpy as np
import pytest
from scipy import integrate

from nav.allan import (FLOOR_FACTOR, allan_deviation, edf_overlapping, fit_noise_terms, gauss_markov_avar)
from nav.imu_spec import DEG_PER_H, G0, load_imu_spec
from sim_backends.imu_errors import ImuErrorModel


def _static_record(spec, dt, n, seed):
    """What the IMU outputs at rest: a constant sensed rate and gravity through the error model."""
    dth = np.tile([5e-5 * dt, 0.0, 6e-5 * dt], (n, 1))
    dv = np.tile([0.0, 0.0, G0 * dt], (n, 1))
    ImuErrorModel(spec, dt, seed).apply(dth, dv)
    return dth, dv


def _inside(est, truth):
    return est.low <= truth <= est.high


# --------------------------------------------------------------------------- the estimator
def test_overlapping_adev_equals_allantools_freq_and_phase():
    allantools = pytest.importorskip("allantools")
    dt = 0.01
    rng = np.random.default_rng(7)
    y = rng.standard_normal((3001, 2)) * 1e-4 + np.array([3e-3, -1e-6])
    a = allan_deviation(y, dt)
    assert a.adev.shape == (len(a.tau_s), 2) and a.n_samples == 3001
    for k in range(2):
        taus, ad, _, _ = allantools.oadev(y[:, k] / dt, rate=1 / dt, data_type="freq", taus=a.tau_s)
        np.testing.assert_allclose(taus, a.tau_s, rtol=1e-12)
        np.testing.assert_allclose(a.adev[:, k], ad, rtol=1e-10)
        phase = np.concatenate([[0.0], np.cumsum(y[:, k])])  # the integral of the rate, rad
        taus, ad, _, _ = allantools.oadev(phase, rate=1 / dt, data_type="phase", taus=a.tau_s)
        np.testing.assert_allclose(a.adev[:, k], ad, rtol=1e-9)
    # explicit taus: rounded to whole samples, the same values as the default curve there
    b = allan_deviation(y[:, 1], dt, taus_s=[0.01, 0.1, 0.104, 1.0])
    np.testing.assert_array_equal(b.tau_s, [0.01, 0.1, 1.0])
    np.testing.assert_allclose(b.adev, a.adev[np.isin(a.tau_s, b.tau_s), 1], rtol=1e-12)


@pytest.mark.parametrize("alpha", [2, 1, 0, -1, -2])
def test_edf_is_nist_sp1065_table5(alpha):
    allantools = pytest.importorskip("allantools")
    N = 1001
    for m in (1, 2, 7, 50, 200):
        ours = edf_overlapping(N, np.array([m]), np.array([alpha]))[0]
        if alpha == -1 and m == 1:
            # allantools' simple formula lost its square here (0.87 dof from 1001 points); Greenhall's
            # exact algorithm (also allantools) agrees with the squared form of the table
            assert ours == pytest.approx(allantools.ci.edf_greenhall(
                alpha=-1, d=2, m=1, N=N, overlapping=True), rel=0.05)
        else:
            assert ours == pytest.approx(allantools.ci.edf_simple(N, m, alpha), rel=1e-12)


def test_a_constant_rate_leaves_the_curve_unchanged():
    # second differences of the phase cancel a linear phase; 20 rad of Earth-rate phase must not
    # drown the 1e-8 rad noise in float64
    dt = 0.005
    noise = np.random.default_rng(3).standard_normal(100_000) * 1e-8
    base = allan_deviation(noise, dt)
    shifted = allan_deviation(noise + 7.292e-5 * dt, dt)
    np.testing.assert_allclose(shifted.adev, base.adev, rtol=1e-6)


def test_white_noise_intervals_hold_the_true_sigma_95_percent_of_the_time():
    # white rate noise: sigma(tau) = N / sqrt(tau) (IEEE 952 C.1.2); 200 seeds of 1000 samples
    dt, N = 0.1, 2e-3
    hits = None
    for seed in range(200):
        y = np.random.default_rng(seed).standard_normal(1000) * N * math.sqrt(dt)
        a = allan_deviation(y, dt, points_per_decade=5)
        true = N / np.sqrt(a.tau_s)
        h = ((a.low <= true) & (true <= a.high)).astype(int)
        hits = h if hits is None else hits + h
    coverage = hits / 200
    assert 0.93 <= coverage.mean() <= 0.975, coverage
    assert coverage.min() >= 0.88, coverage


# --------------------------------------------------------------------------- Gauss-Markov
@pytest.mark.parametrize("x", [0.01, 0.3, 1.0, 1.89, 10.0, 100.0])
def test_gauss_markov_closed_form_is_the_spectral_integral(x):
    # IEEE 952 eq. C.2: sigma^2(tau) = 4 int_0^inf S(f) sin^4(pi f tau) / (pi f tau)^2 df, with the
    # two-sided PSD of a first-order GM of variance s^2 and correlation time T: 2 s^2 T / (1 + (2 pi f T)^2)
    s, T = 3e-7, 40.0
    tau = x * T
    f = lambda u: (2 * s**2 * T / (1 + (2 * u * T / tau) ** 2)) * math.sin(u) ** 4 / u**2 / (math.pi * tau)
    # substitute u = pi f tau; integrate period by period (the integrand oscillates)
    total = sum(integrate.quad(f, k * math.pi, (k + 1) * math.pi, epsabs=0, epsrel=1e-12)[0] for k in range(400))
    total += 2 * s**2 * T / (math.pi * tau) * (3 / 8) / (400 * math.pi) / (1 + (2 * 400 * math.pi * T / tau) ** 2)
    assert gauss_markov_avar(tau, s, T) == pytest.approx(4 * total, rel=2e-5)


def test_gauss_markov_limits_are_rrw_and_white():
    # El-Sheimy et al. 2008: tau << T -> sigma^2 = (2 s^2 / T) tau / 3 (RRW, K^2 = 2 s^2/T),
    # tau >> T -> 2 s^2 T / tau (white, N^2 = 2 s^2 T); the peak is about 0.62 s near tau = 1.89 T
    s, T = 1.0, 10.0
    assert gauss_markov_avar(1e-4 * T, s, T) == pytest.approx(2 * s**2 / T * 1e-4 * T / 3, rel=1e-4)
    assert gauss_markov_avar(1e5 * T, s, T) == pytest.approx(2 * s**2 * T / (1e5 * T), rel=1e-4)
    tau = np.geomspace(0.1, 10, 20001) * T
    sig = np.sqrt(gauss_markov_avar(tau, s, T))
    assert tau[np.argmax(sig)] / T == pytest.approx(1.89, abs=0.01)
    assert sig.max() == pytest.approx(0.62, abs=0.005)


@pytest.fixture(scope="module")
def gm_record():
    """harbin-fog's ARW/VRW plus a Gauss-Markov bias on gyro and accelerometer (T = 50 s), 10 Hz, 6 h."""
    spec = load_imu_spec("harbin-fog").replace(
        gyro_bias_instability=0.02 * DEG_PER_H, gyro_bias_instability_tau_s=50.0,
        accel_bias_instability=20 * 9.80665e-6, accel_bias_instability_tau_s=50.0)
    dt = 0.1
    dth, dv = _static_record(spec, dt, 216_000, seed=11)
    return spec, dt, dth, dv


def test_simulator_gauss_markov_is_the_exact_discrete_recursion(gm_record):
    # b[k+1] = phi b[k] + w, phi = exp(-dt/T), w ~ N(0, s^2 (1 - phi^2)), the exact discretisation of
    # the continuous GM whose Allan variance the closed form is; read the state off an ARW-free record
    spec, dt, _, _ = gm_record
    only_gm = spec.replace(gyro_arw=0.0, accel_vrw=0.0)
    dth, _ = _static_record(only_gm, dt, 216_000, seed=11)
    b = dth[:, 0] / dt - 5e-5 * (1 + only_gm.gyro_scale_factor[0]) - only_gm.gyro_bias[0]
    phi = math.exp(-dt / only_gm.gyro_bias_instability_tau_s)
    w = b[1:] - phi * b[:-1]
    s = only_gm.gyro_bias_instability
    assert w.std() == pytest.approx(s * math.sqrt(1 - phi**2), rel=0.01)  # 1/sqrt(2n) = 0.15 %
    assert abs(np.corrcoef(w[1:], w[:-1])[0, 1]) < 0.01  # white innovations (sd 1/sqrt(n) = 0.2 %)


def test_gauss_markov_bias_recovered_with_known_and_fitted_correlation_time(gm_record):
    spec, dt, dth, dv = gm_record
    a = allan_deviation(np.hstack([dth, dv]), dt)
    truth = [(spec.gyro_arw, spec.gyro_bias_instability)] * 3 + [(spec.accel_vrw, spec.accel_bias_instability)] * 3
    misses = []
    for k, (rw, gm) in enumerate(truth):
        known = fit_noise_terms(a, axis=k, correlation_time_s=50.0)
        assert known.bias_instability.identified and known.random_walk.identified
        assert not known.rate_random_walk.identified
        misses += [(k, e, t) for e, t in ((known.bias_instability, gm), (known.random_walk, rw)) if not _inside(e, t)]
    # 12 independent 95 % intervals: P(more than 2 outside) = 2 %; a miss is a near miss
    assert len(misses) <= 2, misses
    assert all(abs(e.value - t) < 2 * (e.high - e.low) for _, e, t in misses), misses
    fitted = fit_noise_terms(a, axis=0)
    assert fitted.bias_instability.identified
    assert 25.0 <= fitted.correlation_time_s <= 100.0
    assert fitted.bias_instability.value == pytest.approx(spec.gyro_bias_instability, rel=0.25)
    # GM plus white noise is a bump on a falling line: no minimum to rise from, so no Allan floor
    assert not fitted.allan_floor.identified


# --------------------------------------------------------------------------- presets
@pytest.fixture(scope="module")
def preset_curves():
    out = {}
    for name in ("harbin-fog", "paper-group1"):
        spec = load_imu_spec(name)
        dth, dv = _static_record(spec, 0.005, 200_000, seed=5)  # 1000 s at 200 Hz
        out[name] = spec, allan_deviation(np.hstack([dth, dv]), 0.005)
    return out


@pytest.mark.parametrize("name", ["harbin-fog", "paper-group1"])
def test_presets_random_walks_recovered_and_absent_terms_only_bounded(preset_curves, name):
    spec, a = preset_curves[name]
    misses = []
    for k in range(6):
        terms = fit_noise_terms(a, axis=k, correlation_time_s=spec.gyro_bias_instability_tau_s)
        rw = spec.gyro_arw if k < 3 else spec.accel_vrw
        gm = spec.gyro_bias_instability if k < 3 else spec.accel_bias_instability
        assert terms.random_walk.identified == (rw > 0), (k, terms.random_walk)
        if not _inside(terms.random_walk, rw):
            misses.append((k, terms.random_walk, rw))
        # neither preset has a GM bias or an RRW: not identified, an upper bound above the truth
        for est, truth in ((terms.bias_instability, gm), (terms.rate_random_walk, 0.0)):
            assert not est.identified and est.value == est.high >= truth and est.low == 0.0, (k, est)
    # six independent 95 % intervals: P(more than one outside) = 3 %; a miss must be a near miss
    assert len(misses) <= 1, misses
    assert all(abs(e.value - t) < 2 * (e.high - e.low) for _, e, t in misses), misses


def test_rate_random_walk_read_from_the_plus_half_slope():
    # sigma^2 = N^2/tau + K^2 tau / 3 (IEEE 952 C.1.2, C.1.4): a random-walk rate plus white noise
    dt, N, K, n = 0.1, 1e-5, 2e-6, 400_000
    rng = np.random.default_rng(2)
    rate = np.cumsum(rng.standard_normal(n)) * K * math.sqrt(dt)
    y = rate * dt + rng.standard_normal(n) * N * math.sqrt(dt)
    terms = fit_noise_terms(allan_deviation(y, dt))
    assert terms.rate_random_walk.identified and _inside(terms.rate_random_walk, K), terms.rate_random_walk
    assert terms.random_walk.identified and _inside(terms.random_walk, N), terms.random_walk
    # the lab's B is the curve's minimum (here where the two slopes meet) over 0.664 (IEEE 952 C.1.3)
    a = allan_deviation(y, dt)
    floor = fit_noise_terms(a).allan_floor
    assert floor.identified and floor.value == pytest.approx(a.adev.min() / FLOOR_FACTOR, rel=1e-12)
    assert 0.1 < floor.tau_s < 1000


@pytest.mark.parametrize("n", [3, 4, 7])
def test_the_shortest_records_give_bounds_not_errors(n):
    a = allan_deviation(np.random.default_rng(n).standard_normal(n), 1.0)
    assert np.all(a.low <= a.adev) and np.all(a.adev <= a.high)
    terms = fit_noise_terms(a)
    assert not terms.bias_instability.identified and not terms.allan_floor.identified


def test_same_record_same_result():
    y = np.random.default_rng(0).standard_normal(2000) * 1e-6
    a, b = allan_deviation(y, 0.01), allan_deviation(y.copy(), 0.01)
    np.testing.assert_array_equal(a.adev, b.adev)
    np.testing.assert_array_equal(a.edf, b.edf)
    assert fit_noise_terms(a) == fit_noise_terms(b)


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("call, field", [
    (lambda: allan_deviation(np.zeros(100), 0.0), "dt_s"),
    (lambda: allan_deviation(np.zeros(100), float("nan")), "dt_s"),
    (lambda: allan_deviation(np.zeros(2), 0.1), "increments"),
    (lambda: allan_deviation(np.zeros((4, 3, 2)), 0.1), "increments"),
    (lambda: allan_deviation(np.r_[np.zeros(50), np.nan], 0.1), "increments: sample 50"),
    (lambda: allan_deviation(np.zeros(100), 0.1, taus_s=[0.1, 10.0]), "taus_s"),
    (lambda: allan_deviation(np.zeros(100), 0.1, taus_s=[0.01]), "taus_s"),
    (lambda: allan_deviation(np.zeros(100), 0.1, points_per_decade=0), "points_per_decade"),
    (lambda: allan_deviation(["a", "b", "c"], 0.1), "increments"),
    (lambda: allan_deviation(np.zeros(100), True), "dt_s"),
    (lambda: allan_deviation(np.zeros(100), 0.1, taus_s=["x"]), "taus_s"),
    (lambda: fit_noise_terms(allan_deviation(np.ones((100, 2)), 0.1), axis=2), "axis"),
    (lambda: fit_noise_terms(allan_deviation(np.ones((100, 2)), 0.1), axis="x"), "axis"),
    (lambda: fit_noise_terms({"tau_s": []}), "adev"),
    (lambda: fit_noise_terms(allan_deviation(np.ones(100), 0.1), correlation_time_s=-1.0), "correlation_time_s"),
])
def test_bad_input_is_one_line_naming_the_field(call, field):
    with pytest.raises(ValueError) as info:
        call()
    msg = str(info.value)
    assert msg.startswith(field) and "\n" not in msg


def test_absent_terms_are_identified_in_at_most_five_percent_of_white_records():
    """The identification rule's false-positive rate (nav.allan.FALSE_POSITIVE, 5 % per term): on pure
    white rate noise (IEEE 952 C.1.2: only N/sqrt(tau)), with T fitted as bench characterize does, a
    GM, RRW or quantization term is identified in at most 1 of 30 records. The read tau and T are
    searched over the whole curve; the former rule, a 95 % bound at the chosen tau, passed 6 of 200
    such records on three terms (benchmarks/allan_coverage.py measures the rate on the bench's noise)."""
    false = 0
    for seed in range(30):
        y = np.random.default_rng(1000 + seed).standard_normal(2000)
        t = fit_noise_terms(allan_deviation(y, 0.01))
        assert t.random_walk.identified  # N = 1 / sqrt(dt) = 10 (rate sigma 1/dt, times sqrt(dt))
        false += t.bias_instability.identified or t.rate_random_walk.identified or t.quantization.identified
    assert false <= 1
