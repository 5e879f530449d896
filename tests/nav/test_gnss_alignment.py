"""GNSS-velocity-aided alignment (issue 15): on a rolling moored ship and under way.

Expected accuracy. Moored, the ship does not translate, so velocity matching sees no horizontal
specific force and heading is observable only through the Earth rate, as in gyrocompassing:
the bound is the east gyro error over Omega cos L (Titterton & Weston 2004 §10.2.2; Groves 2013
§14.2.3) — ~0.016° for the experiment's FOG at 45.7° N, modulated further by the table, so the
issue's 0.05° holds with room for the GNSS noise. The roll does not hurt velocity matching
(the rocking is in the gyros and in the lever-arm term, both modelled) but wrecks the rate-averaging
coarse phase of the zero-velocity method: over 60 s the mean roll rate (roll(T) - roll(0)) / T is up
to 0.17 rad / 60 s = 3e-3 rad/s, forty times the Earth rate, so its gyrocompass heading is garbage.

Under way on a straight course the same holds (the velocity is known, the specific force is still
vertical): heading is observable through the Earth rate only, and for this FOG that is enough in
10 minutes. A turn adds a horizontal specific force a = V psi' (4.1 m/s x 1 °/s = 0.07 m/s²); then
dv' = f^n x phi puts phi_U directly into the velocity error at a phi_U per second (Groves 2013 §14.2.3:
heading observability under velocity matching grows with horizontal acceleration), which over the 95 s
turn is worth ~ sigma_v sqrt(12 / N) / (a T) ~ 0.1°: it speeds the convergence (tested below) rather
than setting the 10-minute figure.
"""
import dataclasses
import math

import numpy as np
import pytest

from drivers.interfaces import ImuBlock
from nav.alignment import HEADING_SIGMA_UNKNOWN_RAD
from nav.imu_spec import load_imu_spec
from nav.loop import NavLoop, NavLoopConfig
from sim_backends.fast_path import SimulationConfig, simulate
from sim_backends.memory_feed import MemoryFeed
from sim_backends.motion import RotationScheme
from sim_backends.trajectory import Leg, ShipTrajectory, Waves

DEG = math.pi / 180
LAT, LON = 45.7 * DEG, 126.6 * DEG
KNOT = 1852.0 / 3600.0
SCHEME = RotationScheme("eight-sequence", 7 * DEG, 0.7 * DEG)


def ship_cfg(legs, seed, method="gnss-velocity", lever=(0.0, 0.0, 0.0), roll_deg=5.0, pitch_deg=0.0):
    ship = ShipTrajectory(legs=legs, lat_rad=LAT, lon_rad=LON,
                          waves=Waves(roll_amplitude_deg=roll_deg, roll_period_s=8.0, pitch_amplitude_deg=pitch_deg,
                                      pitch_period_s=6.5))
    return SimulationConfig(load_imu_spec("harbin-fog"), SCHEME, duration_s=10.0, imu_rate_hz=200.0, seed=seed,
                            ship=ship, align_s=600.0, align_method=method, antenna_lever_arm_m=lever)


def heading_error_deg(result):
    return result.summary()["alignment"]["heading_error_deg"]


MOORED = (Leg(heading_deg=37.0, speed_mps=0.0, duration_s=3600.0),)
# 8 kn, a 90° starboard turn after 4 min (1 °/s: 96 s with the yaw ramps), then straight
UNDER_WAY = (Leg(heading_deg=30.0, speed_mps=8 * KNOT, duration_s=240.0),
             Leg(heading_deg=120.0, speed_mps=8 * KNOT, duration_s=3600.0))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_moored_rolling_ship_aligns_within_0_05_degrees(seed):
    """5° roll at 8 s, 1° pitch, the antenna 10 m up and 5 m forward (±0.7 m/s of lever-arm velocity)."""
    r = simulate(ship_cfg(MOORED, seed, lever=(0.0, 5.0, 10.0), pitch_deg=1.0))
    a = r.alignment
    err = heading_error_deg(r)
    assert a.method == "gnss-velocity" and a.status == "aligned"
    assert a.gnss_fixes >= 590
    assert abs(err) <= 0.05
    assert abs(err) < 4 * math.degrees(a.heading_sigma_rad)  # the sigma is honest
    assert abs(r.velocity_error_enu_mps[0, :2]).max() < 0.05


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_ship_under_way_with_a_turn_aligns_within_0_1_degrees(seed):
    r = simulate(ship_cfg(UNDER_WAY, seed, lever=(1.0, -3.0, 8.0), roll_deg=3.0))
    a = r.alignment
    err = heading_error_deg(r)
    assert a.status == "aligned"
    assert abs(err) <= 0.1
    assert abs(err) < 4 * math.degrees(a.heading_sigma_rad)
    assert abs(r.velocity_error_enu_mps[0, :2]).max() < 0.05
    assert r.position_error_m[0] < 20.0  # the position followed the fixes


def test_a_turn_makes_heading_observable_sooner():
    """Alignment ending 5 s after the turn (240-335 s): the turn's horizontal specific force has
    shrunk the heading sigma well below what the Earth rate alone gives by then."""
    straight = (Leg(heading_deg=30.0, speed_mps=8 * KNOT, duration_s=3600.0),)
    turn = simulate(dataclasses.replace(ship_cfg(UNDER_WAY, 1, roll_deg=3.0), align_s=340.0)).alignment
    no_turn = simulate(dataclasses.replace(ship_cfg(straight, 1, roll_deg=3.0), align_s=340.0)).alignment
    assert turn.heading_sigma_rad < 0.75 * no_turn.heading_sigma_rad


def test_zero_velocity_alignment_on_the_rolling_deck_is_much_worse():
    """The same moored rolling, pitching ship: the zero-velocity method's rate-averaging coarse heading is
    off by degrees (its 60 s ends at 9.2 pitch periods: a mean pitch rate of 1° x 0.99 / 60 s, four times
    the Earth rate) and its 1° fine filter cannot recover it in 10 minutes; velocity matching gets 0.05°."""
    zv = simulate(ship_cfg(MOORED, 1, method="zero-velocity", pitch_deg=1.0))
    gv = simulate(ship_cfg(MOORED, 1, lever=(0.0, 5.0, 10.0), pitch_deg=1.0))
    assert abs(heading_error_deg(gv)) <= 0.05
    assert abs(heading_error_deg(zv)) > 10 * max(abs(heading_error_deg(gv)), 0.05)


def test_zero_velocity_alignment_under_way_is_refused_and_gnss_velocity_accepted():
    with pytest.raises(ValueError, match="moored base"):
        ship_cfg(UNDER_WAY, 1, method="zero-velocity")
    with pytest.raises(ValueError, match="align-method"):
        ship_cfg(UNDER_WAY, 1, method="gps")
    with pytest.raises(ValueError, match="align_method"):
        NavLoopConfig(LAT, LON, align_method="doppler")
    with pytest.raises(ValueError, match="antenna-lever-arm"):
        ship_cfg(UNDER_WAY, 1, lever=(0.0, math.nan, 1.0))
    ship_cfg(UNDER_WAY, 1)  # accepted


def _stationary(align_s=600.0, heading_deg=30.0, seed=4):
    return SimulationConfig(load_imu_spec("harbin-fog"), SCHEME, duration_s=30.0, imu_rate_hz=200.0,
                            heading_rad=heading_deg * DEG, seed=seed, align_s=align_s)


def _run(loop, feed, with_gps=True):
    sols = []
    loop.subscribe(sols.extend)
    for blk in feed:
        loop.on_table(blk.table)
        loop.on_imu(blk.imu)
        if with_gps:
            loop.on_gps(blk.gps)
    return sols


def test_nav_loop_aligns_on_gps_fixes():
    """NavLoop hands its fixes (on the IMU clock) to the aligner; a moored bench with a GPS aligns as well
    as the zero-velocity filter would."""
    cfg = _stationary()
    loop = NavLoop(NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_method="gnss-velocity"))
    sols = _run(loop, MemoryFeed(cfg))
    a = loop.alignment
    assert a.status == "aligned" and a.gnss_fixes >= 590
    assert abs((math.degrees(a.heading_rad) - 30.0 + 180.0) % 360.0 - 180.0) < 0.05
    assert sols and sols[0].time_s == pytest.approx(600.1, abs=1e-6)
    assert any(e.kind == "alignment" and e.message == "alignment complete" for e in loop.events)
    # the fast path's own receiver (noisy, 1 Hz) on the same still bench
    fast = simulate(dataclasses.replace(cfg, align_method="gnss-velocity"))
    assert fast.alignment.status == "aligned" and abs(heading_error_deg(fast)) < 0.05


def test_alignment_without_fixes_fails_clearly_and_navigation_goes_on():
    cfg = _stationary(align_s=120.0)
    loop = NavLoop(NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=120.0, coarse_align_s=30.0,
                                 align_method="gnss-velocity"))
    sols = _run(loop, MemoryFeed(cfg), with_gps=False)
    a = loop.alignment
    assert a.status == "failed" and not a.ok and a.gnss_fixes == 0
    assert a.heading_sigma_rad == pytest.approx(HEADING_SIGMA_UNKNOWN_RAD)
    assert sols  # navigates (on a heading it says it does not know)
    ev = [e for e in loop.events if e.kind == "alignment"]
    assert len(ev) == 1 and "failed" in ev[0].message and ev[0].data["status"] == "failed"


def test_fixes_lost_after_the_coarse_phase_leave_the_alignment_not_converged():
    """Fixes only in the first 45 s: the coarse heading stands, the filter never refines it."""
    cfg = _stationary(align_s=300.0)
    loop = NavLoop(NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=300.0, coarse_align_s=40.0,
                                 align_method="gnss-velocity"))
    sols = []
    loop.subscribe(sols.extend)
    for blk in MemoryFeed(cfg):
        loop.on_table(blk.table)
        loop.on_imu(blk.imu)
        loop.on_gps([f for f in blk.gps if f.time_s <= 45.0])
    a = loop.alignment
    assert a.status == "not converged"
    assert math.degrees(a.heading_sigma_rad) > 0.5
    assert sols
