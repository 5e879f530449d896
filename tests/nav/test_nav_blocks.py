"""NavLoop.on_imu_blocks (many blocks in one call) against its definition: on_table_columns, on_imu, on_gps
block by block. The reference is the per-block path itself, not numbers copied from either: every solution
column, status, event and counter and the final state must agree bit for bit, on a leg with what makes the
per-block path branch (alignment ending inside a block, short and long IMU gaps, an empty block, table
silences long enough to extrapolate and to go stale, a GPS outage, an invalid fix, a GNSS heading, output
rows straddling blocks), zero-velocity and GNSS-velocity aligned."""
import dataclasses
import math

import numpy as np
import pytest

from drivers.interfaces import IMU_SAMPLE_DTYPE, FixQuality, ImuBlock
from nav.imu_spec import load_imu_spec
from nav.loop import SOLUTION_COLUMNS, NavLoop, NavLoopConfig
from nav.solution import NavStatus
from sim_backends.fast_path import SimulationConfig
from sim_backends.memory_feed import MemoryFeed
from sim_backends.motion import RotationScheme

DEG = math.pi / 180
LAT, LON = 45.7 * DEG, 126.6 * DEG
ALIGN_S, NAV_S = 40.0, 120.0


def _leg():
    """(samples, bounds, statuses (3, m), status ends, fixes, fix ends) of a short leg with faults."""
    cfg = SimulationConfig(load_imu_spec("harbin-fog"), RotationScheme("eight-sequence", 7 * DEG, 0.7 * DEG),
                           duration_s=NAV_S, imu_rate_hz=200.0, heading_rad=30 * DEG, seed=3, align_s=61.0)
    parts, sizes, statuses, status_ends, fixes, fix_ends = [], [], [], [], [], []
    for i, blk in enumerate(MemoryFeed(cfg, block_s=0.37)):  # odd blocks: output rows straddle them
        t0 = float(blk.imu.device_time_s[0])
        s = blk.imu.samples
        if i == 150:
            s = np.concatenate([s[:20], s[60:]])  # a 0.2 s gap inside a block
        elif i == 200:
            s = s[20:]  # a gap at a block's start
        elif i == 260:
            s = s[:0]  # an empty block
        elif 400 <= i < 404:
            s = s[:0]  # 1.5 s without IMU: beyond max_gap_s, invalid from then on
        table = blk.table
        if 280 <= i < 281 or 330 <= i < 332:  # 0.37 s and 0.74 s without a table status
            table = []
        gps = blk.gps
        if 120 < t0 < 140:  # an outage
            gps = []
        if 90 < t0 < 91 and gps:
            gps = [dataclasses.replace(gps[0], quality=FixQuality.INVALID)] + gps  # an invalid fix
        if 60 < t0 < 61 and gps:  # a fix without velocity: moved on by none
            gps = [dataclasses.replace(f, vel_enu_mps=(math.nan, math.nan, math.nan)) for f in gps]
        if 100 < t0 < 101 and fixes:  # a dual-antenna heading (a fix late by a block): the heading comparison
            gps = [dataclasses.replace(fixes[-1], heading_rad=31 * DEG, heading_valid=True)] + gps
        parts.append(s)
        sizes.append(len(s))
        statuses += [(st.time_s, st.angle_rad, st.rate_rad_s) for st in table]
        status_ends.append(len(statuses))
        fixes += gps
        fix_ends.append(len(fixes))
    samples = np.concatenate(parts) if parts else np.zeros(0, IMU_SAMPLE_DTYPE)
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    return samples, bounds, np.array(statuses, dtype=float).T.copy(), np.array(status_ends), fixes, \
        np.array(fix_ends)


@pytest.fixture(scope="module")
def leg():
    return _leg()


def _nav(method):
    nav = NavLoop(NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=ALIGN_S, coarse_align_s=15.0,
                                align_method=method))
    cols, sols, arrays = [], [], []
    nav.subscribe_columns(cols.append)
    nav.subscribe_columns(arrays.append, arrays=True)
    nav.subscribe(sols.extend)
    nav.arrays = arrays
    return nav, cols, sols


def _per_block(nav, leg):
    samples, bounds, statuses, status_ends, fixes, fix_ends = leg
    for k in range(len(bounds) - 1):
        nav.on_table_columns(statuses[:, status_ends[k - 1] if k else 0:status_ends[k]])
        nav.on_imu(ImuBlock(samples[bounds[k]:bounds[k + 1]]))
        nav.on_gps(fixes[fix_ends[k - 1] if k else 0:fix_ends[k]])


def _many_blocks(nav, leg, cuts):
    """on_imu_blocks over the blocks cut into calls at ``cuts`` (block indices)."""
    samples, bounds, statuses, status_ends, fixes, fix_ends = leg
    made = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        s0, f0 = (status_ends[a - 1], fix_ends[a - 1]) if a else (0, 0)
        made.append(nav.on_imu_blocks(samples[bounds[a]:bounds[b]], bounds[a:b + 1] - bounds[a],
                                      statuses[:, s0:status_ends[b - 1]], status_ends[a:b] - s0,
                                      fixes[f0:fix_ends[b - 1]], fix_ends[a:b] - f0))
    return np.concatenate(made)


def _columns(cols):
    return {k: np.concatenate([np.asarray(c[k], dtype=float) for c in cols]) for k in SOLUTION_COLUMNS}


def _objects(sols):
    return np.array([(s.time_s, s.lat_rad, s.lon_rad, s.height_m, *s.vel_enu_mps, s.roll_rad, s.pitch_rad,
                      s.heading_rad, s.position_error_north_m, s.position_error_east_m, int(s.status),
                      s.table_angle_rad, math.nan if s.ship_heading_error_rad is None else s.ship_heading_error_rad)
                     for s in sols])


@pytest.mark.parametrize("method", ["zero-velocity", "gnss-velocity"])
def test_many_blocks_give_the_per_block_solutions_bit_for_bit(leg, method):
    ref, ref_cols, ref_sols = _nav(method)
    _per_block(ref, leg)
    n_blocks = len(leg[1]) - 1
    # what the leg must exercise, seen in the reference
    kinds = {e.kind for e in ref.events}
    assert {"alignment", "imu_gap", "invalid", "table_stale", "gps_missing", "gps_back"} <= kinds, kinds
    statuses = np.concatenate([c["status"] for c in ref_cols])
    for flag in (NavStatus.TABLE_EXTRAPOLATED, NavStatus.TABLE_STALE, NavStatus.GPS_MISSING, NavStatus.INVALID):
        assert np.any(statuses & flag), flag
    assert np.count_nonzero(np.isfinite(np.concatenate([c["ship_heading_error_rad"] for c in ref_cols]))) == 1

    rng = np.random.default_rng(18)
    cuts = np.unique(np.concatenate([[0, n_blocks], rng.integers(1, n_blocks, 6)])).tolist()
    nav, cols, sols = _nav(method)
    per_block_calls = []
    on_imu = nav.on_imu
    nav.on_imu = lambda block: per_block_calls.append(1) or on_imu(block)
    made = _many_blocks(nav, leg, cuts)
    # the compiled runs did the work: per-block calls only for alignment and the rare blocks
    aligning = int(ALIGN_S / 0.37) + 2
    assert aligning < len(per_block_calls) < aligning + 40, len(per_block_calls)

    expected, got = _columns(ref_cols), _columns(cols)
    for name in SOLUTION_COLUMNS:
        assert np.array_equal(expected[name], got[name], equal_nan=True), name
    for arrays in (ref.arrays, nav.arrays):  # the columns as arrays: the same numbers
        assert all(c["status"].dtype == np.int64 and c["lat_rad"].dtype == np.float64 for c in arrays)
        as_arrays = _columns(arrays)
        for name in SOLUTION_COLUMNS:
            assert np.array_equal(expected[name], as_arrays[name], equal_nan=True), name
    assert np.array_equal(_objects(ref_sols), _objects(sols), equal_nan=True)
    assert made.sum() == len(expected["time_s"]) and len(made) == n_blocks
    assert [(e.time_s, e.kind, e.message, e.data) for e in ref.events] == \
        [(e.time_s, e.kind, e.message, e.data) for e in nav.events]
    wall = {"last_block_wall_s", "max_block_wall_s"}
    assert {k: v for k, v in vars(ref.stats).items() if k not in wall} == \
        {k: v for k, v in vars(nav.stats).items() if k not in wall}
    assert np.array_equal(ref.state, nav.state) and ref._phase == nav._phase and ref.invalid and nav.invalid
    assert np.array_equal(ref._table.t, nav._table.t) and np.array_equal(ref._table.angle, nav._table.angle)
    assert ref._recent_headings == nav._recent_headings


def test_solutions_made_per_block_are_the_blocks_own():
    """The count returned per block: what on_imu made in that block (a block of 13 samples at 10 Hz output
    from 200 Hz makes 0 or 1)."""
    samples, bounds, statuses, status_ends, fixes, fix_ends = leg = _short_leg()
    nav = NavLoop(NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=0.0))
    nav.start_from(_state(), 0.0)
    seen = []
    nav.subscribe_columns(lambda c: seen.append(len(c["time_s"])))
    made = nav.on_imu_blocks(*leg)
    # sample k (from 0) ends at (k + 1) dt; a solution at every 20th
    ends = bounds[1:]
    assert made.tolist() == (ends // 20 - bounds[:-1] // 20).tolist()
    assert sum(seen) == made.sum()


def _state():
    from nav import strapdown
    return strapdown.new_state([1.0, 0.0, 0.0, 0.0], (0.0, 0.0, 0.0), LAT, LON, 0.0)


def _short_leg(n_blocks=40, size=13):
    samples = np.zeros(n_blocks * size, IMU_SAMPLE_DTYPE)
    samples["device_time_s"] = (np.arange(len(samples)) + 1) * 0.005
    bounds = np.arange(n_blocks + 1) * size
    statuses = np.zeros((3, 0))
    return samples, bounds, statuses, np.zeros(n_blocks, np.int64), [], np.zeros(n_blocks, np.int64)


def test_cut_points_out_of_order_are_a_one_line_error_naming_them():
    samples, bounds, statuses, status_ends, fixes, fix_ends = _short_leg(4)
    nav = NavLoop(NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=0.0))
    nav.start_from(_state(), 0.0)
    with pytest.raises(ValueError, match="^status_ends: "):
        nav.on_imu_blocks(samples, bounds, np.zeros((3, 3)), np.array([2, 1, 3, 3]), fixes, fix_ends)
    with pytest.raises(ValueError, match="^fix_ends: "):
        nav.on_imu_blocks(samples, bounds, statuses, status_ends, fixes, fix_ends[:2])
    with pytest.raises(ValueError, match="^bounds: "):
        nav.on_imu_blocks(samples, bounds[::-1], statuses, status_ends, fixes, fix_ends)
    assert nav.stats.blocks == 0
