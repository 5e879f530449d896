"""The numerical floor of the mechanization, and determinism.

With error-free increments of the exact motion (sim_backends.imu_truth) any
position error is the algorithm's own: coning/sculling truncation, the
trapezoidal position update and rounding. Issue 2 asks for < 1 m in 72 h.
"""
import math

import numpy as np

from nav.imu_spec import load_imu_spec
from sim_backends.motion import RotationScheme
from sim_backends.fast_path import SimulationConfig, simulate


def test_ideal_imu_72h_rotating_at_64_8_dps_stays_below_one_metre():
    cfg = SimulationConfig(load_imu_spec("ideal"), RotationScheme("eight-sequence", math.radians(64.8)),
                           duration_s=72 * 3600.0, imu_rate_hz=200.0)
    r = simulate(cfg)
    assert r.samples == 72 * 3600 * 200
    assert np.max(r.position_error_m) < 1.0
    assert np.max(np.abs(r.attitude_error_enu_rad)) < 1e-8  # 2 milli-arcsec


def test_ideal_imu_with_finite_acceleration_and_a_heading():
    cfg = SimulationConfig(load_imu_spec("ideal"), RotationScheme("back-and-forth", math.radians(20), math.radians(5.6)),
                           duration_s=6 * 3600.0, imu_rate_hz=100.0, heading_rad=math.radians(123.0))
    r = simulate(cfg)
    assert np.max(r.position_error_m) < 0.1


def test_a_seed_gives_the_same_run_and_another_seed_another():
    def go(seed):
        cfg = SimulationConfig(load_imu_spec("harbin-fog"), RotationScheme("eight-sequence", math.radians(7.0)),
                               duration_s=1800.0, imu_rate_hz=200.0, seed=seed)
        return simulate(cfg)
    a, b, c = go(1), go(1), go(2)
    # (equal to rounding: the truth's piece lookup may round differently at a block edge)
    assert np.allclose(a.position_error_north_m, b.position_error_north_m, rtol=0, atol=1e-6)
    assert np.allclose(a.attitude_error_enu_rad, b.attitude_error_enu_rad, rtol=0, atol=1e-12)
    assert not np.array_equal(a.position_error_north_m, c.position_error_north_m)


def test_block_size_does_not_change_the_result():
    # block boundaries carry the full state, previous increments included, and the noise stream
    # is drawn in fixed chunks, so any block partition gives the same run
    def go(block):
        cfg = SimulationConfig(load_imu_spec("harbin-fog"), RotationScheme("eight-sequence", math.radians(7.0)),
                               duration_s=600.0, imu_rate_hz=200.0, block_samples=block)
        return simulate(cfg)
    a, b = go(1 << 16), go(777)
    # (equal to rounding: the truth's piece lookup may round differently at a block edge)
    assert np.allclose(a.position_error_north_m, b.position_error_north_m, rtol=0, atol=1e-6)
    assert np.allclose(a.attitude_error_enu_rad, b.attitude_error_enu_rad, rtol=0, atol=1e-12)
