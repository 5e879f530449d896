"""nav.rate_design: symbolic transfer functions vs an independent time-domain solution,
closed-form limits (Titterton & Weston 2nd ed. §12.3, docs/physics.md), the rate
dependence of each source, and the optimum."""
import math
import time

import numpy as np
import pytest

from nav import rate_design as rd
from nav.imu_spec import ARCSEC, DEG_PER_H
from nav.imu_spec import load_imu_spec

LAT = math.radians(45.7)
G1 = load_imu_spec("paper-group1")


def all_terms():
    v = rd.term_values(G1)
    for k, pair in enumerate(("xy", "xz", "yx", "yz", "zx", "zy")):
        v[f"gyro_inst_{pair}"] = (1.0 + 0.3 * k) * 5 * ARCSEC  # every installation term, typical size
    v["gyro_bias_y"] *= -0.7  # break the symmetry of the preset
    return v


def modal_velocity(rate_dps, values, t, lat=LAT):
    modes = rd.term_modes([math.radians(rate_dps)], lat)
    return rd.combine(modes, values, rd.TERMS).velocity(t)[0]


@pytest.mark.parametrize("rate_dps", [0.0, 0.05, 3.0])
def test_symbolic_residues_match_the_ode_solution_to_1e9(rate_dps):
    values = all_terms()
    t = np.linspace(0.0, 4 * 3600.0, 481)
    X = rd.simulate_linear(math.radians(rate_dps), values, LAT, t)
    v = modal_velocity(rate_dps, values, t)
    assert np.max(np.abs(v - X[:, :2])) <= 1e-9 * np.max(np.abs(X[:, :2]))
    assert np.max(np.abs(v[0])) <= 1e-9 * np.max(np.abs(X[:, :2]))  # zero initial error


def test_symbolic_frequency_response_and_poles_match_the_numeric_matrix():
    p = rd.EarthParams.at(LAT)
    A = rd.system_matrix(p)
    adj_f, delta_f, _, _ = rd._lambdified(True)
    for nu in (1e-5, 1e-3, 0.3):
        s = 1j * nu
        M = np.array(adj_f(s, p.R, p.omega, p.omega_s, p.lat_rad), dtype=complex).reshape(2, 6) / delta_f(
            s, p.R, p.omega, p.omega_s, p.lat_rad)
        Mn = np.linalg.inv(s * np.eye(6) - A)[:2]
        Mn[:, 2] = M[:, 2] = 0.0  # the paper's '*' column (adj not derived for the dL input)
        assert np.max(np.abs(M - Mn)) <= 1e-10 * np.max(np.abs(Mn))
    ev = np.linalg.eigvals(A)
    assert np.max(np.abs(ev.real)) < 1e-12 * p.omega_s
    poles = rd.natural_poles(p)
    assert np.allclose(np.sort(ev.imag), np.sort(poles.imag), rtol=0, atol=1e-9 * p.omega_s)


def closed_forms(p, t, eps, d):
    """Stationary responses at the equator (T&W §12.3; docs/physics.md), velocity form."""
    R, ws, W = p.R, p.omega_s, p.omega
    return {
        "north gyro bias -> dV_E": R * eps * (1 - np.cos(ws * t)),
        "east accel bias -> dV_E": d / ws * np.sin(ws * t),
        "east gyro bias -> dV_N": -R * eps * ws**2 / (ws**2 - W**2) * (np.cos(W * t) - np.cos(ws * t)),
    }


CASES = {"north gyro bias -> dV_E": ("gyro_bias_y", 0), "east accel bias -> dV_E": ("accel_bias_x", 0),
         "east gyro bias -> dV_N": ("gyro_bias_x", 1)}


def test_zero_rate_ode_is_the_stationary_closed_form_at_the_equator():
    p = rd.EarthParams.at(0.0)
    t = np.linspace(0.0, 30 * 3600.0, 601)
    eps, d = 0.01 * DEG_PER_H, 1e-3
    for case, ref in closed_forms(p, t, eps, d).items():
        term, comp = CASES[case]
        X = rd.simulate_linear(0.0, {term: d if "accel" in term else eps}, 0.0, t)
        assert np.max(np.abs(X[:, comp] - ref)) <= 1e-9 * np.max(np.abs(ref)), case


def test_zero_rate_residues_approach_the_closed_form_near_the_equator():
    # the residue path needs the Foucault-split poles, so evaluate at 0.05° (Omega sin L t ~ 1e-2 over 30 h)
    lat = math.radians(0.05)
    p = rd.EarthParams.at(0.0)
    t = np.linspace(0.0, 30 * 3600.0, 601)
    eps, d = 0.01 * DEG_PER_H, 1e-3
    for case, ref in closed_forms(p, t, eps, d).items():
        term, comp = CASES[case]
        v = modal_velocity(0.0, {term: d if "accel" in term else eps}, t, lat=lat)
        assert np.max(np.abs(v[:, comp] - ref)) <= 2e-2 * np.max(np.abs(ref)), case
    with pytest.raises(ValueError, match="^lat:"):
        rd.term_modes([0.1], 0.0)


def test_vertical_gyro_bias_is_not_modulated_and_settles_on_R_sinL_cosL_eps():
    p = rd.EarthParams.at(LAT)
    eps = 0.01 * DEG_PER_H
    for rate in (0.0, 7.2, 64.8):
        m = rd.term_modes([math.radians(rate)], LAT)["gyro_bias_z"].scaled(eps)
        assert m.F[0, 0, 0].real == pytest.approx(p.R * math.sin(LAT) * math.cos(LAT) * eps, rel=1e-12)
    assert p.R * math.sin(LAT) * math.cos(LAT) * eps == pytest.approx(0.154, abs=0.002)
    from nav.imu_spec import ImuErrors
    c = rd.amplitude_curve(ImuErrors(gyro_bias=np.array([0, 0, eps])), [1.0, 10.0, 100.0], LAT)
    assert np.ptp(c.total) < 0.01 * c.total.mean()  # rate-independent


def test_rate_dependence_of_each_source():
    rates = np.geomspace(1.0, 100.0, 25)
    modes = rd.term_modes(np.radians(rates), LAT)

    def peak(name, value):
        return modes[name].scaled(value).peak()

    eps, d = 0.01 * DEG_PER_H, 1e-3
    # paper §3.1: bias-driven amplitudes decrease with the rate — physics agrees (horizontal axes)
    for name, val in (("gyro_bias_x", eps), ("gyro_bias_y", eps), ("accel_bias_x", d), ("accel_bias_y", d)):
        assert np.all(np.diff(peak(name, val)) < 0), name
        assert np.all(np.diff(modes[name].scaled(val).omega_r_amplitude()) < 0), name
    # scale factor: the vertical one acts on w_r (a vertical drift K_z w_r) -> grows ~linearly with the rate
    sfz = peak("gyro_sf_z", 1e-6)
    assert np.all(np.diff(sfz) > 0) and sfz[-1] / sfz[0] == pytest.approx(100.0, rel=0.05)
    # ... the horizontal ones do NOT grow: constant north part W cosL (Kx+Ky)/2 plus decreasing 2 w_r terms
    sfx = peak("gyro_sf_x", 1e-6)
    assert np.ptp(sfx) < 0.01 * sfx.mean()  # flat: rate-independent
    # installation: the paper says it grows with the rate; the linear model says it does not
    for pair in ("xy", "xz", "yx", "yz", "zx", "zy"):
        a = peak(f"gyro_inst_{pair}", 5 * ARCSEC)
        assert a.max() <= a[0] * (1 + 1e-3), pair  # flat or falling, never growing
    # the d_xy Schuler excitation tends to delta sqrt(g R), independent of the rate
    p = rd.EarthParams.at(LAT)
    assert peak("gyro_inst_xy", 5 * ARCSEC)[-1] == pytest.approx(5 * ARCSEC * math.sqrt(p.g * p.R), rel=0.05)


def test_envelope_peak_bounds_the_brute_force_peak_tightly():
    values = rd.term_values(G1)
    window = 24 * 3600.0
    t = np.arange(0.0, window, 0.5)
    for rate in (2.0, 10.0):
        m = rd.combine(rd.term_modes([math.radians(rate)], LAT), values, rd.TERMS)
        v = m.velocity(t)[0]
        exact = np.hypot(v[:, 0], v[:, 1]).max()
        env = m.peak(window)[0]
        assert exact * (1 - 1e-3) <= env <= exact * 1.05


def test_group1_optimum_is_a_true_interior_minimum():
    grid = np.geomspace(rd.RATE_MIN_DPS, rd.RATE_MAX_DPS, 200)
    curve = rd.amplitude_curve(G1, grid, LAT)
    opt = rd.optimal_rate(G1, LAT, curve=curve)
    assert rd.RATE_MIN_DPS * 10 < opt.rate_dps < rd.RATE_MAX_DPS / 10
    assert opt.amplitude_mps <= curve.total.min() + 1e-12
    near = rd.amplitude_curve(G1, [opt.rate_dps / 1.3, opt.rate_dps, opt.rate_dps * 1.3], LAT).total
    assert near[1] < near[0] and near[1] < near[2]
    # bias-driven side on the left, scale-factor-driven on the right
    c = rd.amplitude_curve(G1, [opt.rate_dps / 3, opt.rate_dps * 3], LAT)
    assert c.by_source["accel_bias"][0] > c.by_source["accel_bias"][1]
    assert c.by_source["gyro_scale_factor"][1] > c.by_source["gyro_scale_factor"][0]


def test_500_rate_curve_is_fast_after_the_derivation():
    rd.amplitude_curve(G1, [1.0], LAT)  # derivation + lambdify, cached
    best = math.inf
    for _ in range(2):
        t0 = time.perf_counter()
        rd.amplitude_curve(G1, np.geomspace(0.005, 100, 500), LAT)
        best = min(best, time.perf_counter() - t0)
    # target 2 s on the idle 2-core machine; other engineers' jobs share it, so scale by the load
    import os
    load = max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1))
    assert best <= 2.0 * load, (best, load)


# --------------------------------------------------------------------------- beyond the paper: installation terms
INSTALL = {"lever_arm_x": 0.1, "lever_arm_y": -0.05, "gyro_sf_asym_z": 2e-6, "gyro_bias_x": 1e-8}


@pytest.mark.parametrize("rate_dps", [0.05, 3.0, 30.0])
def test_lever_arm_and_asymmetric_sf_modes_match_the_ode_to_1e9(rate_dps):
    """The ODE builds its input from the s-frame model (centripetal -(w^2 + 2 w W sL) r rotated, K_a |w_z|,
    the spin-up impulse as X(0)); the modes use the Fourier/residue form."""
    t = np.linspace(0.0, 2 * 3600.0, 241)
    X = rd.simulate_linear(math.radians(rate_dps), INSTALL, LAT, t)
    v = modal_velocity(rate_dps, INSTALL, t)
    assert np.max(np.abs(v - X[:, :2])) <= 1e-9 * np.max(np.abs(X[:, :2]))


def test_lever_arm_amplitude_is_the_arm_speed_proportional_to_the_rate():
    """Rigid body: the IMU point circles the axis at w |r_h|; the specific-force error grows as w^2 but
    integrates (1/(i w)) to a velocity proportional to w. Bounds: w r <= peak <= (w + w_s + 2 W) r."""
    imu = load_imu_spec("ideal").replace(lever_arm=np.array([0.08, 0.06, 0.3]))  # |r_h| = 0.1 m
    rates = np.array([1.0, 5.0, 50.0, 100.0])
    c = rd.amplitude_curve(imu, rates, LAT)
    amp = c.by_source["lever_arm"]
    w = np.radians(rates)
    p = rd.EarthParams.at(LAT)
    assert np.all(amp >= w * 0.1 * (1 - 1e-9))
    assert np.all(amp <= (w + p.omega_s + 2 * p.omega) * 0.1)
    assert amp[2] / amp[1] == pytest.approx(10.0, rel=0.03)  # x10 in rate -> x10 (less the w_s r part), not x100
    assert np.allclose(c.total, amp)  # the only source here


def test_asymmetric_z_scale_factor_is_the_symmetric_one_under_constant_rotation():
    k = 3e-6
    sym = load_imu_spec("ideal").replace(gyro_scale_factor=np.array([0.0, 0.0, k]))
    asym = load_imu_spec("ideal").replace(gyro_scale_factor_asym=np.array([0.0, 0.0, k]))
    rates = np.geomspace(0.01, 100, 7)
    a = rd.amplitude_curve(sym, rates, LAT)
    b = rd.amplitude_curve(asym, rates, LAT)
    assert set(b.by_source) == {"gyro_bias", "accel_bias", "gyro_scale_factor", "gyro_installation",
                                "gyro_scale_factor_asym"}
    assert np.allclose(b.by_source["gyro_scale_factor_asym"], a.by_source["gyro_scale_factor"], rtol=1e-12)
    assert "lever_arm" not in a.by_source  # optional groups appear only when the spec has them


@pytest.mark.parametrize("name, turned", [("back-and-forth", 3 * math.pi), ("eight-sequence", 6 * math.pi)])
def test_reversing_asym_drift_times_the_cycle_is_ka_times_the_angle_turned(name, turned):
    from sim_backends.motion import RotationScheme

    k_a = 2e-6
    for rate_dps, accel_dps2, dwell in ((10.0, math.inf, 45.0), (40.0, 2.0, 10.0), (0.5, 5.0, 100.0)):
        scheme = RotationScheme(name, math.radians(rate_dps), math.radians(accel_dps2), dwell)
        _, period = scheme.cycle()
        drift = rd.reversing_asym_drift(k_a, math.radians(rate_dps), math.radians(accel_dps2), dwell,
                                        scheme.moves_rad)[0]
        assert drift * period == pytest.approx(k_a * turned, rel=1e-12)
    # fast moves: the drift levels off at K_a * turned / (n dwell), the dwell-vs-move balance
    fast = rd.reversing_asym_drift(k_a, math.radians(1e4), math.inf, 45.0, RotationScheme(name).moves_rad)[0]
    n = len(RotationScheme(name).moves_rad)
    assert fast == pytest.approx(k_a * turned / (n * 45.0), rel=1e-3)
