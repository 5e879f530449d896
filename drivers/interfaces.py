"""Device interfaces and the plain data types every layer shares.

SI units everywhere (rad, rad/s, m, m/s, s). Every record carries the device
time it was measured at. This module imports nothing of ours: drivers, the
nav loop, emulators and the bench all depend on it, never the reverse.

Like python-can's ``BusABC``: one small interface per device kind, many
backends (real hardware, emulator over a pty, emulator over a virtual bus)
chosen by configuration.
"""
from __future__ import annotations

import enum
import time
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Protocol, runtime_checkable

import numpy as np


# --------------------------------------------------------------------------- time
@runtime_checkable
class Clock(Protocol):
    """Time source for drivers and controllers.

    Hardware mode uses the wall clock. The virtual bench uses a lockstep clock
    whose ``sleep`` advances the simulated world (emulators produce that tick's
    frames), so a driver waiting for an acknowledgement works unchanged.

    ``realtime`` says which: True for wall time (a background thread may keep time
    for the caller, e.g. python-can's ``send_periodic``), False for simulated time
    (only the caller's ``sleep`` moves time, so anything periodic must be driven
    from the caller's own calls). Drivers choose by it, never by the clock's type.
    """

    realtime: bool

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...


class MonotonicClock:
    """Wall clock (real time); the default for hardware."""

    realtime = True

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


# --------------------------------------------------------------------------- IMU
IMU_SAMPLE_DTYPE = np.dtype(
    [
        ("device_time_s", "f8"),  # unwrapped device time stamp
        ("dtheta_rad", "f8", (3,)),  # gyro delta-angle, sensor axes x, y, z
        ("dv_mps", "f8", (3,)),  # accelerometer delta-velocity
        ("sequence", "u1"),  # device rolling counter 0..127
        ("status", "u1"),  # device validity bits
        ("temperature_c", "f4"),
    ]
)


@dataclass
class ImuBlock:
    """Consecutive IMU samples as a structured array of ``IMU_SAMPLE_DTYPE``."""

    samples: np.ndarray

    def __len__(self) -> int:
        return len(self.samples)

    @property
    def device_time_s(self) -> np.ndarray:
        return self.samples["device_time_s"]

    @property
    def dtheta_rad(self) -> np.ndarray:
        return self.samples["dtheta_rad"]

    @property
    def dv_mps(self) -> np.ndarray:
        return self.samples["dv_mps"]

    @classmethod
    def empty(cls) -> "ImuBlock":
        return cls(np.zeros(0, IMU_SAMPLE_DTYPE))


@dataclass
class ImuCounters:
    frames: int = 0
    crc_errors: int = 0
    resyncs: int = 0
    discarded_bytes: int = 0
    sequence_gaps: int = 0  # number of gap events
    missing_frames: int = 0  # frames lost inside those gaps
    invalid_samples: int = 0  # frames whose status marks an axis invalid
    reconnects: int = 0


# --------------------------------------------------------------------------- turntable
class TableMode(enum.IntEnum):
    OFF = 0
    RATE = 1
    POSITION = 2
    RELATIVE = 3
    STOP = 4
    ESTOP = 5


class TableFault(enum.IntFlag):
    NONE = 0
    INTERLOCK_OPEN = 1
    OVERSPEED = 2
    WATCHDOG = 4
    ENCODER = 8
    AMPLIFIER = 16


class TableStatus(NamedTuple):
    """One status report. A NamedTuple, not a dataclass: about 110 are made per second of table
    time, and a batch turns into columns with ``zip(*statuses)`` (the log, the nav loop)."""

    time_s: float  # table device time
    angle_rad: float  # 0 .. 2*pi
    rate_rad_s: float
    mode: TableMode = TableMode.OFF
    in_position: bool = False
    faults: TableFault = TableFault.NONE
    ack_counter: int = 0  # counter of the last accepted command


class CanFrameRun:
    """Frames of one standard (11-bit) id that follow each other on the bus, as one record.

    What a bus with a bulk receive delivers (``recv_frames``, the lockstep virtual bus
    here): the frames' payloads end to end in ``data``, ``dlc`` bytes each, so a run of
    status frames crosses the bus, the driver and the log without a ``can.Message`` per
    frame. The bytes are the frames' own; a driver decodes every payload as it would
    decode the frame.
    """

    __slots__ = ("arbitration_id", "dlc", "data", "timestamp")

    def __init__(self, arbitration_id: int, dlc: int, data: bytes, timestamp: float = 0.0):
        if not 0 < dlc <= 8 or len(data) % dlc:
            raise ValueError(f"CanFrameRun: {len(data)} bytes are not whole frames of dlc {dlc}")
        self.arbitration_id, self.dlc, self.data, self.timestamp = arbitration_id, dlc, data, timestamp

    @property
    def count(self) -> int:
        return len(self.data) // self.dlc

    def payloads(self) -> list[bytes]:
        data, dlc = self.data, self.dlc
        return [data[i:i + dlc] for i in range(0, len(data), dlc)]


class CanFrameBlock:
    """Frames of standard (11-bit) ids, ``dlc`` bytes each, in the order they were on the bus, as
    one record: a step's worth of a lockstep emulator's traffic (status and state frames mixed).

    ``ids`` the frames' ids (an integer array), ``data`` their payloads end to end. The bytes
    are the frames' own; a driver takes every frame as it would take it alone (the turntable
    driver decodes the block's status frames in one call). ``CanFrameRun`` is the one-id case.
    """

    __slots__ = ("ids", "dlc", "data", "timestamp")

    def __init__(self, ids, dlc: int, data: bytes, timestamp: float = 0.0):
        ids = np.asarray(ids, dtype=np.int64)
        if ids.ndim != 1 or not 0 < dlc <= 8 or len(data) != len(ids) * dlc:
            raise ValueError(f"CanFrameBlock: {len(data)} bytes are not {len(ids)} frames of dlc {dlc}")
        self.ids, self.dlc, self.data, self.timestamp = ids, dlc, data, timestamp

    @property
    def count(self) -> int:
        return len(self.ids)

    def payloads(self) -> list[bytes]:
        data, dlc = self.data, self.dlc
        return [data[i:i + dlc] for i in range(0, len(data), dlc)]


_TABLE_MODES: dict[int, TableMode] = {int(m): m for m in TableMode}
_TABLE_FAULTS: dict[int, TableFault] = {}


def _table_mode(value: int) -> TableMode:
    mode = _TABLE_MODES.get(value)
    return TableMode(value) if mode is None else mode  # an unknown value raises as TableMode() does


def _table_fault(bits: int) -> TableFault:
    fault = _TABLE_FAULTS.get(bits)
    if fault is None:
        fault = _TABLE_FAULTS[bits] = TableFault(bits)
    return fault


class TableStatusColumns:
    """Table statuses as columns (arrays of equal length, in time order): what a batch of
    ``TableStatus`` records holds, without a record per status. ``len``, indexing and iteration
    give ``TableStatus`` records (a listener written for a list of them works unchanged);
    ``nav_rows`` is the (3, m) array (time, angle, rate) ``NavLoop.on_table_columns`` takes."""

    __slots__ = ("time_s", "angle_rad", "rate_rad_s", "mode", "in_position", "faults", "ack_counter")
    FIELDS = ("time_s", "angle_rad", "rate_rad_s", "mode", "in_position", "faults", "ack_counter")

    def __init__(self, time_s, angle_rad, rate_rad_s, mode, in_position, faults, ack_counter):
        self.time_s, self.angle_rad, self.rate_rad_s = time_s, angle_rad, rate_rad_s
        self.mode, self.in_position, self.faults, self.ack_counter = mode, in_position, faults, ack_counter

    @classmethod
    def from_statuses(cls, statuses) -> "TableStatusColumns":
        statuses = list(statuses)
        if not statuses:
            return cls.empty()
        t, a, r, mode, in_pos, faults, ack = zip(*statuses)
        return cls(np.array(t, float), np.array(a, float), np.array(r, float), np.array(mode, np.int64),
                   np.array(in_pos, bool), np.array(faults, np.int64), np.array(ack, np.int64))

    @classmethod
    def empty(cls) -> "TableStatusColumns":
        f, i = np.empty(0), np.empty(0, np.int64)
        return cls(f, f, f, i, np.empty(0, bool), i, i)

    @classmethod
    def concat(cls, parts) -> "TableStatusColumns":
        parts = [p for p in parts if len(p)]
        if len(parts) == 1:
            return parts[0]
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, name) for p in parts]) for name in cls.FIELDS))

    def __len__(self) -> int:
        return len(self.time_s)

    def __getitem__(self, k: int) -> TableStatus:
        return TableStatus(float(self.time_s[k]), float(self.angle_rad[k]), float(self.rate_rad_s[k]),
                           _table_mode(int(self.mode[k])), bool(self.in_position[k]), _table_fault(int(self.faults[k])),
                           int(self.ack_counter[k]))

    def __iter__(self):
        # the records of ~100 statuses a second: built from lists, the enum members looked up, not called
        modes = [_table_mode(m) for m in self.mode.tolist()]
        faults = [_table_fault(f) for f in self.faults.tolist()]
        return map(TableStatus._make, zip(self.time_s.tolist(), self.angle_rad.tolist(), self.rate_rad_s.tolist(),
                                          modes, self.in_position.tolist(), faults, self.ack_counter.tolist()))

    @property
    def nav_rows(self) -> np.ndarray:
        # np.array of the three equal-length columns: vstack's (3, m) array, without its per-call
        # Python (atleast_2d, dispatch): ~5x cheaper, and it runs per sensor batch
        return np.array((self.time_s, self.angle_rad, self.rate_rad_s))


class TurntableError(Exception):
    """Base of all turntable errors."""


class LimitError(TurntableError, ValueError):
    """A demand beyond a table, IMU or configured limit; nothing was sent."""


class AckTimeout(TurntableError, TimeoutError):
    """A command was not acknowledged in time."""


class TableFaultError(TurntableError):
    def __init__(self, faults: TableFault, message: str = ""):
        self.faults = TableFault(faults)
        super().__init__(message or f"turntable fault: {self.faults!r}")


@dataclass(frozen=True)
class TableEvent:
    """Something the table driver saw that the bench should hear of (``Turntable.on_event``)."""

    time_s: float  # the driver's clock
    kind: str  # fault_raised, fault_cleared, command_rejected, ack_retry, ack_timeout
    faults: TableFault
    detail: str = ""


@runtime_checkable
class Turntable(Protocol):
    """A single-axis turntable, as the bench uses it (``bench.run.scheme_executor``, ``bench.run.runner``,
    ``bench.run.health``, both benches). SI units: rad, rad/s, rad/s².

    Commands return once the table acknowledged them; they raise ``LimitError`` (nothing sent),
    ``AckTimeout`` (no acknowledgement, e.g. a bus-off) or ``TableFaultError`` (the table is
    faulted). The table stops itself when the controller goes silent, so the bench calls ``poll``
    regularly (every tick / service); ``status`` does no I/O.
    """

    counters: object
    """A dataclass of int counts. The bench copies ``vars()`` of it into the leg's counters and reads
    ``retries`` and ``ack_timeouts`` from it where present (0 otherwise)."""

    on_frame: list[Callable[[Any, float, bool], None]]
    """Raw traffic for the log: each ``callback(frame, clock_time_s, sent)`` for every frame received
    and sent; ``frame`` a ``can.Message``, a ``CanFrameRun`` or a ``CanFrameBlock``. Starts empty; a
    backend without a frame-level wire never calls it."""

    on_event: Callable[[TableEvent], None] | None
    """Set by the bench to hear each ``TableEvent`` (faults raised and cleared, rejected, retried
    and unacknowledged commands) as it happens. None (the default): nobody listens."""

    def enable(self) -> None:
        """Reset latched faults whose cause has gone and hold at rest; ``TableFaultError`` if faults remain."""

    def rate_mode(self, rate_rad_s: float, accel_rad_s2: float) -> None:
        """Turn at a constant rate (signed), reached at ``accel_rad_s2``."""

    def move_absolute(self, angle_rad: float, rate_rad_s: float, accel_rad_s2: float) -> None:
        """Go to ``angle_rad`` (wrapped to 0..2π) the shortest way; ``status().in_position`` on arrival."""

    def move_relative(self, delta_rad: float, rate_rad_s: float, accel_rad_s2: float) -> None:
        """Turn by ``delta_rad`` (signed, as commanded) from the current angle."""

    def stop(self) -> None:
        """Controlled stop; sent also while faulted."""

    def emergency_stop(self) -> None:
        """Stop at the table's maximum deceleration; sent also while faulted."""

    def status(self) -> TableStatus | None:
        """The latest status as of the last ``poll`` or command (None before the first)."""

    def poll(self) -> list[TableStatus]:
        """Take in what the table sent; the statuses new since the last poll, in order, stamped
        with the table's device time."""

    def close(self) -> None:
        """Release the bus (not the table: stop it first)."""


# --------------------------------------------------------------------------- IMU device
@runtime_checkable
class InertialSensor(Protocol):
    """An IMU delivering increments (``ImuBlock``), as both benches and the leg's health monitor use it."""

    counters: ImuCounters
    """Link and frame counts; the bench logs them all and reports each ``reconnects`` step as an event."""

    on_bytes: list[Callable[[bytes, float], None]]
    """Raw bytes as read, for the log: each ``callback(data, clock_time_s)``. Starts empty; a backend
    without a byte stream never calls it."""

    @property
    def connected(self) -> bool:
        """Whether the link is up now; False during an outage, while the driver reconnects by itself."""

    def open(self) -> None:
        """Open the link; raises (an ``OSError``) if the first open fails."""

    def read_block(self, max_samples: int | None = None) -> ImuBlock:
        """The samples that arrived since the last read (never blocks long, never raises for a lost
        link: it returns what it has and reconnects later); with ``max_samples`` the rest waits."""

    def close(self) -> None:
        """Close the link."""


# --------------------------------------------------------------------------- GNSS
class FixQuality(enum.IntEnum):
    INVALID = 0
    GPS = 1
    DGPS = 2
    RTK_FIXED = 4
    RTK_FLOAT = 5
    DEAD_RECKONING = 6


@dataclass(frozen=True)
class GpsFix:
    time_s: float  # receiver time of the fix (UTC seconds of day, unwrapped)
    lat_rad: float
    lon_rad: float
    height_m: float  # ellipsoidal: GGA altitude (MSL) + geoid separation
    vel_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)  # NMEA has no vertical: up is 0
    quality: FixQuality = FixQuality.INVALID
    satellites: int = 0
    hdop: float = 0.0
    sigma_horizontal_m: float = float("nan")  # per-axis sigma from GST, sqrt((s_lat^2 + s_lon^2) / 2)
    received_time_s: float = float("nan")  # host/clock time it arrived
    # Dual-antenna GNSS heading (HDT, THS, PASHR of the same epoch). None: the epoch carried no
    # such value (no heading sentence, or its field empty), so a fix without heading compares
    # equal to one built without these fields.
    heading_rad: float | None = None  # true heading of the antenna baseline (= the ship's), clockwise from north, [0, 2π)
    heading_roll_rad: float | None = None  # PASHR roll (right-handed about forward, starboard down positive)
    heading_pitch_rad: float | None = None  # PASHR pitch (bow up positive)
    heading_valid: bool = False  # the receiver marked the heading valid (THS mode A/E, PASHR with a fix, HDT non-empty)

    @property
    def valid(self) -> bool:
        return self.quality != FixQuality.INVALID


@dataclass
class GpsCounters:
    sentences: int = 0
    bad_checksums: int = 0
    unparsed: int = 0  # junk that is not an NMEA sentence
    fixes: int = 0  # every fix returned, valid or not
    invalid_fixes: int = 0  # of those, fixes with quality 0 (outage)
    headings_without_fix: int = 0  # heading sentences of an epoch with no position: dropped
    reconnects: int = 0


@runtime_checkable
class GnssReceiver(Protocol):
    """A GNSS receiver delivering fixes, as both benches and the leg's health monitor use it."""

    counters: GpsCounters
    """Sentence and fix counts; the bench logs them all and reports each ``reconnects`` step as an event."""

    on_bytes: list[Callable[[bytes, float], None]]
    """Raw bytes as read, for the log: each ``callback(data, clock_time_s)``. Starts empty; a backend
    without a byte stream never calls it."""

    @property
    def connected(self) -> bool:
        """Whether the link is up now; False during an outage, while the driver reconnects by itself."""

    def open(self) -> None:
        """Open the link; raises (an ``OSError``) if it cannot."""

    def read_fixes(self) -> list[GpsFix]:
        """The fixes completed since the last read, valid or not, each with ``received_time_s`` on the
        caller's clock (never blocks)."""

    def close(self) -> None:
        """Close the link."""
