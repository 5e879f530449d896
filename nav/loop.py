"""The navigation computer: alignment, then free-inertial strapdown on live streams.

Fed IMU blocks, turntable status and GPS fixes (the plain data types of
``drivers.interfaces`` — the only thing of ours nav imports besides itself;
it never touches a transport). It navigates the sensor frame s, so rotation
modulation happens physically; the ship attitude is C_b_n = C_s_n C_b_s(theta)
with theta the table angle interpolated to each IMU sample time on device time.

Robustness rules (issue 4):
* IMU gaps (device time jumps) are bridged by repeating the last good
  increment for each missing sample — holding the last measured rate and
  specific force — and counted; a gap longer than ``max_gap_s`` marks the
  solution INVALID from then on, with an event.
* Table status gaps: past the last status the angle is extrapolated with its
  rate (normal between 100 Hz statuses); more than ``table_gap_s`` past it the
  solution is flagged TABLE_EXTRAPOLATED, and beyond ``table_extrapolate_s``
  (0.2 s) the extrapolated angle is held and the solution flagged TABLE_STALE.
* GPS is only a reference: outages or invalid fixes flag GPS_MISSING, the
  navigation carries on.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numba as nb
import numpy as np

from drivers.interfaces import GpsFix, ImuBlock, TableStatus
from nav.solution import NavSolution, NavStatus
from nav import earth, strapdown
from nav.alignment import ALIGN_METHODS, Aligner, AlignmentResult, FineAlignmentConfig, GnssAligner
from nav.calibration import ImuCalibration
from nav.rotation import body_euler_wxyz, body_to_nav_vector


@dataclass(frozen=True)
class NavLoopConfig:
    lat_rad: float
    lon_rad: float
    height_m: float = 0.0
    imu_rate_hz: float = 200.0
    align_s: float = 600.0
    coarse_align_s: float = 60.0
    output_rate_hz: float = 10.0
    max_gap_s: float = 1.0
    table_gap_s: float = 0.05  # extrapolating further than this is a status gap (flagged)
    table_extrapolate_s: float = 0.2
    gps_max_age_s: float = 2.0
    calibration: ImuCalibration | None = None
    fine_alignment: FineAlignmentConfig = field(default_factory=FineAlignmentConfig)
    align_method: str = "zero-velocity"  # "zero-velocity" (moored, still deck) | "gnss-velocity" (ship: sway, under way)
    antenna_lever_arm_m: tuple = (0.0, 0.0, 0.0)  # GNSS antenna from the IMU, ship frame b (right-forward-up)

    def __post_init__(self):
        if not 100.0 <= self.imu_rate_hz <= 1000.0:
            raise ValueError(f"imu_rate_hz: {self.imu_rate_hz:g} outside 100-1000 Hz")
        if not 0 < self.output_rate_hz <= self.imu_rate_hz:
            raise ValueError("output_rate_hz: must be > 0 and at most the IMU rate")
        if not self.max_gap_s > 0:
            raise ValueError("max_gap_s: must be > 0")
        if self.align_method not in ALIGN_METHODS:
            raise ValueError(f"align_method: {self.align_method!r} is not one of {', '.join(ALIGN_METHODS)}")
        if len(self.antenna_lever_arm_m) != 3 or not all(math.isfinite(x) for x in self.antenna_lever_arm_m):
            raise ValueError("antenna_lever_arm_m: three finite numbers (right, forward, up), m")


def new_aligner(cfg: NavLoopConfig) -> Aligner | GnssAligner | None:
    """The alignment navigation starts with (None when ``cfg.align_s`` is 0: start from a given state).

    The one entry point: ``NavLoop`` and the fast path (``sim_backends.fast_path.simulate``)
    both align through it, with the same coarse time and fine-alignment filter settings.
    """
    if not cfg.align_s > 0:
        return None
    if cfg.align_method == "gnss-velocity":
        return GnssAligner(cfg.lat_rad, cfg.lon_rad, cfg.height_m, 1.0 / cfg.imu_rate_hz, cfg.align_s,
                           cfg.coarse_align_s, cfg.fine_alignment, cfg.antenna_lever_arm_m)
    return Aligner(cfg.lat_rad, cfg.lon_rad, cfg.height_m, 1.0 / cfg.imu_rate_hz, cfg.align_s, cfg.coarse_align_s,
                   cfg.fine_alignment)


def compensate(cfg: NavLoopConfig, dtheta: np.ndarray, dv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The increments navigated (and aligned on): the IMU's, less the calibrated errors of ``cfg.calibration``.

    Unchanged (the same arrays) without a calibration. Shared by ``NavLoop`` and the fast path.
    """
    if cfg.calibration is None:
        return dtheta, dv
    return cfg.calibration.compensate(dtheta, dv, 1.0 / cfg.imu_rate_hz)


@dataclass
class NavEvent:
    time_s: float
    kind: str  # "alignment", "imu_gap", "invalid", "table_stale", "gps_missing", "gps_back"
    message: str
    data: dict = field(default_factory=dict)


@dataclass
class NavStats:
    samples: int = 0
    blocks: int = 0
    max_block_samples: int = 0
    gaps: int = 0
    bridged_samples: int = 0
    table_extrapolated_samples: int = 0
    table_stale_samples: int = 0
    last_block_wall_s: float = 0.0
    max_block_wall_s: float = 0.0


class _TableTrack:
    """Recent table statuses; the angle at any sample time, by interpolation or short extrapolation.

    The statuses live in one preallocated buffer (rows: time, unwrapped angle, rate); the window
    ``[start, end)`` holds the last ``keep`` statuses before the newest batch plus that batch.
    """

    def __init__(self, gap_s: float, extrapolate_s: float, keep: int = 1024):
        self.keep = keep
        self.gap_s, self.extrapolate_s = gap_s, extrapolate_s
        self._buf = np.empty((3, 4 * keep))
        self._start = self._end = 0

    @property
    def t(self) -> np.ndarray:
        return self._buf[0, self._start : self._end]

    @property
    def angle(self) -> np.ndarray:
        return self._buf[1, self._start : self._end]

    def add(self, statuses: list[TableStatus]) -> None:
        if not statuses:
            return
        m = len(statuses)
        # rows time, angle, rate (TableStatus is a NamedTuple: zip gives its columns)
        time_s, angle_rad, rate_rad_s = list(zip(*statuses))[:3]
        self.add_columns(np.fromiter(time_s + angle_rad + rate_rad_s, dtype=float, count=3 * m).reshape(3, m))

    def add_columns(self, new: np.ndarray) -> None:
        """``add`` from a (3, m) float array: rows time, angle, rate (a replay has them so)."""
        m = new.shape[1]
        if m == 0:
            return
        if self.keep + m > self._buf.shape[1]:  # a batch larger than the spare room: grow once
            grown = np.empty((3, 2 * (self.keep + m)))
            count = self._end - self._start
            grown[:, :count] = self._buf[:, self._start : self._end]
            self._buf, self._start, self._end = grown, 0, count
        self._start, self._end = _table_append(self._buf, self._start, self._end, self.keep, new)

    def angles_at(self, t: np.ndarray) -> tuple[np.ndarray, int, int]:
        """Angle at each time; counts of samples in a status gap (extrapolated) and stale."""
        angle = np.empty(len(t))
        extrapolated, stale = _table_angles(t, self._buf, self._start, self._end, self.gap_s, self.extrapolate_s,
                                            angle)
        return angle, extrapolated, stale


@nb.njit(cache=True, fastmath=False)
def _table_append(buf, start, end, keep, new):
    """Append statuses (``new``: rows time, angle 0..2pi, rate) to the window; returns the new (start, end).

    A driver delivers in order: statuses not newer than the last one are dropped. Angles are
    unwrapped against the previous status (each step taken within +-pi).
    """
    m = new.shape[1]
    last_t = buf[0, end - 1] if end > start else 0.0
    drop_old = end > start and new[0, 0] <= last_t
    kept = 0
    for i in range(m):
        if not drop_old or new[0, i] > last_t:
            kept += 1
    if kept == 0:
        return start, end
    start = max(start, end - keep)
    if end + kept > buf.shape[1]:  # slide the window to the front
        count = end - start
        for r in range(3):
            for i in range(count):
                buf[r, i] = buf[r, start + i]
        start, end = 0, count
    prev = buf[1, end - 1] if end > start else -1.0
    first = True
    raw_prev = 0.0
    acc = 0.0
    j = end
    for i in range(m):
        if drop_old and not new[0, i] > last_t:
            continue
        a = new[1, i]
        if first:
            if end == start:
                prev = a
            raw_prev = prev
            first = False
        acc += (a - raw_prev + math.pi) % (2.0 * math.pi) - math.pi
        raw_prev = a
        buf[0, j], buf[1, j], buf[2, j] = new[0, i], prev + acc, new[2, i]
        j += 1
    return start, j


@nb.njit(cache=True, fastmath=False)
def _table_angles(t, buf, start, end, gap_s, extrapolate_s, angle):
    """Table angle at each time into ``angle``: linear interpolation between statuses (np.interp's
    arithmetic), past the last one extrapolation with its rate for at most ``extrapolate_s``.
    Returns (samples extrapolated beyond ``gap_s`` but not stale, stale samples)."""
    n = t.shape[0]
    if end == start:
        angle[:] = 0.0
        return 0, n
    ts, an = buf[0], buf[1]
    last_t, last_a, last_rate = ts[end - 1], an[end - 1], buf[2, end - 1]
    beyond_gap = stale = 0
    for i in range(n):
        x = t[i]
        if x != x:
            angle[i] = x
        elif x > last_t:
            lead = x - last_t
            angle[i] = last_a + last_rate * min(lead, extrapolate_s)
            if lead > extrapolate_s:
                stale += 1
            if lead > gap_s:
                beyond_gap += 1
        elif x < ts[start]:
            angle[i] = an[start]
        else:
            lo, hi = start, end  # last j with ts[j] <= x
            while lo < hi:
                mid = (lo + hi) >> 1
                if x >= ts[mid]:
                    lo = mid + 1
                else:
                    hi = mid
            j = lo - 1
            if j == end - 1 or ts[j] == x:
                angle[i] = an[j]
            else:
                slope = (an[j + 1] - an[j]) / (ts[j + 1] - ts[j])
                a = slope * (x - ts[j]) + an[j]
                if a != a:
                    a = slope * (x - ts[j + 1]) + an[j + 1]
                    if a != a and an[j] == an[j + 1]:
                        a = an[j]
                angle[i] = a
    return beyond_gap - stale, stale


@nb.njit(cache=True, fastmath=False)
def _table_blocks(t, sample_bounds, statuses, status_bounds, buf, start, end, keep, gap_s, extrapolate_s, angle,
                  counts):
    """``_TableTrack.add_columns`` then ``angles_at`` block by block: block b's samples
    ``t[sample_bounds[b]:sample_bounds[b + 1]]`` after the statuses
    ``statuses[:, status_bounds[b]:status_bounds[b + 1]]`` (the caller has checked that each batch fits the buffer's spare room). Angles into ``angle``, the block's
    (extrapolated, stale) sample counts into ``counts[b]``; returns the window's new (start, end)."""
    for b in range(sample_bounds.shape[0] - 1):
        s0, s1 = status_bounds[b], status_bounds[b + 1]
        if s1 > s0:
            start, end = _table_append(buf, start, end, keep, statuses[:, s0:s1])
        i0, i1 = sample_bounds[b], sample_bounds[b + 1]
        extrapolated, stale = _table_angles(t[i0:i1], buf, start, end, gap_s, extrapolate_s, angle[i0:i1])
        counts[b, 0], counts[b, 1] = extrapolated, stale
    return start, end


@nb.njit(cache=True, fastmath=False)
def _first_gap(t, prev_t, dt):
    """Index of the first sample more than one interval after the one before it (``prev_t`` before the
    first; NaN: none), as ``_has_gap`` counts steps; -1 when there is none."""
    prev = t[0] - dt if prev_t != prev_t else prev_t
    for i in range(t.shape[0]):
        r = np.rint((t[i] - prev) / dt)
        if r > 1.0 and r < 9.2e18:
            return i
        prev = t[i]
    return -1


_EXTRAPOLATED, _STALE = 1, 2  # a block's table flags, as a small int (the key of NavLoop._statuses)
_RUN_SAMPLES = 1 << 18  # on_imu_blocks' longest run: ~22 min at 200 Hz, ~20 MB of scratch and solutions


def _floats(a: np.ndarray) -> np.ndarray:
    """``a`` itself when float64 (a field of the samples: strided), else a float64 copy."""
    return a if a.dtype == np.float64 else a.astype(np.float64)


def _fix_numbers(fixes, a: int, b: int) -> dict:
    """What ``on_imu_blocks`` reads of fixes ``a:b`` as arrays: valid, heading (a GNSS heading to compare),
    time_s, lat_rad, lon_rad, vel_east_mps, vel_north_mps. From ``fixes.fix_columns(a, b)`` where the
    sequence has it (a replay's fixes: the numbers without the objects), else from the GpsFix objects."""
    columns = getattr(fixes, "fix_columns", None)
    if columns is not None:
        return columns(a, b)
    part = fixes[a:b]
    return {"valid": np.array([f.valid for f in part], dtype=bool),
            "heading": np.array([bool(f.heading_valid) and f.heading_rad is not None for f in part], dtype=bool),
            "time_s": np.array([f.time_s for f in part], dtype=float),
            "lat_rad": np.array([f.lat_rad for f in part], dtype=float),
            "lon_rad": np.array([f.lon_rad for f in part], dtype=float),
            "vel_east_mps": np.array([f.vel_enu_mps[0] for f in part], dtype=float),
            "vel_north_mps": np.array([f.vel_enu_mps[1] for f in part], dtype=float)}


@nb.njit(cache=True, fastmath=False)
def _references(lat, lon, t, ve, vn, offset_s, max_age_s, out):
    """``NavLoop._reference`` of each fix into the rows of ``out`` (the same operations, compiled)."""
    for j in range(lat.shape[0]):
        r_m, r_n = earth.radii(lat[j])
        out[j, _REF_HAS], out[j, _REF_T], out[j, _REF_LAT], out[j, _REF_LON] = 1.0, t[j] + offset_s, lat[j], lon[j]
        out[j, _REF_VE] = ve[j] if math.isfinite(ve[j]) else 0.0
        out[j, _REF_VN] = vn[j] if math.isfinite(vn[j]) else 0.0
        out[j, _REF_RM], out[j, _REF_RN_COS], out[j, _REF_MAX_AGE] = r_m, r_n * math.cos(lat[j]), max_age_s


class NavLoop:
    """Streaming navigation. Call ``on_table``/``on_gps`` as data arrives and ``on_imu`` with each block."""

    def __init__(self, cfg: NavLoopConfig):
        self.cfg = cfg
        self.dt = 1.0 / cfg.imu_rate_hz
        self.out_every = max(1, int(round(cfg.imu_rate_hz / cfg.output_rate_hz)))
        self.aligner = new_aligner(cfg)
        self.state: np.ndarray | None = None
        self.alignment: AlignmentResult | None = None
        self.stats = NavStats()
        self.events: list[NavEvent] = []
        self.invalid = False
        self._subscribers: list[Callable[[list[NavSolution]], None]] = []
        self._column_subscribers: list[Callable[[dict], None]] = []
        self._array_subscribers: list[Callable[[dict], None]] = []  # the columns as numpy arrays
        self._event_subscribers: list[Callable[[NavEvent], None]] = []
        self._table = _TableTrack(cfg.table_gap_s, cfg.table_extrapolate_s)
        self._gps: GpsFix | None = None
        self._gps_missing = False
        self._gps_offset_s: float | None = None
        self._gps_offset_samples = 0
        self._last_time: float | None = None
        self._last_dtheta = np.zeros(3)
        self._last_dv = np.zeros(3)
        self._phase = 0
        self._out = np.empty((64, strapdown.OUT_COLUMNS))
        self._rows = np.empty((64, _SOL_COLUMNS))
        self._no_reference = np.zeros(9)
        self._ref, self._ref_key = self._no_reference, (None, None)  # the GPS reference of the last block
        self._recent_headings: tuple[list, list] = ([], [])  # (times, headings) of the last two blocks' solutions
        self._heading_error: float | None = None  # of the latest GNSS heading, for the next solution
        self._lever = np.array(cfg.antenna_lever_arm_m, dtype=float)
        self._status_cache: dict = {}
        self.nav_start_time_s: float | None = None
        self._solutions_made = 0  # solution rows so far (on_imu_blocks' count per block)

    # -------------------------------------------------------------- wiring
    def subscribe(self, callback: Callable[[list[NavSolution]], None]) -> None:
        self._subscribers.append(callback)

    def subscribe_columns(self, callback: Callable[[dict], None], arrays: bool = False) -> None:
        """The solutions of each block as columns (``SOLUTION_COLUMNS`` -> list; no heading error: NaN),
        the same numbers as the NavSolution objects. With only column subscribers no objects are built
        (a replay: they cost as much as the navigation) and ``on_imu`` returns []. ``arrays``: the columns as
        numpy arrays (float64, status int64; the same numbers), made straight from the rows (a replay's
        sink: no list of floats to build and to turn back into an array)."""
        (self._array_subscribers if arrays else self._column_subscribers).append(callback)

    def subscribe_events(self, callback: Callable[[NavEvent], None]) -> None:
        self._event_subscribers.append(callback)

    def start_from(self, state: np.ndarray, time_s: float) -> None:
        """Skip alignment: navigate from a given strapdown state (e.g. the true one)."""
        self.state = state.copy()
        self.aligner = None
        self.nav_start_time_s = time_s

    def _event(self, time_s: float, kind: str, message: str, **data) -> None:
        ev = NavEvent(time_s, kind, message, data)
        self.events.append(ev)
        for cb in self._event_subscribers:
            cb(ev)

    # -------------------------------------------------------------- inputs
    def on_table(self, statuses: list[TableStatus]) -> None:
        self._table.add(statuses)

    def on_table_columns(self, statuses: np.ndarray) -> None:
        """``on_table`` from a (3, m) array, rows time (s), angle (rad), rate (rad/s): the same result."""
        self._table.add_columns(np.ascontiguousarray(statuses, dtype=float))

    def on_gps(self, fixes: list[GpsFix]) -> None:
        """Latest valid fix becomes the reference.

        GPS time (UTC) and IMU device time are different clocks: their offset is
        taken as the smallest (IMU time at arrival - fix time) over the first fixes,
        i.e. the least-delayed arrival.
        """
        for fix in fixes:
            if not fix.valid:
                continue
            if self._last_time is not None and self._gps_offset_samples < 10:
                offset = self._last_time - fix.time_s
                self._gps_offset_s = offset if self._gps_offset_s is None else min(self._gps_offset_s, offset)
                self._gps_offset_samples += 1
            self._gps = fix
            if fix.heading_valid and fix.heading_rad is not None and self._gps_offset_s is not None:
                self._compare_heading(fix.time_s + self._gps_offset_s, fix.heading_rad)
            if (self.state is None and isinstance(self.aligner, GnssAligner) and self._gps_offset_s is not None):
                self.aligner.add_fix(fix.time_s + self._gps_offset_s, fix.vel_enu_mps, fix.lat_rad, fix.lon_rad)

    def _compare_heading(self, t_fix: float, gnss_heading: float) -> None:
        """INS ship heading (sensor attitude and table angle) at the fix's epoch minus the GNSS heading,
        in (-pi, pi]: the next solution carries it. The fix arrives after the IMU samples up to its
        epoch, so the solutions around it are the recent ones; a heading is interpolated to the epoch,
        never moved on by its age as a position is (a ship turning at 1 °/s would show 1° a second)."""
        times, headings = self._recent_headings
        if len(times) < 2 or not times[0] <= t_fix <= times[-1]:
            return
        k = int(np.searchsorted(times, t_fix))
        k = min(max(k, 1), len(times) - 1)
        h0, h1 = headings[k - 1], headings[k]
        step = math.remainder(h1 - h0, 2.0 * math.pi)  # headings are in [0, 2 pi): across north, the short way
        fraction = (t_fix - times[k - 1]) / (times[k] - times[k - 1]) if times[k] > times[k - 1] else 0.0
        self._heading_error = math.remainder(h0 + fraction * step - gnss_heading, 2.0 * math.pi)

    def on_imu(self, block: ImuBlock) -> list[NavSolution]:
        """Process one block; returns (and publishes) the solutions due in it."""
        if len(block) == 0:
            return []
        wall0 = time.perf_counter()
        t, dtheta, dv = self._bridge_gaps(block)
        dtheta, dv = compensate(self.cfg, dtheta, dv)
        angle, n_extra, n_stale = self._table.angles_at(t)  # at each sample's end, like the state
        self.stats.table_extrapolated_samples += n_extra
        if n_stale and not self.stats.table_stale_samples:
            self._event(float(t[0]), "table_stale", "no table status for more than "
                        f"{self.cfg.table_extrapolate_s:g} s: angle held")
        self.stats.table_stale_samples += n_stale
        solutions: list[NavSolution] = []
        columns = None
        start = 0
        if self.state is None and self.aligner is not None:
            start = self.aligner.feed(dtheta, dv, angle, t)
            if self.aligner.done:
                self.state, self.alignment = self.aligner.state, self.aligner.result
                self.nav_start_time_s = float(t[start - 1])
                a = self.alignment
                message = "alignment complete" if a.ok else (
                    f"alignment {a.status} ({a.method}, {a.gnss_fixes} GNSS fixes): heading sigma "
                    f"{math.degrees(a.heading_sigma_rad):.3g}°, navigating on it")
                self._event(self.nav_start_time_s, "alignment", message, **a.as_dict())
        if self.state is not None and start < len(t):
            table_kind = (_EXTRAPOLATED if n_extra else 0) | (_STALE if n_stale else 0)
            solutions, columns = self._navigate(t[start:], dtheta[start:], dv[start:], angle[start:], table_kind)
        self.stats.samples += len(t)
        self.stats.blocks += 1
        self.stats.max_block_samples = max(self.stats.max_block_samples, len(t))
        wall = time.perf_counter() - wall0
        self.stats.last_block_wall_s = wall
        self.stats.max_block_wall_s = max(self.stats.max_block_wall_s, wall)
        self._publish(solutions, columns)
        return solutions

    def on_imu_blocks(self, samples: np.ndarray, bounds, statuses: np.ndarray, status_ends, fixes: list,
                      fix_ends) -> np.ndarray:
        """Many blocks in one call, as if for each block k in turn (``e[-1]`` read as 0):

            on_table_columns(statuses[:, status_ends[k - 1]:status_ends[k]])
            on_imu(ImuBlock(samples[bounds[k]:bounds[k + 1]]))
            on_gps(fixes[fix_ends[k - 1]:fix_ends[k]])

        ``samples``: IMU_SAMPLE_DTYPE; ``bounds``: n + 1 sample indices (non-decreasing); ``statuses``: (3, m)
        rows time, angle, rate. The same solutions, flags, events, stats and state as those calls, bit for
        bit; the difference: runs of ordinary blocks are navigated in a few compiled calls (the table
        angles of every block, one strapdown pass, the solution rows), and the subscribers get a run's
        solutions in one call (the events of the run before them). A block is handed to the per-block
        calls when it is not ordinary: before navigation (alignment), empty, with an IMU gap in it or at
        its start, or with a status batch larger than the table buffer's spare room; the fixes after a
        block end the run when one of them needs more than becoming the reference (the GPS clock offset
        still being estimated, a GNSS heading to compare). ``stats.last_block_wall_s`` is a run's mean.
        Returns the number of solutions made in each block."""
        bounds = np.asarray(bounds, dtype=np.int64)
        status_ends = np.asarray(status_ends, dtype=np.int64)
        fix_ends = np.asarray(fix_ends, dtype=np.int64)
        n = len(bounds) - 1
        for name, cuts, count in (("bounds", bounds, n + 1), ("status_ends", status_ends, n),
                                  ("fix_ends", fix_ends, n)):
            if len(cuts) != count or (count and (cuts[0] < 0 or np.any(np.diff(cuts) < 0))):
                raise ValueError(f"{name}: {count} non-decreasing indices from 0 up")
        statuses = np.ascontiguousarray(statuses, dtype=float)
        made = np.zeros(n, dtype=np.int64)
        k = 0
        while k < n:
            end = self._ordinary_run(samples, bounds, status_ends, fixes, fix_ends, k)
            if end > k:
                made[k:end] = self._navigate_run(samples, bounds, statuses, status_ends, fixes, fix_ends, k, end)
                last = end - 1
            else:  # one block the ordinary way
                before = self._solutions_made
                self.on_table_columns(statuses[:, status_ends[k - 1] if k else 0:status_ends[k]])
                self.on_imu(ImuBlock(samples[bounds[k]:bounds[k + 1]]))
                made[k] = self._solutions_made - before
                last = k
            f0 = fix_ends[last - 1] if last else 0
            if fix_ends[last] > f0:
                self.on_gps(fixes[f0:fix_ends[last]])
            k = last + 1
        return made

    def _ordinary_run(self, samples, bounds, status_ends, fixes, fix_ends, k: int) -> int:
        """The end (exclusive) of the run of ordinary blocks from block k (k: none)."""
        if self.state is None:
            return k
        n = len(bounds) - 1
        # at most _RUN_SAMPLES a run (its scratch arrays and solution lists; a whole leg in one call is fine),
        # and every look below bounded by it (a leg of rare blocks is not scanned to its end at each)
        stop = max(k + 1, min(n, int(np.searchsorted(bounds, bounds[k] + _RUN_SAMPLES, side="right")) - 1))
        empty = np.flatnonzero(np.diff(bounds[k:stop + 1]) == 0)
        if len(empty):
            stop = k + int(empty[0])
        if stop > k:
            t = _floats(samples["device_time_s"][bounds[k]:bounds[stop]])
            gap = _first_gap(t, math.nan if self._last_time is None else self._last_time, self.dt)
            if gap >= 0:
                stop = k + int(np.searchsorted(bounds[k:stop + 1], bounds[k] + gap, side="right")) - 1
        if stop > k:
            s_prev = np.concatenate(([status_ends[k - 1] if k else 0], status_ends[k:stop]))
            room = self._table._buf.shape[1] - self._table.keep
            big = np.flatnonzero(np.diff(s_prev) > room)
            if len(big):
                stop = k + int(big[0])
        if stop > k + 1:  # the fixes after a block (but the run's last) may only replace the reference
            f0 = fix_ends[k - 1] if k else 0
            f1 = fix_ends[stop - 2]
            if f1 > f0:
                numbers = _fix_numbers(fixes, f0, f1)
                special = numbers["valid"].copy()
                if self._gps_offset_s is not None and self._gps_offset_samples >= 10:
                    special &= numbers["heading"]
                if special.any():
                    first = f0 + int(np.argmax(special))
                    # the block the fix comes after ends the run
                    stop = min(stop, int(np.searchsorted(fix_ends[k:stop], first, side="right")) + k + 1)
        return stop

    def _navigate_run(self, samples, bounds, statuses, status_ends, fixes, fix_ends, k: int, end: int) -> np.ndarray:
        """Blocks k..end-1, ordinary (``_ordinary_run``): what on_imu does to each, in a few compiled calls."""
        wall0 = time.perf_counter()
        cfg, nb_ = self.cfg, end - k
        s0, s1 = int(bounds[k]), int(bounds[end])
        part = samples[s0:s1]
        rel = bounds[k:end + 1] - s0
        # the sample array's fields as they are (strided: the kernels read them in place, no copy)
        t, raw_th, raw_dv = _floats(part["device_time_s"]), _floats(part["dtheta_rad"]), _floats(part["dv_mps"])
        if cfg.calibration is None:
            dtheta, dv = raw_th, raw_dv
        else:  # block by block, as on_imu (a matrix product's rounding may depend on the rows it is given)
            dtheta, dv = np.empty_like(raw_th), np.empty_like(raw_dv)
            for a, b in zip(rel[:-1].tolist(), rel[1:].tolist()):
                dtheta[a:b], dv[a:b] = compensate(cfg, raw_th[a:b], raw_dv[a:b])
        self._last_time = float(t[-1])
        self._last_dtheta, self._last_dv = raw_th[-1].copy(), raw_dv[-1].copy()
        # the table: each block's statuses, then its angles
        st0 = int(status_ends[k - 1]) if k else 0
        st_bounds = np.concatenate(([st0], status_ends[k:end])) - st0
        st_bounds = np.maximum.accumulate(st_bounds)
        table = self._table
        angle = np.empty(len(t))
        counts = np.zeros((nb_, 2), dtype=np.int64)
        table._start, table._end = _table_blocks(t, rel, statuses[:, st0:st0 + int(st_bounds[-1])], st_bounds,
                                                 table._buf, table._start, table._end, table.keep, table.gap_s,
                                                 table.extrapolate_s, angle, counts)
        n_extra, n_stale = counts[:, 0], counts[:, 1]
        events = []  # (block, order in it, time, kind, message)
        stale_blocks = np.flatnonzero(n_stale)
        if len(stale_blocks) and not self.stats.table_stale_samples:
            b = int(stale_blocks[0])
            events.append((b, 0, float(t[rel[b]]), "table_stale", "no table status for more than "
                           f"{cfg.table_extrapolate_s:g} s: angle held"))
        # one strapdown pass (its state carries from sample to sample: blocks change nothing in it)
        phase0 = self._phase
        need = len(t) // self.out_every + 2
        if self._out.shape[0] < need:
            self._out = np.empty((need, strapdown.OUT_COLUMNS))
            self._rows = np.empty((need, _SOL_COLUMNS))
        rows, self._phase = strapdown.strapdown_block(self.state, dtheta, dv, self.dt, 0.0, self.out_every,
                                                      phase0, self._out)
        block_rows = np.diff(np.concatenate(([0], (phase0 + rel[1:]) // self.out_every)))
        self._solutions_made += rows
        # the GPS reference of each block: the last valid fix delivered before it (the run's fixes only
        # replace the reference: _ordinary_run)
        f0 = int(fix_ends[k - 1]) if k else 0
        f1 = int(fix_ends[end - 2]) if end - 1 > k else f0
        numbers = _fix_numbers(fixes, f0, f1)
        valid = np.flatnonzero(numbers["valid"])
        refs = np.empty((1 + len(valid), len(self._no_reference)))
        refs[0] = self._reference()
        if len(valid):  # _reference's numbers, in one compiled call
            _references(numbers["lat_rad"][valid], numbers["lon_rad"][valid], numbers["time_s"][valid],
                        numbers["vel_east_mps"][valid], numbers["vel_north_mps"][valid], self._gps_offset_s,
                        cfg.gps_max_age_s, refs[1:])
        cuts = np.concatenate(([f0], fix_ends[k:end - 1])) - f0  # fixes delivered before each block
        ref_of_block = np.searchsorted(valid, cuts, side="left")
        if len(valid):
            last = f0 + int(valid[-1])
            self._gps = fixes[last:last + 1][0]
            self._ref, self._ref_key = refs[-1], (self._gps, self._gps_offset_s)
        self.stats.table_extrapolated_samples += int(n_extra.sum())
        self.stats.table_stale_samples += int(n_stale.sum())
        self.stats.samples += len(t)
        self.stats.blocks += nb_
        self.stats.max_block_samples = max(self.stats.max_block_samples, int(np.diff(rel).max()))
        columns = arrays = solutions = None
        if rows:
            _solution_rows_blocks(t, angle, self._out, block_rows, phase0, self.out_every, refs, ref_of_block,
                                  self._lever, self._rows)
            columns, arrays, solutions = self._run_outputs(rows, block_rows, n_extra, n_stale, events)
        for _, _, time_s, kind, message in sorted(events, key=lambda e: e[:2]):
            self._event(time_s, kind, message)
        wall = time.perf_counter() - wall0
        self.stats.last_block_wall_s = wall / nb_
        self.stats.max_block_wall_s = max(self.stats.max_block_wall_s, wall / nb_)
        self._publish(solutions, columns, arrays)
        return block_rows

    def _run_outputs(self, rows: int, block_rows, n_extra, n_stale, events: list):
        """A run's solution rows (``self._rows[:rows]``) as on_imu's outputs: the columns (lists, arrays: for
        the subscribers there are), the objects (with subscribers), the GPS events (into ``events``), the
        heading history and the pending heading error."""
        out = self._rows[:rows]
        if self._heading_error is not None:  # on the first solution after the GNSS heading
            out[0, _SOL_HEADING_ERR], self._heading_error = self._heading_error, None
        with_rows = np.flatnonzero(block_rows)  # blocks that made solutions: the ones on_imu goes on with
        ends = np.cumsum(block_rows)[with_rows] - 1  # their last rows
        # the recent headings: the last two blocks' (each block keeps as many of the list before it as it has)
        times, headings = self._recent_headings
        keep = len(times)
        for r in block_rows[with_rows].tolist():
            keep = min(r, keep) + r
        if keep <= rows:
            self._recent_headings = (out[rows - keep:, _SOL_T].tolist(), out[rows - keep:, _SOL_HEADING].tolist())
        else:
            self._recent_headings = (times[rows - keep:] + out[:, _SOL_T].tolist(),
                                     headings[rows - keep:] + out[:, _SOL_HEADING].tolist())
        ok = out[:, _SOL_GPS_OK] != 0.0
        ok_last = ok[ends]
        # gps_missing / gps_back on each change of the last solution's reference, from the state before
        changes = np.flatnonzero(ok_last != np.concatenate(([not self._gps_missing], ok_last[:-1])))
        for c in changes.tolist():
            b, time_s = int(with_rows[c]), float(out[ends[c], _SOL_T])
            if ok_last[c]:
                events.append((b, 1, time_s, "gps_back", "GPS reference back"))
            else:
                events.append((b, 1, time_s, "gps_missing", "GPS reference missing"))
        if len(changes):
            self._gps_missing = not bool(ok_last[-1])
        # status: by the block's table flags (4 kinds) and the row's reference
        kind = _EXTRAPOLATED * (n_extra != 0).astype(np.int64) + _STALE * (n_stale != 0)
        pairs = [self._statuses(c) for c in range(4)]
        row_kind = np.repeat(kind, block_rows)
        h = float(self.state[strapdown.H_REF])
        columns = arrays = solutions = None
        if self._column_subscribers or self._array_subscribers:
            with_int = np.array([int(p[0]) for p in pairs], dtype=np.int64)
            without_int = np.array([int(p[1]) for p in pairs], dtype=np.int64)
            status = np.where(ok, with_int[row_kind], without_int[row_kind])
        if self._array_subscribers:
            col = lambda c: out[:, c].copy()  # noqa: E731 - out is reused by the next call
            arrays = dict(zip(SOLUTION_COLUMNS, (
                col(_SOL_T), col(_SOL_LAT), col(_SOL_LON), np.full(rows, h), col(_SOL_VE), col(_SOL_VN),
                np.zeros(rows), col(_SOL_ROLL), col(_SOL_PITCH), col(_SOL_HEADING), col(_SOL_ERR_N),
                col(_SOL_ERR_E), status, col(_SOL_TABLE_ANGLE), col(_SOL_HEADING_ERR))))
        if self._column_subscribers or self._subscribers:
            cols = out.T.tolist()
        if self._column_subscribers:
            columns = dict(zip(SOLUTION_COLUMNS, (
                cols[_SOL_T], cols[_SOL_LAT], cols[_SOL_LON], [h] * rows, cols[_SOL_VE], cols[_SOL_VN], [0.0] * rows,
                cols[_SOL_ROLL], cols[_SOL_PITCH], cols[_SOL_HEADING], cols[_SOL_ERR_N], cols[_SOL_ERR_E],
                status.tolist(), cols[_SOL_TABLE_ANGLE], cols[_SOL_HEADING_ERR])))
        if self._subscribers:
            flags = [pairs[c][0] if o else pairs[c][1] for c, o in zip(row_kind.tolist(), ok.tolist())]
            values = [(t_, la, lo, h, (ve, vn, 0.0), ro, pi, he, en, ee, fl, an, hd if hd == hd else None)
                      for t_, la, lo, ve, vn, ro, pi, he, en, ee, an, hd, fl in zip(*cols[:_SOL_GPS_OK], flags)]
            solutions = _solutions(values)
        return columns, arrays, solutions

    def _publish(self, solutions: list[NavSolution], columns: dict | None, arrays: dict | None = None) -> None:
        """To the subscribers: the solution objects, their columns as lists, and as arrays (made from the
        lists when not given)."""
        if solutions:
            for cb in self._subscribers:
                cb(solutions)
        if columns is not None:
            for cb in self._column_subscribers:
                cb(columns)
            if arrays is None and self._array_subscribers:
                arrays = {k: np.array(v, dtype=np.int64 if k == "status" else float) for k, v in columns.items()}
        if arrays is not None:
            for cb in self._array_subscribers:
                cb(arrays)

    # -------------------------------------------------------------- internals
    def _bridge_gaps(self, block: ImuBlock):
        t = np.asarray(block.device_time_s, dtype=float)
        dtheta = np.asarray(block.dtheta_rad, dtype=float)
        dv = np.asarray(block.dv_mps, dtype=float)
        prev = self._last_time
        if _has_gap(t, math.nan if prev is None else prev, self.dt):
            steps = np.diff(t, prepend=t[0] - self.dt if prev is None else prev)
            missing = np.rint(steps / self.dt).astype(np.int64) - 1
            fill_t, fill_th, fill_dv = [], [], []
            last_th, last_dv = self._last_dtheta, self._last_dv
            start = 0
            for i in np.nonzero(missing > 0)[0]:
                m = int(missing[i])
                gap_s = m * self.dt
                t_gap = float(t[i - 1] if i > 0 else prev)
                self.stats.gaps += 1
                self.stats.bridged_samples += m
                if i > 0:
                    last_th, last_dv = dtheta[i - 1], dv[i - 1]
                fill_t.append(t[start:i])
                fill_th.append(dtheta[start:i])
                fill_dv.append(dv[start:i])
                fill_t.append(t_gap + self.dt * np.arange(1, m + 1))
                fill_th.append(np.tile(last_th, (m, 1)))
                fill_dv.append(np.tile(last_dv, (m, 1)))
                start = i
                self._event(t_gap, "imu_gap", f"IMU gap of {gap_s:.3f} s ({m} samples) bridged", samples=m)
                if gap_s > self.cfg.max_gap_s and not self.invalid:
                    self.invalid = True
                    self._event(t_gap, "invalid", f"IMU gap of {gap_s:.3f} s exceeds {self.cfg.max_gap_s:g} s: "
                                "solution invalid from here on", gap_s=gap_s)
            fill_t.append(t[start:])
            fill_th.append(dtheta[start:])
            fill_dv.append(dv[start:])
            t, dtheta, dv = np.concatenate(fill_t), np.vstack(fill_th), np.vstack(fill_dv)
        self._last_time = float(t[-1])
        self._last_dtheta, self._last_dv = dtheta[-1].copy(), dv[-1].copy()
        return t, np.ascontiguousarray(dtheta), np.ascontiguousarray(dv)

    def _navigate(self, t, dtheta, dv, angle, table_kind: int) -> tuple[list[NavSolution], dict | None]:
        n = len(t)
        need = n // self.out_every + 2
        if self._out.shape[0] < need:
            self._out = np.empty((need, strapdown.OUT_COLUMNS))
            self._rows = np.empty((need, _SOL_COLUMNS))
        ref = self._reference()
        phase0 = self._phase
        rows, self._phase = strapdown.strapdown_block(self.state, dtheta, dv, self.dt, 0.0, self.out_every,
                                                      self._phase, self._out)
        self._solutions_made += rows
        if rows == 0:
            return [], None
        # (a separate call, not from inside a kernel: numba's cache would not see edits to the strapdown)
        _solution_rows(t, angle, self._out, rows, phase0, self.out_every, ref, self._lever, self._rows)
        cols = self._rows[:rows].T.tolist()
        times, headings = self._recent_headings
        self._recent_headings = (times[-rows:] + cols[_SOL_T], headings[-rows:] + cols[_SOL_HEADING])
        if self._heading_error is not None:
            cols[_SOL_HEADING_ERR][0], self._heading_error = self._heading_error, None
        ok_last = cols[_SOL_GPS_OK][-1] != 0.0
        if not ok_last and not self._gps_missing:
            self._gps_missing = True
            self._event(cols[_SOL_T][-1], "gps_missing", "GPS reference missing")
        elif ok_last and self._gps_missing:
            self._gps_missing = False
            self._event(cols[_SOL_T][-1], "gps_back", "GPS reference back")
        with_gps, without_gps = self._statuses(table_kind)
        h = float(self.state[strapdown.H_REF])
        columns = None
        if self._column_subscribers or self._array_subscribers:
            wi, wo = int(with_gps), int(without_gps)
            columns = dict(zip(SOLUTION_COLUMNS, (
                cols[_SOL_T], cols[_SOL_LAT], cols[_SOL_LON], [h] * rows, cols[_SOL_VE], cols[_SOL_VN], [0.0] * rows,
                cols[_SOL_ROLL], cols[_SOL_PITCH], cols[_SOL_HEADING], cols[_SOL_ERR_N], cols[_SOL_ERR_E],
                [wi if ok else wo for ok in cols[_SOL_GPS_OK]], cols[_SOL_TABLE_ANGLE], cols[_SOL_HEADING_ERR])))
            if not self._subscribers:
                return [], columns
        flags = [with_gps if ok else without_gps for ok in cols[_SOL_GPS_OK]]
        values = [(t_, la, lo, h, (ve, vn, 0.0), ro, pi, he, en, ee, fl, an, hd if hd == hd else None)
                 for t_, la, lo, ve, vn, ro, pi, he, en, ee, an, hd, fl in zip(*cols[:_SOL_GPS_OK], flags)]
        return _solutions(values), columns

    def _reference(self, fix: GpsFix | None = None) -> np.ndarray:
        """The GPS reference row of ``_solution_rows`` for ``fix`` (default: the latest), on the current offset."""
        fix = self._gps if fix is None else fix
        if fix is None or self._gps_offset_s is None:
            return self._no_reference
        if self._ref_key[0] is fix and self._ref_key[1] == self._gps_offset_s:
            return self._ref  # the same fix and offset as the last block (a 1 Hz fix spans ~5 blocks)
        r_m, r_n = earth.radii(fix.lat_rad)
        ve, vn = fix.vel_enu_mps[0], fix.vel_enu_mps[1]
        ve, vn = ve if math.isfinite(ve) else 0.0, vn if math.isfinite(vn) else 0.0
        ref = np.array([1.0, fix.time_s + self._gps_offset_s, fix.lat_rad, fix.lon_rad, ve, vn, r_m,
                        r_n * math.cos(fix.lat_rad), self.cfg.gps_max_age_s])
        self._ref, self._ref_key = ref, (fix, self._gps_offset_s)
        return ref

    def _statuses(self, table_kind: int) -> tuple[NavStatus, NavStatus]:
        """Status of a solution with and without the GPS reference, for a block's table flags (``table_kind``:
        _EXTRAPOLATED | _STALE), cached (enum arithmetic is slow: a few µs a block)."""
        key = (table_kind, self.invalid)
        pair = self._status_cache.get(key)
        if pair is None:
            status = NavStatus.NAVIGATING
            if table_kind & _EXTRAPOLATED:
                status |= NavStatus.TABLE_EXTRAPOLATED
            if table_kind & _STALE:
                status |= NavStatus.TABLE_STALE
            if self.invalid:
                status |= NavStatus.INVALID
            pair = self._status_cache[key] = (status, status | NavStatus.GPS_MISSING)
        return pair


_SOLUTION_FIELDS = tuple(f.name for f in dataclasses.fields(NavSolution))
# what NavSolution's (frozen dataclass) __init__ does is to put its fields in the instance's __dict__, one
# object.__setattr__ each: half the cost of a block's solutions. Only while that is all it does.
_PLAIN_SOLUTION = not hasattr(NavSolution, "__post_init__") and "__slots__" not in vars(NavSolution) and all(
    f.init for f in dataclasses.fields(NavSolution))


def _solutions(rows: list[tuple]) -> list[NavSolution]:
    """``[NavSolution(*row) for row in rows]``, the rows' values in field order."""
    if not _PLAIN_SOLUTION:
        return [NavSolution(*row) for row in rows]
    new, names, out = object.__new__, _SOLUTION_FIELDS, []
    for row in rows:
        solution = new(NavSolution)
        solution.__dict__.update(zip(names, row))
        out.append(solution)
    return out


# subscribe_columns' names: RunLogWriter.write_nav_solution_columns' keywords
SOLUTION_COLUMNS = ("time_s", "lat_rad", "lon_rad", "height_m", "vel_east_mps", "vel_north_mps", "vel_up_mps",
                    "roll_rad", "pitch_rad", "heading_rad", "position_error_north_m", "position_error_east_m",
                    "status", "table_angle_rad", "ship_heading_error_rad")
# columns of _solution_rows: one row per solution
_SOL_T, _SOL_LAT, _SOL_LON, _SOL_VE, _SOL_VN, _SOL_ROLL, _SOL_PITCH, _SOL_HEADING, _SOL_ERR_N, _SOL_ERR_E, \
    _SOL_TABLE_ANGLE, _SOL_HEADING_ERR, _SOL_GPS_OK = range(13)
_SOL_COLUMNS = 13
# the GPS reference of _solution_rows: [has fix, fix time on IMU time, lat, lon, v_E, v_N, R_M, R_N cos(lat), max age]
_REF_HAS, _REF_T, _REF_LAT, _REF_LON, _REF_VE, _REF_VN, _REF_RM, _REF_RN_COS, _REF_MAX_AGE = range(9)


@nb.njit(cache=True, fastmath=False)
def _has_gap(t, prev_t, dt):
    """Whether any step between samples (from ``prev_t``, NaN at the start) is more than one interval."""
    prev = t[0] - dt if prev_t != prev_t else prev_t
    for i in range(t.shape[0]):
        r = np.rint((t[i] - prev) / dt)
        if r > 1.0 and r < 9.2e18:  # as int64(rint(step / dt)) - 1 > 0 (NaN/inf do not count)
            return True
        prev = t[i]
    return False


@nb.njit(cache=True, fastmath=False)
def _solution_rows(t, angle, out, rows, phase0, out_every, ref, lever, rows_out):
    """One solution row per strapdown output row: time, position, velocity, ship attitude, error against
    the GPS reference (at the antenna: the INS position moved by C_b_n ``lever``, the antenna's lever arm
    in the ship frame), table angle, and NaN for the ship-heading error (NavLoop's, per GNSS heading).
    ``phase0``: the strapdown's output phase before the block."""
    for r in range(rows):
        # the kernel counts samples; map its rows back to the samples (and device times) they belong to
        _solution_row(r, (out_every - phase0 - 1) + out_every * r, t, angle, out, ref, lever, rows_out)


@nb.njit(cache=True, fastmath=False)
def _solution_rows_blocks(t, angle, out, block_rows, phase0, out_every, refs, ref_of_block, lever, rows_out):
    """``_solution_rows`` over many blocks navigated in one strapdown call: block b has ``block_rows[b]``
    rows, made against the reference ``refs[ref_of_block[b]]``."""
    r = 0
    for b in range(block_rows.shape[0]):
        ref = refs[ref_of_block[b]]
        for _ in range(block_rows[b]):
            _solution_row(r, (out_every - phase0 - 1) + out_every * r, t, angle, out, ref, lever, rows_out)
            r += 1


@nb.njit(cache=True, fastmath=False)
def _solution_row(r, k, t, angle, out, ref, lever, rows_out):
    """Row ``r`` of ``_solution_rows`` (strapdown output row ``r``, made at sample ``k``)."""
    two_pi = 2.0 * math.pi
    ts, th = t[k], angle[k]
    lat, lon = out[r, strapdown.OUT_LAT], out[r, strapdown.OUT_LON]
    rows_out[r, _SOL_T], rows_out[r, _SOL_LAT], rows_out[r, _SOL_LON] = ts, lat, lon
    rows_out[r, _SOL_VE], rows_out[r, _SOL_VN] = out[r, strapdown.OUT_VE], out[r, strapdown.OUT_VN]
    roll, pitch, heading = body_euler_wxyz(out[r, strapdown.OUT_QW], out[r, strapdown.OUT_QX],
                                           out[r, strapdown.OUT_QY], out[r, strapdown.OUT_QZ], th)
    rows_out[r, _SOL_ROLL], rows_out[r, _SOL_PITCH], rows_out[r, _SOL_HEADING] = roll, pitch, heading % two_pi
    rows_out[r, _SOL_TABLE_ANGLE] = th % two_pi
    age = ts - ref[_REF_T] if ref[_REF_HAS] != 0.0 else math.inf
    if abs(age) <= ref[_REF_MAX_AGE]:
        # the fix moved on by its velocity to the solution time
        ref_lat = ref[_REF_LAT] + ref[_REF_VN] * age / ref[_REF_RM]
        ref_lon = ref[_REF_LON] + ref[_REF_VE] * age / ref[_REF_RN_COS]
        arm_e, arm_n, _ = body_to_nav_vector(roll, pitch, heading, lever[0], lever[1], lever[2])
        rows_out[r, _SOL_ERR_N], rows_out[r, _SOL_ERR_E] = earth.position_error_ne(
            lat + arm_n / ref[_REF_RM], lon + arm_e / ref[_REF_RN_COS], ref_lat, ref_lon, 0.0)
        rows_out[r, _SOL_GPS_OK] = 1.0
    else:
        rows_out[r, _SOL_ERR_N] = rows_out[r, _SOL_ERR_E] = math.nan
        rows_out[r, _SOL_GPS_OK] = 0.0
    rows_out[r, _SOL_HEADING_ERR] = math.nan  # set by NavLoop when a GNSS heading arrives
