"""The run log: one MCAP file per leg, protobuf channels, a writer and a streaming reader.

Channels (topic -> schema):

    /imu/block           rsins.ImuBlock          one message per decoded IMU block
    /table/status        rsins.TableStatusBatch  table status reports, batched (~1 s per message)
    /table/state         rsins.TableState        mode / in-position / fault changes
    /gps/fix             foxglove.LocationFix    GPS fixes (GpsFix fields LocationFix lacks in metadata)
    /nav/solution        rsins.NavSolutionBatch  nav solutions, batched (~1 s per message)
    /events              foxglove.Log            nav events, campaign events, operator messages
    /raw/can             rsins.CanFrameBatch     every CAN frame (received and sent), batched per bus
    /raw/serial/<port>   rsins.SerialChunk       serial bytes as read, per port (can be switched off)

Batching: the 100 Hz channels (table status, CAN) and the nav solutions are one
message per ~1 s of log time (``batch_span_s``) or ``max_batch_rows`` rows, each
field a packed array (as the IMU blocks): one message per row made a 72 h log
~60 M messages and ~170 s just to walk. A batch still is a plain protobuf message
whose repeated fields Rerun's and Foxglove's MCAP loaders show as queryable
columns. Rows wait in the writer until their batch is full or the next flush
deadline, whichever comes first, so a crash still loses at most that one second.
``RunLogReader.columns`` decodes batches straight into numpy arrays (no protobuf
objects) for the viewer and the report; ``table_statuses()``, ``can_frames()``,
``nav_solutions()`` yield one record per row as before.

Times: the MCAP log time is the device (or simulated) time of the measurement in
integer nanoseconds (of the first row for a batch); the publish time is the wall
time (Unix ns) it was written.

Chunk layout: the review topics (``REVIEW_TOPICS``: nav solutions, GPS fixes,
events, table state; ~8 % of a 200 Hz leg's bytes) wait in the writer until the
next flush and then go in a chunk of their own, after the chunk of the bulky ones
(IMU blocks, table status, raw CAN and serial). A chunk index entry lists a chunk's channels, so
``read_chunks`` on a complete file reads only the chunks holding a wanted topic:
``bench report`` skips the bulky ones. The two kinds' log-time ranges overlap
(allowed by MCAP); each topic still comes in time order, as it was written.

Crash safety: a background thread finishes the open chunks (zstd) and flushes them to
the OS at least every ``flush_interval_s`` of wall time, so a kill -9 loses at most
that much; ``close`` writes the summary and fsyncs. The reader walks records
itself (never loading the file) and stops cleanly at the first incomplete or
corrupt record, reporting what it recovered.
"""
from __future__ import annotations

import io
import json
import math
import os
import platform
import socket
import struct
import threading
import time
import zlib
from bisect import bisect_left
from collections import Counter, deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, NamedTuple

import numpy as np
import zstandard
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from google.protobuf import descriptor_pb2
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap import records as mcap_records
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType, IndexType, Writer as McapWriter
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import register_schema

from bench import proto
from drivers.interfaces import (
    IMU_SAMPLE_DTYPE,
    CanFrameRun,
    FixQuality,
    GpsFix,
    ImuBlock,
    NavSolution,
    NavStatus,
    TableFault,
    TableMode,
    TableStatus,
)

TOPIC_IMU_BLOCK = "/imu/block"
TOPIC_TABLE_STATUS = "/table/status"
TOPIC_TABLE_STATE = "/table/state"
TOPIC_GPS_FIX = "/gps/fix"
TOPIC_NAV_SOLUTION = "/nav/solution"
TOPIC_EVENTS = "/events"
TOPIC_RAW_CAN = "/raw/can"
TOPIC_RAW_SERIAL_PREFIX = "/raw/serial/"

# The small channels a review (``bench report``) needs. The writer puts them in chunks
# of their own (one per flush, after the bulky chunk of IMU blocks, table status and
# raw frames), so a reader wanting only these decompresses ~8 % of a leg's log.
REVIEW_TOPICS = frozenset({TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX, TOPIC_EVENTS, TOPIC_TABLE_STATE})

MCAP_MAGIC = b"\x89MCAP0\r\n"
PROFILE = ""  # no ROS profile: plain protobuf channels
DEFAULT_FLUSH_INTERVAL_S = 0.5  # half the 1 s budget: margin for thread wake-up and the write itself
DEFAULT_BATCH_SPAN_S = 1.0  # log time per batched message (table status, CAN, nav)
DEFAULT_MAX_BATCH_ROWS = 1000  # and at most this many rows (a burst must not grow one message unbounded)

_LOG_LEVELS = {"debug": Log.DEBUG, "info": Log.INFO, "warning": Log.WARNING,
               "error": Log.ERROR, "fatal": Log.FATAL}
_LEVEL_NAMES = {v: k for k, v in _LOG_LEVELS.items()} | {Log.UNKNOWN: "unknown"}
# NavEvent kinds worth more than "info" in a log viewer.
_NAV_EVENT_LEVELS = {"invalid": "error", "imu_gap": "warning", "table_stale": "warning",
                     "gps_missing": "warning"}
_EVENT_DATA_SEPARATOR = "\ndata: "  # Log has no key-value field: JSON data follows the text

GPS_TRACK_RGBA = (0.1, 0.7, 0.2, 1.0)  # green on Rerun's / Foxglove's maps

CAN_FLAG_EXTENDED_ID, CAN_FLAG_REMOTE, CAN_FLAG_ERROR, CAN_FLAG_FD, CAN_FLAG_TX = 1, 2, 4, 8, 16


class NotMcapError(ValueError):
    """The file is not an MCAP file; the message is one line naming it."""


class LogTimeError(ValueError):
    """A log time that MCAP cannot hold (negative or not finite)."""


def seconds_to_ns(time_s: float) -> int:
    """Device time in seconds -> MCAP log time (integer ns, >= 0)."""
    if not math.isfinite(time_s) or time_s < 0:
        raise LogTimeError(f"log time must be finite and >= 0 s, got {time_s!r}")
    return round(time_s * 1e9)


# =========================================================================== records read back
@dataclass(frozen=True)
class TableStateRecord:
    time_s: float
    mode: TableMode
    in_position: bool
    faults: TableFault
    fault_names: tuple[str, ...] = ()
    reason: str = ""


@dataclass(frozen=True)
class LogEvent:
    time_s: float  # ns resolution (the Log timestamp)
    level: str  # debug, info, warning, error, fatal, unknown
    name: str  # source, e.g. "nav.imu_gap", "campaign", "operator"
    message: str
    data: dict = field(default_factory=dict)

    @property
    def nav_kind(self) -> str | None:
        """The NavEvent kind when this came from ``write_nav_event``."""
        return self.name[len("nav."):] if self.name.startswith("nav.") else None


@dataclass(frozen=True)
class CanFrameRecord:
    bus_time_s: float
    arbitration_id: int
    data: bytes
    flags: int
    bus: str
    time_s: float = float("nan")  # clock time it was logged (the row's log time)

    @property
    def is_extended_id(self) -> bool:
        return bool(self.flags & CAN_FLAG_EXTENDED_ID)

    @property
    def is_tx(self) -> bool:
        return bool(self.flags & CAN_FLAG_TX)


@dataclass(frozen=True)
class SerialChunkRecord:
    port: str
    time_s: float
    data: bytes
    offset_bytes: int


@dataclass(frozen=True)
class LogMessage:
    """One message as stored: ``message`` is the decoded protobuf object."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    message: Any


@dataclass(frozen=True)
class LogValue:
    """One message converted to the bench's own type (ImuBlock, TableStatus, GpsFix, ...)."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    value: Any


@dataclass(frozen=True)
class LogColumns:
    """One batched message decoded straight into numpy arrays, one per repeated field
    (``RunLogReader.columns``); scalar fields (e.g. a CAN batch's ``bus``) are plain values."""

    topic: str
    log_time_ns: int
    columns: dict[str, Any]

    def __getitem__(self, name: str):
        return self.columns[name]

    def __len__(self) -> int:
        return len(next((v for v in self.columns.values() if isinstance(v, np.ndarray)), ()))


@dataclass(frozen=True)
class LogBatch:
    """The messages of one topic in one chunk (``RunLogReader.read_chunks``).

    Flat schemas (IMU blocks, batches): ``columns`` holds each wanted repeated field
    concatenated over the messages, message k owning ``rows[k]`` rows of it (from
    ``row_start[k]``), and each scalar field one value per message. Other schemas:
    ``messages`` holds the decoded protobuf messages. ``order``: each message's place in
    file order within the pass, comparable across topics (to interleave, e.g. hold the
    latest GPS fix for the nav rows after it)."""

    topic: str
    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    order: np.ndarray
    rows: np.ndarray | None = None
    columns: dict[str, Any] = field(default_factory=dict)
    messages: list = field(default_factory=list)
    scalars: frozenset = frozenset()  # the columns holding one value per message

    def __len__(self) -> int:
        return len(self.order)

    def __getitem__(self, name: str):
        return self.columns[name]

    @property
    def row_start(self) -> np.ndarray:
        return np.cumsum(self.rows) - self.rows

    def message_columns(self, k: int) -> dict[str, Any]:
        """Message ``k`` alone, as ``LogColumns.columns`` would hold it."""
        start = int(self.row_start[k])
        stop = start + int(self.rows[k])
        return {name: (value[k] if name in self.scalars else value[start:stop])
                for name, value in self.columns.items()}


@dataclass(frozen=True)
class LogAttachment:
    name: str
    media_type: str
    data: bytes
    log_time_ns: int
    create_time_ns: int


@dataclass
class RecoveryReport:
    """What a pass over a log could read. ``complete`` means the footer was reached."""

    path: str
    file_bytes: int
    readable_bytes: int = 0  # end of the last complete record
    complete: bool = False
    stop_reason: str = ""  # why reading stopped early ("" when complete)
    messages: int = 0
    messages_by_topic: dict[str, int] = field(default_factory=dict)
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    malformed_messages: int = 0  # decoded by read_chunks: counted and skipped (bad protobuf, ragged columns)
    chunks_skipped: int = 0  # read_chunks: chunks left unread (the chunk index says no wanted channel is in them)

    @property
    def time_span_s(self) -> float:
        if self.first_log_time_ns is None:
            return 0.0
        return (self.last_log_time_ns - self.first_log_time_ns) * 1e-9

    def describe(self) -> str:
        span = (f"log time {self.first_log_time_ns * 1e-9:.3f} .. {self.last_log_time_ns * 1e-9:.3f} s"
                if self.first_log_time_ns is not None else "no log time")
        state = ("complete" if self.complete else
                 f"truncated ({self.stop_reason}): recovered {self.readable_bytes} of {self.file_bytes} bytes")
        return f"{self.path}: {state}; {self.messages} messages, {span} ({self.time_span_s:.3f} s)"


# =========================================================================== writer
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
        # our reader does not need them, other MCAP tools may.
        index_types = IndexType.ALL if message_indexes else IndexType.ALL & ~IndexType.MESSAGE
        self._mcap = McapWriter(self._file, chunk_size=chunk_size_bytes, compression=CompressionType.ZSTD,
                                index_types=index_types)
        self._lock = threading.RLock()  # the mcap Writer is not thread-safe; the flusher shares it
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
        self._mcap.start(profile=PROFILE, library=f"rsins-bench/{_software_version()} (mcap-python)")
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
        sequence = self._sequence[topic]
        self._sequence[topic] += 1
        self._unflushed = True
        if topic in REVIEW_TOPICS:
            # Held for the review chunk of the next flush (registered there too, so the
            # channel record sits in a review chunk).
            self._review.append((topic, type(message), message.SerializeToString(), log_time_ns,
                                 publish_time_ns, sequence))
            return
        channel_id = self._channel_id(topic, type(message))
        self._mcap.add_message(channel_id=channel_id, log_time=log_time_ns, data=message.SerializeToString(),
                               publish_time=publish_time_ns, sequence=sequence)

    def _write_review_chunk(self) -> None:
        """End the open (bulky) chunk, then write the held review messages: they get
        chunk(s) of their own, which ``read_chunks`` can pick from the chunk index."""
        # Caller holds the lock.
        if not self._review:
            return
        self._mcap.flush()
        held, self._review = self._review, []
        for topic, message_class, data, log_time_ns, publish_time_ns, sequence in held:
            self._mcap.add_message(channel_id=self._channel_id(topic, message_class), log_time=log_time_ns,
                                   data=data, publish_time=publish_time_ns, sequence=sequence)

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
        dtheta, dv = samples["dtheta_rad"], samples["dv_mps"]
        # tolist(): protobuf copies Python floats/ints much faster than numpy scalars.
        message = proto.ImuBlock(
            device_time_s=samples["device_time_s"].tolist(),
            dtheta_x_rad=dtheta[:, 0].tolist(), dtheta_y_rad=dtheta[:, 1].tolist(),
            dtheta_z_rad=dtheta[:, 2].tolist(),
            dv_x_mps=dv[:, 0].tolist(), dv_y_mps=dv[:, 1].tolist(), dv_z_mps=dv[:, 2].tolist(),
            sequence=samples["sequence"].tolist(), status=samples["status"].tolist(),
            temperature_c=samples["temperature_c"].tolist(),
        )
        log_time_ns = seconds_to_ns(float(samples["device_time_s"][0]))
        with self._lock:
            self._check_open()
            self._write(TOPIC_IMU_BLOCK, message, log_time_ns, self._wall_clock_ns())

    def write_table_status(self, statuses: TableStatus | Iterable[TableStatus]) -> None:
        """Table status reports, buffered into ~1 s batches; a change of mode,
        in-position or faults also goes to /table/state at once."""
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
        with self._lock:
            self._check_open()
            publish_time_ns = self._wall_clock_ns()
            modes, in_pos, fault_bits = columns["mode"], columns["in_position"], columns["faults"]
            # Only rows whose state differs from the previous row are visited (a few per leg).
            for k in _change_indices(self._last_table_state, modes, in_pos, fault_bits):
                state = (TableMode(modes[k]), bool(in_pos[k]), TableFault(fault_bits[k]))
                reason = "first" if self._last_table_state is None else "changed"
                self._write_table_state(columns["time_s"][k], *state, reason, publish_time_ns)
            self._buffer_rows(TOPIC_TABLE_STATUS, "", columns)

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
            for fix in fixes:
                log_time_ns = seconds_to_ns(fix.time_s)
                message = LocationFix(
                    frame_id=frame_id, latitude=math.degrees(fix.lat_rad), longitude=math.degrees(fix.lon_rad),
                    altitude=fix.height_m)
                message.timestamp.FromNanoseconds(log_time_ns)
                message.velocity.x, message.velocity.y, message.velocity.z = fix.vel_enu_mps
                # Rerun's LocationFix importer turns the colour into GeoPoints colours and
                # rejects the recording (``rerun rrd verify``) when it is unset.
                message.color.r, message.color.g, message.color.b, message.color.a = GPS_TRACK_RGBA
                if math.isfinite(fix.sigma_horizontal_m):
                    # Horizontal only (GST); the vertical variance is not known: left 0.
                    variance_m2 = fix.sigma_horizontal_m ** 2
                    message.position_covariance.extend([variance_m2, 0, 0, 0, variance_m2, 0, 0, 0, 0])
                    message.position_covariance_type = LocationFix.APPROXIMATED
                extra = {
                    "time_s": repr(float(fix.time_s)), "lat_rad": repr(float(fix.lat_rad)),
                    "lon_rad": repr(float(fix.lon_rad)), "quality": FixQuality(fix.quality).name,
                    "satellites": str(fix.satellites), "hdop": repr(float(fix.hdop)),
                    "sigma_horizontal_m": repr(float(fix.sigma_horizontal_m)),
                    "received_time_s": repr(float(fix.received_time_s)),
                }
                for key, value in extra.items():
                    message.metadata.add(key=key, value=value)
                self._write(TOPIC_GPS_FIX, message, log_time_ns, publish_time_ns)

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
            status=[int(s.status) for s in solutions], table_angle_rad=[s.table_angle_rad for s in solutions])

    def write_nav_solution_columns(self, *, time_s, lat_rad, lon_rad, height_m, vel_east_mps, vel_north_mps,
                                   vel_up_mps, roll_rad, pitch_rad, heading_rad, position_error_north_m=None,
                                   position_error_east_m=None, status=None, table_angle_rad=None) -> None:
        """The same as ``write_nav_solutions`` from equal-length columns; the horizontal
        error is computed here. Omitted errors / table angle are NaN, status 0."""
        nan = float("nan")
        columns = _columns(time_s=time_s, lat_rad=lat_rad, lon_rad=lon_rad, height_m=height_m,
                           vel_east_mps=vel_east_mps, vel_north_mps=vel_north_mps, vel_up_mps=vel_up_mps,
                           roll_rad=roll_rad, pitch_rad=pitch_rad, heading_rad=heading_rad,
                           position_error_north_m=position_error_north_m,
                           position_error_east_m=position_error_east_m, status=status,
                           table_angle_rad=table_angle_rad,
                           defaults={"position_error_north_m": nan, "position_error_east_m": nan, "status": 0,
                                     "table_angle_rad": nan})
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
        if level not in _LOG_LEVELS:
            raise ValueError(f"level: must be one of {', '.join(_LOG_LEVELS)}, got {level!r}")
        text = message
        if data:
            text += _EVENT_DATA_SEPARATOR + json.dumps(dict(data), sort_keys=True, default=_json_default)
        log_time_ns = seconds_to_ns(time_s)
        record = Log(level=_LOG_LEVELS[level], message=text, name=name)
        record.timestamp.FromNanoseconds(log_time_ns)
        with self._lock:
            self._check_open()
            self._write(TOPIC_EVENTS, record, log_time_ns, self._wall_clock_ns())

    def write_nav_event(self, event) -> None:
        """A ``nav.loop.NavEvent`` (usable directly as ``NavLoop.subscribe_events`` callback)."""
        self.write_event(event.time_s, event.message, level=_NAV_EVENT_LEVELS.get(event.kind, "info"),
                         name=f"nav.{event.kind}", data=event.data)

    def write_can_frame(self, frame, *, time_s: float | None = None, bus: str | None = None,
                        tx: bool | None = None) -> None:
        """A python-can ``Message`` (or anything with its attributes) or a ``CanFrameRun``,
        buffered into a ~1 s batch of its bus. Log time = ``time_s`` if given (e.g.
        simulated time) else the frame's bus time stamp."""
        if not self.raw_can:
            return
        if type(frame) is CanFrameRun:
            return self._write_can_run(frame, time_s, bus, tx)
        flags = ((CAN_FLAG_EXTENDED_ID if getattr(frame, "is_extended_id", False) else 0)
                 | (CAN_FLAG_REMOTE if getattr(frame, "is_remote_frame", False) else 0)
                 | (CAN_FLAG_ERROR if getattr(frame, "is_error_frame", False) else 0)
                 | (CAN_FLAG_FD if getattr(frame, "is_fd", False) else 0))
        is_tx = (not getattr(frame, "is_rx", True)) if tx is None else tx
        flags |= CAN_FLAG_TX if is_tx else 0
        bus_time_s = float(getattr(frame, "timestamp", 0.0) or 0.0)
        bus_name = bus if bus is not None else str(getattr(frame, "channel", "") or "")
        # One row straight into the bus's pending batch (what write_can_frame_columns does for
        # n rows, without building and checking six one-element columns: ~110 frames a second).
        log_time_s = bus_time_s if time_s is None else time_s
        if not (math.isfinite(float(log_time_s)) and log_time_s >= 0):
            raise LogTimeError(f"log time must be finite and >= 0 s, got {float(log_time_s)!r}")
        payload = bytes(frame.data)
        with self._lock:
            self._check_open()
            bus_name = str(bus_name)
            appenders = self._can_appenders.get(bus_name)
            if appenders is None:
                appenders = self._can_row_appenders(bus_name)
            pending, times, add_time, add_bus_time, add_id, add_flags, add_length, add_data = appenders
            add_time(log_time_s)
            add_bus_time(bus_time_s)
            add_id(int(frame.arbitration_id))
            add_flags(flags)
            add_length(len(payload))
            add_data(payload)
            if times[-1] >= times[0] + self.batch_span_s or len(times) >= self.max_batch_rows:
                self._write_full_batches(pending, force=False)

    def _write_can_run(self, run: CanFrameRun, time_s: float | None, bus: str | None, tx: bool | None) -> None:
        """The frames of a run: one row each, like ``write_can_frame`` of each frame in turn."""
        bus_time_s = float(run.timestamp or 0.0)
        log_time_s = bus_time_s if time_s is None else time_s
        if not (math.isfinite(float(log_time_s)) and log_time_s >= 0):
            raise LogTimeError(f"log time must be finite and >= 0 s, got {float(log_time_s)!r}")
        n = run.count
        flags = CAN_FLAG_TX if tx else 0
        with self._lock:
            self._check_open()
            bus_name = str(bus or "")
            pending = (self._can_appenders.get(bus_name) or self._can_row_appenders(bus_name))[0]
            columns = pending.columns
            for name, values in (("time_s", [log_time_s] * n), ("bus_time_s", [bus_time_s] * n),
                                 ("id", [int(run.arbitration_id)] * n), ("flags", [flags] * n),
                                 ("length_bytes", [run.dlc] * n), ("data", run.payloads())):
                columns[name].extend(values)
            times = columns["time_s"]
            if times[-1] >= times[0] + self.batch_span_s or len(times) >= self.max_batch_rows:
                self._write_full_batches(pending, force=False)

    def _can_row_appenders(self, bus: str) -> tuple:
        """The pending raw CAN batch of ``bus`` and the ``append`` of each of its columns (the
        column lists live as long as the batch: written rows are deleted from them in place)."""
        # Caller holds the lock.
        pending = self._pending.get((TOPIC_RAW_CAN, bus))
        if pending is None:
            pending = self._pending[(TOPIC_RAW_CAN, bus)] = _PendingBatch(
                TOPIC_RAW_CAN, bus, {name: [] for name in _CAN_COLUMNS})
        columns = pending.columns
        appenders = (pending, columns["time_s"], *(columns[name].append for name in _CAN_COLUMNS))
        self._can_appenders[bus] = appenders
        return appenders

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
        with self._lock:
            self._check_open()
            self._buffer_rows(TOPIC_RAW_CAN, str(bus), columns)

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
            if pending.topic == TOPIC_RAW_CAN:
                batch["data"] = b"".join(batch["data"])
                message = proto.CanFrameBatch(bus=pending.bus, **batch)
            elif pending.topic == TOPIC_TABLE_STATUS:
                message = proto.TableStatusBatch(**batch)
            else:
                message = proto.NavSolutionBatch(**batch)
            self._write(pending.topic, message, log_time_ns, self._wall_clock_ns())


# the columns of a raw CAN batch, in the order write_can_frame_columns buffers them
_CAN_COLUMNS = ("time_s", "bus_time_s", "id", "flags", "length_bytes", "data")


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


# =========================================================================== reader
class _Truncated(Exception):
    """Internal: reading stopped at an incomplete or corrupt record."""


def _record_from(opcode: int, body: bytes):
    stream = ReadDataStream(io.BytesIO(body))
    reader = {
        Opcode.HEADER: mcap_records.Header.read, Opcode.FOOTER: mcap_records.Footer.read,
        Opcode.SCHEMA: mcap_records.Schema.read, Opcode.CHANNEL: mcap_records.Channel.read,
        Opcode.CHUNK: mcap_records.Chunk.read, Opcode.METADATA: mcap_records.Metadata.read,
        Opcode.ATTACHMENT: mcap_records.Attachment.read, Opcode.DATA_END: mcap_records.DataEnd.read,
    }.get(opcode)
    if opcode == Opcode.MESSAGE:
        return mcap_records.Message.read(stream, len(body))
    return reader(stream) if reader else None  # indexes and statistics: not needed to stream


# Top-level records a pass parses; the rest (indexes, statistics) _record_from ignores.
_PARSED_OPCODES = frozenset({Opcode.HEADER, Opcode.FOOTER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE,
                             Opcode.CHUNK, Opcode.METADATA, Opcode.ATTACHMENT, Opcode.DATA_END})


def _open_chunk(body: bytes) -> list:
    return _chunk_records(_chunk_record(body))


_CHUNK_HEAD = struct.Struct("<QQQII")  # start/end time, uncompressed size and CRC, compression name length


def _chunk_record(body: bytes) -> mcap_records.Chunk:
    """The Chunk record of ``body``, its compressed records as a view (mcap's reader
    copies them: ~3 GB of memcpy on a 72 h log)."""
    view = memoryview(body)
    if len(view) < _CHUNK_HEAD.size:
        raise ValueError("chunk header cut")
    start_ns, end_ns, uncompressed_size, crc, name_length = _CHUNK_HEAD.unpack_from(view)
    at = _CHUNK_HEAD.size + name_length
    if at + 8 > len(view):
        raise ValueError("chunk header cut")
    (data_length,) = struct.unpack_from("<Q", view, at)
    if at + 8 + data_length > len(view):
        raise ValueError("chunk records cut")
    return mcap_records.Chunk(compression=str(view[_CHUNK_HEAD.size:at], "utf-8"),
                              data=view[at + 8:at + 8 + data_length], message_end_time=end_ns,
                              message_start_time=start_ns, uncompressed_crc=crc, uncompressed_size=uncompressed_size)


_ZSTD = threading.local()


def _chunk_data(chunk: mcap_records.Chunk) -> bytes:
    """The chunk's records area, decompressed, after its CRC checks out."""
    if chunk.compression == "zstd":
        decompressor = getattr(_ZSTD, "decompressor", None)
        if decompressor is None:  # one per thread (not thread-safe): a new one per chunk costs ~15 µs
            decompressor = _ZSTD.decompressor = zstandard.ZstdDecompressor()
        data = decompressor.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise _Truncated(f"unsupported chunk compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size or (chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc):
        raise _Truncated("chunk CRC mismatch")
    return data


def _chunk_records(chunk: mcap_records.Chunk) -> list:
    """Schema, Channel and Message records of a chunk, after its CRC checks out."""
    data = _chunk_data(chunk)
    out, offset, view = [], 0, memoryview(data)
    while offset < len(data):
        if offset + 9 > len(data):
            raise _Truncated("chunk record header cut")
        opcode, length = struct.unpack_from("<BQ", data, offset)
        end = offset + 9 + length
        if end > len(data):
            raise _Truncated("chunk record cut")
        if opcode == Opcode.MESSAGE:
            # The hot path (every message of a 72 h log): unpack the fixed header only,
            # keep the payload as a view; decoding happens only for wanted topics.
            if length < 22:
                raise _Truncated("message record too short")
            channel_id, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", data, offset + 9)
            out.append(_RawMessage(channel_id, sequence, log_time, publish_time, view[offset + 31:end]))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            out.append(_record_from(opcode, data[offset + 9:end]))
        offset = end
    return out


class _RawMessage(NamedTuple):
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: memoryview


_GROUP_BYTES = 1 << 20  # compressed bytes of chunks unpacked and decoded together


class _Stop(NamedTuple):
    """resolve(): the last batches of a pass that stops at a bad record."""

    batches: list


_SPAN_GAP_BYTES = 4096  # chunks closer than this are read in one go, the bytes between unused
_SPAN_BYTES = 8 * 1024 * 1024


def _spans(path: Path, offsets: list[int], lengths: list[int]) -> Iterator[tuple]:
    """(offset, length, span, span start) per chunk record, read unbuffered: exactly
    the chunks' bytes (adjacent ones in one read). A real-time log has a review chunk
    every ~13 kB between bulky ones; through a buffered file every read refilled the
    buffer, reading the whole file again (9 s of a 72 h report)."""
    with open(path, "rb", buffering=0) as f:
        yield from _spans_of(f, offsets, lengths)


def _spans_of(f, offsets: list[int], lengths: list[int]) -> Iterator[tuple]:
    k, n = 0, len(offsets)
    while k < n:
        start, end, last = offsets[k], offsets[k] + lengths[k], k + 1
        while last < n and offsets[last] - end <= _SPAN_GAP_BYTES and offsets[last] + lengths[last] - start \
                <= _SPAN_BYTES:
            end = offsets[last] + lengths[last]
            last += 1
        f.seek(start)
        span = memoryview(f.read(end - start))
        for j in range(k, last):
            yield offsets[j], lengths[j], span, start
        k = last


class _IndexedChunks(NamedTuple):
    """``RunLogReader._indexed_chunks``: what the summary says a pass must read."""

    records: list  # schemas and channels
    offsets: list[int]  # of the chunk records to read, in file order
    lengths: list[int]  # whole records (opcode and length included)
    statistics: Any  # mcap Statistics or None
    skipped: int  # chunks not holding a wanted channel


class _ChunkResult(NamedTuple):
    messages: int
    by_topic: dict[str, int]
    first_log_time_ns: int | None
    last_log_time_ns: int | None
    malformed: int
    batches: list[LogBatch]


_NO_MESSAGES = _ChunkResult(0, {}, None, None, 0, [])
_MAX_FLAT_FIELD_NUMBER = 1024  # a layout is an array indexed by field number


class _FlatPlan(NamedTuple):
    """How ``log_kernels.decode_flat`` decodes one flat schema into numpy columns."""

    kind: np.ndarray  # per field number: KIND_*
    column: np.ndarray  # per field number: output column
    width: np.ndarray  # per column: bytes per element (0: varint or bytes)
    names: list[str]
    dtypes: list  # per column: numpy dtype, or "string"/"bytes"
    repeated: list[bool]


def _flat_plan(layout: dict) -> _FlatPlan | None:
    from bench import log_kernels as k

    if layout and max(layout) > _MAX_FLAT_FIELD_NUMBER:
        return None
    size = max(layout, default=0) + 1
    kind, column = np.zeros(size, np.int64), np.zeros(size, np.int64)
    width, names, dtypes, repeated = [], [], [], []
    for c, (number, (name, wire_kind, dtype, is_repeated)) in enumerate(sorted(layout.items())):
        column[number] = c
        names.append(name)
        repeated.append(is_repeated)
        if wire_kind == "fixed":
            kind[number] = k.KIND_FIXED64 if dtype.itemsize == 8 else k.KIND_FIXED32
            width.append(dtype.itemsize)
            dtypes.append(dtype)
        elif wire_kind == "varint":
            kind[number] = k.KIND_VARINT
            width.append(0)
            dtypes.append(dtype)
        else:
            kind[number] = k.KIND_BYTES
            width.append(0)
            dtypes.append(wire_kind)
    return _FlatPlan(kind, column, np.array(width, np.int64), names, dtypes, repeated)


class _ChunkDecoder:
    """One pass of ``RunLogReader.read_chunks``: the schemas and channels seen so far
    and, per chunk, its wanted messages decoded into ``LogBatch``es. Runs on the
    reader's worker thread, one chunk after the other in file order."""

    def __init__(self, topics: Iterable[str], fields: Mapping[str, Iterable[str]] | None):
        self.wanted = set(topics)
        self.fields = dict(fields or {})
        self.schemas: dict[int, mcap_records.Schema] = {}
        self.channels: dict[int, mcap_records.Channel] = {}
        self.plans: dict[int, tuple] = {}  # channel id -> ("flat", plan) | ("value", decode) | ("skip",)
        self.decoder_factory = DecoderFactory()
        self.records_seen = 0  # file-order position of the next record

    def _register(self, record) -> None:
        if isinstance(record, mcap_records.Schema):
            self.schemas[record.id] = record
        elif isinstance(record, mcap_records.Channel):
            self.channels[record.id] = record
            self.plans.pop(record.id, None)

    def _plan(self, channel_id: int) -> tuple:
        plan = self.plans.get(channel_id)
        if plan is None:
            channel = self.channels[channel_id]
            schema = self.schemas.get(channel.schema_id)
            plan = ("skip",)
            if channel.topic in self.wanted:
                layout = _wire_layout(schema, self.fields.get(channel.topic))
                flat = _flat_plan(layout) if layout is not None else None
                fix_numbers = _location_fix_numbers(schema) if channel.topic in self.fields else None
                if fix_numbers is not None and set(self.fields[channel.topic]) <= set(LOCATION_FIX_COLUMNS):
                    plan = ("location_fix", fix_numbers, list(self.fields[channel.topic]))
                elif flat is not None:
                    plan = ("flat", flat)
                else:
                    decode = self.decoder_factory.decoder_for(channel.message_encoding, schema)
                    plan = ("value", decode) if decode is not None else ("skip",)
            self.plans[channel_id] = plan
        return plan

    @staticmethod
    def unpack(body: bytes) -> tuple:
        """A chunk's records, decompressed, CRC-checked and walked (no pass state: chunks
        can be unpacked in parallel). Raises ``_Truncated`` for a bad chunk."""
        from bench import log_kernels as k

        data = np.frombuffer(_chunk_data(_chunk_record(body)), np.uint8)
        walk = k.walk_records(data)
        if walk[0] != k.WALK_OK:
            raise _Truncated(k.WALK_ERRORS[walk[0]])  # as the per-record walk: the chunk is not used
        return data, walk

    @staticmethod
    def unpack_group(bodies: list) -> tuple:
        """Several consecutive chunks unpacked into one records area (records never span
        chunks, so they can be walked as one): (data, walk, chunks unpacked, the
        exception that stopped at the next one or None). A real-time log ends a chunk
        every flush (~0.5 s): per-chunk overhead would dominate, so chunks go in groups,
        decompressed one by one and walked as one (one kernel call a group)."""
        from bench import log_kernels as k

        datas, error = [], None
        for body in bodies:
            try:
                datas.append(_chunk_data(_chunk_record(body)))
            except Exception as exc:
                error = exc
                break
        if not datas:
            return None, None, 0, error
        data = np.frombuffer(datas[0] if len(datas) == 1 else b"".join(datas), np.uint8)
        walk = k.walk_records(data)
        # Every chunk must end on a record end, or a record cut at a chunk's end would
        # have been read on into the next chunk: then walk chunk by chunk to say which.
        if walk[0] == k.WALK_OK and np.isin(np.cumsum([len(d) for d in datas]), walk[3]).all():
            return data, walk, len(datas), error
        return _ChunkDecoder._unpack_each(bodies)

    @staticmethod
    def _unpack_each(bodies: list) -> tuple:
        """``unpack_group`` one chunk at a time (stops at the first bad one)."""
        datas, walks, error = [], [], None
        for body in bodies:
            try:
                data, walk = _ChunkDecoder.unpack(body)
            except Exception as exc:
                error = exc
                break
            datas.append(data)
            walks.append(walk)
        if len(datas) <= 1:
            return (datas[0], walks[0], 1, error) if datas else (None, None, 0, error)
        base = np.cumsum([0] + [len(d) for d in datas[:-1]])
        walk = (0, *(np.concatenate([w[k] + (b if k in (2, 3) else 0) for w, b in zip(walks, base)])
                     for k in range(1, 8)))
        return np.concatenate(datas), walk, len(datas), error

    def chunk(self, unpacked: Future) -> tuple[_ChunkResult, int, Exception | None]:
        """The messages of unpacked chunks (in file order: this one holds the pass's state)."""
        data, walk, good, error = unpacked.result()
        return (self._records(data, walk) if good else _NO_MESSAGES), good, error

    def top_level(self, record) -> _ChunkResult:
        """A record outside any chunk (schemas, channels; messages of an unchunked file)."""
        self.records_seen += 1
        if isinstance(record, mcap_records.Message):
            if record.channel_id not in self.channels:
                return _NO_MESSAGES
            data = np.frombuffer(bytes(record.data), np.uint8)
            topic = self.channels[record.channel_id].topic
            batch = self._decode(record.channel_id, data, np.zeros(1, np.int64), np.array([len(data)], np.int64),
                                 np.array([record.log_time], np.int64), np.array([record.publish_time], np.int64),
                                 np.array([self.records_seen - 1], np.int64))
            malformed = 1 if batch is not None and len(batch) == 0 else 0
            return _ChunkResult(1, {topic: 1}, record.log_time, record.log_time, malformed,
                                [batch] if batch is not None and len(batch) else [])
        self._register(record)
        return _NO_MESSAGES

    def _records(self, data: np.ndarray, walk: tuple) -> _ChunkResult:
        from bench import log_kernels as k

        _, opcode, start, end, channel_id, _, log_time, publish_time = walk
        order = self.records_seen + np.arange(len(opcode), dtype=np.int64)
        self.records_seen += len(opcode)
        is_message = opcode == k.OPCODE_MESSAGE
        # A message counts only after its channel (as the per-record walk): where a
        # chunk defines a channel, its messages before that record are dropped.
        known = set(self.channels)
        defined_at: dict[int, int] = {}
        for index in np.flatnonzero((opcode == k.OPCODE_SCHEMA) | (opcode == k.OPCODE_CHANNEL)).tolist():
            record = _record_from(int(opcode[index]), bytes(data[start[index]:end[index]]))
            self._register(record)
            if isinstance(record, mcap_records.Channel) and record.id not in known:
                defined_at.setdefault(record.id, index)
        message_index = np.flatnonzero(is_message)
        ids = channel_id[message_index]
        valid = np.ones(len(message_index), bool)
        present = np.unique(ids).tolist()
        for cid in present:
            if cid in known:
                continue
            if cid not in defined_at:
                valid &= ids != cid
            else:
                valid &= ~((ids == cid) & (message_index < defined_at[cid]))
        if not valid.all():
            message_index, ids = message_index[valid], ids[valid]
            present = np.unique(ids).tolist()
        if len(message_index) == 0:
            return _NO_MESSAGES
        times = log_time[message_index]
        by_topic: Counter[str] = Counter()
        batches, malformed = [], 0
        for cid in present:
            of_channel = message_index[ids == cid] if len(present) > 1 else message_index
            by_topic[self.channels[cid].topic] += len(of_channel)
            batch = self._decode(cid, data, start[of_channel], end[of_channel], log_time[of_channel],
                                 publish_time[of_channel], order[of_channel])
            if batch is not None:
                malformed += len(of_channel) - len(batch)
                if len(batch):
                    batches.append(batch)
        return _ChunkResult(len(message_index), dict(by_topic), int(times.min()), int(times.max()), malformed,
                            batches)

    def _decode(self, cid, data, starts, ends, log_time, publish_time, order) -> LogBatch | None:
        """The wanted messages of one channel; None when the topic is not wanted.
        Messages that do not decode are left out (the caller counts them)."""
        plan = self._plan(cid)
        topic = self.channels[cid].topic
        if plan[0] == "skip":
            return None
        if plan[0] == "location_fix":
            return _decode_location_fixes(topic, plan[1], plan[2], data, starts, ends, log_time, publish_time, order)
        if plan[0] == "value":
            decode, messages, keep = plan[1], [], []
            for k, (s, e) in enumerate(zip(starts.tolist(), ends.tolist())):
                try:
                    messages.append(decode(data[s:e].tobytes()))
                    keep.append(k)
                except Exception:  # protobuf's DecodeError and friends: counted, skipped
                    continue
            if len(keep) < len(starts):
                log_time, publish_time, order = log_time[keep], publish_time[keep], order[keep]
            return LogBatch(topic, log_time, publish_time, order, messages=messages)
        return _decode_flat_batch(topic, plan[1], data, starts, ends, log_time, publish_time, order)


# foxglove.LocationFix (nested: velocity, metadata) as columns, one value per message: the
# GPS fixes of a 72 h log are 259 k messages, too many to decode as protobuf objects.
LOCATION_FIX_COLUMNS = ("latitude", "longitude", "altitude", "velocity_x", "velocity_y", "velocity_z",
                        "quality_invalid")
_QUALITY_KEY = np.frombuffer(b"quality", np.uint8)
_INVALID_QUALITY = np.frombuffer(FixQuality.INVALID.name.encode(), np.uint8)


def _location_fix_numbers(schema) -> np.ndarray | None:
    """Field numbers ``log_kernels.location_fixes`` needs, from the schema stored in the
    file; None when it is not a foxglove.LocationFix with those fields."""
    if schema is None or schema.name != "foxglove.LocationFix" or schema.encoding != "protobuf":
        return None
    try:
        files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    except Exception:
        return None
    messages = {f"{file.package}.{m.name}": {field.name: field for field in m.field}
                for file in files.file for m in file.message_type}
    fix, vector, pair = (messages.get(name, {}) for name in
                         ("foxglove.LocationFix", "foxglove.Vector3", "foxglove.KeyValuePair"))
    wanted = [(fix, "latitude", _FD.TYPE_DOUBLE), (fix, "longitude", _FD.TYPE_DOUBLE),
              (fix, "altitude", _FD.TYPE_DOUBLE), (fix, "velocity", _FD.TYPE_MESSAGE),
              (fix, "metadata", _FD.TYPE_MESSAGE), (vector, "x", _FD.TYPE_DOUBLE), (vector, "y", _FD.TYPE_DOUBLE),
              (vector, "z", _FD.TYPE_DOUBLE), (pair, "key", _FD.TYPE_STRING), (pair, "value", _FD.TYPE_STRING)]
    if any(name not in fields or fields[name].type != kind for fields, name, kind in wanted):
        return None
    return np.array([fields[name].number for fields, name, _ in wanted], np.int64)


def _decode_location_fixes(topic, numbers, names, data, starts, ends, log_time, publish_time, order) -> LogBatch:
    from bench import log_kernels as k

    status, values, invalid = k.location_fixes(data, starts, ends, numbers, _QUALITY_KEY, _INVALID_QUALITY)
    if status != k.DECODE_OK:  # leave out only the messages that do not decode (a corrupt log)
        good = [m for m in range(len(starts)) if k.location_fixes(
            data, starts[m:m + 1], ends[m:m + 1], numbers, _QUALITY_KEY, _INVALID_QUALITY)[0] == k.DECODE_OK]
        starts, ends, log_time, publish_time, order = (a[good] for a in (starts, ends, log_time, publish_time, order))
        status, values, invalid = k.location_fixes(data, starts, ends, numbers, _QUALITY_KEY, _INVALID_QUALITY)
    columns = dict(zip(LOCATION_FIX_COLUMNS, [*values, invalid]))
    return LogBatch(topic, log_time, publish_time, order, np.ones(len(starts), np.int64),
                    {name: columns[name] for name in names}, scalars=frozenset(names))


def _decode_flat_batch(topic, plan: _FlatPlan, data, starts, ends, log_time, publish_time, order) -> LogBatch:
    from bench import log_kernels as k

    n_columns = len(plan.names)
    result = k.decode_flat(data, starts, ends, plan.kind, plan.column, n_columns, plan.width)
    if result[0] != k.DECODE_OK:
        if len(starts) == 1:
            return LogBatch(topic, log_time[:0], publish_time[:0], order[:0], np.zeros(0, np.int64))
        # Decode message by message to leave out only the bad ones (rare: a corrupt log).
        good = [m for m in range(len(starts))
                if k.decode_flat(data, starts[m:m + 1], ends[m:m + 1], plan.kind, plan.column, n_columns,
                                 plan.width)[0] == k.DECODE_OK]
        if not good:
            return LogBatch(topic, log_time[:0], publish_time[:0], order[:0], np.zeros(0, np.int64))
        starts, ends, log_time, publish_time, order = (a[good] for a in (starts, ends, log_time, publish_time, order))
        result = k.decode_flat(data, starts, ends, plan.kind, plan.column, n_columns, plan.width)
    _, counts, fixed, fixed_base, varints, varint_base, bytes_start, bytes_length = result
    repeated = [c for c in range(n_columns) if plan.repeated[c]]
    rows = counts[:, repeated[0]] if repeated else np.zeros(len(starts), np.int64)
    if repeated and not all(np.array_equal(counts[:, c], rows) for c in repeated[1:]):
        # Ragged columns (not from our writer): the messages whose fields disagree are left out.
        aligned = (counts[:, repeated] == rows[:, None]).all(axis=1)
        good = np.flatnonzero(aligned)
        if len(good) == 0:
            return LogBatch(topic, log_time[:0], publish_time[:0], order[:0], np.zeros(0, np.int64))
        starts, ends, log_time, publish_time, order = (a[good] for a in (starts, ends, log_time, publish_time, order))
        return _decode_flat_batch(topic, plan, data, starts, ends, log_time, publish_time, order)
    columns, scalars = {}, set()
    for c, name in enumerate(plan.names):
        dtype = plan.dtypes[c]
        if isinstance(dtype, str):  # a bytes/string scalar
            values = [b"" if s < 0 else data[s:s + n].tobytes() for s, n in zip(bytes_start[:, c].tolist(),
                                                                                  bytes_length[:, c].tolist())]
            columns[name] = [v.decode(errors="replace") for v in values] if dtype == "string" else values
            scalars.add(name)
            continue
        if plan.width[c]:
            values = fixed[fixed_base[c]:fixed_base[c + 1]].view(dtype)
        else:
            values = varints[varint_base[c]:varint_base[c + 1]].astype(dtype)
        if not plan.repeated[c]:  # a scalar: the last value of each message, 0 when absent
            present = counts[:, c] > 0
            last = np.cumsum(counts[:, c]) - 1
            scalar = np.zeros(len(starts), dtype)
            scalar[present] = values[last[present]]
            values = scalar
            scalars.add(name)
        columns[name] = values
    return LogBatch(topic, log_time, publish_time, order, rows.astype(np.int64), columns, scalars=frozenset(scalars))


class RunLogReader:
    """Streaming reader of a run log, tolerant of a truncated (crashed) file.

    Every pass walks the records from the start, one at a time (at most one chunk
    in memory) and stops at the first incomplete or corrupt record; only
    ``read_chunks`` on a complete file goes by the chunk index instead. After a pass,
    ``report`` says how much was read. A file that is not MCAP is refused in the
    constructor with ``NotMcapError`` (one line).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        with open(self.path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
        # A prefix of the magic (including an empty file) is a log cut before its first record.
        is_log_cut_in_magic = len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head)
        if head != MCAP_MAGIC and not is_log_cut_in_magic:
            raise NotMcapError(f"{self.path}: not an MCAP file (it does not start with the MCAP magic bytes)")
        self.report: RecoveryReport | None = None

    # ----------------------------------------------------------------- record walk
    def _records(self, report: RecoveryReport, open_chunks: bool) -> Iterator[Any]:
        """Top-level records (chunks opened into their records when ``open_chunks``).

        Chunks are decompressed and CRC-checked on a worker thread, a couple ahead of
        the consumer (zstd and crc32 release the GIL): on a 72 h log that work then
        overlaps the decoding instead of adding to it. Records are still handed out,
        and ``report`` advanced, strictly in file order; the first bad record ends it."""
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-chunk") if open_chunks else None
        pending: deque = deque()  # (offset, end, future | record | None), in file order

        def resolve(item) -> list | None:
            offset, end, value = item
            if isinstance(value, Future):
                try:
                    value = value.result()
                except _Truncated as exc:
                    report.stop_reason = f"{exc} at byte {offset}"
                    return None
                except Exception as exc:  # a corrupt chunk: mcap/zstd raise struct/zstd errors
                    report.stop_reason = f"corrupt record at byte {offset} ({type(exc).__name__})"
                    return None
            else:
                value = [] if value is None else [value]
            report.readable_bytes = end
            return value

        try:
            with open(self.path, "rb", buffering=1024 * 1024) as f:
                for kind, offset, end, value in self._top_level(f, report, open_chunks):
                    if kind == "stop":
                        while pending:
                            records = resolve(pending.popleft())
                            if records is None:
                                return
                            yield from records
                        report.stop_reason, complete = value
                        if complete:
                            report.readable_bytes, report.complete = report.file_bytes, True
                        return
                    pending.append((offset, end, pool.submit(_open_chunk, value) if kind == "chunk" else value))
                    while len(pending) > 2:
                        records = resolve(pending.popleft())
                        if records is None:
                            return
                        yield from records
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)

    def _top_level(self, f, report: RecoveryReport, open_chunks: bool) -> Iterator[tuple]:
        """(kind, offset, end, value) per top-level record: kind "chunk" (value: its body),
        "record" (value: the parsed record or None) and last "stop" (value: (reason, complete))."""
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            yield "stop", 0, 0, ("cut inside the magic", False)
            return
        report.readable_bytes = offset = len(MCAP_MAGIC)
        while True:
            head = f.read(9)
            if len(head) < 9:
                yield "stop", offset, offset, (
                    "no footer (cut between records)" if not head else "record header cut", False)
                return
            opcode, length = struct.unpack("<BQ", head)
            end = offset + 9 + length
            if end > report.file_bytes:
                yield "stop", offset, offset, (f"record at byte {offset} cut", False)
                return
            if (opcode == Opcode.CHUNK and not open_chunks) or opcode not in _PARSED_OPCODES:
                # Skip the body unread: metadata/attachment scans stay cheap, and the message
                # indexes after each chunk (7 records a chunk) are not needed to stream.
                f.seek(length, io.SEEK_CUR)
                yield "record", offset, end, None
            elif opcode == Opcode.CHUNK:
                yield "chunk", offset, end, f.read(length)
            else:
                body = f.read(length)
                try:
                    if opcode == Opcode.FOOTER:
                        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                            raise _Truncated("closing magic missing")
                        yield "stop", offset, end, ("", True)
                        return
                    record = _record_from(opcode, body)
                except _Truncated as exc:
                    yield "stop", offset, offset, (f"{exc} at byte {offset}", False)
                    return
                except Exception as exc:  # a corrupt record: mcap raises struct/Unicode errors
                    yield "stop", offset, offset, (f"corrupt record at byte {offset} ({type(exc).__name__})", False)
                    return
                yield "record", offset, end, record
            offset = end

    def _new_report(self) -> RecoveryReport:
        return RecoveryReport(path=str(self.path), file_bytes=self.path.stat().st_size)

    def _raw_messages(self, topics: Iterable[str] | None, topic_prefixes: Iterable[str] = ()):
        wanted = set(topics) if topics is not None else None
        prefixes = tuple(topic_prefixes)
        report = self._new_report()
        schemas: dict[int, mcap_records.Schema] = {}
        channels: dict[int, mcap_records.Channel] = {}
        by_topic: Counter[str] = Counter()
        try:
            for record in self._records(report, open_chunks=True):
                if isinstance(record, (_RawMessage, mcap_records.Message)):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        continue  # a message before its channel: not from a valid writer
                    report.messages += 1
                    by_topic[channel.topic] += 1
                    if report.first_log_time_ns is None or record.log_time < report.first_log_time_ns:
                        report.first_log_time_ns = record.log_time
                    if report.last_log_time_ns is None or record.log_time > report.last_log_time_ns:
                        report.last_log_time_ns = record.log_time
                    if (wanted is None and not prefixes) or channel.topic in (wanted or ()) \
                            or (prefixes and channel.topic.startswith(prefixes)):
                        yield channel, schemas.get(channel.schema_id), record
                elif isinstance(record, mcap_records.Schema):
                    schemas[record.id] = record
                elif isinstance(record, mcap_records.Channel):
                    channels[record.id] = record
        finally:
            report.messages_by_topic = dict(by_topic)
            self.report = report

    # ----------------------------------------------------------------- public passes
    def scan(self) -> RecoveryReport:
        """One pass without decoding: how much of the file is readable."""
        for _ in self._raw_messages(topics=()):
            pass
        return self.report

    def topics(self) -> dict[str, str]:
        """Topic -> schema name, from the readable part."""
        out: dict[str, str] = {}
        schemas: dict[int, str] = {}
        report = self._new_report()
        for record in self._records(report, open_chunks=True):
            if isinstance(record, mcap_records.Schema):
                schemas[record.id] = record.name
            elif isinstance(record, mcap_records.Channel):
                out[record.topic] = schemas.get(record.schema_id, "")
        self.report = report
        return out

    def messages(self, topics: Iterable[str] | None = None, *,
                 topic_prefixes: Iterable[str] = ()) -> Iterator[LogMessage]:
        """Decoded protobuf messages in file order (all topics when none are named).
        Decoding uses the schemas stored in the file."""
        decoder_factory = DecoderFactory()
        decoders: dict[int, Callable[[bytes], Any]] = {}
        for channel, schema, record in self._raw_messages(topics, topic_prefixes):
            decode = decoders.get(channel.id)
            if decode is None:
                decode = decoder_factory.decoder_for(channel.message_encoding, schema)
                if decode is None:
                    continue  # not protobuf: nothing of ours
                decoders[channel.id] = decode
            yield LogMessage(channel.topic, schema.name if schema else "", record.log_time,
                             record.publish_time, record.sequence, decode(bytes(record.data)))

    def values(self, topics: Iterable[str] | None = None, *,
               topic_prefixes: Iterable[str] = ()) -> Iterator[LogValue]:
        """Messages converted to the bench's types (unknown schemas yield the protobuf object)."""
        for item in self.messages(topics, topic_prefixes=topic_prefixes):
            convert = _CONVERTERS.get(item.schema_name)
            value = convert(item.message) if convert else item.message
            yield LogValue(item.topic, item.log_time_ns, item.publish_time_ns, value)

    def columns(self, topics: Iterable[str]) -> Iterator[LogColumns]:
        """Messages of the named topics decoded straight from the wire format into numpy
        arrays (one per repeated field; zero-copy for float fields): the fast path for
        batches and IMU blocks. Messages of a topic whose schema is not ours are skipped."""
        layouts: dict[int, dict | None] = {}
        for channel, schema, record in self._raw_messages(topics):
            layout = layouts.get(channel.id, False)
            if layout is False:
                layout = layouts[channel.id] = _wire_layout(schema)
            if layout is None:
                continue
            yield LogColumns(channel.topic, record.log_time, _decode_columns(record.data, layout))

    def read(self, topics: Iterable[str], fields: Mapping[str, Iterable[str]] | None = None, *,
             convert: bool = True) -> Iterator[LogColumns | LogValue]:
        """One pass over several topics: flat messages (IMU blocks, batches) as
        ``LogColumns``, the rest (GPS fixes, events, ...) as ``LogValue``.
        ``fields``: topic -> the field names wanted (others are skipped undecoded).
        ``convert=False``: LogValue holds the protobuf message, not the bench type
        (several times cheaper for 1 Hz GPS fixes over 72 h)."""
        decoder_factory = DecoderFactory()
        kinds: dict[int, tuple] = {}
        for channel, schema, record in self._raw_messages(topics):
            kind = kinds.get(channel.id)
            if kind is None:
                layout = _wire_layout(schema, (fields or {}).get(channel.topic))
                if layout is not None:
                    kind = kinds[channel.id] = ("columns", layout)
                else:
                    decode = decoder_factory.decoder_for(channel.message_encoding, schema)
                    converter = _CONVERTERS.get(schema.name if schema else "") if convert else None
                    kind = kinds[channel.id] = ("value", decode, converter)
            if kind[0] == "columns":
                yield LogColumns(channel.topic, record.log_time, _decode_columns(record.data, kind[1]))
            elif kind[1] is not None:
                message = kind[1](bytes(record.data))
                yield LogValue(channel.topic, record.log_time, record.publish_time,
                               kind[2](message) if kind[2] else message)

    def _indexed_chunks(self, topics: set[str]) -> "_IndexedChunks | None":
        """The chunks holding any of ``topics``, from the summary of a complete file (its
        chunk index lists the channels of each chunk), or None when that cannot be
        trusted: no footer or summary (a crashed run), a summary CRC mismatch, no message
        indexes (a chunk's channels unknown), anything malformed. None means: scan every
        chunk, which is always correct."""
        from bench import log_kernels as k

        size = self.path.stat().st_size
        footer_bytes = 9 + 20  # opcode, length, summary start, summary offset start, CRC
        footer_offset = size - len(MCAP_MAGIC) - footer_bytes
        if footer_offset < len(MCAP_MAGIC):
            return None
        try:
            with open(self.path, "rb") as f:
                f.seek(footer_offset)
                tail = f.read(footer_bytes + len(MCAP_MAGIC))
                if tail[-len(MCAP_MAGIC):] != MCAP_MAGIC or struct.unpack_from("<BQ", tail) != (Opcode.FOOTER, 20):
                    return None
                summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", tail, 9)
                if not len(MCAP_MAGIC) < summary_start <= footer_offset:
                    return None
                f.seek(summary_start)
                blob = f.read(footer_offset + 9 + 16 - summary_start)  # the CRC covers up to the footer's CRC
                if summary_crc and zlib.crc32(blob) != summary_crc:
                    return None
                summary_end = summary_offset_start if summary_start <= summary_offset_start <= footer_offset \
                    else footer_offset
                data = np.frombuffer(blob, np.uint8)[:summary_end - summary_start]
                walk = k.walk_records(data)
                if walk[0] != k.WALK_OK:
                    return None
                _, opcode, start, end = walk[:4]
                records, statistics = [], None
                for index in np.flatnonzero((opcode == Opcode.SCHEMA) | (opcode == Opcode.CHANNEL)
                                            | (opcode == Opcode.STATISTICS)).tolist():
                    body = blob[start[index]:end[index]]
                    if opcode[index] == Opcode.STATISTICS:
                        statistics = mcap_records.Statistics.read(ReadDataStream(io.BytesIO(body)))
                    else:
                        records.append(_record_from(int(opcode[index]), body))
                is_index = opcode == Opcode.CHUNK_INDEX
                if not is_index.any():
                    return None
                wanted = np.zeros(1 << 16, np.bool_)
                for record in records:
                    if isinstance(record, mcap_records.Channel) and record.topic in topics:
                        wanted[record.id] = True
                status, offsets, lengths, channels, has_wanted = k.chunk_indexes(
                    data, start[is_index], end[is_index], wanted)
                if status != k.INDEX_OK or (channels == 0).any() or \
                        ((offsets < len(MCAP_MAGIC)) | (offsets + lengths > summary_start)).any():
                    return None
        except Exception:  # a malformed summary: the full scan will say what is wrong
            return None
        order = np.argsort(offsets[has_wanted], kind="stable")  # file order, as a scan reads them
        return _IndexedChunks(records, offsets[has_wanted][order].tolist(), lengths[has_wanted][order].tolist(),
                              statistics, int((~has_wanted).sum()))

    def read_chunks(self, topics: Iterable[str], fields: Mapping[str, Iterable[str]] | None = None, *,
                    readahead: int = 4, use_index: bool = True) -> Iterator[list[LogBatch]]:
        """One pass over several topics, a chunk at a time: per chunk, a ``LogBatch`` per
        wanted topic in it (flat messages as concatenated numpy columns, the rest as
        protobuf messages). The fast path of ``bench view`` and ``bench report``: chunks
        are decompressed and CRC-checked on two threads (zstd and crc32 release the GIL),
        then walked and decoded in whole-chunk kernels on a third, in file order,
        ``readahead`` groups ahead of the consumer. Small chunks (a real-time log ends
        one per flush) are taken together, ~1 MB compressed a group, so a "chunk" here
        may be several of the file's. ``fields`` as in ``read``; for
        foxglove.LocationFix (GPS) fields among ``LOCATION_FIX_COLUMNS`` give those as
        columns, one value per fix, instead of protobuf messages.
        Same recovery as every pass: stops at the first incomplete or corrupt record;
        messages that do not decode are counted (``report.malformed_messages``) and skipped.
        A complete file is read by its chunk index: only the chunks that hold a wanted
        channel are read (the writer keeps the review topics in chunks of their own, so
        ``bench report`` skips the IMU and raw-frame chunks; ``report.chunks_skipped``);
        the report's message counts then come from the file's statistics. A file without
        a usable summary (a crashed run), or ``use_index=False``, is scanned chunk by chunk."""
        report = self._new_report()
        decoder = _ChunkDecoder(topics, fields)
        indexed = self._indexed_chunks(decoder.wanted) if use_index else None
        by_topic: Counter[str] = Counter()
        unpack_pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mcap-unpack")
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-decode")
        # In file order: (items, future | None); items: the (offset, end, is_chunk) of the
        # top-level records the entry covers (a group of chunks and the indexes between).
        pending: deque = deque()
        group: list = []  # records not submitted yet
        group_bodies: list[bytes] = []
        group_bytes = 0

        def resolve(entry) -> _ChunkResult | None:
            items, future = entry
            result, good, error = _NO_MESSAGES, None, None
            if future is not None:
                try:
                    result = future.result()
                    if not isinstance(result, _ChunkResult):  # a group of chunks: how many unpacked, why not more
                        result, good, error = result
                except Exception as exc:
                    error, good = exc, 0
            if error is not None:
                chunks_seen, stop_at = 0, len(items)
                for k, (_, _, is_chunk) in enumerate(items):
                    if is_chunk:
                        if chunks_seen == good:
                            stop_at = k
                            break
                        chunks_seen += 1
                offset = items[stop_at][0] if stop_at < len(items) else items[-1][1]
                report.stop_reason = (f"{error} at byte {offset}" if isinstance(error, _Truncated) else
                                      f"corrupt record at byte {offset} ({type(error).__name__})")
                items = items[:stop_at]
                if indexed is not None:
                    # Read by the index: what precedes the bad chunk in the file is whole (the
                    # summary vouches for it), as a scan would have found it.
                    report.readable_bytes, items = offset, []
            if items:
                report.readable_bytes = items[-1][1]
            if result.messages:
                report.messages += result.messages
                report.malformed_messages += result.malformed
                by_topic.update(result.by_topic)
                if report.first_log_time_ns is None or result.first_log_time_ns < report.first_log_time_ns:
                    report.first_log_time_ns = result.first_log_time_ns
                if report.last_log_time_ns is None or result.last_log_time_ns > report.last_log_time_ns:
                    report.last_log_time_ns = result.last_log_time_ns
            return result if error is None else _Stop(result.batches)

        def submit_group() -> None:
            nonlocal group, group_bodies, group_bytes
            if group:
                future = (pool.submit(decoder.chunk, unpack_pool.submit(decoder.unpack_group, group_bodies))
                          if group_bodies else None)
                pending.append((group, future))
            group, group_bodies, group_bytes = [], [], 0

        def drain(limit: int):
            while len(pending) > limit:
                result = resolve(pending.popleft())
                if result.batches:
                    yield result.batches
                if isinstance(result, _Stop):
                    return True
            return False

        try:
            with open(self.path, "rb", buffering=1024 * 1024) as f:
                if indexed is not None:
                    for record in indexed.records:  # the summary's schemas and channels
                        decoder._register(record)
                    for offset, length, span, span_start in _spans(self.path, indexed.offsets, indexed.lengths):
                        at = offset - span_start
                        if len(span) < at + length or struct.unpack_from("<BQ", span, at) != (Opcode.CHUNK,
                                                                                              length - 9):
                            submit_group()
                            if (yield from drain(0)):
                                return
                            report.stop_reason = f"the chunk index points at no chunk at byte {offset}"
                            return
                        body = span[at + 9:at + length]
                        group.append((offset, offset + length, True))
                        group_bodies.append(body)
                        group_bytes += len(body)
                        if group_bytes >= _GROUP_BYTES:
                            submit_group()
                        if (yield from drain(readahead)):
                            return
                    submit_group()
                    if (yield from drain(0)):
                        return
                    report.readable_bytes, report.complete = report.file_bytes, True
                    report.chunks_skipped = indexed.skipped
                    stats = indexed.statistics
                    if stats is not None and stats.message_count:  # the whole file's, not just the chunks read
                        topic_of = {r.id: r.topic for r in indexed.records if isinstance(r, mcap_records.Channel)}
                        by_topic.clear()
                        for channel_id, count in stats.channel_message_counts.items():
                            by_topic[topic_of.get(channel_id, str(channel_id))] += count
                        report.messages = stats.message_count
                        report.first_log_time_ns = stats.message_start_time
                        report.last_log_time_ns = stats.message_end_time
                    return
                for kind, offset, end, value in self._top_level(f, report, open_chunks=True):
                    if kind == "stop":
                        submit_group()
                        if (yield from drain(0)):
                            return
                        report.stop_reason, complete = value
                        if complete:
                            report.readable_bytes, report.complete = report.file_bytes, True
                        return
                    if kind == "chunk":
                        group.append((offset, end, True))
                        group_bodies.append(value)
                        group_bytes += len(value)
                        if group_bytes >= _GROUP_BYTES:
                            submit_group()
                    elif isinstance(value, (mcap_records.Schema, mcap_records.Channel, mcap_records.Message)):
                        submit_group()  # after the chunks before it, in order
                        pending.append(([(offset, end, False)], pool.submit(decoder.top_level, value)))
                    else:
                        group.append((offset, end, False))
                    if (yield from drain(readahead)):
                        return
        finally:
            pool.shutdown(wait=False, cancel_futures=True)
            unpack_pool.shutdown(wait=True, cancel_futures=True)
            pool.shutdown(wait=True)
            report.messages_by_topic = dict(by_topic)
            self.report = report

    def imu_blocks(self) -> Iterator[ImuBlock]:
        return (v.value for v in self.values([TOPIC_IMU_BLOCK]))

    def table_statuses(self) -> Iterator[TableStatus]:
        """One TableStatus per row of the batches."""
        return (row for v in self.values([TOPIC_TABLE_STATUS]) for row in v.value)

    def table_states(self) -> Iterator[TableStateRecord]:
        return (v.value for v in self.values([TOPIC_TABLE_STATE]))

    def gps_fixes(self) -> Iterator[GpsFix]:
        return (v.value for v in self.values([TOPIC_GPS_FIX]))

    def nav_solutions(self) -> Iterator[NavSolution]:
        """One NavSolution per row of the batches."""
        return (row for v in self.values([TOPIC_NAV_SOLUTION]) for row in v.value)

    def events(self) -> Iterator[LogEvent]:
        return (v.value for v in self.values([TOPIC_EVENTS]))

    def can_frames(self) -> Iterator[CanFrameRecord]:
        """One record per frame of the batches."""
        return (row for v in self.values([TOPIC_RAW_CAN]) for row in v.value)

    def serial_chunks(self, port: str | None = None) -> Iterator[SerialChunkRecord]:
        if port is None:
            return (v.value for v in self.values(topic_prefixes=[TOPIC_RAW_SERIAL_PREFIX]))
        return (v.value for v in self.values([TOPIC_RAW_SERIAL_PREFIX + port]))

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (chunks are skipped, not decompressed)."""
        report = self._new_report()
        out = {r.name: dict(r.metadata) for r in self._records(report, open_chunks=False)
               if isinstance(r, mcap_records.Metadata)}
        return out

    def attachments(self) -> list[LogAttachment]:
        report = self._new_report()
        return [LogAttachment(r.name, r.media_type, bytes(r.data), r.log_time, r.create_time)
                for r in self._records(report, open_chunks=False) if isinstance(r, mcap_records.Attachment)]


# =========================================================================== protobuf -> bench types
def _imu_block_from(message) -> ImuBlock:
    n = len(message.device_time_s)
    samples = np.zeros(n, IMU_SAMPLE_DTYPE)
    samples["device_time_s"] = np.fromiter(message.device_time_s, np.float64, n)
    for axis, suffix in enumerate("xyz"):
        samples["dtheta_rad"][:, axis] = np.fromiter(getattr(message, f"dtheta_{suffix}_rad"), np.float64, n)
        samples["dv_mps"][:, axis] = np.fromiter(getattr(message, f"dv_{suffix}_mps"), np.float64, n)
    samples["sequence"] = np.fromiter(message.sequence, np.uint32, n)
    samples["status"] = np.fromiter(message.status, np.uint32, n)
    samples["temperature_c"] = np.fromiter(message.temperature_c, np.float32, n)
    return ImuBlock(samples)


def _table_statuses_from(m) -> list[TableStatus]:
    return [TableStatus(time_s=t, angle_rad=a, rate_rad_s=r, mode=TableMode(mode), in_position=p,
                        faults=TableFault(f), ack_counter=ack)
            for t, a, r, mode, p, f, ack in zip(m.time_s, m.angle_rad, m.rate_rad_s, m.mode, m.in_position,
                                                m.faults, m.ack_counter, strict=True)]


def _table_state_from(m) -> TableStateRecord:
    return TableStateRecord(time_s=m.time_s, mode=TableMode(m.mode), in_position=m.in_position,
                            faults=TableFault(m.faults), fault_names=tuple(m.fault_names), reason=m.reason)


def _gps_fix_from(m) -> GpsFix:
    extra = {kv.key: kv.value for kv in m.metadata}
    time_s = float(extra["time_s"]) if "time_s" in extra else m.timestamp.ToNanoseconds() * 1e-9
    return GpsFix(
        time_s=time_s,
        lat_rad=float(extra["lat_rad"]) if "lat_rad" in extra else math.radians(m.latitude),
        lon_rad=float(extra["lon_rad"]) if "lon_rad" in extra else math.radians(m.longitude),
        height_m=m.altitude,
        vel_enu_mps=(m.velocity.x, m.velocity.y, m.velocity.z),
        quality=FixQuality[extra["quality"]] if "quality" in extra else FixQuality.GPS,
        satellites=int(extra.get("satellites", 0)),
        hdop=float(extra.get("hdop", 0.0)),
        sigma_horizontal_m=float(extra.get("sigma_horizontal_m", "nan")),
        received_time_s=float(extra.get("received_time_s", "nan")),
    )


def _nav_solutions_from(m) -> list[NavSolution]:
    return [NavSolution(time_s=t, lat_rad=lat, lon_rad=lon, height_m=h, vel_enu_mps=(ve, vn, vu), roll_rad=roll,
                        pitch_rad=pitch, heading_rad=heading, position_error_north_m=en, position_error_east_m=ee,
                        status=NavStatus(status), table_angle_rad=table)
            for t, lat, lon, h, ve, vn, vu, roll, pitch, heading, en, ee, status, table in zip(
                m.time_s, m.lat_rad, m.lon_rad, m.height_m, m.vel_east_mps, m.vel_north_mps, m.vel_up_mps,
                m.roll_rad, m.pitch_rad, m.heading_rad, m.position_error_north_m, m.position_error_east_m,
                m.status, m.table_angle_rad, strict=True)]


def _log_event_from(m) -> LogEvent:
    text, data = m.message, {}
    head, sep, tail = text.rpartition(_EVENT_DATA_SEPARATOR)
    if sep:
        try:
            data, text = json.loads(tail), head
        except ValueError:
            pass  # not our JSON: keep the whole text
    return LogEvent(time_s=m.timestamp.ToNanoseconds() * 1e-9, level=_LEVEL_NAMES.get(m.level, "unknown"),
                    name=m.name, message=text, data=data)


def _can_frames_from(m) -> list[CanFrameRecord]:
    data, offset, out = bytes(m.data), 0, []
    for t, bus_t, frame_id, flags, length in zip(m.time_s, m.bus_time_s, m.id, m.flags, m.length_bytes, strict=True):
        out.append(CanFrameRecord(bus_time_s=bus_t, arbitration_id=frame_id, data=data[offset:offset + length],
                                  flags=flags, bus=m.bus, time_s=t))
        offset += length
    return out


def _serial_chunk_from(m) -> SerialChunkRecord:
    return SerialChunkRecord(port=m.port, time_s=m.time_s, data=bytes(m.data), offset_bytes=m.offset_bytes)


_CONVERTERS: dict[str, Callable[[Any], Any]] = {
    "rsins.ImuBlock": _imu_block_from,
    "rsins.TableStatusBatch": _table_statuses_from,
    "rsins.TableState": _table_state_from,
    "foxglove.LocationFix": _gps_fix_from,
    "rsins.NavSolutionBatch": _nav_solutions_from,
    "foxglove.Log": _log_event_from,
    "rsins.CanFrameBatch": _can_frames_from,
    "rsins.SerialChunk": _serial_chunk_from,
}

# =========================================================================== wire format -> numpy
# Our messages are flat: packed repeated scalars plus a few scalar fields. Reading
# the protobuf wire format directly gives numpy arrays without building protobuf
# objects or Python floats (~10x faster for a 200-sample IMU block).
_FD = descriptor_pb2.FieldDescriptorProto
_FIXED_DTYPES = {_FD.TYPE_DOUBLE: "<f8", _FD.TYPE_FLOAT: "<f4", _FD.TYPE_FIXED64: "<u8", _FD.TYPE_SFIXED64: "<i8",
                 _FD.TYPE_FIXED32: "<u4", _FD.TYPE_SFIXED32: "<i4"}
_VARINT_DTYPES = {_FD.TYPE_UINT32: np.uint32, _FD.TYPE_UINT64: np.uint64, _FD.TYPE_INT32: np.int32,
                  _FD.TYPE_INT64: np.int64, _FD.TYPE_ENUM: np.int32, _FD.TYPE_BOOL: np.bool_}


def _wire_layout(schema, wanted: Iterable[str] | None = None) -> dict | None:
    """Field number -> (name, kind, dtype, repeated) of a flat protobuf schema, or None
    when the schema is not one this decoder handles (nested messages, zigzag ints).
    With ``wanted``, only those fields are in the layout (the rest are skipped)."""
    wanted = set(wanted) if wanted is not None else None
    if schema is None or schema.encoding != "protobuf":
        return None
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    package_name, _, message_name = schema.name.rpartition(".")
    for file in files.file:
        if file.package != package_name:
            continue
        for message in file.message_type:
            if message.name != message_name:
                continue
            layout = {}
            for f in message.field:
                if wanted is not None and f.name not in wanted:
                    continue
                repeated = f.label == _FD.LABEL_REPEATED
                if f.type in _FIXED_DTYPES:
                    layout[f.number] = (f.name, "fixed", np.dtype(_FIXED_DTYPES[f.type]), repeated)
                elif f.type in _VARINT_DTYPES:
                    layout[f.number] = (f.name, "varint", np.dtype(_VARINT_DTYPES[f.type]), repeated)
                elif f.type in (_FD.TYPE_BYTES, _FD.TYPE_STRING) and not repeated:
                    layout[f.number] = (f.name, "string" if f.type == _FD.TYPE_STRING else "bytes", None, False)
                else:
                    return None
            return layout
    return None


def _read_varint(data, offset: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[offset]
        offset += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, offset
        shift += 7


def _varints(payload) -> np.ndarray:
    """Decode a packed run of varints (vectorised; one byte each is the common case)."""
    b = np.frombuffer(payload, np.uint8)
    if b.size == 0 or (b < 0x80).all():
        return b.astype(np.uint64)
    ends = np.flatnonzero(b < 0x80)
    starts = np.concatenate(([0], ends[:-1] + 1))
    position = np.arange(b.size) - np.repeat(starts, ends - starts + 1)
    parts = (b & 0x7F).astype(np.uint64) << (7 * position).astype(np.uint64)
    return np.add.reduceat(parts, starts)


def _decode_columns(data, layout: dict) -> dict[str, Any]:
    out: dict[str, Any] = {}
    pieces: dict[str, list] | None = None  # a packed field split over several records (rare)
    offset, size = 0, len(data)
    while offset < size:
        key = data[offset]  # field numbers < 16: a one-byte key (inlined: the hot loop)
        if key < 0x80:
            offset += 1
        else:
            key, offset = _read_varint(data, offset)
        number, wire_type = key >> 3, key & 7
        field_layout = layout.get(number)
        if wire_type == 2:
            length = data[offset]
            if length < 0x80:
                offset += 1
            else:
                length, offset = _read_varint(data, offset)
            payload, offset = data[offset:offset + length], offset + length
            if field_layout is None:
                continue
            name, kind, dtype, repeated = field_layout
            if kind == "fixed":
                # A copy: a view would pin the whole decompressed chunk (~MBs) for as long
                # as the caller keeps this small array (a 72 h report kept 5 GB that way).
                value = np.frombuffer(payload, dtype).copy()
            elif kind == "varint":
                value = _varints(payload).astype(dtype)
            else:
                out[name] = bytes(payload).decode() if kind == "string" else bytes(payload)
                continue
        elif wire_type == 0:
            value, offset = _read_varint(data, offset)
            if field_layout is None:
                continue
            name, _, dtype, repeated = field_layout
            value = np.array([value]).astype(dtype) if repeated else dtype.type(value)
        elif wire_type in (1, 5):
            width = 8 if wire_type == 1 else 4
            payload, offset = data[offset:offset + width], offset + width
            if field_layout is None:
                continue
            name, _, dtype, repeated = field_layout
            value = np.frombuffer(payload, dtype)
            if not repeated:
                value = value[0]
        else:
            raise ValueError(f"unsupported protobuf wire type {wire_type}")
        if name in out and repeated:
            pieces = pieces if pieces is not None else {}
            pieces.setdefault(name, [out[name]]).append(value)
        else:
            out[name] = value
    if pieces:
        for name, parts in pieces.items():
            out[name] = np.concatenate(parts)
    if len(out) < len(layout):  # proto3 leaves defaults out: fill them in
        for name, kind, dtype, repeated in layout.values():
            if name not in out:
                out[name] = (np.empty(0, dtype) if repeated else
                             (dtype.type(0) if dtype is not None else ("" if kind == "string" else b"")))
    return out


__all__ = [
    "RunLogWriter", "RunLogReader", "RecoveryReport", "NotMcapError", "LogTimeError",
    "LogMessage", "LogValue", "LogColumns", "LogBatch", "LogAttachment", "LogEvent", "TableStateRecord", "CanFrameRecord",
    "SerialChunkRecord", "seconds_to_ns",
    "TOPIC_IMU_BLOCK", "TOPIC_TABLE_STATUS", "TOPIC_TABLE_STATE", "TOPIC_GPS_FIX", "TOPIC_NAV_SOLUTION",
    "TOPIC_EVENTS", "TOPIC_RAW_CAN", "TOPIC_RAW_SERIAL_PREFIX", "REVIEW_TOPICS",
]
