"""The run log's vocabulary: topics, batching constants, the records a reader yields, its errors."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.Log_pb2 import Log

from drivers.interfaces import TableFault, TableMode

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

LOG_LEVELS = {"debug": Log.DEBUG, "info": Log.INFO, "warning": Log.WARNING,
               "error": Log.ERROR, "fatal": Log.FATAL}
LEVEL_NAMES = {v: k for k, v in LOG_LEVELS.items()} | {Log.UNKNOWN: "unknown"}
# NavEvent kinds worth more than "info" in a log viewer.
NAV_EVENT_LEVELS = {"invalid": "error", "imu_gap": "warning", "table_stale": "warning",
                     "gps_missing": "warning"}
EVENT_DATA_SEPARATOR = "\ndata: "  # Log has no key-value field: JSON data follows the text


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
