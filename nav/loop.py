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

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from drivers.interfaces import GpsFix, ImuBlock, NavSolution, NavStatus, TableStatus
from nav import earth, strapdown
from nav.alignment import Aligner, AlignmentResult, FineAlignmentConfig
from nav.calibration import ImuCalibration
from nav.rotation import body_euler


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

    def __post_init__(self):
        if not 100.0 <= self.imu_rate_hz <= 1000.0:
            raise ValueError(f"imu_rate_hz: {self.imu_rate_hz:g} outside 100-1000 Hz")
        if not 0 < self.output_rate_hz <= self.imu_rate_hz:
            raise ValueError("output_rate_hz: must be > 0 and at most the IMU rate")
        if not self.max_gap_s > 0:
            raise ValueError("max_gap_s: must be > 0")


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
    """Recent table statuses; the angle at any sample time, by interpolation or short extrapolation."""

    def __init__(self, gap_s: float, extrapolate_s: float, keep: int = 4096):
        self.t = deque(maxlen=keep)
        self.angle = deque(maxlen=keep)  # unwrapped
        self.rate = deque(maxlen=keep)
        self.gap_s, self.extrapolate_s = gap_s, extrapolate_s

    def add(self, statuses: list[TableStatus]) -> None:
        for s in statuses:
            if self.t and s.time_s <= self.t[-1]:
                continue  # stale or duplicate status
            a = s.angle_rad
            if self.angle:
                prev = self.angle[-1]
                a = prev + ((a - prev + math.pi) % (2.0 * math.pi) - math.pi)
            self.t.append(s.time_s)
            self.angle.append(a)
            self.rate.append(s.rate_rad_s)

    def angles_at(self, t: np.ndarray) -> tuple[np.ndarray, int, int]:
        """Angle at each time; counts of samples in a status gap (extrapolated) and stale."""
        if not self.t:
            return np.zeros_like(t), 0, len(t)
        ts = np.fromiter(self.t, float, len(self.t))
        an = np.fromiter(self.angle, float, len(self.angle))
        angle = np.interp(t, ts, an)
        ahead = t > ts[-1]
        extrapolated = stale = 0
        if np.any(ahead):
            horizon = np.minimum(t[ahead] - ts[-1], self.extrapolate_s)
            angle[ahead] = an[-1] + self.rate[-1] * horizon
            lead = t[ahead] - ts[-1]
            stale = int(np.count_nonzero(lead > self.extrapolate_s))
            extrapolated = int(np.count_nonzero(lead > self.gap_s)) - stale
        return angle, extrapolated, stale


class NavLoop:
    """Streaming navigation. Call ``on_table``/``on_gps`` as data arrives and ``on_imu`` with each block."""

    def __init__(self, cfg: NavLoopConfig):
        self.cfg = cfg
        self.dt = 1.0 / cfg.imu_rate_hz
        self.out_every = max(1, int(round(cfg.imu_rate_hz / cfg.output_rate_hz)))
        self.aligner = Aligner(cfg.lat_rad, cfg.lon_rad, cfg.height_m, self.dt, cfg.align_s, cfg.coarse_align_s,
                               cfg.fine_alignment) if cfg.align_s > 0 else None
        self.state: np.ndarray | None = None
        self.alignment: AlignmentResult | None = None
        self.stats = NavStats()
        self.events: list[NavEvent] = []
        self.invalid = False
        self._subscribers: list[Callable[[list[NavSolution]], None]] = []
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
        self.nav_start_time_s: float | None = None

    # -------------------------------------------------------------- wiring
    def subscribe(self, callback: Callable[[list[NavSolution]], None]) -> None:
        self._subscribers.append(callback)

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

    def on_imu(self, block: ImuBlock) -> list[NavSolution]:
        """Process one block; returns (and publishes) the solutions due in it."""
        if len(block) == 0:
            return []
        wall0 = time.perf_counter()
        t, dtheta, dv = self._bridge_gaps(block)
        if self.cfg.calibration is not None:
            dtheta, dv = self.cfg.calibration.compensate(dtheta, dv, self.dt)
        angle, n_extra, n_stale = self._table.angles_at(t)  # at each sample's end, like the state
        self.stats.table_extrapolated_samples += n_extra
        if n_stale and not self.stats.table_stale_samples:
            self._event(float(t[0]), "table_stale", "no table status for more than "
                        f"{self.cfg.table_extrapolate_s:g} s: angle held")
        self.stats.table_stale_samples += n_stale
        solutions: list[NavSolution] = []
        start = 0
        if self.state is None and self.aligner is not None:
            start = self.aligner.feed(dtheta, dv, angle)
            if self.aligner.done:
                self.state, self.alignment = self.aligner.state, self.aligner.result
                self.nav_start_time_s = float(t[start - 1])
                self._event(self.nav_start_time_s, "alignment", "alignment complete", **self.alignment.as_dict())
        if self.state is not None and start < len(t):
            flags = NavStatus.NONE
            if n_extra:
                flags |= NavStatus.TABLE_EXTRAPOLATED
            if n_stale:
                flags |= NavStatus.TABLE_STALE
            solutions = self._navigate(t[start:], dtheta[start:], dv[start:], angle[start:], flags)
        self.stats.samples += len(t)
        self.stats.blocks += 1
        self.stats.max_block_samples = max(self.stats.max_block_samples, len(t))
        wall = time.perf_counter() - wall0
        self.stats.last_block_wall_s = wall
        self.stats.max_block_wall_s = max(self.stats.max_block_wall_s, wall)
        if solutions:
            for cb in self._subscribers:
                cb(solutions)
        return solutions

    # -------------------------------------------------------------- internals
    def _bridge_gaps(self, block: ImuBlock):
        t = np.asarray(block.device_time_s, dtype=float)
        dtheta = np.asarray(block.dtheta_rad, dtype=float)
        dv = np.asarray(block.dv_mps, dtype=float)
        prev = self._last_time
        steps = np.diff(t, prepend=t[0] - self.dt if prev is None else prev)
        missing = np.rint(steps / self.dt).astype(np.int64) - 1
        if np.any(missing > 0):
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

    def _navigate(self, t, dtheta, dv, angle, table_flags: NavStatus) -> list[NavSolution]:
        n = len(t)
        need = n // self.out_every + 2
        if self._out.shape[0] < need:
            self._out = np.empty((need, strapdown.OUT_COLUMNS))
        # the kernel stamps rows by sample index: t0 + (k+1) dt; map rows back to device time below
        rows, phase0 = 0, self._phase
        rows, self._phase = strapdown.strapdown_block(self.state, dtheta, dv, self.dt, 0.0, self.out_every,
                                                      self._phase, self._out)
        if rows == 0:
            return []
        idx = (self.out_every - phase0 - 1) + self.out_every * np.arange(rows)
        status = NavStatus.NAVIGATING | table_flags
        if self.invalid:
            status |= NavStatus.INVALID
        solutions = []
        for r, k in enumerate(idx):
            row = self._out[r]
            ts = float(t[k])
            q = row[strapdown.OUT_QW : strapdown.OUT_QZ + 1]
            roll, pitch, heading = body_euler(q, float(angle[k]))
            err_n, err_e, flags = self._gps_error(ts, row[strapdown.OUT_LAT], row[strapdown.OUT_LON])
            solutions.append(NavSolution(
                time_s=ts, lat_rad=float(row[strapdown.OUT_LAT]), lon_rad=float(row[strapdown.OUT_LON]),
                height_m=float(self.state[strapdown.H_REF]),
                vel_enu_mps=(float(row[strapdown.OUT_VE]), float(row[strapdown.OUT_VN]), 0.0),
                roll_rad=roll, pitch_rad=pitch, heading_rad=heading,
                position_error_north_m=err_n, position_error_east_m=err_e, status=status | flags,
                extra={"table_angle_rad": float(angle[k] % (2 * math.pi))}))
        return solutions

    def _gps_error(self, ts: float, lat: float, lon: float):
        fix = self._gps
        age = math.inf if fix is None or self._gps_offset_s is None else ts - (fix.time_s + self._gps_offset_s)
        if not abs(age) <= self.cfg.gps_max_age_s:
            if not self._gps_missing:
                self._gps_missing = True
                self._event(ts, "gps_missing", "GPS reference missing")
            return math.nan, math.nan, NavStatus.GPS_MISSING
        if self._gps_missing:
            self._gps_missing = False
            self._event(ts, "gps_back", "GPS reference back")
        # the fix moved on by its velocity to the solution time
        r_m, r_n = earth.radii(fix.lat_rad)
        ref_lat = fix.lat_rad + fix.vel_enu_mps[1] * age / r_m if math.isfinite(fix.vel_enu_mps[1]) else fix.lat_rad
        ref_lon = (fix.lon_rad + fix.vel_enu_mps[0] * age / (r_n * math.cos(fix.lat_rad))
                   if math.isfinite(fix.vel_enu_mps[0]) else fix.lon_rad)
        north, east = earth.position_error_ne_m(lat, lon, ref_lat, ref_lon)
        return float(north), float(east), NavStatus.NONE
