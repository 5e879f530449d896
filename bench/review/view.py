"""`bench view LOG.mcap [LOG2.mcap …] [--save OUT.rrd] [--web] [--port N]`: run logs in Rerun.

Each log is read in one streaming pass (``RunLogReader.read_chunks``: a chunk's
messages decode at once into numpy columns) and turned into a Rerun recording (rerun-sdk, pinned in
pyproject.toml) with ``send_columns`` and a blueprint: table angle and rate,
gyro and accelerometer outputs, nav velocity error east/north, horizontal
position error in m and nmi (with tick marks every Schuler period, 84.4 min, and
every 24 h), heading, a map of the GPS track against the INS track, and the
events as a text log. Several legs go side by side in one recording, on one
timeline ``leg_time`` that starts at each leg's first message. A `bench replay` log given with the
leg it replays (its ``replay_of`` metadata) shares its original's column, time line and nav plots
as ``<label>-replay``, with one more plot: the position error original − replay; several replays of
one leg (``bench view ORIG REPLAY1 REPLAY2``) all share its column (``<label>-replay``, ``<label>-replay_2``,
each line named by its label, one difference plot each). The entity paths
and the blueprint (``GROUPS``, ``PLOTS``, ``blueprint_for``) are also `bench run --live`'s.

Long logs stay responsive: every series goes through a min/max envelope
decimator (``EnvelopeDecimator``) whose buckets widen as data arrives, so the
whole recording stays within ``--max-points`` (default 2 M) and a one-sample
spike still shows as the bucket's max. A truncated log (a crash) is read up to
its last complete chunk, and how much was recovered is printed.

Without ``--save`` the recording is written to a temporary .rrd and opened in
the native viewer when a display exists; ``--web`` serves it with the web viewer
on 127.0.0.1 only (Rerun binds 0.0.0.0 by default: ``--bind`` overrides it) and
prints the URL once both ports answer; SIGINT, SIGTERM or SIGHUP stops the server
(freeing its ports) and removes the temporary recording. The ports and the --save
path are checked before the logs are read. ``rerun LOG.mcap`` works too: Rerun's
own MCAP loader shows every protobuf channel as queryable fields, just without
this blueprint.
"""
from __future__ import annotations

import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import numpy as np

from bench.checks import check_writable
from bench.log import (
    TOPIC_EVENTS,
    TOPIC_GPS_FIX,
    TOPIC_IMU_BLOCK,
    TOPIC_NAV_SOLUTION,
    TOPIC_TABLE_STATUS,
    RecoveryReport,
    RunLogReader,
)
from bench.log.convert import log_event_from
from bench.review.gps_reference import GPS_FIELDS, gps_velocity_fixes, held_gps_velocity
from nav.earth import NMI_M, SCHULER_PERIOD_S

TIMELINE = "leg_time"  # a duration timeline: seconds since the leg's first message
DEFAULT_MAX_POINTS = 2_000_000  # per recording, all legs and series together
MAX_TRACK_POINTS = 20_000  # per map track (GPS, INS); stride-decimated
MAX_EVENTS = 50_000
EARTH_PERIOD_S = 24 * 3600.0
RAD_S_TO_DEG_H = math.degrees(1.0) * 3600.0
DEFAULT_WEB_PORT = 9090
WEB_START_TIMEOUT_S = 30.0  # the server binds within a second or two; a cold start on a loaded host is slower
APPLICATION_ID = "rsins_bench"
_TEXT_LEVELS = {"debug": "DEBUG", "info": "INFO", "warning": "WARN", "error": "ERROR", "fatal": "CRITICAL",
                "unknown": "INFO"}


# =========================================================================== decimation
class EnvelopeDecimator:
    """Streaming min/max envelope of ``columns`` series sharing one time base, in at most
    ``max_buckets`` time buckets.

    Buckets start ``initial_width_s`` wide; whenever there are more than twice the
    allowed number, the width doubles and neighbours merge (min of mins, max of
    maxes, so merging is exact and a peak survives every merge). Input is buffered
    and reduced in large slices, all columns at once: at 200 Hz the per-call numpy
    overhead would otherwise dominate. NaN samples are ignored (fmin/fmax).
    """

    def __init__(self, max_buckets: int, columns: int = 1, initial_width_s: float = 1e-3,
                 buffer_samples: int = 1 << 17):
        if max_buckets < 1:
            raise ValueError("max_buckets: must be >= 1")
        self.max_buckets = int(max_buckets)
        self.columns = columns
        self.width_s = float(initial_width_s)
        self.samples = 0
        self._origin_s: float | None = None
        self._buffer_t: list[np.ndarray] = []
        self._buffer_v: list[np.ndarray] = []
        self._buffered = 0
        self._buffer_samples = buffer_samples
        # Per bucket: index, first sample time, min (n, columns), max (n, columns).
        self._parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._bucket_count = 0
        self.merged = False  # True once any bucket holds more than one sample

    def add(self, time_s: np.ndarray, *values: np.ndarray) -> None:
        """``values``: one array per column, each as long as ``time_s``."""
        if len(time_s) == 0:
            return
        self._buffer_t.append(np.asarray(time_s, np.float64))
        self._buffer_v.append(values)  # stacked per slice in _process, not per call
        self._buffered += len(time_s)
        if self._buffered >= self._buffer_samples:
            self._process()

    def _process(self) -> None:
        if not self._buffered:
            return
        t = np.concatenate(self._buffer_t)
        # (columns, n): each column stays contiguous (a column_stack to (n, columns) cost
        # as much as the reduction itself on a 72 h log).
        v = np.stack([np.concatenate([values[k] for values in self._buffer_v]).astype(np.float64, copy=False)
                      for k in range(self.columns)])
        self._buffer_t, self._buffer_v, self._buffered = [], [], 0
        if not np.isfinite(t).all():
            keep = np.isfinite(t)
            t, v = t[keep], v[:, keep]
        if len(t) == 0:
            return
        if self._origin_s is None:
            self._origin_s = float(t[0])
        self.samples += len(t)
        index = np.floor((t - self._origin_s) / self.width_s).astype(np.int64)
        part = self._reduce(index, t, v, v)
        if len(part[0]) < len(index):
            self.merged = True
        self._parts.append(part)
        self._bucket_count += len(part[0])
        if self._bucket_count > 2 * self.max_buckets:
            self._compact()

    @staticmethod
    def _reduce(index, first_t, low, high):
        """Merge runs of equal bucket index: min of mins, max of maxes (a numba kernel:
        one pass, all columns; ``low``/``high`` are (columns, n))."""
        from bench.log.kernels import envelope

        if len(index) > 1 and (index[1:] < index[:-1]).any():  # out of order (rare): sort, ties stable
            order = np.argsort(index, kind="stable")
            index, first_t, low, high = index[order], first_t[order], low[:, order], high[:, order]
        return envelope(np.ascontiguousarray(index), np.ascontiguousarray(first_t), np.ascontiguousarray(low),
                        np.ascontiguousarray(high))

    def _compact(self) -> None:
        if len(self._parts) == 1:
            index, first_t, low, high = self._parts[0]
        else:
            index, first_t = np.concatenate([p[0] for p in self._parts]), np.concatenate([p[1] for p in self._parts])
            low, high = np.concatenate([p[2] for p in self._parts], axis=1), np.concatenate(
                [p[3] for p in self._parts], axis=1)
        merged = self._reduce(index, first_t, low, high)
        if len(merged[0]) < len(index):
            self.merged = True
        index, first_t, low, high = merged
        while len(index) > self.max_buckets:
            self.width_s *= 2
            index, first_t, low, high = self._reduce(index // 2, first_t, low, high)
            self.merged = True
        self._parts = [(index, first_t, low, high)]
        self._bucket_count = len(index)

    def result(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(time_s of each bucket's first sample, min (n, columns), max (n, columns))."""
        self._process()
        if not self._parts:
            empty = np.empty((0, self.columns))
            return np.empty(0), empty, empty
        self._compact()
        _, first_t, low, high = self._parts[0]
        return first_t, low.T, high.T


class TrackDecimator:
    """Every k-th point of a track, k doubling whenever more than ``max_points`` are kept."""

    def __init__(self, max_points: int = MAX_TRACK_POINTS):
        self.max_points = max_points
        self.stride = 1
        self._phase = 0
        self._count = 0  # points given to add
        self._lat: list[float] = []
        self._lon: list[float] = []

    def add(self, lat_deg: np.ndarray, lon_deg: np.ndarray) -> None:
        """Keeps the points whose index since the first is a multiple of the stride, so the
        result does not depend on how the points were split into calls."""
        n = len(lat_deg)
        take = slice((-self._phase) % self.stride, n, self.stride)
        self._lat.extend(np.asarray(lat_deg)[take].tolist())
        self._lon.extend(np.asarray(lon_deg)[take].tolist())
        self._count += n
        while len(self._lat) > self.max_points:
            self._lat, self._lon = self._lat[::2], self._lon[::2]
            self.stride *= 2
        self._phase = self._count % self.stride

    def add_point(self, lat_deg: float, lon_deg: float) -> None:
        self._phase = (self._phase + 1) % self.stride
        if self._phase:
            return
        self._lat.append(lat_deg)
        self._lon.append(lon_deg)
        if len(self._lat) > self.max_points:
            self._lat, self._lon = self._lat[::2], self._lon[::2]
            self.stride *= 2
            self._phase = 0

    def result(self) -> np.ndarray:
        return np.column_stack([self._lat, self._lon]) if self._lat else np.empty((0, 2))


# =========================================================================== one leg
# Decimator groups (one shared time base each) -> entity path of each column under the leg.
GROUPS = {
    "imu": ["gyro_dph/x", "gyro_dph/y", "gyro_dph/z", "accel_mps2/x", "accel_mps2/y", "accel_mps2/z"],
    "table": ["table_angle_deg", "table_rate_dps"],
    "nav": ["velocity_error_mps/east", "velocity_error_mps/north", "position_error_m/horizontal", "heading_deg"],
}
# position_error_m is also shown in nmi (same envelope, scaled): one more series in the budget.
SERIES_SHOWN = sum(len(paths) for paths in GROUPS.values()) + 1
# The one list of what a leg shows, under /<label>/: `bench view` and `bench run --live` both use it.
ENTITY_POSITION_M = "position_error_m/horizontal"
ENTITY_NMI = "position_error_nmi/horizontal"
ENTITY_MAP = "map"  # map/gps, map/ins
ENTITY_EVENTS = "events"
TRACK_COLORS = {"gps": (40, 180, 60), "ins": (230, 60, 40)}
ENTITY_DIFFERENCE = "position_error_difference_m/original_minus_replay"  # under the replay's label
NAV_PLOTS = {"velocity_error_mps", "position_error_m", "position_error_nmi", "heading_deg"}  # shared by a pair
PLOTS = [  # (entity under the leg, title): the blueprint's plots, in order
    ("table_angle_deg", "table angle (°)"),
    ("table_rate_dps", "table rate (°/s)"),
    ("gyro_dph", "gyro output (°/h)"),
    ("accel_mps2", "accelerometer output (m/s²)"),
    ("velocity_error_mps", "velocity error E/N (m/s)"),
    ("position_error_m", "horizontal position error (m)"),
    ("position_error_nmi", "horizontal position error (nmi); ticks: Schuler 84.4 min, 24 h"),
    ("heading_deg", "heading (°)"),
]
_FIELDS = {  # only these are decoded (the rest of each message is skipped)
    TOPIC_IMU_BLOCK: ["device_time_s", "dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad", "dv_x_mps", "dv_y_mps",
                      "dv_z_mps"],
    TOPIC_TABLE_STATUS: ["time_s", "angle_rad", "rate_rad_s"],
    TOPIC_NAV_SOLUTION: ["time_s", "lat_rad", "lon_rad", "vel_east_mps", "vel_north_mps",
                         "position_error_horizontal_m", "heading_rad"],
    TOPIC_GPS_FIX: GPS_FIELDS,
}


@dataclass
class LegView:
    path: Path
    label: str
    groups: dict[str, EnvelopeDecimator]
    gps_track: TrackDecimator = field(default_factory=TrackDecimator)
    ins_track: TrackDecimator = field(default_factory=TrackDecimator)
    events: list = field(default_factory=list)
    events_dropped: int = 0
    report: RecoveryReport | None = None
    start_s: float | None = None  # device time of the leg's first message
    end_s: float | None = None
    # side by side (`bench view ORIGINAL REPLAY`): "original" or "replay", the other one's label,
    # the horizontal position error as read (only for such a pair), and original − replay
    role: str | None = None
    partner: str | None = None  # a replay's original; an original's (first) replay
    partners: list = field(default_factory=list)  # an original's replays, in the order given
    series_name: str | None = None  # the name of its lines in a shared plot (role, or label among several)
    position_error: list = field(default_factory=list)  # (time_s, error_m) per batch
    difference: "EnvelopeDecimator | None" = None
    difference_range_m: tuple[float, float] | None = None

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_s is None else self.end_s - self.start_s


def read_leg_view(path: str | os.PathLike, label: str, max_points: int, keep_position_error: bool = False) -> LegView:
    """One streaming pass over a leg log into decimated series (at most ``max_points``
    points over all series: two, min and max, per bucket). ``keep_position_error``: also keep the
    horizontal position error as read (for the difference original − replay)."""
    reader = RunLogReader(path)  # NotMcapError (a ValueError, one line) for a foreign file
    buckets = max(1, max_points // (2 * SERIES_SHOWN))
    leg = LegView(Path(path), label, {name: EnvelopeDecimator(buckets, len(paths)) for name, paths in GROUPS.items()})
    imu, table, nav = leg.groups["imu"], leg.groups["table"], leg.groups["nav"]
    held_en_mps = np.zeros(2)  # GPS velocity, zero-order hold (GPS at 1 Hz, nav at 10 Hz)
    imu_dt_s = math.nan  # sample interval of the latest IMU block with two samples or more
    topics = [TOPIC_IMU_BLOCK, TOPIC_TABLE_STATUS, TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX, TOPIC_EVENTS]
    # A chunk at a time (~2 min of log): every series gets whole-chunk arrays.
    for batches in reader.read_chunks(topics, _FIELDS):
        fix_order, fix_velocity, fix_position_deg = gps_velocity_fixes(
            b for b in batches if b.topic == TOPIC_GPS_FIX)
        for batch in batches:
            first_s = float(batch.log_time_ns.min()) * 1e-9
            if leg.start_s is None or first_s < leg.start_s:
                leg.start_s = first_s
            if batch.topic == TOPIC_GPS_FIX:
                last_s = float(batch.log_time_ns.max()) * 1e-9
                if leg.end_s is None or last_s > leg.end_s:
                    leg.end_s = last_s
            elif batch.rows is not None:
                columns, rows = batch.columns, batch.rows
                t = columns["time_s"] if batch.topic != TOPIC_IMU_BLOCK else columns["device_time_s"]
                if len(t) == 0:
                    continue
                last_s = float(t[batch.row_start[rows > 0] + rows[rows > 0] - 1].max())  # each message's last row
                if leg.end_s is None or last_s > leg.end_s:
                    leg.end_s = last_s
                if batch.topic == TOPIC_IMU_BLOCK:
                    imu_dt_s, per_row_dt_s = _imu_intervals(t, batch.row_start, rows, imu_dt_s)
                    known = np.isfinite(per_row_dt_s) & (per_row_dt_s != 0)  # a lone first sample: not yet
                    if not known.all():
                        t, per_row_dt_s = t[known], per_row_dt_s[known]
                        columns = {name: columns[name][known] for name in _FIELDS[TOPIC_IMU_BLOCK]}
                    # Increments over one sample interval -> rates (gyro in °/h, accelerometer in m/s²).
                    gyro_scale, accel_scale = RAD_S_TO_DEG_H / per_row_dt_s, 1.0 / per_row_dt_s
                    imu.add(t, columns["dtheta_x_rad"] * gyro_scale, columns["dtheta_y_rad"] * gyro_scale,
                            columns["dtheta_z_rad"] * gyro_scale, columns["dv_x_mps"] * accel_scale,
                            columns["dv_y_mps"] * accel_scale, columns["dv_z_mps"] * accel_scale)
                elif batch.topic == TOPIC_TABLE_STATUS:
                    table.add(t, np.degrees(columns["angle_rad"]), np.degrees(columns["rate_rad_s"]))
                else:  # nav solutions
                    gps_east, gps_north = held_gps_velocity(batch, fix_order, fix_velocity, held_en_mps)
                    nav.add(t, columns["vel_east_mps"] - gps_east, columns["vel_north_mps"] - gps_north,
                            columns["position_error_horizontal_m"], np.degrees(columns["heading_rad"]) % 360.0)
                    if keep_position_error:
                        leg.position_error.append((np.array(t), np.array(columns["position_error_horizontal_m"])))
                    leg.ins_track.add(np.degrees(columns["lat_rad"]), np.degrees(columns["lon_rad"]))
            elif batch.topic == TOPIC_EVENTS:
                for message in batch.messages:
                    if len(leg.events) < MAX_EVENTS:
                        leg.events.append(log_event_from(message))
                    else:
                        leg.events_dropped += 1
        for lat_deg, lon_deg in fix_position_deg.tolist():
            leg.gps_track.add_point(lat_deg, lon_deg)
        if len(fix_order):
            held_en_mps = fix_velocity[-1]
    leg.report = reader.report
    if leg.end_s is None:
        leg.end_s = leg.start_s
    return leg


def _imu_intervals(t: np.ndarray, row_start: np.ndarray, rows: np.ndarray,
                   last_dt_s: float) -> tuple[float, np.ndarray]:
    """Per row, its block's sample interval ((last - first time) / (samples - 1)); a block
    of one sample keeps the interval of the block before (``last_dt_s``, NaN at first).
    Returns (interval of the last block, per-row intervals)."""
    per_block = np.full(len(rows), np.nan)
    several = rows > 1
    first, last = row_start[several], row_start[several] + rows[several] - 1
    per_block[several] = (t[last] - t[first]) / (rows[several] - 1)
    # Forward fill: a block without its own interval keeps the latest one before it.
    known = np.flatnonzero(~np.isnan(per_block))
    latest = np.searchsorted(known, np.arange(len(rows)), side="right") - 1
    filled = np.where(latest >= 0, per_block[known[np.maximum(latest, 0)]] if len(known) else last_dt_s, last_dt_s)
    return float(filled[-1]) if len(filled) else last_dt_s, np.repeat(filled, rows)


# =========================================================================== recording
def _entity_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_") or "leg"


def _leg_labels(paths: list[Path]) -> list[str]:
    labels, seen = [], {}
    for path in paths:
        base = _entity_name(path.stem)
        seen[base] = seen.get(base, 0) + 1
        labels.append(base if seen[base] == 1 else f"{base}_{seen[base]}")
    return labels


@dataclass
class RecordingStats:
    points: int = 0  # scalar points sent (a min/max pair is 2)
    points_by_entity: dict[str, int] = field(default_factory=dict)
    map_points: int = 0
    events: int = 0


def _send_series(rec, entity: str, time_s: np.ndarray, low: np.ndarray, high: np.ndarray, merged: bool,
                 stats: RecordingStats, scale: float = 1.0, role: str | None = None) -> None:
    import rerun as rr

    if len(time_s) == 0:
        return
    if merged:
        values = np.column_stack([low, high]) * scale
        series_style(rec, entity, role)
    else:
        values = low * scale
        if role:  # an original and its replay share the plot: say which line is which
            rec.log(entity, rr.SeriesLines(names=[role]), static=True)
    rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=time_s)],
                     columns=rr.Scalars.columns(scalars=values))
    stats.points += values.size
    stats.points_by_entity[entity] = values.size


def series_style(rec, entity: str, role: str | None = None) -> None:
    """Two lines, min and max, per entity: the envelope; a spike shows in "max"."""
    import rerun as rr

    names = ["min", "max"] if not role else [f"{role} min", f"{role} max"]
    rec.log(entity, rr.SeriesLines(names=names, widths=[1.0, 1.0]), static=True)


def send_period_ticks(rec, root: str, duration_s: float) -> None:
    """Ticks on the nmi plot where the Schuler (84.4 min) and Earth (24 h) cycles turn over."""
    import rerun as rr

    for name, period_s in (("schuler_84_4_min", SCHULER_PERIOD_S), ("earth_24_h", EARTH_PERIOD_S)):
        ticks_s = np.arange(0.0, duration_s + 1e-9, period_s)  # within the leg: the axis stays the leg's
        entity = f"{root}/{ENTITY_NMI.rsplit('/', 1)[0]}/{name}"
        rec.log(entity, rr.SeriesPoints(names=[name.replace("_", " ").replace("4 4", "4.4")],
                                        marker_sizes=[3.0 if "earth" in name else 1.5]), static=True)
        rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=ticks_s)],
                         columns=rr.Scalars.columns(scalars=np.zeros(len(ticks_s))))


def send_events(rec, root: str, times_s, text: list[str], levels: list[str]) -> None:
    import rerun as rr

    rec.send_columns(f"{root}/{ENTITY_EVENTS}", indexes=[rr.TimeColumn(TIMELINE, duration=times_s)],
                     columns=rr.TextLog.columns(text=text, level=levels))


def event_text(name: str, message: str, data=None) -> str:
    return f"[{name}] {message}" + (f" {data}" if data else "")


def text_level(level: str) -> str:
    return _TEXT_LEVELS.get(level, "INFO")


def _send_leg(rec, leg: LegView, stats: RecordingStats) -> None:
    import rerun as rr

    root = f"/{leg.label}"
    start_s = leg.start_s or 0.0
    for name, entities in GROUPS.items():
        decimator = leg.groups[name]
        time_s, low, high = decimator.result()
        for column, entity in enumerate(entities):
            _send_series(rec, f"{root}/{entity}", time_s - start_s, low[:, column], high[:, column],
                         decimator.merged, stats, role=leg.series_name or leg.role)
            if entity == ENTITY_POSITION_M:
                _send_series(rec, f"{root}/{ENTITY_NMI}", time_s - start_s, low[:, column],
                             high[:, column], decimator.merged, stats, scale=1.0 / NMI_M,
                             role=leg.series_name or leg.role)
    if leg.difference is not None:
        time_s, low, high = leg.difference.result()
        _send_series(rec, f"{root}/{ENTITY_DIFFERENCE}", time_s - start_s, low[:, 0], high[:, 0],
                     leg.difference.merged, stats)
    if leg.role != "replay":  # a replay's ticks are its original's
        send_period_ticks(rec, root, leg.duration_s)
    for track, name in ((leg.gps_track, "gps"), (leg.ins_track, "ins")):
        lat_lon = track.result()
        if len(lat_lon):
            rec.log(f"{root}/{ENTITY_MAP}/{name}", rr.GeoPoints(lat_lon=lat_lon, radii=rr.Radius.ui_points(2.0),
                                                              colors=[TRACK_COLORS[name]]), static=True)
            stats.map_points += len(lat_lon)
    if leg.events:
        times = np.array([e.time_s for e in leg.events]) - start_s
        send_events(rec, root, times, [event_text(e.name, e.message, e.data) for e in leg.events],
                    [text_level(e.level) for e in leg.events])
        stats.events += len(leg.events)


def plot_columns(legs) -> list[dict]:
    """The blueprint's columns: one per leg, except that a replay given with its original shares the
    original's column: the nav plots and the map hold both, and one more plot shows original − replay.
    Each column: name, x-axis length (s), plots as (title, origin, contents), map and events contents."""
    labels = {leg.label for leg in legs}
    columns = []
    for leg in legs:
        if getattr(leg, "role", None) == "replay" and leg.partner in labels:
            continue  # shown in its original's column
        r = f"/{leg.label}"
        replays = []
        if getattr(leg, "role", None) == "original":
            replays = [p for p in (getattr(leg, "partners", None) or [leg.partner]) if p in labels]
        plots = []
        for entity, title in PLOTS:
            contents = [f"{r}/{entity}/**"]
            if replays and entity in NAV_PLOTS:
                contents += [f"/{replay}/{entity}/**" for replay in replays]
                title += f" — {leg.label} and {', '.join(replays)}"
            plots.append((f"{leg.label}: {title}", f"{r}/{entity}" if len(contents) == 1 else "/", contents))
        for replay in replays:
            name = "original − replay" if len(replays) == 1 else f"original − {replay}"
            plots.append((f"{leg.label}: horizontal position error, {name} (m)", f"/{replay}",
                          [f"/{replay}/{ENTITY_DIFFERENCE.split('/')[0]}/**"]))
        duration_s = max([leg.duration_s] + [other.duration_s for other in legs if other.label in replays])
        columns.append({"name": " | ".join([leg.label, *replays]), "duration_s": duration_s,
                        "plots": plots,
                        "map": [f"{r}/{ENTITY_MAP}/**"] + [f"/{replay}/{ENTITY_MAP}/**" for replay in replays],
                        "events": [f"{r}/{ENTITY_EVENTS}/**"] + [f"/{replay}/{ENTITY_EVENTS}/**" for replay in replays],
                        "label": leg.label})
    return columns


def blueprint_for(legs, play_state: str = "paused"):
    """The layout of ``bench view`` and of ``bench run --live``: per leg (anything with ``label`` and
    ``duration_s``; the live view passes the leg's planned duration) a column of plots, the map and
    the events (``plot_columns``)."""
    import rerun as rr
    import rerun.blueprint as rrb

    whole_leg = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                     end=rrb.TimeRangeBoundary.infinite())  # not a window around the cursor

    columns = []
    for column in plot_columns(legs):
        label = column["label"]
        # The x axis opens on the whole leg (otherwise ±30 s around the cursor), so the
        # Schuler and 24 h swings are visible at once.
        leg_axis = rrb.TimeAxis(view_range=rr.encodings.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
            end=rrb.TimeRangeBoundary.absolute(seconds=max(column["duration_s"], 1.0))))
        plots = [rrb.TimeSeriesView(origin=origin, contents=contents, name=title, time_ranges=whole_leg,
                                    axis_x=leg_axis) for title, origin, contents in column["plots"]]
        map_view = rrb.MapView(origin="/", contents=column["map"], name=f"{label}: GPS (green) vs INS (red) track")
        events = rrb.TextLogView(origin="/", contents=column["events"], name=f"{label}: events")
        columns.append(rrb.Vertical(rrb.Grid(*plots, grid_columns=2), rrb.Horizontal(map_view, events),
                                    row_shares=[3, 1], name=column["name"]))
    return rrb.Blueprint(rrb.Horizontal(*columns), rrb.TimePanel(timeline=TIMELINE, play_state=play_state),
                         collapse_panels=True)


def build_recording(paths: list[str | os.PathLike], rrd_path: str | os.PathLike, *,
                    max_points: int = DEFAULT_MAX_POINTS, out=print) -> tuple[list[LegView], RecordingStats]:
    """Read every leg and write one .rrd with the blueprint; prints a line per leg."""
    import rerun as rr

    paths = [Path(p) for p in paths]
    for path in paths:
        if not path.is_file():
            raise ValueError(f"{path}: no such file")
    if max_points < 2 * SERIES_SHOWN * len(paths):
        raise ValueError(f"--max-points: at least {2 * SERIES_SHOWN * len(paths)} for {len(paths)} leg(s)")
    per_leg = max_points // len(paths)
    labels = _leg_labels(paths)
    originals = replay_pairs(paths)  # replay index -> its original's index
    for replay, original in originals.items():
        labels[replay] = _unique(f"{labels[original]}-replay", labels[:replay] + labels[replay + 1:])
    paired = set(originals) | set(originals.values())
    legs = []
    for index, (path, label) in enumerate(zip(paths, labels)):
        started = time.perf_counter()
        leg = read_leg_view(path, label, per_leg, keep_position_error=index in paired)
        legs.append(leg)
        report = leg.report
        state = ("complete" if report.complete else
                 f"TRUNCATED ({report.stop_reason}): recovered {report.readable_bytes:,} of "
                 f"{report.file_bytes:,} bytes ({100 * report.readable_bytes / max(1, report.file_bytes):.1f} %)")
        out(f"{path}: {state}; {report.messages:,} messages, {leg.duration_s / 3600:.2f} h of log time "
            f"read in {time.perf_counter() - started:.1f} s")
        if leg.events_dropped:
            out(f"{path}: {leg.events_dropped} events beyond the first {MAX_EVENTS} not shown")
    for replay, original in originals.items():
        _pair(legs[original], legs[replay], max(1, per_leg // (2 * SERIES_SHOWN)))
    for replay, original in originals.items():
        legs[original].position_error = []  # every difference taken
        if len(legs[original].partners) > 1:  # several replays in one plot: each line says which
            legs[replay].series_name = legs[replay].label
        low_high = legs[replay].difference_range_m
        out(f"{paths[replay]}: a replay of {paths[original]}, side by side as {legs[original].label} and "
            f"{legs[replay].label}; original − replay position error "
            + (f"from {low_high[0]:.6g} to {low_high[1]:.6g} m" if low_high else "not comparable (no common times)"))
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"view-{os.getpid()}-{time.time_ns()}")
    blueprint = blueprint_for(legs)
    try:
        rec.save(str(rrd_path), default_blueprint=blueprint)
    except RuntimeError as exc:  # rerun reports I/O errors as RuntimeError: one line, not a traceback
        raise ValueError(f"save: {exc}") from None
    stats = RecordingStats()
    for leg in legs:
        _send_leg(rec, leg, stats)
    rec.flush(blocking=True) if _accepts_blocking(rec.flush) else rec.flush()
    rec.disconnect()
    return legs, stats


def replay_source(path: Path) -> Path | None:
    """The leg log a replayed log was made from: `bench replay` writes it as ``replay_of`` in the
    ``rsins.run`` metadata (an absolute path). None for a leg's own log or a foreign file."""
    try:
        source = RunLogReader(path).metadata().get("rsins.run", {}).get("replay_of")
    except (ValueError, OSError):
        return None
    return Path(source) if source else None


def replay_pairs(paths: list[Path]) -> dict[int, int]:
    """{index of a replay: index of its original} among ``paths`` (an original with all its replays given). The
    original is the log at the replay's ``replay_of`` path or, when the logs were moved since (copied
    to a review station), the one given with that file name."""
    resolved = [p.resolve() for p in paths]
    pairs: dict[int, int] = {}
    for index, path in enumerate(paths):
        source = replay_source(path)
        if source is None:
            continue
        candidates = [k for k, p in enumerate(resolved) if p == source.resolve()]
        candidates = candidates or [k for k, p in enumerate(paths) if p.name == source.name]
        for original in candidates:
            if original != index and original not in pairs:
                pairs[index] = original
                break
    return pairs


def _unique(label: str, taken: list[str]) -> str:
    k, name = 1, label
    while name in taken:
        k += 1
        name = f"{label}_{k}"
    return name


def _pair(original: LegView, replay: LegView, buckets: int) -> None:
    """Original − replay horizontal position error at the solution times both logs have (a replay
    with nothing changed has the same times and, bit-identical, a difference of exactly 0)."""
    original.role, original.partner = "original", original.partner or replay.label
    original.partners.append(replay.label)
    replay.role, replay.partner = "replay", original.label
    # one time line: the replay's log starts later (at its first solution or event), on the same IMU
    # time; relative to its own start its lines would be shifted against the original's
    if original.start_s is not None:
        replay.end_s = max(replay.end_s if replay.end_s is not None else original.start_s, original.start_s)
        replay.start_s = original.start_s
    if not original.position_error or not replay.position_error:
        return
    t_o = np.concatenate([t for t, _ in original.position_error])
    e_o = np.concatenate([e for _, e in original.position_error])
    t_r = np.concatenate([t for t, _ in replay.position_error])
    e_r = np.concatenate([e for _, e in replay.position_error])
    replay.position_error = []  # the original's: kept for its other replays (build_recording frees it)
    order = np.argsort(t_r, kind="stable")
    t_r, e_r = t_r[order], e_r[order]
    at = np.minimum(np.searchsorted(t_r, t_o), len(t_r) - 1)
    common = t_r[at] == t_o
    difference = e_o[common] - e_r[at[common]]
    if not len(difference):
        return
    replay.difference = EnvelopeDecimator(buckets, 1)
    replay.difference.add(t_o[common], difference)
    finite = difference[np.isfinite(difference)]
    if len(finite):
        replay.difference_range_m = (float(finite.min()), float(finite.max()))


def _accepts_blocking(flush) -> bool:
    import inspect

    return "blocking" in inspect.signature(flush).parameters


# =========================================================================== viewers
def rerun_command() -> list[str]:
    """The Rerun CLI binary shipped in the installed rerun-sdk (same version). Called
    directly, not through the ``rerun`` Python wrapper, so stopping it stops the server."""
    import rerun_cli

    binary = Path(rerun_cli.__file__).with_name("rerun")
    return [str(binary)] if binary.exists() else [sys.executable, "-m", "rerun_cli"]


def stop_process(process: subprocess.Popen) -> None:
    """Stop a viewer/server we started (its own session: the group goes too)."""
    if process.poll() is not None:
        return
    try:
        os.killpg(process.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        process.wait(timeout=5)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=5)


def web_viewer_url(web_port: int, grpc_port: int) -> str:
    proxy = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    return f"http://127.0.0.1:{web_port}/?url={quote(proxy, safe='')}"


def start_web_viewer(rrd_path: str | os.PathLike, web_port: int, grpc_port: int,
                     stderr=subprocess.DEVNULL) -> subprocess.Popen:
    """Serve ``rrd_path`` with the web viewer on 127.0.0.1 only (HTTP on ``web_port``,
    the recording over gRPC on ``grpc_port``). In its own session, so a terminal's Ctrl-C reaches
    only us and we stop it (``stop_process``). ``stderr``: a file, not a pipe nobody reads (a full
    pipe would block the server)."""
    command = rerun_command() + ["--bind", "127.0.0.1", "--web-viewer", "--web-viewer-port", str(web_port),
                                 "--port", str(grpc_port), str(rrd_path)]
    # nothing phones home from a review station; plain log lines (we may quote one in an error)
    env = dict(os.environ, RERUN_ANALYTICS="false", NO_COLOR="1")
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=stderr, env=env, start_new_session=True)


_ANSI = re.compile(r"\x1b\[[0-9;?]*[ -/]*[@-~]")


def _last_log_line(stream) -> str:
    """The server's last stderr line without terminal colour codes."""
    stream.seek(0)
    lines = [line.strip() for line in _ANSI.sub("", stream.read().decode(errors="replace")).splitlines()]
    lines = [line for line in lines if line]
    return lines[-1] if lines else ""


def _port_free(port: int) -> bool:
    """Nothing listens on 127.0.0.1:port. SO_REUSEADDR as the server binds, so a TIME_WAIT left by
    an earlier viewer does not count as taken."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(1.0)
        return s.connect_ex(("127.0.0.1", port)) == 0


def check_web_ports(web_port: int) -> None:
    """Before the (long) read: both ports the web viewer needs must be free."""
    for port, what in ((web_port, "HTTP"), (web_port + 1, "gRPC")):
        if not _port_free(port):
            raise ValueError(f"port: 127.0.0.1:{port} ({what}) is in use; the web viewer needs {web_port} and "
                             f"{web_port + 1}: choose another --port")


class _Stopped(KeyboardInterrupt):
    """SIGTERM/SIGHUP unwind like Ctrl-C, so every ``finally`` runs: the server stopped, ports freed,
    the temp dir removed. (Python's default for SIGTERM is to die on the spot, leaving all three.)"""


class StopSignals:
    """While active (main thread only), SIGINT/SIGTERM/SIGHUP raise ``_Stopped``. ``held()`` holds a
    signal across a section that must not be cut (starting the server: interrupted between fork
    and return, the child would run on unknown to us); ``finishing()`` ignores signals once we are
    cleaning up anyway."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self):
        self._previous: dict = {}
        self._holding = False
        self._pending: int | None = None
        self._finishing = False

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = {signum: signal.signal(signum, self._handle) for signum in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}

    def _handle(self, signum, frame) -> None:
        if self._finishing:
            return
        if self._holding:
            self._pending = signum
            return
        self._finishing = True
        raise _Stopped(signal.Signals(signum).name)

    @contextmanager
    def held(self):
        self._holding = True
        try:
            yield
        finally:
            self._holding = False
        if self._pending is not None and not self._finishing:
            self._finishing = True
            raise _Stopped(signal.Signals(self._pending).name)

    def finishing(self) -> None:
        self._finishing = True


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _port(text: str) -> int:
    port = int(text)
    if not 1 <= port <= 65535:
        raise ValueError
    return port


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "view", help="open run logs in Rerun (or save an .rrd)",
        description="Build a Rerun recording from one or more leg logs (MCAP), legs side by side on one "
                    "timeline relative to each leg's start, decimated with min/max envelopes; a leg's log and "
                    "its `bench replay` log side by side in the same plots, with original − replay.")
    parser.add_argument("logs", nargs="+", metavar="LOG.mcap", help="leg logs (truncated logs are recovered)")
    parser.add_argument("--save", metavar="OUT.rrd", help="write the recording here instead of opening a viewer")
    parser.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 and print its URL")
    parser.add_argument("--port", type=_port, default=DEFAULT_WEB_PORT, metavar="N",
                        help=f"web viewer HTTP port (default {DEFAULT_WEB_PORT}); the gRPC port is N+1")
    parser.add_argument("--max-points", type=int, default=DEFAULT_MAX_POINTS, metavar="N",
                        help=f"point budget of the recording (default {DEFAULT_MAX_POINTS:,})")
    parser.set_defaults(func=cmd_view)


def cmd_view(args) -> int:
    # Everything that can be checked is checked before the (long) read, not after.
    if args.save and not str(args.save).endswith(".rrd"):
        raise ValueError(f"save: {args.save}: the output must be an .rrd file")
    if args.save:
        check_writable(args.save, "save")
    if args.port + 1 > 65535:
        raise ValueError(f"port: {args.port}: needs port N+1 free for gRPC too")
    if args.web:
        check_web_ports(args.port)
    if not args.save and not args.web and not has_display():
        print("bench view: no display (DISPLAY/WAYLAND_DISPLAY unset): use --save OUT.rrd or --web")
        return 1
    with StopSignals() as stop:
        return _view(args, stop)


def _view(args, stop: StopSignals) -> int:
    temp_dir = None
    if args.save:
        rrd_path = Path(args.save)
    else:
        temp_dir = tempfile.mkdtemp(prefix="bench_view_")
        rrd_path = Path(temp_dir) / "view.rrd"
    try:
        started = time.perf_counter()
        legs, stats = build_recording(args.logs, rrd_path, max_points=args.max_points)
        print(f"recording: {len(legs)} leg(s), {stats.points:,} plot points (budget {args.max_points:,}), "
              f"{stats.map_points:,} map points, {stats.events:,} events; built in "
              f"{time.perf_counter() - started:.1f} s")
        if args.save:
            print(f"saved {rrd_path} ({rrd_path.stat().st_size:,} bytes); open it with: rerun {rrd_path}")
            if not args.web:
                return 0
        if args.web:
            return _serve_web(rrd_path, args.port, stop)
        viewer = subprocess.run(rerun_command() + ["--bind", "127.0.0.1", "--port", "0", str(rrd_path)],
                                env=dict(os.environ, RERUN_ANALYTICS="false"))
        return viewer.returncode
    finally:
        stop.finishing()
        if temp_dir:
            shutil.rmtree(temp_dir, ignore_errors=True)


def _serve_web(rrd_path: Path, web_port: int, stop: StopSignals) -> int:
    """Serve until the server exits or a stop signal (then exit status 0: stopping is how one ends it)."""
    server = None
    with tempfile.TemporaryFile() as log:  # unlinked at once: nothing left behind, however we end
        try:
            with stop.held():
                server = start_web_viewer(rrd_path, web_port, web_port + 1, stderr=log)
            _wait_until_serving(server, web_port, log)
            print(f"web viewer (127.0.0.1 only): {web_viewer_url(web_port, web_port + 1)}  (Ctrl-C to stop)",
                  flush=True)
            return server.wait()
        except _Stopped:
            return 0
        finally:
            stop.finishing()
            if server is not None:
                stop_process(server)


def _wait_until_serving(server: subprocess.Popen, web_port: int, log) -> None:
    """Until both ports accept connections; the server's own reason, without colour codes, if it exits."""
    deadline = time.monotonic() + WEB_START_TIMEOUT_S
    while not (_listening(web_port) and _listening(web_port + 1)):
        if server.poll() is not None:
            detail = _last_log_line(log)
            if "address already in use" in detail.lower() or "os error 98" in detail:
                raise ValueError(f"port: 127.0.0.1:{web_port} or {web_port + 1} was taken as the web viewer started "
                                 f"({detail}); choose another --port")
            raise ValueError(f"web: the web viewer exited with status {server.returncode}"
                             + (f": {detail}" if detail else ""))
        if time.monotonic() > deadline:
            raise ValueError(f"web: the web viewer did not listen on 127.0.0.1:{web_port} within "
                             f"{WEB_START_TIMEOUT_S:g} s")
        time.sleep(0.1)


__all__ = ["EnvelopeDecimator", "TrackDecimator", "LegView", "RecordingStats", "read_leg_view", "build_recording",
           "blueprint_for", "add_parser", "cmd_view", "start_web_viewer", "stop_process", "web_viewer_url", "TIMELINE"]
