"""The navigation loop through drivers and emulators (virtual bench, lockstep) against the fast path.

Issue 4's consistency check: same seed, IMU spec, scheme and duration (2 h);
final position errors within 1 % or 1 m. They share only the physics modules
(truth increments, error model, strapdown kernel); everything between —
table emulator and its CAN protocol, the FOG frame codec over a pty, the NMEA
GPS, the drivers, the scheme executor, the nav loop's bookkeeping — is what
is being checked.
"""
import math

import numpy as np
import pytest

from bench.rig.virtual import VirtualBench
from bench.run.scheme_executor import run_scheme
from nav import earth, strapdown
from nav.loop import NavLoopConfig
from nav.imu_spec import load_imu_spec
from sim_backends.motion import RotationScheme
from sim_backends.fast_path import SimulationConfig, simulate
from sim_backends.world import WorldConfig

LAT, LON = math.radians(45.7), math.radians(126.6)
SCHEME = RotationScheme("eight-sequence", math.radians(7.0), math.radians(0.7), 45.0)


def bench_run(spec, duration_s, seed, align_s=0.0, heading_deg=0.0):
    bench = VirtualBench(WorldConfig(load_imu_spec(spec), LAT, LON, heading_rad=math.radians(heading_deg), seed=seed),
                         NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=align_s, output_rate_hz=1.0))
    if not align_s:  # the fast path's start: the true state, table at 0
        bench.nav.start_from(strapdown.new_state([1.0, 0.0, 0.0, 0.0], (0.0, 0.0, 0.0), LAT, LON, 0.0), 0.0)
    try:
        run_scheme(bench, SCHEME, duration_s)
        return bench.solutions, bench.nav, bench.counters()
    finally:
        bench.close()


def truth_error_m(solution):
    north, east = earth.position_error_ne_m(solution.lat_rad, solution.lon_rad, LAT, LON)
    return math.hypot(north, east)


def test_loop_through_drivers_agrees_with_the_fast_path_over_2_hours():
    solutions, nav, counters = bench_run("harbin-fog", 7200.0, seed=5)
    fast = simulate(SimulationConfig(load_imu_spec("harbin-fog"), SCHEME, 7200.0, imu_rate_hz=200.0, seed=5))
    assert solutions[-1].time_s == pytest.approx(7200.0)
    ours, theirs = truth_error_m(solutions[-1]), fast.position_error_m[-1]
    assert abs(ours - theirs) <= max(0.01 * theirs, 1.0), (ours, theirs)
    assert theirs > 50.0  # a real error to agree on, not two zeros
    assert counters.imu["crc_errors"] == counters.imu["sequence_gaps"] == 0
    # the leg's sequence homes first: the table is at 0° already, so that is one confirmation (< 1 s)
    assert 7200 * 200 <= nav.stats.samples <= 7201 * 200


def test_heading_after_ten_minutes_of_alignment_on_the_virtual_bench():
    solutions, nav, _ = bench_run("harbin-fog", 660.0, seed=2, align_s=600.0, heading_deg=123.0)
    error = (math.degrees(nav.alignment.heading_rad) - 123.0 + 180.0) % 360.0 - 180.0
    assert abs(error) < 0.05
    # the ship heading reported while the table keeps turning
    assert all(abs((math.degrees(s.heading_rad) - 123.0 + 180.0) % 360.0 - 180.0) < 0.06 for s in solutions)


def test_two_runs_with_a_seed_are_bit_identical():
    a, _, _ = bench_run("harbin-fog", 300.0, seed=9)
    b, _, _ = bench_run("harbin-fog", 300.0, seed=9)
    assert len(a) == len(b) > 0
    # repr prints every float exactly (shortest round trip) and NaN equal to NaN
    assert [repr(s) for s in a] == [repr(s) for s in b]


def test_a_scheme_without_moves_holds_for_the_whole_run_whatever_its_dwell():
    # characterization's static steps: no moves; a dwell ending a hair before the run's end used to
    # look up moves[i % 0] (ZeroDivisionError)
    from bench.run.scheme_executor import SchemeExecutor

    bench = VirtualBench(WorldConfig(load_imu_spec("ideal"), LAT, LON, seed=1),
                         NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=0.0, output_rate_hz=1.0))
    try:
        bench.table.enable()
        executor = SchemeExecutor(bench.table, bench.clock, (), math.radians(10.0), math.radians(5.0),
                                  dwell_s=20.0 - 1e-10)
        executor.run(bench.clock.now() + 20.0)
        assert bench.clock.now() >= 20.0 - 1e-9 and executor.moves_done == 0
        assert abs(bench.table.status().angle_rad) < 1e-9
    finally:
        bench.close()
