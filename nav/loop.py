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
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from drivers.interfaces import GpsFix, ImuBlock, NavSolution, NavStatus, TableStatus
from nav import earth, strapdown
from nav.alignment import Aligner, AlignmentResult, FineAlignmentConfig
from nav.calibration import ImuCalibration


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

    def __init__(self, gap_s: float, extrapolate_s: float, keep: int = 1024):
        self.t = np.zeros(0)
        self.angle = np.zeros(0)  # unwrapped
        self.rate = np.zeros(0)
        self.keep = keep
        self.gap_s, self.extrapolate_s = gap_s, extrapolate_s

    def add(self, statuses: list[TableStatus]) -> None:
        if not statuses:
            return
        t = np.array([s.time_s for s in statuses])
        a = np.array([s.angle_rad for s in statuses])
        r = np.array([s.rate_rad_s for s in statuses])
        if len(self.t) and t[0] <= self.t[-1]:  # a driver delivers in order; drop stale or repeated ones
            keep = t > self.t[-1]
            t, a, r = t[keep], a[keep], r[keep]
            if not len(t):
                return
        prev = self.angle[-1] if len(self.angle) else a[0]
        a = prev + np.cumsum((np.diff(np.concatenate([[prev], a])) + math.pi) % (2.0 * math.pi) - math.pi)
        self.t = np.concatenate([self.t[-self.keep:], t])
        self.angle = np.concatenate([self.angle[-self.keep:], a])
        self.rate = np.concatenate([self.rate[-self.keep:], r])

    def angles_at(self, t: np.ndarray) -> tuple[np.ndarray, int, int]:
        """Angle at each time; counts of samples in a status gap (extrapolated) and stale."""
        if not len(self.t):
            return np.zeros_like(t), 0, len(t)
        ts, an = self.t, self.angle
        angle = np.interp(t, ts, an)
        ahead = t > ts[-1]
        extrapolated = stale = 0
        if ahead.any():
            lead = t[ahead] - ts[-1]
            angle[ahead] = an[-1] + self.rate[-1] * np.minimum(lead, self.extrapolate_s)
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
        phase0 = self._phase
        rows, self._phase = strapdown.strapdown_block(self.state, dtheta, dv, self.dt, 0.0, self.out_every,
                                                      self._phase, self._out)
        if rows == 0:
            return []
        # the kernel counts samples; map its rows back to the samples (and device times) they belong to
        idx = (self.out_every - phase0 - 1) + self.out_every * np.arange(rows)
        out = self._out[:rows]
        ts, th = t[idx], angle[idx]
        roll, pitch, heading = _body_euler_rows(out[:, strapdown.OUT_QW : strapdown.OUT_QZ + 1], th)
        lat, lon = out[:, strapdown.OUT_LAT], out[:, strapdown.OUT_LON]
        err_n, err_e, gps_missing = self._gps_errors(ts, lat, lon)
        status = NavStatus.NAVIGATING | table_flags
        if self.invalid:
            status |= NavStatus.INVALID
        h = float(self.state[strapdown.H_REF])
        with_gps, without_gps = status, status | NavStatus.GPS_MISSING
        flags = [without_gps if missing else with_gps for missing in gps_missing]
        cols = (ts, lat, lon, out[:, strapdown.OUT_VE], out[:, strapdown.OUT_VN], roll, pitch, heading, err_n, err_e,
                np.mod(th, 2.0 * math.pi))
        return [NavSolution(t_, la, lo, h, (ve, vn, 0.0), ro, pi, he, en, ee, fl, an)
                for t_, la, lo, ve, vn, ro, pi, he, en, ee, an, fl in zip(*(c.tolist() for c in cols), flags)]

    def _gps_errors(self, ts: np.ndarray, lat: np.ndarray, lon: np.ndarray):
        """North/east error of each row against the GPS reference, and which rows have none."""
        fix = self._gps
        if fix is None or self._gps_offset_s is None:
            age = np.full(len(ts), math.inf)
        else:
            age = ts - (fix.time_s + self._gps_offset_s)
        ok = np.abs(age) <= self.cfg.gps_max_age_s
        if not ok[-1] and not self._gps_missing:
            self._gps_missing = True
            self._event(float(ts[-1]), "gps_missing", "GPS reference missing")
        elif ok[-1] and self._gps_missing:
            self._gps_missing = False
            self._event(float(ts[-1]), "gps_back", "GPS reference back")
        missing = ~ok
        if not ok.any():
            nan = np.full(len(ts), math.nan)
            return nan, nan, missing
        # the fix moved on by its velocity to each solution time
        r_m, r_n = earth.radii(fix.lat_rad)
        ve, vn = (v if math.isfinite(v) else 0.0 for v in fix.vel_enu_mps[:2])
        ref_lat = fix.lat_rad + vn * age / r_m
        ref_lon = fix.lon_rad + ve * age / (r_n * math.cos(fix.lat_rad))
        north, east = earth.position_error_ne_m(lat, lon, ref_lat, ref_lon)
        return np.where(ok, north, math.nan), np.where(ok, east, math.nan), missing


def _body_euler_rows(q: np.ndarray, table_angle: np.ndarray):
    """Vectorised nav.rotation.body_euler: C_b_n = C_s_n Rz(theta)^T -> roll, pitch, heading."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    c, s = np.cos(table_angle), np.sin(table_angle)
    # columns 0 and 1 of C_s_n, and row 2; C_b_n = C_s_n Rz(-theta) mixes columns 0 and 1 only
    c00, c10, c20 = w * w + x * x - y * y - z * z, 2 * (x * y + w * z), 2 * (x * z - w * y)
    c01, c11, c21 = 2 * (x * y - w * z), w * w - x * x + y * y - z * z, 2 * (y * z + w * x)
    c22 = w * w - x * x - y * y + z * z
    b01, b11, b21 = s * c00 + c * c01, s * c10 + c * c11, s * c20 + c * c21
    b20 = c * c20 - s * c21
    pitch = np.arcsin(np.clip(b21, -1.0, 1.0))
    roll = np.arctan2(-b20, c22)
    heading = np.mod(np.arctan2(b01, b11), 2.0 * math.pi)
    return roll, pitch, heading
