"""Free-inertial error responses of the full nonlinear fast path against the
closed-form solutions of the linearised INS error equations.

Reference: Titterton & Weston, "Strapdown Inertial Navigation Technology",
2nd ed., §12.3 (error equations, Schuler and Earth-rate loops); Groves 2nd ed.
§14.2. At the equator the Foucault coupling (Omega sin L) vanishes and each
channel has an exact closed form (phi = attitude error, R = radius of the
channel, w_s^2 = g/R, Omega = Earth rate):

  east accel bias d_E:  dx_E(t) = d_E / w_s^2 (1 - cos w_s t)
  north gyro bias e_N:  dx_E(t) = R e_N (t - sin(w_s t) / w_s)
  east gyro bias  e_E:  dx_N(t) = -R e_E/Omega * w_s^2/(w_s^2 - Omega^2) (sin Omega t - Omega/w_s sin w_s t)

derived in docs/physics.md from dv_E' = -g phi_N + d_E, phi_N' = dv_E/R - e_N,
dv_N' = g phi_E, phi_E' = -Omega phi_U - dv_N/R - e_E, phi_U' = Omega (phi_E + dL).
"""
import math

import numpy as np
import pytest

from nav import earth
from nav.imu_spec import imu_errors_from_dict
from sim_backends.motion import RotationScheme
from sim_backends.fast_path import SimulationConfig, simulate

DPH = math.radians(1) / 3600
UG = 9.80665e-6
NO_ROTATION = RotationScheme("none", 0.0)


def run(doc, hours, lat_deg=0.0, scheme=NO_ROTATION, rate_hz=100.0, output_rate_hz=1.0 / 30):
    cfg = SimulationConfig(imu=imu_errors_from_dict(doc), scheme=scheme, duration_s=hours * 3600.0,
                           imu_rate_hz=rate_hz, lat_rad=math.radians(lat_deg), lon_rad=0.0,
                           output_rate_hz=output_rate_hz)
    return simulate(cfg)


def assert_curve_close(actual, expected, rel=0.02):
    """Agreement within rel of the response's peak, at every output time."""
    scale = np.max(np.abs(expected))
    assert np.max(np.abs(actual - expected)) <= rel * scale, np.max(np.abs(actual - expected)) / scale


def test_east_accelerometer_bias_gives_the_schuler_oscillation():
    bias = 100.0  # µg, on s-x = east
    r = run({"accel": {"bias_ug": [bias, 0, 0]}}, hours=6)
    g = earth.gravity(0.0, 0.0)
    ws = math.sqrt(g / earth.A)  # east channel radius at the equator: R_N = a
    expected = bias * UG / ws**2 * (1 - np.cos(ws * r.t_s))
    assert_curve_close(r.position_error_east_m, expected)
    assert np.max(np.abs(r.position_error_north_m)) < 0.01 * np.max(expected)
    # the tilt that balances the bias oscillates about d_E / g: phi_N = d_E/g (1 - cos w_s t) (T&W §12.3.3);
    # our attitude error is C_nav = (I + [a x]) C_true, the textbook's phi = -a
    assert_curve_close(-r.attitude_error_enu_rad[:, 1], bias * UG / g * (1 - np.cos(ws * r.t_s)))


def test_schuler_period_is_84_4_minutes_within_half_a_percent():
    r = run({"accel": {"bias_ug": [100.0, 0, 0]}}, hours=8, output_rate_hz=1.0)
    v = r.velocity_error_enu_mps[:, 0]  # d_E/w_s sin(w_s t): zero every half period
    sign_change = np.nonzero(np.diff(np.sign(v)) != 0)[0]
    t0 = r.t_s[sign_change] - v[sign_change] * (r.t_s[sign_change + 1] - r.t_s[sign_change]) / (
        v[sign_change + 1] - v[sign_change])
    period_min = 2 * np.mean(np.diff(t0)) / 60
    assert period_min == pytest.approx(84.4, rel=0.005)
    # and it is the textbook 2 pi sqrt(R/g) of this channel
    assert period_min * 60 == pytest.approx(2 * math.pi * math.sqrt(earth.A / earth.gravity(0.0, 0.0)), rel=1e-3)


def test_north_gyro_bias_gives_a_ramp_with_schuler_ripple():
    eps = 0.01 * DPH  # on s-y = north
    r = run({"gyro": {"bias_dph": [0, 0.01, 0]}}, hours=6)
    R = earth.A
    ws = math.sqrt(earth.gravity(0.0, 0.0) / R)
    expected = R * eps * (r.t_s - np.sin(ws * r.t_s) / ws)
    assert_curve_close(r.position_error_east_m, expected)


def test_east_gyro_bias_gives_the_24_hour_oscillation():
    eps = 0.01 * DPH  # on s-x = east
    r = run({"gyro": {"bias_dph": [0.01, 0, 0]}}, hours=30)
    R = earth.radii(0.0)[0]  # north channel: meridian radius
    W = earth.OMEGA_IE
    ws = math.sqrt(earth.gravity(0.0, 0.0) / R)
    t = r.t_s
    expected = -R * eps / W * ws**2 / (ws**2 - W**2) * (np.sin(W * t) - W / ws * np.sin(ws * t))
    assert_curve_close(r.position_error_north_m, expected)
    # the oscillation's period is the sidereal day: first return to zero after half of it
    crossing = t[np.nonzero(np.diff(np.sign(r.position_error_north_m[t > 3600])) != 0)[0][0] + np.sum(t <= 3600)]
    assert crossing / 3600 == pytest.approx(0.5 * 2 * math.pi / W / 3600, rel=0.02)


def test_rotation_modulates_horizontal_biases():
    # horizontal gyro and accelerometer biases only (z axis untouched): paper eqs. (2)-(3)
    doc = {"gyro": {"bias_dph": [0.01, 0.01, 0]}, "accel": {"bias_ug": [100, 100, 0]}}
    still = run(doc, hours=72, lat_deg=45.7)
    turning = run(doc, hours=72, lat_deg=45.7, scheme=RotationScheme("eight-sequence", math.radians(10.0)))
    assert np.max(turning.position_error_m) * 10 <= np.max(still.position_error_m)


def test_back_and_forth_cancels_the_symmetric_scale_factor():
    # heading error from the z scale factor is K * (net angle turned): unbounded one way, cancelled back and forth
    doc = {"gyro": {"scale_factor_ppm": [0, 0, 10]}}
    rate = math.radians(10.0)
    one_way = run(doc, hours=4, lat_deg=45.7, scheme=RotationScheme("continuous", rate), output_rate_hz=1 / 60)
    back = run(doc, hours=4, lat_deg=45.7, scheme=RotationScheme("back-and-forth", rate), output_rate_hz=1 / 60)
    # over the first 10 minutes the heading error is -K w t (counter-clockwise over-read); later the
    # Earth-rate (gyrocompass) coupling of heading and tilt bends it
    assert one_way.heading_error_rad[9] == pytest.approx(-10e-6 * rate * 600.0, rel=0.01)
    assert abs(one_way.heading_error_rad[-1]) >= 10 * np.max(np.abs(back.heading_error_rad))
