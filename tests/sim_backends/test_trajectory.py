"""Ship mode of the truth world: the legs are sailed as specified, and the
increments are consistent with the trajectory (an error-free IMU navigates it)."""
import math

import numpy as np
import pytest

from nav import earth
from nav.imu_spec import load_imu_spec
from sim_backends.motion import RotationScheme, angle_rate_at
from sim_backends.fast_path import SimulationConfig, simulate
from sim_backends.trajectory import Leg, ShipTrajectory, Waves

LAT, LON = math.radians(45.7), math.radians(126.6)


def test_legs_are_sailed_with_smooth_turns():
    ship = ShipTrajectory(legs=(Leg(0, 5, 600), Leg(90, 8, 600), Leg(270, 3, 600)), lat_rad=LAT, lon_rad=LON,
                          turn_rate_dps=2.0, yaw_accel_dps2=0.5, speed_accel_mps2=0.1)
    heading, speed = ship.profiles()
    psi, psi_d = angle_rate_at(heading, np.array([300.0, 1150.0, 1750.0]))
    assert np.degrees(psi) == pytest.approx([0.0, 90.0, 270.0], abs=1e-9)
    t = np.arange(0.0, 1800.0, 0.01)
    _, rate = angle_rate_at(heading, t)
    assert np.max(np.abs(rate)) == pytest.approx(math.radians(2.0), rel=1e-9)  # the turn-rate limit
    i = np.searchsorted(speed[:, 0], [300.0, 1150.0, 1750.0], side="right") - 1
    v = speed[i, 1] + speed[i, 2] * (np.array([300.0, 1150.0, 1750.0]) - speed[i, 0])
    assert v == pytest.approx([5.0, 8.0, 3.0])


def test_a_northbound_leg_moves_the_truth_by_speed_times_time():
    ship = ShipTrajectory(legs=(Leg(0, 10, 3600),), lat_rad=LAT, lon_rad=LON)
    cfg = SimulationConfig(load_imu_spec("ideal"), RotationScheme("none", 0.0), 3600.0, imu_rate_hz=100.0, ship=ship)
    r = simulate(cfg)
    # meridian arc length from the start: integral of R_M dL (trapezoid over the 1 s output grid)
    lat = np.concatenate([[LAT], r.truth_lat_rad])
    r_m = np.array([earth.radii(x)[0] for x in lat])
    arc = np.sum(0.5 * (r_m[1:] + r_m[:-1]) * np.diff(lat))
    assert arc == pytest.approx(10.0 * 3600.0, abs=0.01)
    assert r.truth_lon_rad[-1] == pytest.approx(LON, abs=1e-12)
    assert np.max(r.position_error_m) < 0.05


@pytest.mark.parametrize("scheme", [RotationScheme("eight-sequence", math.radians(20), math.radians(5.6)),
                                    RotationScheme("continuous", math.radians(10))])
def test_ideal_imu_on_a_manoeuvring_rolling_ship_navigates_to_centimetres(scheme):
    ship = ShipTrajectory(legs=(Leg(30, 5, 1800), Leg(120, 8, 1800), Leg(300, 3, 3600)), lat_rad=LAT, lon_rad=LON,
                          waves=Waves(roll_amplitude_deg=5, pitch_amplitude_deg=2, heave_amplitude_m=0.5))
    cfg = SimulationConfig(load_imu_spec("ideal"), scheme, 7200.0, imu_rate_hz=200.0, ship=ship)
    r = simulate(cfg)
    assert np.max(r.position_error_m) < 0.5
    # attitude to better than 0.01 arcsec despite 5° roll, turns and table moves
    assert np.max(np.abs(r.attitude_error_enu_rad)) < 5e-8
    # the held vertical channel ignores heave (0.5 m at 8 s): its Coriolis leakage stays below 1 mm/s
    assert np.max(np.abs(r.velocity_error_enu_mps[:, :2])) < 1e-3


def test_bad_legs_name_the_field():
    with pytest.raises(ValueError, match=r"legs\[1\].duration_s"):
        ShipTrajectory(legs=(Leg(0, 5, 10), Leg(0, 5, 0)), lat_rad=LAT, lon_rad=LON)
