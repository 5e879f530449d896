"""Rate-dependent error sources the paper's model leaves out: lever arm (size effect), asymmetric
gyro scale factor, table angle (encoder) error and IMU/table time misalignment.

References: Titterton & Weston, Strapdown Inertial Navigation Technology (2004) §3.4 and §11.2.3
(the acceleration of a point fixed in a rotating body: omega x (omega x r) + omega_dot x r);
Savage, Strapdown Analytics §6.1.1 (accelerometer size effect).
"""
import math

import numpy as np
import pytest

from nav import earth
from nav.imu_spec import SpecError, imu_errors_from_dict
from sim_backends.imu_truth import StationaryBase
from sim_backends.motion import RotationScheme, angle_rate_at
from sim_backends.fast_path import SimulationConfig, simulate

DEG = math.pi / 180
ARCSEC = DEG / 3600
LAT = math.radians(45.7)


def _gauss(fun, a, b, n=16):
    x, w = np.polynomial.legendre.leggauss(n)
    half, mid = 0.5 * (b - a), 0.5 * (a + b)
    return half * sum(wi * fun(mid + half * xi) for xi, wi in zip(x, w))


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _c_n_e(lat, lon):
    """Columns E, N, U of the local ENU frame in Earth-fixed coordinates."""
    sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    return np.array([[-so, -sl * co, cl * co], [co, -sl * so, cl * so], [0.0, cl, sl]])


def test_lever_arm_matches_the_second_derivative_of_the_inertial_position():
    """Independent of the closed form: f_r^s = C_i_s d2/dt2 (C_s_i(t) r), by central differences and Gauss quadrature.

    C_s_i(t) = Rz(Omega t) C_n_e C_b_n Rz(theta(t)); the base's own acceleration is already in f^b, so the
    extra specific force of the offset point is the second derivative of the rotated lever arm.
    """
    lat, lon = LAT, math.radians(126.6)
    r = np.array([0.12, -0.07, 0.05])
    base = StationaryBase(lat, lon, 0.0, math.radians(30.0), math.radians(2.0), math.radians(-3.0), lever_arm_m=r)
    plain = StationaryBase(lat, lon, 0.0, math.radians(30.0), math.radians(2.0), math.radians(-3.0))
    scheme = RotationScheme("eight-sequence", 40 * DEG, 20 * DEG, 45.0037)  # move start inside a sample
    seg = scheme.segments(0.0, 200.0)
    C_n_e = _c_n_e(lat, lon)

    def c_s_i(t, piece):
        # theta from one piece's polynomial, so the difference stencil never straddles a rate kink
        p = seg[piece]
        tau = t - p[0]
        theta = p[1] + p[2] * tau + 0.5 * p[3] * tau * tau
        return _rz(earth.OMEGA_IE * t) @ C_n_e @ base.C_b_n @ _rz(theta)

    h = 2e-3

    def f_lever(t, i):
        piece = int(np.searchsorted(seg[:, 0], t, side="right") - 1)

        def d2(step):
            return (c_s_i(t + step, piece) @ r - 2.0 * c_s_i(t, piece) @ r + c_s_i(t - step, piece) @ r) / (step * step)

        acc = (4.0 * d2(h / 2) - d2(h)) / 3.0  # Richardson: O(h^4)
        return (c_s_i(t, piece).T @ acc)[i]

    dt = 0.01
    k0 = int(45.0 / dt) - 2  # straddles the start of the first move (acceleration), then into it
    dtheta, dv = base.increments(seg, k0, dt, 700)
    _, dv0 = plain.increments(seg, k0, dt, 700)
    extra = dv - dv0
    breaks = list(seg[:, 0])
    for i in (1, 2, 3, 100, 350, 699):  # rest, the step into the ramp, ramp, cruise
        ta, tb = (k0 + i) * dt, (k0 + i + 1) * dt
        # the integrand is smooth inside each piece: split at the breaks, 16-point Gauss-Legendre on each
        edges = [ta, *[p for p in breaks if ta < p < tb], tb]
        ref = [sum(_gauss(lambda t: f_lever(t, j), a, b) for a, b in zip(edges[:-1], edges[1:])) for j in range(3)]
        # left out by the model: u x (u x r) ~ Omega^2 |r| = 8e-10 m/s^2 -> 1e-11 m/s per sample
        assert np.allclose(extra[i], ref, rtol=0, atol=2e-11), (i, extra[i] - ref)


def test_constant_rate_about_z_gives_minus_omega_squared_r():
    """omega x (omega x r) for omega = w z, r = [0.1, 0, 0]: -w^2 r along x (plus the 2 w Omega sinL r cross term)."""
    w = 30 * DEG
    r = 0.1
    base = StationaryBase(LAT, 0.0, lever_arm_m=[r, 0.0, 0.0])
    plain = StationaryBase(LAT, 0.0)
    scheme = RotationScheme("continuous", w, math.inf, 45.0)
    dt = 0.005
    dv = base.increments(scheme.segments(0, 20), 0, dt, 2000)[1] - plain.increments(scheme.segments(0, 20), 0, dt, 2000)[1]
    f = dv[1:] / dt  # sample 0 holds the spin-up impulse w r (next test)
    omega_z = earth.OMEGA_IE * math.sin(LAT)
    assert np.allclose(f[:, 0], -w * w * r - 2 * w * omega_z * r, rtol=1e-12, atol=1e-13)
    assert np.allclose(f[:, 1], 0.0, atol=1e-13)
    # z: 2 w (u.r), u the Earth rate turning in s: 2 w Omega cosL r cos(theta) on average over a sample
    th_mid = w * (np.arange(1, 2000) + 0.5) * dt
    assert np.allclose(f[:, 2], 2 * w * earth.OMEGA_IE * math.cos(LAT) * r * np.sin(th_mid), rtol=1e-6, atol=1e-13)
    assert abs(f[0, 0] + w * w * r) < 3 * w * omega_z * r  # the dominant term is the centripetal one


def test_a_rate_step_gives_the_tangential_impulse_w_r():
    """Instantaneous moves: int theta'' dt over the step is the rate jump, so the arm gains w r at once
    (tangential, +y for r along +x and a positive step) and loses it at the stop."""
    w, r = 20 * DEG, 0.1
    scheme = RotationScheme("eight-sequence", w, math.inf, 10.0025)
    seg = scheme.segments(0, 40)
    dt = 0.005
    for split in (1, 7, 4000):  # block boundaries must not change the result
        base = StationaryBase(LAT, 0.0, lever_arm_m=[r, 0.0, 0.0])
        plain = StationaryBase(LAT, 0.0)
        parts = [base.increments(seg, k, dt, min(split, 4000 - k))[1] - plain.increments(seg, k, dt, min(split, 4000 - k))[1]
                 for k in range(0, 4000, split)]
        extra = np.vstack(parts)
        k_step = int(10.0025 / dt)  # the sample holding the start of the first move (+180 deg)
        t_stop = 10.0025 + math.pi / w
        k_stop = int(t_stop / dt)
        assert extra[k_step, 1] == pytest.approx(w * r, rel=1e-3)
        assert extra[k_stop, 1] == pytest.approx(-w * r, rel=1e-3)  # the stop takes it back (s frame: still along y)
        assert abs(extra[:k_step, 1]).max() < 1e-15
        if split == 1:
            first = extra
        else:
            assert np.array_equal(extra, first)


def _ideal_with(extra: dict, name="test") -> object:
    return imu_errors_from_dict(extra, name=name)


def test_lever_arm_velocity_error_is_the_arm_s_speed_and_does_not_accumulate():
    """Rigid-body kinematics: the navigated point moves on a circle, velocity w r, position within |r| of the axis.

    The paper's 'velocity error' of an uncompensated lever arm is therefore w |r_h| (proportional to w),
    not a drift: the specific force error is w^2 r, but it integrates to the point's tangential velocity.
    """
    r = 0.1
    imu = _ideal_with({"mounting": {"lever_arm_m": [r, 0.0, 0.0]}})
    for rate_dps in (10.0, 40.0):
        w = rate_dps * DEG
        cfg = SimulationConfig(imu=imu, scheme=RotationScheme("continuous", w, 20 * DEG, 45.0), duration_s=600.0,
                               output_rate_hz=10.0, lat_rad=LAT)
        res = simulate(cfg)
        vh = np.hypot(res.velocity_error_enu_mps[:, 0], res.velocity_error_enu_mps[:, 1])
        assert np.median(vh) == pytest.approx(w * r, rel=2e-3)
        # the point circles the axis: position within 2|r| of the start, plus the Schuler response to
        # that offset (the nav's level frame follows the point: tilt ~ 2r/R, velocity ~ 2r w_s)
        assert res.position_error_m.max() < 2.0 * r * 1.02


def test_lever_arm_in_a_reversing_scheme_only_acts_during_moves():
    r = 0.2
    imu = _ideal_with({"mounting": {"lever_arm_m": [0.0, r, 0.0]}})
    w, a = 20 * DEG, 10 * DEG
    scheme = RotationScheme("eight-sequence", w, a, 30.0)
    res = simulate(SimulationConfig(imu=imu, scheme=scheme, duration_s=400.0, output_rate_hz=20.0, lat_rad=LAT))
    vh = np.hypot(res.velocity_error_enu_mps[:, 0], res.velocity_error_enu_mps[:, 1])
    _, rate = angle_rate_at(scheme.segments(0, 400), res.t_s)
    moving = np.abs(rate) > 1e-9
    # what is left after a move is the Schuler response to the arm's position offset (<= 2r):
    # velocity <= 2 r w_s (w_s = sqrt(g/R) = 1.24e-3 rad/s)
    schuler = 2 * r * 1.24e-3
    assert vh[moving].max() == pytest.approx(w * r, abs=schuler)  # the cruise speed of the arm
    assert np.allclose(vh[moving], np.abs(rate[moving]) * r, rtol=0, atol=schuler)
    assert vh[~moving].max() < schuler  # at rest the arm is at rest
    assert vh[~moving].max() < 0.05 * w * r


def test_asymmetric_scale_factor_does_not_cancel_in_back_and_forth():
    """dtheta~ = (1 + K + K_a sign(dtheta)) dtheta: over a +270/-270 cycle the K part integrates to
    K * 0, the asymmetric part to K_a * sum|dtheta| = K_a * 3 pi about up -> heading error -K_a * 3 pi
    (heading is clockwise) per cycle, a ramp of K_a * 3 pi / T_cycle."""
    w = 10 * DEG
    dwell = 20.0
    scheme = RotationScheme("back-and-forth", w, math.inf, dwell)
    _, period = scheme.cycle()
    k_sym, k_asym = 5e-6, 2e-6
    sym = _ideal_with({"gyro": {"scale_factor_ppm": [0, 0, k_sym * 1e6]}})
    both = _ideal_with({"gyro": {"scale_factor_ppm": [0, 0, k_sym * 1e6], "scale_factor_asym_ppm": [0, 0, k_asym * 1e6]}})
    out = {}
    for name, imu in (("sym", sym), ("both", both)):
        res = simulate(SimulationConfig(imu=imu, scheme=scheme, duration_s=2 * period, output_rate_hz=10.0, lat_rad=LAT))
        i1 = int(np.argmin(np.abs(res.t_s - period)))
        i2 = int(np.argmin(np.abs(res.t_s - 2 * period)))
        out[name] = res.heading_error_rad[[i1, i2]]
    # the z gyro also senses Omega sinL > 0 all the time: K sees its integral Omega sinL T; K_a sees
    # Omega sinL T_dwell (the +-w moves last equally long and their Earth parts cancel in |dtheta|)
    omega_z = earth.OMEGA_IE * math.sin(LAT)
    t_dwell = 6 * dwell
    sym_per_cycle = k_sym * omega_z * period
    assert out["sym"] == pytest.approx([-sym_per_cycle, -2 * sym_per_cycle], rel=0.05)  # the table part cancels
    per_cycle = k_asym * (3 * math.pi + omega_z * t_dwell) + sym_per_cycle
    assert out["both"][0] == pytest.approx(-per_cycle, rel=2e-3)
    assert out["both"][1] == pytest.approx(-2 * per_cycle, rel=2e-3)  # it accumulates


def test_table_time_lag_biases_the_ship_heading_by_rate_times_lag_and_nothing_else():
    """theta_rep(t) = theta(t - dt): C_b_n = C_s_n Rz(theta_rep)^T turns the ship heading by -(theta - theta_rep)
    = -w dt while the table turns at w; the sensor-frame navigation is untouched (same numbers bit for bit)."""
    w, lag_ms = 20 * DEG, 8.0
    scheme = RotationScheme("continuous", w, math.inf, 45.0)
    plain = _ideal_with({})
    lagged = _ideal_with({"table": {"time_offset_ms": lag_ms}})
    a = simulate(SimulationConfig(imu=plain, scheme=scheme, duration_s=120.0, output_rate_hz=5.0, lat_rad=LAT))
    b = simulate(SimulationConfig(imu=lagged, scheme=scheme, duration_s=120.0, output_rate_hz=5.0, lat_rad=LAT))
    assert np.array_equal(a.position_error_m, b.position_error_m)
    assert np.array_equal(a.attitude_error_enu_rad, b.attitude_error_enu_rad)
    late = b.t_s > 1.0
    expected = -w * lag_ms * 1e-3 + a.ship_heading_error_rad[late]
    assert np.allclose(b.ship_heading_error_rad[late], expected, rtol=0, atol=1e-9)
    assert np.abs(a.ship_heading_error_rad).max() < 1e-7  # ideal: ship heading = the sensor-frame heading


def test_encoder_offset_and_cyclic_error_appear_in_the_ship_heading():
    scheme = RotationScheme("eight-sequence", 20 * DEG, math.inf, 10.0)
    imu = _ideal_with({"table": {"angle_offset_arcsec": 2.5, "angle_cyclic_arcsec": 3.0}})
    res = simulate(SimulationConfig(imu=imu, scheme=scheme, duration_s=120.0, output_rate_hz=10.0, lat_rad=LAT))
    theta = res.table_angle_rad
    expected = 2.5 * ARCSEC + 3.0 * ARCSEC * np.sin(theta)
    assert np.allclose(res.ship_heading_error_rad, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("doc, field", [
    ({"mounting": {"lever_arm_m": 0.1}}, "mounting.lever_arm_m"),
    ({"mounting": {"lever_arm_m": [0.1, 0.0]}}, "mounting.lever_arm_m"),
    ({"mounting": {"lever_arm_m": [50.0, 0.0, 0.0]}}, "mounting.lever_arm_m"),
    ({"mounting": {"lever_arm": [0.1, 0.0, 0.0]}}, "mounting.lever_arm"),
    ({"table": {"time_offset_ms": "late"}}, "table.time_offset_ms"),
    ({"table": {"time_offset_ms": 5000}}, "table.time_offset_ms"),
    ({"table": {"angle_offset_arcsec": math.inf}}, "table.angle_offset_arcsec"),
    ({"table": {"encoder": 1}}, "table.encoder"),
])
def test_bad_installation_fields_are_named(doc, field):
    with pytest.raises(SpecError) as info:
        imu_errors_from_dict(doc)
    assert str(info.value).startswith(field + ":")
