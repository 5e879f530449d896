"""RunLogWriter: one leg's MCAP log, batched protobuf channels, flushed at least every second."""
from __future__ import annotations

import json
import math
import os
import platform
import socket
import struct
import threading
import time
from bisect import bisect_left
from collections import Counter
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping

import numpy as np
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.well_known import MessageEncoding
from mcap_protobuf.schema import register_schema

from bench.log import proto
from bench.log.mcap_file import McapFileWriter
from drivers.interfaces import (CanFrameBlock, CanFrameRun, FixQuality, GpsFix, ImuBlock, TableFault, TableMode,
                                TableStatus, TableStatusColumns)
from nav.solution import NavSolution
from bench.log.schema import (
    CAN_FLAG_ERROR,
    CAN_FLAG_EXTENDED_ID,
    CAN_FLAG_FD,
    CAN_FLAG_REMOTE,
    CAN_FLAG_TX,
    DEFAULT_BATCH_SPAN_S,
    DEFAULT_FLUSH_INTERVAL_S,
    DEFAULT_MAX_BATCH_ROWS,
    EVENT_DATA_SEPARATOR,
    LOG_LEVELS,
    NAV_EVENT_LEVELS,
    PROFILE,
    REVIEW_TOPICS,
    TOPIC_EVENTS,
    TOPIC_GPS_FIX,
    TOPIC_IMU_BLOCK,
    TOPIC_NAV_SOLUTION,
    TOPIC_RAW_CAN,
    TOPIC_RAW_SERIAL_PREFIX,
    TOPIC_TABLE_STATE,
    TOPIC_TABLE_STATUS,
    LogTimeError,
    seconds_to_ns,
)

GPS_TRACK_RGBA = (0.1, 0.7, 0.2, 1.0)  # green on Rerun's / Foxglove's maps
ZSTD_LEVEL = 1  # the log's chunks' zstd level (see RunLogWriter.__init__)


def _software_version() -> str:
    try:
        return importlib_metadata.version("rsins-bench")
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def _package_version(name: str) -> str:
    try:
        return importlib_metadata.version(name)
    except importlib_metadata.PackageNotFoundError:
        return "unknown"


def _media_type_for(path: Path) -> str:
    return {".toml": "application/toml", ".json": "application/json", ".yaml": "application/yaml",
            ".yml": "application/yaml"}.get(path.suffix.lower(), "text/plain")


class RunLogWriter:
    """Writes one leg's MCAP log. Thread-safe; use as a context manager or call ``close``.

    ``campaign_file``: the campaign file (attached verbatim). ``imu_spec``: a mapping
    (attached as JSON), a path (attached verbatim) or TOML text. ``metadata``: extra
    key/value strings for the ``rsins.run`` metadata record. ``raw_serial`` and
    ``raw_can`` switch those forensic channels off (their write calls become no-ops).
    ``message_indexes=False`` drops the per-chunk message indexes (smaller file).
    ``batch_span_s`` / ``max_batch_rows``: how much log time / how many rows one
    batched message (table status, nav, CAN) holds; pending rows are written at
    the latest on the next flush deadline.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        campaign_file: str | os.PathLike | None = None,
        imu_spec: Mapping | str | os.PathLike | None = None,
        metadata: Mapping[str, str] | None = None,
        raw_serial: bool = True,
        raw_can: bool = True,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        chunk_size_bytes: int = 4 * 1024 * 1024,
        message_indexes: bool = True,
        batch_span_s: float = DEFAULT_BATCH_SPAN_S,
        max_batch_rows: int = DEFAULT_MAX_BATCH_ROWS,
        wall_clock_ns: Callable[[], int] = time.time_ns,
    ):
        if not 0 < flush_interval_s <= 1.0:
            raise ValueError("flush_interval_s: must be in (0, 1] s (a crash may lose at most 1 s)")
        if not batch_span_s > 0 or max_batch_rows < 1:
            raise ValueError("batch_span_s and max_batch_rows: must be > 0 and >= 1")
        self.batch_span_s = float(batch_span_s)
        self.max_batch_rows = int(max_batch_rows)
        self._pending: dict[tuple[str, str], _PendingBatch] = {}  # (topic, bus) -> rows not yet written
        self._can_appenders: dict[str, tuple] = {}  # bus -> its raw CAN batch's column appends
        self.path = Path(path)
        self.raw_serial = raw_serial
        self.raw_can = raw_can
        self.flush_interval_s = flush_interval_s
        self._wall_clock_ns = wall_clock_ns
        self._file = open(self.path, "wb")
        # Message indexes (~25 % of a 200 Hz log) only speed up seeking inside a chunk;
        # our reader does not need them, other MCAP tools may. The file is the one mcap-python's
        # Writer would write (zstd chunks, every index, statistics, summary offsets) at ~1/5 of its CPU
        # a message (benchmarks/mcap_writer.py). zstd level 1, not mcap-python's 3: half the flusher's
        # CPU (~3 instead of ~6 ns an uncompressed byte) for a ~7 % larger file (docs/architecture.md).
        self._mcap = McapFileWriter(self._file, chunk_size=chunk_size_bytes, compression="zstd",
                                    message_indexes=message_indexes, compression_level=ZSTD_LEVEL)
        self._lock = threading.RLock()  # the MCAP writer is not thread-safe; the flusher shares it
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._sequence: Counter[str] = Counter()
        self._serial_offset_bytes: Counter[str] = Counter()
        self._last_table_state: tuple | None = None
        self._unflushed = False
        self._review: list[tuple] = []  # review-topic messages until the next flush
        self._closed = False
        self._failed: OSError | None = None  # an error of the background flush, raised to the writer
        self.flushes = 0
        self._mcap.start(profile=PROFILE, library=f"rsins-bench/{_software_version()} (bench.log.mcap_file)")
        self._write_self_description(campaign_file, imu_spec, metadata)
        self._mcap.flush()  # header, metadata and attachments reach the OS before any data
        self._stop_flusher = threading.Event()
        self._flusher = threading.Thread(target=self._flush_periodically, name="mcap-log-flush", daemon=True)
        self._flusher.start()

    # ----------------------------------------------------------------- self-description
    def _write_self_description(self, campaign_file, imu_spec, metadata) -> None:
        now_ns = self._wall_clock_ns()
        run = {
            "software": "rsins-bench",
            "software_version": _software_version(),
            "host": socket.gethostname(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "started_utc": datetime.fromtimestamp(now_ns * 1e-9, timezone.utc).isoformat(),
            "mcap_version": _package_version("mcap"),
            "protobuf_version": _package_version("protobuf"),
            "foxglove_schemas_protobuf_version": _package_version("foxglove-schemas-protobuf"),
            "raw_serial": str(self.raw_serial).lower(),
            "raw_can": str(self.raw_can).lower(),
            "flush_interval_s": repr(self.flush_interval_s),
            "log_time": "device/simulated time of the measurement, integer ns",
            "publish_time": "wall time written, Unix ns",
        }
        if campaign_file is not None:
            run["campaign_file"] = str(campaign_file)
        run.update({str(k): str(v) for k, v in (metadata or {}).items()})
        self._mcap.add_metadata("rsins.run", run)
        if campaign_file is not None:
            campaign_path = Path(campaign_file)
            self._mcap.add_attachment(now_ns, 0, f"campaign/{campaign_path.name}",
                                      _media_type_for(campaign_path), campaign_path.read_bytes())
        if imu_spec is not None:
            if isinstance(imu_spec, Mapping):
                name, media, data = "imu_spec.json", "application/json", json.dumps(
                    imu_spec, indent=2, sort_keys=True, default=_json_default).encode()
            elif isinstance(imu_spec, os.PathLike):
                spec_path = Path(imu_spec)
                name, media, data = f"imu_spec/{spec_path.name}", _media_type_for(spec_path), spec_path.read_bytes()
            else:
                name, media, data = "imu_spec.toml", "application/toml", str(imu_spec).encode()
            self._mcap.add_attachment(now_ns, 0, name, media, data)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        with self._lock:
            self._check_open()
            self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, name: str, data: bytes | str, media_type: str = "text/plain",
                       log_time_s: float = 0.0) -> None:
        with self._lock:
            self._check_open()
            payload = data.encode() if isinstance(data, str) else bytes(data)
            self._mcap.add_attachment(self._wall_clock_ns(), seconds_to_ns(log_time_s), name, media_type, payload)

    # ----------------------------------------------------------------- plumbing
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: log writer is closed")
        if self._failed is not None:
            raise self._failed

    def _channel_id(self, topic: str, message_class) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is None:
            schema_name = message_class.DESCRIPTOR.full_name
            schema_id = self._schemas.get(schema_name)
            if schema_id is None:
                # The schema is a FileDescriptorSet with its dependencies: self-describing.
                schema_id = self._schemas[schema_name] = register_schema(self._mcap, message_class)
            channel_id = self._channels[topic] = self._mcap.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=schema_id)
        return channel_id

    def _write(self, topic: str, message, log_time_ns: int, publish_time_ns: int) -> None:
        # Caller holds the lock.
        self._write_serialized(topic, type(message), message.SerializeToString(), log_time_ns, publish_time_ns)

    def _write_serialized(self, topic: str, message_class, data: bytes, log_time_ns: int,
                          publish_time_ns: int) -> None:
        """``_write`` of a message already serialized (``data``: a ``message_class`` message's bytes)."""
        # Caller holds the lock.
        sequence = self._sequence[topic]
        self._sequence[topic] += 1
        self._unflushed = True
        if topic in REVIEW_TOPICS:
            # Held for the review chunk of the next flush (registered there too, so the
            # channel record sits in a review chunk).
            self._review.append((topic, message_class, data, log_time_ns, publish_time_ns, sequence))
            return
        channel_id = self._channels.get(topic) or self._channel_id(topic, message_class)
        self._mcap.add_message(channel_id, log_time_ns, data, publish_time_ns, sequence)

    def _write_review_chunk(self) -> None:
        """End the open (bulky) chunk, then write the held review messages: they get
        chunk(s) of their own, which ``read_chunks`` can pick from the chunk index."""
        # Caller holds the lock.
        if not self._review:
            return
        self._mcap.flush()
        held, self._review = self._review, []
        add, channels = self._mcap.add_message, self._channels
        for topic, message_class, data, log_time_ns, publish_time_ns, sequence in held:
            add(channels.get(topic) or self._channel_id(topic, message_class), log_time_ns, data, publish_time_ns,
                sequence)

    def _flush_periodically(self) -> None:
        # Fixed wall-clock deadlines, so the time a flush takes does not stretch the period.
        next_flush_s = time.monotonic() + self.flush_interval_s
        while not self._stop_flusher.wait(max(0.0, next_flush_s - time.monotonic())):
            try:
                self.flush()
            except OSError as exc:  # e.g. disk full: the writing thread raises it at its next call
                self._failed = exc
                return
            next_flush_s = max(next_flush_s + self.flush_interval_s, time.monotonic())

    def flush(self) -> None:
        """Write pending batches, finish the open chunk and hand everything to the OS (no fsync)."""
        with self._lock:
            if self._closed:
                return
            self._write_pending(force=True)
            if not self._unflushed:
                return
            self._write_review_chunk()
            self._mcap.flush()
            self._unflushed = False
            self.flushes += 1

    def close(self) -> None:
        """Write the summary (indexes, statistics) and footer, fsync, close.

        After a write error (disk full) the file is closed as far as it can be and the error
        is raised once more; the reader recovers what reached the disk.
        """
        if self._closed:
            return
        self._stop_flusher.set()
        self._flusher.join(timeout=5.0)
        with self._lock:
            try:
                if self._failed is None:
                    self._write_pending(force=True)
                    self._write_review_chunk()
                    self._mcap.finish()
                    self._file.flush()
                    os.fsync(self._file.fileno())
            finally:
                self._closed = True
                try:
                    self._file.close()
                except OSError:
                    pass

    def __enter__(self) -> "RunLogWriter":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # ----------------------------------------------------------------- channels
    def write_imu_block(self, block: ImuBlock) -> None:
        """One message per block; log time = device time of its first sample."""
        samples = block.samples
        if len(samples) == 0:
            return
        data = imu_block_message_bytes(samples)
        log_time_ns = seconds_to_ns(float(samples["device_time_s"][0]))
        with self._lock:
            self._check_open()
            self._write_serialized(TOPIC_IMU_BLOCK, proto.ImuBlock, data, log_time_ns, self._wall_clock_ns())

    def write_table_status(self, statuses: TableStatus | Iterable[TableStatus]) -> None:
        """Table status reports, buffered into ~1 s batches; a change of mode,
        in-position or faults also goes to /table/state at once."""
        if type(statuses) is TableStatusColumns:  # columns already (the lockstep bench's batches)
            if len(statuses):
                self._write_table_status_arrays(statuses)
            return
        if isinstance(statuses, TableStatus):
            statuses = (statuses,)
        statuses = list(statuses)
        if not statuses:
            return
        # TableStatus is a NamedTuple: one zip makes the columns
        time_s, angle_rad, rate_rad_s, mode, in_position, faults, ack_counter = zip(*statuses)
        self.write_table_status_columns(
            time_s=time_s, angle_rad=angle_rad, rate_rad_s=rate_rad_s, mode=_plain(mode, int),
            in_position=_plain(in_position, bool), faults=_plain(faults, int), ack_counter=ack_counter)

    def write_table_status_columns(self, *, time_s, angle_rad, rate_rad_s, mode=None, in_position=None,
                                   faults=None, ack_counter=None) -> None:
        """The same as ``write_table_status`` from equal-length columns (lists or arrays);
        omitted columns are 0/False. For a fast producer (or a synthetic log)."""
        columns = _columns(time_s=time_s, angle_rad=angle_rad, rate_rad_s=rate_rad_s, mode=mode,
                           in_position=in_position, faults=faults, ack_counter=ack_counter,
                           defaults={"mode": 0, "in_position": False, "faults": 0, "ack_counter": 0})
        if columns is None:
            return
        # the rows wait as arrays, as TableStatusColumns' do (one kind of pending row, one serialiser)
        arrays = tuple(_number_array(name, columns[name]) for name in TableStatusColumns.FIELDS)
        with self._lock:
            self._check_open()
            publish_time_ns = self._wall_clock_ns()
            modes, in_pos, fault_bits = columns["mode"], columns["in_position"], columns["faults"]
            # Only rows whose state differs from the previous row are visited (a few per leg).
            for k in _change_indices(self._last_table_state, modes, in_pos, fault_bits):
                state = (TableMode(modes[k]), bool(in_pos[k]), TableFault(fault_bits[k]))
                reason = "first" if self._last_table_state is None else "changed"
                self._write_table_state(columns["time_s"][k], *state, reason, publish_time_ns)
            self._buffer_table_rows(arrays)

    def _write_table_status_arrays(self, statuses: TableStatusColumns) -> None:
        """``write_table_status_columns`` of TableStatusColumns, its checks and state changes done
        on the arrays (a batch is ~100 statuses a second: one compiled pass, not a loop per row); the same rows."""
        from bench.log.kernels import table_status_changes  # numba loads with the first batch, not the writer

        time_s = statuses.time_s
        modes, in_pos, fault_bits = statuses.mode, statuses.in_position, statuses.faults
        with self._lock:
            last = self._last_table_state
            last_mode, last_in_pos, last_faults = (0, 0, 0) if last is None else tuple(map(int, last))
            # one compiled pass: the log-time check and the rows whose state changed (as numpy did it)
            bad, changed = table_status_changes(time_s, modes, in_pos, fault_bits, last is not None, last_mode,
                                                last_in_pos, last_faults)
            if bad >= 0:
                raise LogTimeError(f"log time must be finite and >= 0 s, got {float(time_s[bad])!r}")
            self._check_open()
            publish_time_ns = self._wall_clock_ns()
            for k in changed.tolist():  # a few per leg
                reason = "first" if self._last_table_state is None else "changed"
                self._write_table_state(float(time_s[k]), TableMode(int(modes[k])), bool(in_pos[k]),
                                        TableFault(int(fault_bits[k])), reason, publish_time_ns)
            self._buffer_table_rows((time_s, statuses.angle_rad, statuses.rate_rad_s, modes, in_pos, fault_bits,
                                     statuses.ack_counter))

    def _buffer_table_rows(self, arrays: tuple) -> None:
        """Rows (``TableStatusColumns.FIELDS``' arrays) into the pending table-status batch; full
        batches written (the cuts of ``_write_full_batches``). The arrays are kept, not copied (the
        driver's are new each poll): nothing may write into them afterwards."""
        # Caller holds the lock.
        pending = self._pending.get((TOPIC_TABLE_STATUS, ""))
        if pending is None:
            pending = self._pending[(TOPIC_TABLE_STATUS, "")] = _TablePending(TOPIC_TABLE_STATUS, "")
        time_s = arrays[0]
        if not pending.rows:
            pending.first_time_s = float(time_s[0])
        pending.segments.append(arrays)
        pending.rows += len(time_s)
        # a batch is due once a row is a span after the first one (rows come in time order) or it is full
        if float(time_s[-1]) >= pending.first_time_s + self.batch_span_s or pending.rows >= self.max_batch_rows:
            self._write_table_batches(pending, force=False)

    def _write_table_batches(self, pending: "_TablePending", force: bool) -> None:
        """``_write_full_batches`` of the table-status rows: the same cuts, each batch serialised
        from its pieces of the segments' arrays (``table_status_batch_bytes``), never concatenated."""
        # Caller holds the lock.
        segments, span_s, max_rows = pending.segments, self.batch_span_s, self.max_batch_rows
        while segments:
            # the batch ends at the first row one span after its first (rows come in time order),
            # or at max_rows: segments[:i] whole and the first k rows of segments[i]
            end_s = float(segments[0][0][0]) + span_s
            rows = 0
            for i, segment in enumerate(segments):
                times = segment[0]
                m = len(times)
                k = m if float(times[-1]) < end_s else int(times.searchsorted(end_s))
                k = min(k, max_rows - rows)
                rows += k
                if k < m or rows >= max_rows:
                    break
            else:  # no row a span after the first yet, and fewer than max_rows
                if not force:
                    break  # keep buffering until it is full or the flush deadline
            if rows == 0:  # (a first row a span after itself: a huge time) one row, as bisect's cut gave
                i, k, rows = 0, 1, 1
            segment = segments[i]
            pieces = segments[:i]
            if k:
                pieces.append(segment if k == len(segment[0]) else tuple(column[:k] for column in segment))
            if k == len(segment[0]):
                del segments[:i + 1]
            else:
                del segments[:i]
                segments[0] = tuple(column[k:] for column in segment) if k else segment
            pending.rows -= rows
            data = (table_status_batch_bytes(*pieces[0]) if len(pieces) == 1
                    else table_status_batch_bytes(*map(_Pieces, zip(*pieces))))
            self._write_serialized(TOPIC_TABLE_STATUS, proto.TableStatusBatch, data,
                                   seconds_to_ns(float(pieces[0][0][0])), self._wall_clock_ns())
        if segments:
            pending.first_time_s = float(segments[0][0][0])

    def write_table_state(self, time_s: float, mode: TableMode, in_position: bool, faults: TableFault,
                          reason: str = "") -> None:
        """An explicit state record (e.g. a command or a fault seen by the controller)."""
        with self._lock:
            self._check_open()
            self._write_table_state(time_s, TableMode(mode), bool(in_position), TableFault(faults),
                                    reason, self._wall_clock_ns())

    def _write_table_state(self, time_s, mode, in_position, faults, reason, publish_time_ns) -> None:
        self._last_table_state = (mode, in_position, faults)
        fault_names = [flag.name for flag in TableFault if flag and flag in faults]
        message = proto.TableState(time_s=time_s, mode=int(mode), in_position=in_position,
                                   faults=int(faults), fault_names=fault_names, reason=reason)
        self._write(TOPIC_TABLE_STATE, message, seconds_to_ns(time_s), publish_time_ns)

    def write_gps_fixes(self, fixes: GpsFix | Iterable[GpsFix], frame_id: str = "gps") -> None:
        """GPS fixes as foxglove.LocationFix (degrees, for maps); the exact radians and the
        GpsFix fields LocationFix lacks go in its metadata, so a fix reads back equal."""
        if isinstance(fixes, GpsFix):
            fixes = (fixes,)
        with self._lock:
            self._check_open()
            publish_time_ns = self._wall_clock_ns()
            frame = _string_field(b"\x3a", frame_id)
            for fix in fixes:
                log_time_ns = seconds_to_ns(fix.time_s)
                self._write_serialized(TOPIC_GPS_FIX, LocationFix, location_fix_message_bytes(fix, log_time_ns, frame),
                                       log_time_ns, publish_time_ns)

    def write_nav_solutions(self, solutions: NavSolution | Iterable[NavSolution]) -> None:
        """Nav solutions as the nav loop emits them (a list per IMU block), buffered into ~1 s batches."""
        if isinstance(solutions, NavSolution):
            solutions = (solutions,)
        solutions = list(solutions)
        if not solutions:
            return
        self.write_nav_solution_columns(
            time_s=[s.time_s for s in solutions], lat_rad=[s.lat_rad for s in solutions],
            lon_rad=[s.lon_rad for s in solutions], height_m=[s.height_m for s in solutions],
            vel_east_mps=[s.vel_enu_mps[0] for s in solutions], vel_north_mps=[s.vel_enu_mps[1] for s in solutions],
            vel_up_mps=[s.vel_enu_mps[2] for s in solutions], roll_rad=[s.roll_rad for s in solutions],
            pitch_rad=[s.pitch_rad for s in solutions], heading_rad=[s.heading_rad for s in solutions],
            position_error_north_m=[s.position_error_north_m for s in solutions],
            position_error_east_m=[s.position_error_east_m for s in solutions],
            status=[int(s.status) for s in solutions], table_angle_rad=[s.table_angle_rad for s in solutions],
            ship_heading_error_rad=[math.nan if s.ship_heading_error_rad is None else s.ship_heading_error_rad
                                    for s in solutions])

    def write_nav_solution_columns(self, *, time_s, lat_rad, lon_rad, height_m, vel_east_mps, vel_north_mps,
                                   vel_up_mps, roll_rad, pitch_rad, heading_rad, position_error_north_m=None,
                                   position_error_east_m=None, status=None, table_angle_rad=None,
                                   ship_heading_error_rad=None) -> None:
        """The same as ``write_nav_solutions`` from equal-length columns; the horizontal
        error is computed here. Omitted errors, table angle and ship-heading error are NaN, status 0."""
        nan = float("nan")
        columns = _columns(time_s=time_s, lat_rad=lat_rad, lon_rad=lon_rad, height_m=height_m,
                           vel_east_mps=vel_east_mps, vel_north_mps=vel_north_mps, vel_up_mps=vel_up_mps,
                           roll_rad=roll_rad, pitch_rad=pitch_rad, heading_rad=heading_rad,
                           position_error_north_m=position_error_north_m,
                           position_error_east_m=position_error_east_m, status=status,
                           table_angle_rad=table_angle_rad, ship_heading_error_rad=ship_heading_error_rad,
                           defaults={"position_error_north_m": nan, "position_error_east_m": nan, "status": 0,
                                     "table_angle_rad": nan, "ship_heading_error_rad": nan})
        if columns is None:
            return
        columns["position_error_horizontal_m"] = np.hypot(columns["position_error_north_m"],
                                                          columns["position_error_east_m"]).tolist()
        with self._lock:
            self._check_open()
            self._buffer_rows(TOPIC_NAV_SOLUTION, "", columns)

    def write_event(self, time_s: float, message: str, *, level: str = "info", name: str = "campaign",
                    data: Mapping | None = None) -> None:
        """A campaign event or operator message (foxglove.Log); ``data`` rides along as JSON."""
        if level not in LOG_LEVELS:
            raise ValueError(f"level: must be one of {', '.join(LOG_LEVELS)}, got {level!r}")
        text = message
        if data:
            text += EVENT_DATA_SEPARATOR + json.dumps(dict(data), sort_keys=True, default=_json_default)
        log_time_ns = seconds_to_ns(time_s)
        record = Log(level=LOG_LEVELS[level], message=text, name=name)
        record.timestamp.FromNanoseconds(log_time_ns)
        with self._lock:
            self._check_open()
            self._write(TOPIC_EVENTS, record, log_time_ns, self._wall_clock_ns())

    def write_nav_event(self, event) -> None:
        """A ``nav.loop.NavEvent`` (usable directly as ``NavLoop.subscribe_events`` callback)."""
        self.write_event(event.time_s, event.message, level=NAV_EVENT_LEVELS.get(event.kind, "info"),
                         name=f"nav.{event.kind}", data=event.data)

    def write_can_frame(self, frame, *, time_s: float | None = None, bus: str | None = None,
                        tx: bool | None = None) -> None:
        """A python-can ``Message`` (or anything with its attributes), a ``CanFrameRun`` or a
        ``CanFrameBlock``, buffered into a ~1 s batch of its bus. Log time = ``time_s`` if given
        (e.g. simulated time) else the frame's bus time stamp."""
        if not self.raw_can:
            return
        kind = type(frame)
        if kind is CanFrameRun or kind is CanFrameBlock:
            return self._write_can_run(frame, time_s, bus, tx)
        if kind is _CAN_MESSAGE:  # python-can's own: its attributes are there (a heartbeat 10 a second)
            flags = ((CAN_FLAG_EXTENDED_ID if frame.is_extended_id else 0) | (CAN_FLAG_REMOTE if frame.is_remote_frame
                     else 0) | (CAN_FLAG_ERROR if frame.is_error_frame else 0) | (CAN_FLAG_FD if frame.is_fd else 0))
            if (not frame.is_rx) if tx is None else tx:
                flags |= CAN_FLAG_TX
            bus_time_s = float(frame.timestamp or 0.0)
            if bus is None:
                bus = str(frame.channel or "")
        else:
            flags = ((CAN_FLAG_EXTENDED_ID if getattr(frame, "is_extended_id", False) else 0)
                     | (CAN_FLAG_REMOTE if getattr(frame, "is_remote_frame", False) else 0)
                     | (CAN_FLAG_ERROR if getattr(frame, "is_error_frame", False) else 0)
                     | (CAN_FLAG_FD if getattr(frame, "is_fd", False) else 0))
            if (not getattr(frame, "is_rx", True)) if tx is None else tx:
                flags |= CAN_FLAG_TX
            bus_time_s = float(getattr(frame, "timestamp", 0.0) or 0.0)
            if bus is None:
                bus = str(getattr(frame, "channel", "") or "")
        log_time_s = bus_time_s if time_s is None else time_s
        if not 0.0 <= log_time_s < math.inf:  # NaN fails both comparisons
            raise LogTimeError(f"log time must be finite and >= 0 s, got {float(log_time_s)!r}")
        # one row, one segment of the bus's pending batch (its columns are made when the batch is written)
        segment = (log_time_s, bus_time_s, int(frame.arbitration_id), flags, bytes(frame.data))
        with self._lock:
            if self._closed or self._failed is not None:
                self._check_open()
            pending = self._can_appenders.get(bus) if type(bus) is str else None
            if pending is None:
                pending = self._can_row_appenders(str(bus))
            times = pending.times
            times.append(log_time_s)
            pending.segments.append(segment)
            pending.rows += 1
            if log_time_s >= times[0] + self.batch_span_s or pending.rows >= self.max_batch_rows:
                self._write_full_batches(pending, force=False)

    def _write_can_run(self, run: CanFrameRun | CanFrameBlock, time_s: float | None, bus: str | None,
                       tx: bool | None) -> None:
        """The frames of a run or block: one row each, like ``write_can_frame`` of each frame in turn
        (kept as one segment: the block's ids array and payload bytes as they are)."""
        bus_time_s = float(run.timestamp or 0.0)
        log_time_s = bus_time_s if time_s is None else time_s
        if not (math.isfinite(float(log_time_s)) and log_time_s >= 0):
            raise LogTimeError(f"log time must be finite and >= 0 s, got {float(log_time_s)!r}")
        n = run.count
        if n == 0:
            return
        ids = run.ids if type(run) is CanFrameBlock else int(run.arbitration_id)
        self._add_can_segment(str(bus or ""), log_time_s, (log_time_s, bus_time_s, ids, CAN_FLAG_TX if tx else 0,
                                                           bytes(run.data), n, run.dlc), n)

    def _add_can_segment(self, bus: str, log_time_s: float, segment: tuple, rows: int) -> None:
        """``segment`` (``_CanPending``'s) into the pending batch of ``bus``; full batches written."""
        with self._lock:
            self._check_open()
            pending = self._can_appenders.get(bus)
            if pending is None:
                pending = self._can_row_appenders(bus)
            times = pending.times
            times.append(log_time_s)
            pending.segments.append(segment)
            pending.rows += rows
            if log_time_s >= times[0] + self.batch_span_s or pending.rows >= self.max_batch_rows:
                self._write_full_batches(pending, force=False)

    def _can_row_appenders(self, bus: str) -> "_CanPending":
        """The pending raw CAN batch of ``bus`` (made on its first frame)."""
        # Caller holds the lock.
        pending = self._pending.get((TOPIC_RAW_CAN, bus))
        if pending is None:
            pending = self._pending[(TOPIC_RAW_CAN, bus)] = _CanPending(TOPIC_RAW_CAN, bus)
        self._can_appenders[bus] = pending
        return pending

    def write_can_frame_columns(self, *, time_s, id, data, bus: str = "", bus_time_s=None, flags=None) -> None:
        """Frames of one bus from equal-length columns: ``data`` a list of payloads
        (bytes), ``flags`` CAN_FLAG_* bits (default 0), ``bus_time_s`` default ``time_s``."""
        if not self.raw_can:
            return
        payloads = [bytes(d) for d in data]
        columns = _columns(time_s=time_s, bus_time_s=time_s if bus_time_s is None else bus_time_s, id=id,
                           flags=flags, length_bytes=[len(d) for d in payloads], data=payloads,
                           defaults={"flags": 0})
        if columns is None:
            return
        for row in zip(columns["time_s"], columns["bus_time_s"], columns["id"], columns["flags"], columns["data"]):
            self._add_can_segment(str(bus), row[0], (row[0], float(row[1]), int(row[2]), int(row[3]), row[4]), 1)

    def write_serial_chunk(self, port: str, data: bytes, time_s: float) -> None:
        """Bytes as read from serial ``port`` (logical name, e.g. "imu") at clock time ``time_s``."""
        if not self.raw_serial or not data:
            return
        if not port or "/" in port:
            raise ValueError(f"port: a logical name without '/', got {port!r}")
        with self._lock:
            self._check_open()
            message = proto.SerialChunk(port=port, data=bytes(data), time_s=time_s,
                                        offset_bytes=self._serial_offset_bytes[port])
            self._serial_offset_bytes[port] += len(data)
            self._write(TOPIC_RAW_SERIAL_PREFIX + port, message, seconds_to_ns(time_s), self._wall_clock_ns())


    def write_encoded(self, records, schemas: Mapping[str, Any]) -> None:
        """Messages already encoded (``bench replay``: copied verbatim from the leg's log, or batches
        encoded by bench/log/copy.py), written in the order given: ``records`` (topic, log time ns,
        publish time ns, payload bytes); ``schemas``: topic -> its protobuf message class, or (schema
        name, schema encoding, schema data, message encoding) as in the source log, for a topic's first
        message. One lock for all (no row batching); review-topic records go into chunks of their own,
        as the writer keeps them (write them apart from the bulky ones)."""
        if not records:
            return
        with self._lock:
            self._check_open()
            review = any(record[0] in REVIEW_TOPICS for record in records)
            if review:
                self._mcap.flush()  # end the bulky chunk: these (and their channels) go in one of their own
            ids = {}
            for topic in {record[0] for record in records}:
                channel_id = self._channels.get(topic)
                if channel_id is None:
                    schema = schemas[topic]
                    if not isinstance(schema, tuple):
                        channel_id = self._channel_id(topic, schema)
                    else:
                        name, encoding, data, message_encoding = schema
                        schema_id = self._schemas.get(name)
                        if schema_id is None:
                            schema_id = self._schemas[name] = self._mcap.register_schema(name, encoding, bytes(data))
                        channel_id = self._channels[topic] = self._mcap.register_channel(
                            topic=topic, message_encoding=message_encoding, schema_id=schema_id)
                ids[topic] = channel_id
            self._mcap.add_messages(records, ids, self._sequence)
            if review:
                self._mcap.flush()
            self._unflushed = True

    # ----------------------------------------------------------------- batching
    def _buffer_rows(self, topic: str, bus: str, columns: dict[str, list]) -> None:
        # Caller holds the lock.
        pending = self._pending.get((topic, bus))
        if pending is None:
            pending = self._pending[(topic, bus)] = _PendingBatch(topic, bus, {name: [] for name in columns})
        for name, values in columns.items():
            pending.columns[name].extend(values)
        self._write_full_batches(pending, force=False)

    def _write_pending(self, force: bool) -> None:
        for pending in self._pending.values():
            self._write_full_batches(pending, force)

    def _write_full_batches(self, pending: "_PendingBatch", force: bool) -> None:
        """Write the rows of ``pending`` that fill a batch (all of them when ``force``)."""
        if type(pending) is _CanPending:
            return self._write_can_batches(pending, force)
        if type(pending) is _TablePending:
            return self._write_table_batches(pending, force)
        times = pending.columns["time_s"]
        while times:
            # Rows come in time order: the batch ends at the first row one span after its first.
            end = bisect_left(times, times[0] + self.batch_span_s)
            if end >= len(times) and len(times) < self.max_batch_rows and not force:
                return  # the span is not full yet: keep buffering until it is or the flush deadline
            end = max(1, min(end, len(times), self.max_batch_rows))
            batch = {name: values[:end] for name, values in pending.columns.items()}
            for values in pending.columns.values():
                del values[:end]
            log_time_ns = seconds_to_ns(batch["time_s"][0])
            self._write_serialized(pending.topic, proto.NavSolutionBatch, nav_solution_batch_bytes(batch),
                                   log_time_ns, self._wall_clock_ns())


    def _write_can_batches(self, pending: "_CanPending", force: bool) -> None:
        """``_write_full_batches`` of a raw CAN batch: the same cuts (a batch ends at the first row one
        span after its first, or at ``max_batch_rows``), its message serialised from the segments'
        arrays (``can_batch_message_bytes``)."""
        # Caller holds the lock.
        times, segments = pending.times, pending.segments
        while segments:
            # a segment's rows share its log time: the span ends at a segment's start
            end = bisect_left(times, times[0] + self.batch_span_s)
            if end >= len(times) and pending.rows < self.max_batch_rows and not force:
                return
            rows = sum([1 if len(segment) == 5 else segment[5] for segment in segments[:end]]) if end < len(
                segments) else pending.rows
            if 0 < rows <= self.max_batch_rows:  # whole segments (the common case)
                batch = segments[:end]
                del segments[:end], times[:end]
                pending.rows -= rows
                self._write_serialized(TOPIC_RAW_CAN, proto.CanFrameBatch, can_batch_message_bytes(batch, pending.bus),
                                       seconds_to_ns(batch[0][0]), self._wall_clock_ns())
                continue
            rows = max(1, min(rows, pending.rows, self.max_batch_rows))
            batch, taken = [], 0
            while taken < rows:  # whole segments, the last one cut at max_batch_rows
                segment = segments[0]
                n = 1 if len(segment) == 5 else segment[5]
                if taken + n > rows:
                    k = rows - taken
                    head, tail = _split_can_segment(segment, k)
                    batch.append(head)
                    segments[0] = tail
                    taken += k
                    break
                batch.append(segments.pop(0))
                times.pop(0)
                taken += n
            pending.rows -= taken
            data = can_batch_message_bytes(batch, pending.bus)
            self._write_serialized(TOPIC_RAW_CAN, proto.CanFrameBatch, data, seconds_to_ns(batch[0][0]),
                                   self._wall_clock_ns())


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _packed(field_number: int, payload: bytes) -> bytes:
    """A packed repeated field: key (wire type 2), length, the values' bytes."""
    return _varint(field_number << 3 | 2) + _varint(len(payload)) + payload


def _packed_varints(field_number: int, values: np.ndarray) -> bytes:
    raw = values.tobytes()
    if values.itemsize == 1 and raw.isascii():  # all < 0x80 (sequence 0..127, status bits): a byte each, the value
        return _packed(field_number, raw)
    return _packed(field_number, b"".join(_varint(v) for v in values.tolist()))


def imu_block_message_bytes(samples: np.ndarray) -> bytes:
    """The serialized ``proto.ImuBlock`` of a non-empty ``IMU_SAMPLE_DTYPE`` array: the bytes
    ``SerializeToString`` gives (fields in number order, each packed), without building the
    message (filling its ten repeated fields from lists cost ~0.1 ms a 200-sample block)."""
    n = len(samples)
    doubles = np.empty((7, n), dtype="<f8")  # fields 1-7: time, dtheta x y z, dv x y z
    doubles[0] = samples["device_time_s"]
    doubles[1:4] = samples["dtheta_rad"].T
    doubles[4:7] = samples["dv_mps"].T
    raw, size = doubles.tobytes(), 8 * n
    length = _varint(size)
    parts = [_varint(number << 3 | 2) + length + raw[(number - 1) * size:number * size] for number in range(1, 8)]
    parts.append(_packed_varints(8, samples["sequence"]))
    parts.append(_packed_varints(9, samples["status"]))
    parts.append(_packed(10, samples["temperature_c"].astype("<f4", copy=False).tobytes()))
    return b"".join(parts)


class _CanPending:
    """A bus's raw CAN rows not yet written, as segments in order: one frame (log time, bus time,
    id, flags, payload), or the frames of a run or block that share a log time (log time, bus time,
    ids (an array, or one id for a run), flags, payloads end to end, frames, dlc). ``times``: each
    segment's log time (rows come in time order), ``rows``: how many frames in all."""

    __slots__ = ("topic", "bus", "segments", "times", "rows")

    def __init__(self, topic: str, bus: str):
        self.topic, self.bus = topic, bus
        self.segments: list[tuple] = []
        self.times: list[float] = []
        self.rows = 0


def _split_can_segment(segment: tuple, k: int) -> tuple[tuple, tuple]:
    """A run or block segment as its first ``k`` frames and the rest."""
    log_time_s, bus_time_s, ids, flags, data, n, dlc = segment
    head_ids, tail_ids = (ids[:k], ids[k:]) if isinstance(ids, np.ndarray) else (ids, ids)
    return ((log_time_s, bus_time_s, head_ids, flags, data[:k * dlc], k, dlc),
            (log_time_s, bus_time_s, tail_ids, flags, data[k * dlc:], n - k, dlc))


try:  # python-can's Message, whose attributes write_can_frame reads without getattr's defaults
    from can import Message as _CAN_MESSAGE
except ImportError:  # pragma: no cover - the bench installs python-can; anything else takes the getattr way
    _CAN_MESSAGE = None


_pack_double = struct.Struct("<d").pack
_VARINT_CACHE: dict[int, bytes] = {}


def _uint32_varint(value: int, what: str) -> bytes:
    """``_varint`` of a uint32 (a few distinct ones: ids, flags, lengths), remembered."""
    out = _VARINT_CACHE.get(value)
    if out is None:
        if not 0 <= value <= 0xFFFFFFFF:
            raise ValueError(f"{what}: {value} is not a uint32")
        out = _varint(value)
        if len(_VARINT_CACHE) < 4096:  # bounded: a bus of many ids just computes the rest
            _VARINT_CACHE[value] = out
    return out


_VARINT_CACHE.update((value, _varint(value)) for value in range(2048))  # the 11-bit ids, flags, lengths


def _uint32_varints(values: np.ndarray, what: str) -> bytes:
    """The varints of uint32 ``values`` (an int64 array) end to end (protobuf's packed encoding): a
    lockstep table's blocks repeat a few patterns of two ids, remembered whole (bounded); any other
    from the cache of single values."""
    key = np.asarray(values, np.int64).tobytes()
    out = _ID_PATTERNS.get(key)
    if out is None:
        values = values.tolist()
        try:
            out = b"".join(map(_VARINT_CACHE.__getitem__, values))
        except KeyError:  # a value not seen yet: checked and remembered
            out = b"".join(_uint32_varint(v, what) for v in values)
        if len(_ID_PATTERNS) >= 256:
            _ID_PATTERNS.clear()
        _ID_PATTERNS[key] = out
    return out


_ID_PATTERNS: dict[bytes, bytes] = {}


def _can_field(key: bytes, payload: bytes) -> bytes:
    """A length-delimited field (a packed repeated one, bytes, a string): key, length, payload."""
    size = len(payload)
    return key + (_VARINT_CACHE.get(size) or _varint(size)) + payload


def can_batch_message_bytes(segments: list[tuple], bus: str) -> bytes:
    """The serialized ``proto.CanFrameBatch`` of ``_CanPending`` segments (at least one row): the
    bytes ``SerializeToString`` gives (fields in number order, repeated ones packed, empty ``data``
    and ``bus`` left out). A block's rows share their log time, bus time, flags and length, so
    those fields are one value's bytes repeated, its ids come from its array; consecutive single
    frames (a step's heartbeats) are packed together, column by column."""
    times, bus_times, ids, flags, lengths, data = [], [], [], [], [], []
    varints = _VARINT_CACHE
    start = 0
    for k in range(len(segments) + 1):
        segment = segments[k] if k < len(segments) else None
        if segment is not None and len(segment) == 5:
            continue
        if k > start:  # the single frames before this segment, column by column
            run_times, run_bus_times, run_ids, run_flags, run_payloads = zip(*segments[start:k])
            fmt = f"<{k - start}d"
            times.append(struct.pack(fmt, *run_times))
            bus_times.append(struct.pack(fmt, *run_bus_times))
            run_lengths = list(map(len, run_payloads))
            for column, values, what in ((ids, run_ids, "id"), (flags, run_flags, "flags"),
                                         (lengths, run_lengths, "length_bytes")):
                try:
                    column.append(b"".join(map(varints.__getitem__, values)))
                except KeyError:  # a value not seen yet: checked and remembered
                    column.append(b"".join(_uint32_varint(v, what) for v in values))
            data.extend(run_payloads)
        start = k + 1
        if segment is None:
            break
        log_time_s, bus_time_s, frame_ids, flag, payload, n, dlc = segment  # a run or block of n frames
        times.append(_pack_double(log_time_s) * n)
        bus_times.append(_pack_double(bus_time_s) * n)
        ids.append(_uint32_varints(frame_ids, "id") if isinstance(frame_ids, np.ndarray)
                   else _uint32_varint(frame_ids, "id") * n)
        flags.append(_uint32_varint(flag, "flags") * n)
        lengths.append(_uint32_varint(dlc, "length_bytes") * n)
        data.append(payload)
    # fields 1-7 are length-delimited (wire type 2): keys 0x0a, 0x12, ... 0x3a
    parts = [_can_field(b"\x0a", b"".join(times)), _can_field(b"\x12", b"".join(bus_times)),
             _can_field(b"\x1a", b"".join(ids)), _can_field(b"\x22", b"".join(flags)),
             _can_field(b"\x2a", b"".join(lengths))]
    data = b"".join(data)
    if data:
        parts.append(_can_field(b"\x32", data))
    if bus:
        parts.append(_can_field(b"\x3a", bus.encode()))
    return b"".join(parts)


_ZERO_DOUBLE = bytes(8)
# foxglove.Color of GPS_TRACK_RGBA, field 8: Rerun's LocationFix importer turns the colour into its
# GeoPoints' colours and rejects the recording (``rerun rrd verify``) when it is unset
_GPS_COLOR_FIELD = (lambda color: b"\x42" + _varint(len(color)) + color)(
    b"".join(bytes([number << 3 | 1]) + _pack_double(v) for number, v in enumerate(GPS_TRACK_RGBA, 1) if v))


def _string_field(key: bytes, text: str) -> bytes:
    """A proto3 string field (left out when empty)."""
    if not text:
        return b""
    raw = text.encode()
    return key + _varint(len(raw)) + raw


def _metadata_field(key: str, value: str) -> bytes:
    """One foxglove.KeyValuePair of LocationFix.metadata (field 9)."""
    pair = _string_field(b"\x0a", key) + _string_field(b"\x12", value)
    return b"\x4a" + _varint(len(pair)) + pair


_BYTES = [bytes((n,)) for n in range(128)]
_GPS_METADATA_KEYS = ("time_s", "lat_rad", "lon_rad", "quality", "satellites", "hdop", "sigma_horizontal_m",
                      "received_time_s")
# a KeyValuePair's key field and the value field's key: b"\x0a" len key b"\x12"
_GPS_METADATA_PREFIXES = tuple(b"\x0a" + bytes((len(key),)) + key.encode() + b"\x12" for key in _GPS_METADATA_KEYS)


_pack_xyz = struct.Struct("<BdBdBd").pack
_pack_xy = struct.Struct("<BdBd").pack


def _xyz_fields(x, y, z) -> bytes:
    """Double fields 1, 2, 3 (LocationFix's latitude, longitude, altitude; a Vector3's x, y, z),
    proto3's: a +0.0 left out, -0.0 written."""
    if x and y and z:  # none is zero (the common fix)
        return _pack_xyz(9, x, 17, y, 25, z)
    if x and y and _pack_double(z) == _ZERO_DOUBLE:  # a velocity's up: NMEA has none
        return _pack_xy(9, x, 17, y)
    return b"".join(key + raw for key, raw in ((b"\x09", _pack_double(x)), (b"\x11", _pack_double(y)),
                                              (b"\x19", _pack_double(z))) if raw != _ZERO_DOUBLE)


def location_fix_message_bytes(fix: GpsFix, log_time_ns: int, frame: bytes) -> bytes:
    """The serialized foxglove.LocationFix of ``fix`` (``frame``: its frame_id field's bytes): what
    building the message and ``SerializeToString`` gave (fields in number order, proto3's zeros left
    out, the submessages present), without the message object. Degrees for maps; the exact radians and the
    GpsFix fields LocationFix lacks go in its metadata, so a fix reads back equal."""
    parts = [_xyz_fields(math.degrees(fix.lat_rad), math.degrees(fix.lon_rad), fix.height_m)]  # fields 1-3
    if math.isfinite(fix.sigma_horizontal_m):
        # Horizontal only (GST); the vertical variance is not known: left 0. Type APPROXIMATED (1).
        variance_m2 = fix.sigma_horizontal_m ** 2
        parts.append(b"\x22\x48" + struct.pack("<9d", variance_m2, 0, 0, 0, variance_m2, 0, 0, 0, 0) + b"\x28\x01")
    seconds, nanos = divmod(log_time_ns, 1_000_000_000)  # google.protobuf.Timestamp, field 6
    stamp = (b"\x08" + _varint(seconds) if seconds else b"") + (b"\x10" + _varint(nanos) if nanos else b"")
    parts.append(b"\x32" + _BYTES[len(stamp)] + stamp)
    parts.append(frame)
    parts.append(_GPS_COLOR_FIELD)
    values = (repr(float(fix.time_s)), repr(float(fix.lat_rad)), repr(float(fix.lon_rad)),
              FixQuality(fix.quality).name, str(fix.satellites), repr(float(fix.hdop)),
              repr(float(fix.sigma_horizontal_m)), repr(float(fix.received_time_s)))
    byte = _BYTES
    for key, prefix, value in zip(_GPS_METADATA_KEYS, _GPS_METADATA_PREFIXES, values):
        raw = value.encode()
        size = len(raw)
        if 0 < size < 100:  # one byte's lengths: the key's field, a value's key and length prepared
            parts.append(b"\x4a" + byte[len(prefix) + 1 + size] + prefix + byte[size] + raw)
        else:
            parts.append(_metadata_field(key, value))
    if fix.heading_valid or any(v is not None for v in (fix.heading_rad, fix.heading_roll_rad, fix.heading_pitch_rad)):
        # only with a heading, so a log without one stays byte for byte what it was;
        # absent (None) angles are left out, as the reader takes an absent key for None
        for key in ("heading_rad", "heading_roll_rad", "heading_pitch_rad"):
            if getattr(fix, key) is not None:
                parts.append(_metadata_field(key, repr(float(getattr(fix, key)))))
        parts.append(_metadata_field("heading_valid", str(bool(fix.heading_valid))))
    velocity = _xyz_fields(*fix.vel_enu_mps)  # foxglove.Vector3, field 11 (present, if empty)
    parts.append(b"\x5a" + _BYTES[len(velocity)] + velocity)
    return b"".join(parts)


class _TablePending:
    """The table-status rows not yet written: ``segments``, tuples of ``TableStatusColumns.FIELDS``'
    arrays in time order, ``rows`` of them in all, the first at ``first_time_s``."""

    __slots__ = ("topic", "bus", "segments", "rows", "first_time_s")

    def __init__(self, topic: str, bus: str):
        self.topic, self.bus = topic, bus
        self.segments: list[tuple] = []
        self.rows = 0
        self.first_time_s = 0.0


# the varints of 0 .. 4095 (modes, fault bits, ack counters): a dict, so a negative value misses
_SMALL_VARINTS = {value: _varint(value) for value in range(4096)}


class _Pieces(tuple):
    """A column of a batch as its pieces (arrays) in order: serialised one after the other."""

    __slots__ = ()

    def doubles(self) -> bytes:
        return b"".join(piece.astype("<f8", copy=False).tobytes() for piece in self)

    def tolist(self) -> list:
        out = []
        for piece in self:
            out += piece.tolist()
        return out

    def bools(self) -> bytes:
        return b"".join(piece.astype(bool, copy=False).view(np.uint8).tobytes() for piece in self)


def _packed_small(key: bytes, values) -> bytes | None:
    """A packed varint field of ``values`` (an array or _Pieces) from ``_SMALL_VARINTS``; None if
    one is not in it."""
    values = values.tolist()
    first = values[0]
    try:
        if values.count(first) == len(values):  # one value in nearly every batch
            payload = _SMALL_VARINTS[first] * len(values)
        else:
            payload = b"".join(map(_SMALL_VARINTS.__getitem__, values))
    except (KeyError, TypeError):
        return None
    return key + _varint(len(payload)) + payload


def _doubles(values) -> bytes:
    if type(values) is _Pieces:
        return values.doubles()
    return np.ascontiguousarray(values, "<f8").tobytes()


def _list(values) -> list:
    return values.tolist() if type(values) is _Pieces else np.asarray(values).tolist()


def table_status_batch_bytes(time_s, angle_rad, rate_rad_s, mode, in_position, faults, ack_counter) -> bytes:
    """The serialized ``proto.TableStatusBatch`` of equal-length, non-empty columns (arrays, or
    _Pieces of them): the bytes ``SerializeToString`` gives (fields in number order, each packed:
    the doubles' '<f8' bytes, the bools a byte each, small varints from a table), without building
    the message. A mode, fault or counter outside 0..4095 (never on the bench) goes through
    protobuf, its range checks included."""
    raw = [_doubles(time_s), _doubles(angle_rad), _doubles(rate_rad_s)]
    size = _varint(len(raw[0]))
    parts = [b"\x0a" + size + raw[0], b"\x12" + size + raw[1], b"\x1a" + size + raw[2]]
    for key, values in ((b"\x22", mode), (b"\x2a", None), (b"\x32", faults), (b"\x3a", ack_counter)):
        if values is None:  # field 5, bool: 0 or 1, a byte each
            flags = (in_position.bools() if type(in_position) is _Pieces
                     else np.asarray(in_position).astype(bool, copy=False).view(np.uint8).tobytes())
            parts.append(key + _varint(len(flags)) + flags)
            continue
        part = _packed_small(key, values)
        if part is None:
            return proto.TableStatusBatch(
                time_s=_list(time_s), angle_rad=_list(angle_rad), rate_rad_s=_list(rate_rad_s), mode=_list(mode),
                in_position=_list(in_position), faults=_list(faults), ack_counter=_list(ack_counter)
            ).SerializeToString()
        parts.append(part)
    return b"".join(parts)


def _packed_fields(message_class) -> tuple:
    """(key bytes, field name, double?) of a message of packed repeated doubles and small varints, in
    number order (the order ``SerializeToString`` writes them)."""
    out = []
    for field in sorted(message_class.DESCRIPTOR.fields, key=lambda f: f.number):
        assert field.type in (field.TYPE_DOUBLE, field.TYPE_UINT32), field.name
        out.append((_varint(field.number << 3 | 2), field.name, field.type == field.TYPE_DOUBLE))
    return tuple(out)


_NAV_BATCH_FIELDS = _packed_fields(proto.NavSolutionBatch)
_PACK_DOUBLES: dict[int, Callable] = {}


def nav_solution_batch_bytes(batch: Mapping[str, list]) -> bytes:
    """The serialized ``proto.NavSolutionBatch`` of equal-length, non-empty column lists: the bytes
    ``SerializeToString`` gives (fields in number order, each packed: doubles by one ``struct`` pack,
    the status bits from the small varints' table), without filling the message's 16 repeated fields.
    Anything else (a status outside 0..4095, a value that is not a number) goes through protobuf."""
    n = len(batch["time_s"])
    pack = _PACK_DOUBLES.get(n)
    if pack is None:
        pack = _PACK_DOUBLES[n] = struct.Struct(f"<{n}d").pack
        if len(_PACK_DOUBLES) > 256:  # bounded: batches are of a few sizes
            _PACK_DOUBLES.clear()
    size = _varint(8 * n)
    parts = []
    try:
        for key, name, double in _NAV_BATCH_FIELDS:
            values = batch[name]
            if double:
                parts.append(key + size + pack(*values))
                continue
            first = values[0]
            payload = (_SMALL_VARINTS[first] * n if values.count(first) == n
                       else b"".join(map(_SMALL_VARINTS.__getitem__, values)))
            parts.append(key + _varint(len(payload)) + payload)
    except (KeyError, TypeError, struct.error):
        return proto.NavSolutionBatch(**batch).SerializeToString()
    return b"".join(parts)


def _number_array(name: str, values: list) -> np.ndarray:
    """A column's list as an array (numbers and bools only: what protobuf's fields take)."""
    array = np.asarray(values)
    if array.dtype.kind not in "biuf":
        raise ValueError(f"{name}: numbers expected, got {values[0]!r}" if values else f"{name}: numbers expected")
    return array


@dataclass
class _PendingBatch:
    topic: str
    bus: str
    columns: dict[str, list]


def _columns(defaults: Mapping[str, Any], **columns) -> dict[str, list] | None:
    """Equal-length Python lists (protobuf copies lists much faster than numpy arrays);
    None when there are no rows. Log times are checked here, before anything is buffered."""
    n = len(columns["time_s"])
    if n == 0:
        return None
    out = {}
    for name, values in columns.items():
        if values is None:
            out[name] = [defaults[name]] * n
            continue
        values = values.tolist() if isinstance(values, np.ndarray) else list(values)
        if len(values) != n:
            raise ValueError(f"{name}: {len(values)} values for {n} rows")
        out[name] = values
    # a plain loop: batches are ~100 rows, where numpy's per-call cost is more than the work
    if not all(0.0 <= t < math.inf for t in out["time_s"]):  # NaN fails both comparisons
        bad = next(t for t in out["time_s"] if not 0.0 <= t < math.inf)
        raise LogTimeError(f"log time must be finite and >= 0 s, got {float(bad)!r}")
    return out


def _plain(values: tuple, kind: type) -> list:
    """``[kind(v) for v in values]`` for a column that is one value in nearly every batch (a
    status's mode, faults): converting an enum member costs ~0.2 us, comparing it much less."""
    first = values[0]
    if values.count(first) == len(values):
        return [kind(first)] * len(values)
    return [kind(v) for v in values]


def _change_indices(last_state, modes, in_position, faults) -> Iterator[int]:
    """Rows whose (mode, in_position, faults) differs from the row before (or ``last_state``)."""
    states = list(zip(modes, in_position, faults))  # ints or int enums: compared, never converted
    previous = None if last_state is None else tuple(map(int, last_state))
    if states[0] == previous and states.count(previous) == len(states):
        return iter(())  # the common case: nothing changed in the batch
    return (k for k, (state, before) in enumerate(zip(states, [previous] + states[:-1])) if state != before)


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (set, tuple)):
        return list(value)
    return str(value)
