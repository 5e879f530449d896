"""Driver for a 920E-class single-axis turntable on CAN (python-can + cantools).

The protocol lives in ``turntable_920e.dbc`` next to this file; every frame is
encoded and decoded through it (``codec.py``: the DBC loaded once and the fast codec
derived from it, shared with the table emulator). Transport is configuration: any python-can
interface (``virtual``, ``socketcan``, ``slcan``, ``pcan``, ...), resolved by
``can.Bus(**kwargs)`` so python-can's config file and ``CAN_*`` environment
variables work as they do for python-can's own tools, or an already-open bus.

Time: the driver waits only through its ``clock`` (``now``/``sleep``) and polls
the bus without blocking (``recv(timeout=0)``). In the lockstep virtual bench
``clock.sleep`` advances the simulated world, so waiting for an
acknowledgement works unchanged.

Heartbeat (TT_Heartbeat, 10 Hz, rolling counter): with a real-time clock
(``clock.realtime`` True: ``MonotonicClock``, the hardware bench's clock) it is
``bus.send_periodic`` over a sequence of 256 frames (counter 0..255; the
kernel's broadcast manager sends it on socketcan). With simulated time
(``clock.realtime`` False, or a clock that does not say) a wall-clock thread
would be wrong, so the driver sends the heartbeat from ``poll()`` (and from its
own waits) whenever one is due on the clock: the caller must call ``poll()`` at
least a few times a second or the table's 0.5 s watchdog trips. An explicit
``heartbeat=`` overrides the choice: the lockstep virtual bench's event stepping
asks for ``periodic`` on a lockstep bus, whose ``send_periodic`` runs on the
simulated clock (the same frames at the same period, with nobody polling).

Commands each wait for their acknowledgement (TT_State.AckCounter equal to the
command's counter). A lost command or acknowledgement is retried with the SAME
counter, which the table acknowledges again without executing twice.
"""
from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import can
import numba as nb
import numpy as np

from drivers.interfaces import (
    AckTimeout,
    CanFrameBlock,
    CanFrameRun,
    Clock,
    LimitError,
    MonotonicClock,
    TableEvent,  # defined there: the Turntable protocol's on_event hands it to the bench
    TableFault,
    TableFaultError,
    TableMode,
    TableStatus,
    TableStatusColumns,
    TurntableError,
)
from drivers.turntable_920e.codec import REJECT_REASONS, STATUS_TIMESTAMP_MODULUS_S, fast_codec, load_dbc

_DEG = math.pi / 180.0
_REJECT_NAMES = {v: k for k, v in REJECT_REASONS.items()}

_FAULT_SIGNALS = {
    "Fault_InterlockOpen": TableFault.INTERLOCK_OPEN,
    "Fault_Overspeed": TableFault.OVERSPEED,
    "Fault_Watchdog": TableFault.WATCHDOG,
    "Fault_Encoder": TableFault.ENCODER,
    "Fault_Amplifier": TableFault.AMPLIFIER,
}


_FAULT_BITS = tuple((name, int(bit)) for name, bit in _FAULT_SIGNALS.items())
_MODES = {int(mode): mode for mode in TableMode}


class CommandRejected(TurntableError):
    """The table refused a command (reason from TT_State.RejectReason)."""

    def __init__(self, reason: str, message: str):
        self.reason = reason
        super().__init__(message)


@dataclass
class TurntableLimits:
    """Limits checked before anything is sent (engineering units at the edge)."""

    table_min_rate_dps: float = 0.005  # paper Table 10
    table_max_rate_dps: float = 200.0  # paper Table 10
    imu_max_rate_dps: float = 100.0  # gyro range, paper Table 8
    max_accel_dps2: float = 100.0  # configured
    min_accel_dps2: float = 0.1  # DBC resolution; 0 on the wire means "table default"


# python-can logs every failed periodic send with its traceback; the driver counts them instead
logging.getLogger("can.bcm").addHandler(logging.NullHandler())
logging.getLogger("can.bcm").propagate = False


@dataclass
class DriverCounters:
    frames: int = 0
    status_frames: int = 0
    state_frames: int = 0
    unknown_id: int = 0  # ids not in the DBC, extended, remote and error frames
    foreign_frames: int = 0  # controller→table frames seen on the bus (another controller?)
    bad_dlc: int = 0
    decode_errors: int = 0
    out_of_range: int = 0  # decodable but impossible (angle >= 360°, unknown mode): skipped
    bus_errors: int = 0
    garbled_frames: int = 0  # the interface could not parse what the adapter sent (e.g. a line cut by an overrun)
    send_errors: int = 0
    commands: int = 0
    retries: int = 0
    ack_timeouts: int = 0
    rejections: int = 0
    heartbeats_sent: int = 0


@nb.njit(cache=True)
def _unwrap_one(raw_s, clock_s, modulus_s, unwrap):
    """``_TimeUnwrapper.__call__`` on its state ``unwrap`` (has a last value, last device time, last
    clock time, initial guess or NaN), updated in place, expression for expression."""
    if unwrap[0] == 0.0:
        expected = raw_s if math.isnan(unwrap[3]) else unwrap[3]
    else:
        expected = unwrap[1] + (clock_s - unwrap[2])
    wraps = round((expected - raw_s) / modulus_s)
    device_s = raw_s + wraps * modulus_s
    unwrap[0], unwrap[1], unwrap[2] = 1.0, device_s, clock_s
    return device_s


@nb.njit(cache=True)
def _block_columns(words, ids, layout, spec, constants, clock_s, state):
    """A block's TT_Status and TT_State frames in one pass, in order: what ``_handle`` and
    ``_on_status_payloads`` do frame by frame, expression for expression (the codec's
    ``decode_values``, the range checks, ``_TimeUnwrapper``), so the numbers are the same bits.

    ``words``: the payloads as little-endian 64-bit words, ``ids`` their ids. ``layout`` rows
    (start bit, mask, sign bit, span): TT_Status's (angle, rate, time stamp), then every TT_State
    signal. ``spec``: status id, state id, the state's Mode, InPosition, AckCounter and
    TimeStamp_ms signal indices, the known modes as a bit mask, then (signal index, TableFault
    bit) of each fault flag. ``constants``: the status signals' (scale, offset) rows, the state
    time stamp's (scale, offset), degrees to radians, the time stamp's modulus (s). ``state``
    (updated in place): the status and state unwrappers' (has a last value, last device time,
    last clock time, initial guess or NaN), then the state in effect (mode, in position,
    acknowledgement, fault bits), which each status carries.

    Returns the valid statuses' (time, angle, rate) and (mode, in position, acknowledgement,
    faults) rows; the status, state and other frames' counts; the state frames with a known mode
    (counted), the index of the last of them (-1: none); every state frame's raw values; and the
    indices of those whose fault bits differ from the state's before them."""
    n = len(ids)
    status_id, state_id = spec[0], spec[1]
    i_mode, i_pos, i_ack, i_ts, mode_mask = spec[2], spec[3], spec[4], spec[5], spec[6]
    n_faults = (len(spec) - 7) // 2
    n_sig = layout.shape[0] - 3
    deg, modulus_s = constants[8], constants[9]
    floats = np.empty((3, n))
    ints = np.empty((4, n), np.int64)
    state_raw = np.empty((n, n_sig), np.int64)
    changes = np.empty(n, np.int64)
    values = np.empty(3)
    m, n_valid, n_state, n_other, n_good, last_good, n_changes = 0, 0, 0, 0, 0, -1, 0
    for p in range(n):
        w = words[p]
        if ids[p] == status_id:
            m += 1
            for j in range(3):
                raw = np.int64((w >> np.uint64(layout[j, 0])) & np.uint64(layout[j, 1]))
                if raw & layout[j, 2]:
                    raw -= layout[j, 3]
                values[j] = raw * constants[2 * j] + constants[2 * j + 1]
            angle_deg, rate_dps, timestamp_ms = values[0], values[1], values[2]
            if not (0.0 <= angle_deg < 360.0):
                continue
            floats[0, n_valid] = _unwrap_one(timestamp_ms / 1000.0, clock_s, modulus_s, state[0:4])
            floats[1, n_valid] = angle_deg * deg
            floats[2, n_valid] = rate_dps * deg
            for j in range(4):
                ints[j, n_valid] = np.int64(state[8 + j])
            n_valid += 1
        elif ids[p] == state_id:
            for j in range(n_sig):
                raw = np.int64((w >> np.uint64(layout[3 + j, 0])) & np.uint64(layout[3 + j, 1]))
                if raw & layout[3 + j, 2]:
                    raw -= layout[3 + j, 3]
                state_raw[n_state, j] = raw
            mode = state_raw[n_state, i_mode]
            if 0 <= mode < 63 and (mode_mask >> mode) & 1:
                _unwrap_one((state_raw[n_state, i_ts] * constants[6] + constants[7]) / 1000.0, clock_s, modulus_s,
                            state[4:8])
                bits = 0
                for j in range(n_faults):
                    if state_raw[n_state, spec[7 + 2 * j]] != 0:
                        bits |= spec[8 + 2 * j]
                if bits != np.int64(state[11]):
                    changes[n_changes] = n_state
                    n_changes += 1
                state[8] = mode
                state[9] = 1.0 if state_raw[n_state, i_pos] != 0 else 0.0
                state[10] = state_raw[n_state, i_ack]
                state[11] = bits
                n_good += 1
                last_good = n_state
            n_state += 1
        else:
            n_other += 1
    return (floats[:, :n_valid], ints[:, :n_valid], m, n_state, n_other, n_good, last_good, state_raw[:n_state],
            changes[:n_changes])


def _status_block_layout(codec) -> tuple[np.ndarray, np.ndarray] | None:
    """``_block_columns``' layout of TT_Status (angle, rate, time stamp: three linear signals in
    one 8-byte word, in that order), else None (blocks are taken frame by frame)."""
    signals = codec.linear_layout()
    if signals is None or codec.length != 8 or codec.signal_names != ("Angle_deg", "Rate_dps", "TimeStamp_ms"):
        return None
    layout = np.array([(start, mask, sign, span) for (start, mask, *_), (_, _, sign, span, *_)
                       in zip(signals, codec._dec)], np.int64)
    conversion = np.array([(scale, offset) for *_, scale, offset in signals], np.float64)
    return layout, conversion


def _block_spec(status_codec, state_codec):
    """``_block_columns``' ``layout``, ``spec`` and ``constants`` for the two codecs, and the state's
    linear signals (index, name, scale, offset) for its dict; None unless TT_Status is three linear
    signals (angle, rate, time stamp) and TT_State plain integers (identity: the raw value is the
    value; the time stamp may be linear) with Mode, InPosition, AckCounter, TimeStamp_ms and the
    fault flags, each in one 8-byte word (blocks then go frame by frame)."""
    status = _status_block_layout(status_codec)
    codec = state_codec
    if status is None or not codec.fast or codec.length != 8 or any(d[4] not in (1, 2) for d in codec._dec):
        return None
    names = codec.signal_names
    needed = ("Mode", "InPosition", "AckCounter", "TimeStamp_ms", *_FAULT_SIGNALS)
    if any(name not in names for name in needed):
        return None
    if any(codec._dec[names.index(name)][4] != 2 for name in needed if name != "TimeStamp_ms"):
        return None
    layout = np.vstack((status[0], np.array([(start, mask, sign, span) for start, mask, sign, span, *_
                                             in codec._dec], np.int64)))
    index = [names.index(n) for n in ("Mode", "InPosition", "AckCounter", "TimeStamp_ms")]
    mode_mask = sum(1 << int(mode) for mode in TableMode if 0 <= int(mode) < 63)
    spec = np.array([status_codec.frame_id, codec.frame_id, *index, mode_mask,
                     *(v for name, bit in _FAULT_BITS for v in (names.index(name), bit))], np.int64)
    ts = codec._dec[index[3]]
    ts_conversion = (float(ts[5]), float(ts[6])) if ts[4] == 1 else (1.0, 0.0)
    constants = np.array([*status[1].ravel(), *ts_conversion, _DEG, STATUS_TIMESTAMP_MODULUS_S], np.float64)
    linear = tuple((j, names[j], d[5], d[6]) for j, d in enumerate(codec._dec) if d[4] == 1)
    return layout, spec, constants, linear


class _TimeUnwrapper:
    """Unwraps the table's 26.2 s time stamp, using the driver clock to count wraps."""

    def __init__(self, modulus_s: float, initial_guess: Callable[[], float | None]):
        self.modulus_s = modulus_s
        self._initial_guess = initial_guess
        self._last_device_s: float | None = None
        self._last_clock_s = 0.0

    def __call__(self, raw_s: float, clock_s: float) -> float:
        if self._last_device_s is None:
            guess = self._initial_guess()
            expected = raw_s if guess is None else guess
        else:
            expected = self._last_device_s + (clock_s - self._last_clock_s)
        wraps = round((expected - raw_s) / self.modulus_s)
        device_s = raw_s + wraps * self.modulus_s
        self._last_device_s, self._last_clock_s = device_s, clock_s
        return device_s


def _fmt(x: float) -> str:
    return f"{x:.6g}"


class Turntable920E:
    """``drivers.interfaces.Turntable`` for the 920E table over CAN.

    Rates in rad/s, angles in rad, accelerations in rad/s² (SI inside); limits
    and the wire in degrees. ``bus`` may be an open ``can.BusABC``; otherwise
    ``interface``/``channel``/``bitrate`` and ``bus_kwargs`` go to ``can.Bus``,
    which fills what is missing from python-can's config file / ``CAN_*`` env.
    """

    _DRIVER_KEYS = (
        "clock", "limits", "ack_timeout_s", "ack_retries", "poll_interval_s", "heartbeat",
        "stop_accel_dps2", "state_timeout_s", "on_event",
    )

    def __init__(
        self,
        bus: can.BusABC | None = None,
        *,
        interface: str | None = None,
        channel: Any = None,
        bitrate: int | None = None,
        clock: Clock | None = None,
        limits: TurntableLimits | None = None,
        ack_timeout_s: float = 0.2,
        ack_retries: int = 3,
        poll_interval_s: float = 0.002,
        heartbeat: str = "auto",  # "auto", "periodic" (send_periodic), "poll" (from poll()), "off"
        stop_accel_dps2: float = 0.0,  # 0: the table's default deceleration
        state_timeout_s: float = 1.0,  # wait for the first TT_State before the first command
        on_event: Callable[[TableEvent], None] | None = None,
        **bus_kwargs: Any,
    ):
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.limits = limits or TurntableLimits()
        self.ack_timeout_s = ack_timeout_s
        self.ack_retries = ack_retries
        self.poll_interval_s = poll_interval_s
        self.stop_accel_dps2 = stop_accel_dps2
        self.state_timeout_s = state_timeout_s
        self.on_event = on_event
        self.counters = DriverCounters()
        # every frame received and sent, for logging: callback(frame, clock_time_s, sent: bool), frame a
        # can.Message or, from a bus with a bulk receive (recv_frames), a CanFrameRun of received frames
        self.on_frame: list = []
        # a frame callback's error on a lockstep heartbeat, raised from the next poll (see _heartbeat_sent)
        self._heartbeat_error: Exception | None = None
        self.events: deque[TableEvent] = deque(maxlen=1000)

        self.db = load_dbc()
        self._msg_command = self.db.get_message_by_name("TT_Command")
        self._msg_heartbeat = self.db.get_message_by_name("TT_Heartbeat")
        self._msg_status = self.db.get_message_by_name("TT_Status")
        self._msg_state = self.db.get_message_by_name("TT_State")
        self._state_modes = set(int(m) for m in TableMode)
        self._controller_ids = {self._msg_command.frame_id, self._msg_heartbeat.frame_id}
        # received frames are decoded through the DBC-derived fast codecs (byte-identical with cantools)
        self._codec_status = fast_codec("TT_Status")
        self._codec_state = fast_codec("TT_State")
        self._status_id = self._codec_status.frame_id
        self._state_id = self._codec_state.frame_id
        order = [self._codec_status.signal_names.index(n) for n in ("Angle_deg", "Rate_dps", "TimeStamp_ms")]
        # (angle, rate, time stamp) of a TT_Status payload; None: the DBC orders them otherwise, use _handle
        self._decode_status = self._codec_status.decode_values if order == [0, 1, 2] else None
        self._block_spec = _block_spec(self._codec_status, self._codec_state)  # None: blocks frame by frame
        # _block_columns' state: the two unwrappers' and the state in effect (copied in and out per block)
        self._block_state = np.empty(12)

        if bus is None:
            config = {k: v for k, v in (("interface", interface), ("channel", channel), ("bitrate", bitrate)) if v is not None}
            config.update(bus_kwargs)
            if config.get("interface") == "slcan":
                # python-can's slcan reads byte by byte with the serial port's timeout (1 ms by default),
                # so every empty recv(timeout=0) of our poll would block a millisecond of the nav loop
                config.setdefault("timeout", 0.0)
            bus = can.Bus(**config)
            self._owns_bus = True
        else:
            self._owns_bus = False
        self.bus = bus

        self._status: TableStatus | None = None
        # statuses not yet polled, in order: TableStatusColumns (from a block) and lists of TableStatus
        self._pending: list = []
        self._pending_count = 0
        self._state: dict | None = None
        self._state_fields = (TableMode.OFF, False, 0)  # mode, in_position, ack_counter of self._state
        self._state_serial = 0  # TT_State frames decoded so far
        self.faults = TableFault.NONE
        self._next_counter: int | None = None
        # the clock says what kind of time it keeps; one that does not say is taken as simulated
        # (a polled heartbeat is right on either kind as long as the caller polls; a wall-clock
        # thread is wrong on simulated time)
        lockstep = not getattr(self.clock, "realtime", False)
        initial = (lambda: self.clock.now()) if lockstep else (lambda: None)
        self._unwrap_status = _TimeUnwrapper(STATUS_TIMESTAMP_MODULUS_S, initial)
        self._unwrap_state = _TimeUnwrapper(STATUS_TIMESTAMP_MODULUS_S, initial)

        self.heartbeat_period_s = (self._msg_heartbeat.cycle_time or 100) / 1000.0
        self._heartbeat_counter = 0
        self._heartbeat_task = None
        self._heartbeat_due_s: float | None = None
        if heartbeat == "auto":
            heartbeat = "poll" if lockstep else "periodic"
        if heartbeat not in ("periodic", "poll", "off"):
            raise ValueError(f"heartbeat must be auto, periodic, poll or off, not {heartbeat!r}")
        self.heartbeat_mode = heartbeat
        self.start_heartbeat()

    @classmethod
    def from_config(cls, config: Mapping[str, Any], **overrides: Any) -> "Turntable920E":
        """From a TOML-style table: driver keys (``ack_timeout_s``, limit keys such as
        ``imu_max_rate_dps`` ...) are taken; the rest (``interface``, ``channel``,
        ``bitrate``, backend options) go to ``can.Bus``."""
        cfg = dict(config)
        cfg.update(overrides)
        limit_fields = TurntableLimits.__dataclass_fields__
        limit_kwargs = {k: cfg.pop(k) for k in list(cfg) if k in limit_fields}
        if limit_kwargs:
            cfg["limits"] = TurntableLimits(**limit_kwargs)
        return cls(**cfg)

    # ----------------------------------------------------------------- heartbeat
    def start_heartbeat(self) -> None:
        if self.heartbeat_mode == "periodic" and self._heartbeat_task is None:
            frames = [
                can.Message(arbitration_id=self._msg_heartbeat.frame_id, is_extended_id=False,
                            data=self._msg_heartbeat.encode({"Counter": i}))
                for i in range(256)
            ]  # one frame per period, cycling: a rolling counter without a modifier callback
            self._heartbeat_task = self.bus.send_periodic(frames, self.heartbeat_period_s)
            if getattr(self._heartbeat_task, "lockstep", False):
                # a bus that sends periodic frames on simulated time (sim_backends.world.LockstepCanBus
                # with a clock): each frame is counted and logged as a polled beat would be
                self._heartbeat_task.on_send = self._heartbeat_sent
            elif hasattr(self._heartbeat_task, "on_error"):  # python-can's thread-based task
                # a bus that fails (adapter unplugged) is counted and tried again every period; without
                # this the task's thread dies with a traceback and the table's watchdog stops the table
                self._heartbeat_task.on_error = self._heartbeat_failed
        elif self.heartbeat_mode == "poll":
            self._heartbeat_due_s = self.clock.now()

    def _heartbeat_sent(self, msg: can.Message, time_s: float) -> None:
        self.counters.heartbeats_sent += 1
        self._heartbeat_counter = (self._heartbeat_counter + 1) & 0xFF
        # Called from inside the world's take of the due beats (LockstepCyclicTask.take): an error
        # raised here (a log write on a full disk) would leave the take with its frames, so beats
        # already sent would never reach the table and its watchdog would trip. The error is kept
        # and raised from the driver's next poll instead; the other callbacks still hear the beat.
        for callback in self.on_frame:
            try:
                callback(msg, time_s, True)
            except Exception as exc:  # noqa: BLE001 - raised again, unchanged, from the next poll
                if self._heartbeat_error is None:
                    self._heartbeat_error = exc

    def _heartbeat_failed(self, exc: Exception) -> bool:
        self.counters.send_errors += 1
        return True  # keep the task: the bus may come back

    def stop_heartbeat(self) -> None:
        """Stop sending heartbeats (the table's watchdog will then stop it)."""
        if self._heartbeat_task is not None:
            self._heartbeat_task.stop()
            self._heartbeat_task = None
        self._heartbeat_due_s = None

    def _beat(self) -> None:
        self._send(self._msg_heartbeat, {"Counter": self._heartbeat_counter})
        self.counters.heartbeats_sent += 1
        self._heartbeat_counter = (self._heartbeat_counter + 1) & 0xFF

    def _service_heartbeat(self) -> None:
        if self._heartbeat_due_s is None:
            return
        now = self.clock.now()
        if now < self._heartbeat_due_s:
            return
        self._beat()
        self._heartbeat_due_s += self.heartbeat_period_s
        if self._heartbeat_due_s <= now:  # after a pause: one beat, not a burst
            self._heartbeat_due_s = now + self.heartbeat_period_s

    # ----------------------------------------------------------------- receive
    MAX_PENDING = 100_000  # statuses kept for a caller that does not poll (the oldest go first)

    def poll(self) -> list[TableStatus]:
        """Drain received frames; return the TableStatus records new since the last poll."""
        self._pump()
        out = []
        for part in self._take_pending():
            out.extend(part)
        return out

    def poll_columns(self) -> TableStatusColumns:
        """``poll`` as columns: the same statuses without a record each (a bulk receive's are
        decoded into columns; the lockstep bench takes them so, its nav loop and log too)."""
        self._pump()
        parts = self._take_pending()
        return TableStatusColumns.concat([p if type(p) is TableStatusColumns else TableStatusColumns.from_statuses(p)
                                          for p in parts])

    def _take_pending(self) -> list:
        parts, self._pending, self._pending_count = self._pending, [], 0
        return parts

    def _queue(self, statuses) -> None:
        """Statuses (a list of TableStatus or TableStatusColumns) for the next poll, at most MAX_PENDING."""
        pending = self._pending
        if type(statuses) is list and pending and type(pending[-1]) is list:
            pending[-1].extend(statuses)
        else:
            pending.append(statuses)
        self._pending_count += len(statuses)
        while self._pending_count > self.MAX_PENDING:  # nobody polls: forget the oldest
            excess = self._pending_count - self.MAX_PENDING
            first = pending[0]
            if len(first) <= excess:
                pending.pop(0)
                self._pending_count -= len(first)
            else:
                pending[0] = (first[excess:] if type(first) is list else
                              TableStatusColumns(*(getattr(first, f)[excess:] for f in TableStatusColumns.FIELDS)))
                self._pending_count -= excess

    def status(self) -> TableStatus | None:
        """The latest status (from the newest TT_Status and TT_State)."""
        return self._status

    def _pump(self) -> None:
        if self._heartbeat_error is not None:  # a heartbeat's callback failed since the last poll
            exc, self._heartbeat_error = self._heartbeat_error, None
            raise exc
        self._service_heartbeat()
        bus = self.bus
        recv, callbacks, now = getattr(bus, "recv_frames", bus.recv), self.on_frame, self.clock.now
        status_id, status_length = self._status_id, self._codec_status.length
        fast_status = self._decode_status is not None
        counters = self.counters
        for _ in range(10_000):  # bounded drain
            try:
                msg = recv(timeout=0)
            except can.CanError:
                counters.bus_errors += 1
                return
            except (ValueError, IndexError):
                # python-can's serial interfaces (slcan) parse the adapter's text without checking it:
                # a line cut short by a serial overrun raises here. The line is consumed; go on.
                counters.garbled_frames += 1
                continue
            if msg is None:
                return
            for callback in callbacks:
                callback(msg, now(), False)
            if type(msg) is CanFrameBlock:  # a bus's bulk receive: a step's frames of mixed ids
                self._on_block(msg, now())
            elif type(msg) is CanFrameRun:  # a bus's bulk receive: frames of one id back to back
                if msg.arbitration_id == status_id and msg.dlc == status_length and fast_status:
                    counters.frames += msg.count
                    self._on_status_payloads(msg.payloads(), now())
                else:
                    for data in msg.payloads():
                        self._handle(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                                 data=data, timestamp=msg.timestamp))
            # TT_Status (100 Hz, ~90 % of the traffic) straight through; anything else via _handle
            elif (msg.arbitration_id == status_id and len(msg.data) == status_length and fast_status and not (
                    msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd)):
                counters.frames += 1
                self._on_status_payloads((bytes(msg.data),), now())
            else:
                self._handle(msg)

    def _on_block(self, block: CanFrameBlock, now_s: float) -> None:
        """A block of frames, in order: its TT_Status and TT_State frames decoded in one call into
        columns (``_block_columns``), so each status carries the mode, in-position, faults and
        acknowledgement of the TT_State before it; a fault change is an event at its place, every
        other frame goes through ``_handle``. Without the compiled layouts, frame by frame."""
        spec = self._block_spec
        if spec is None or block.dlc != 8 or self._decode_status is None:
            for frame_id, data in zip(block.ids.tolist(), block.payloads()):
                self._handle(can.Message(arbitration_id=frame_id, is_extended_id=False, data=data,
                                         timestamp=block.timestamp))
            return
        us, ua = self._unwrap_status, self._unwrap_state
        unwrap = []
        for u in (us, ua):  # (has a last value, last device time, last clock time, initial guess or NaN)
            if u._last_device_s is not None:
                unwrap += (1.0, u._last_device_s, u._last_clock_s, math.nan)
            else:  # the first frame's guess (the lockstep clock's time)
                first = u._initial_guess()
                unwrap += (0.0, 0.0, 0.0, math.nan if first is None else float(first))
        fields, faults_before = self._state_fields, int(self.faults)
        state = self._block_state
        state[:] = (*unwrap, int(fields[0]), fields[1], fields[2], faults_before)
        floats, ints, m, n_state, n_other, n_good, last_good, state_raw, changes = _block_columns(
            np.frombuffer(block.data, "<u8"), block.ids, spec[0], spec[1], spec[2], float(now_s), state)
        s = state.tolist()
        if s[0]:
            us._last_device_s, us._last_clock_s = s[1], s[2]
        if s[4]:
            ua._last_device_s, ua._last_clock_s = s[5], s[6]
        counters = self.counters
        counters.frames += m + n_state
        if n_other:  # ids the kernel does not take (another controller's frames, unknown ids): counted
            status_id, state_id = self._status_id, self._state_id
            for p, frame_id in enumerate(block.ids.tolist()):
                if frame_id != status_id and frame_id != state_id:
                    self._handle(can.Message(arbitration_id=frame_id, is_extended_id=False,
                                             data=block.data[8 * p:8 * p + 8], timestamp=block.timestamp))
        last_state = None
        if n_state:
            counters.state_frames += n_good
            counters.out_of_range += n_state - n_good
            if n_good:
                self._state_serial += n_good
                for j in changes.tolist():  # a fault raised or cleared: _on_state's events, with that frame's state
                    sig = self._state_dict(state_raw[j], spec[3])
                    self._set_state(sig)
                    bits = 0
                    for name, bit in _FAULT_BITS:
                        if sig.get(name):
                            bits |= bit
                    self._fault_bits(bits)
                last_state = self._state_dict(state_raw[last_good], spec[3])
                self._set_state(last_state)
        n_valid = floats.shape[1]
        counters.status_frames += n_valid
        counters.out_of_range += m - n_valid
        if n_valid == 0:
            if last_state is not None:  # status() with the newest state's fields, as _on_state leaves it
                self._keep_status_current(last_state, self.faults)
            return
        time_s, angle_rad, rate_rad_s = floats
        columns = TableStatusColumns(time_s, angle_rad, rate_rad_s, ints[0], ints[1].astype(bool), ints[3], ints[2])
        # status() as the frames left it: the newest status, with the newest state's fields
        fields = self._state_fields
        self._status = TableStatus(float(time_s[-1]), float(angle_rad[-1]), float(rate_rad_s[-1]), fields[0],
                                   fields[1], self.faults, fields[2])
        self._queue(columns)

    def _state_dict(self, raw: np.ndarray, linear) -> dict:
        """The TT_State signals ``decode`` gives for the raw values ``raw``: an identity signal is
        its raw value, a linear one raw * scale + offset."""
        raw = raw.tolist()
        sig = dict(zip(self._codec_state.signal_names, raw))
        for j, name, scale, offset in linear:
            sig[name] = raw[j] * scale + offset
        return sig

    def _set_state(self, sig: dict) -> None:
        """``_on_state``'s record of the newest TT_State (a block's frames: its time stamp was unwrapped
        by the kernel, its faults are set apart)."""
        self._state = sig
        self._state_fields = (self._mode_of(sig), bool(sig.get("InPosition", 0)), int(sig.get("AckCounter", 0)))

    def _on_status_payloads(self, payloads, now_s: float) -> None:
        """TT_Status payloads of the right length, in order: decoded, checked, queued for ``poll``."""
        counters, decode_status, unwrap = self.counters, self._decode_status, self._unwrap_status
        mode, in_position, ack_counter = self._state_fields
        faults, pending = self.faults, []
        status = None
        for data in payloads:
            try:
                angle_deg, rate_dps, timestamp_ms = decode_status(data)
            except Exception:  # noqa: BLE001 - a bad frame is counted, never a traceback
                counters.decode_errors += 1
                continue
            if not 0.0 <= angle_deg < 360.0:
                counters.out_of_range += 1
                continue
            counters.status_frames += 1
            status = TableStatus(unwrap(timestamp_ms / 1000.0, now_s), float(angle_deg) * _DEG,
                                 float(rate_dps) * _DEG, mode, in_position, faults, ack_counter)
            pending.append(status)
        if status is not None:
            self._status = status
            self._queue(pending)

    def _handle(self, msg: can.Message) -> None:
        counters = self.counters
        counters.frames += 1
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            counters.unknown_id += 1
            return
        arbitration_id = msg.arbitration_id
        if arbitration_id == self._status_id:
            codec = self._codec_status
        elif arbitration_id == self._state_id:
            codec = self._codec_state
        elif arbitration_id in self._controller_ids:
            counters.foreign_frames += 1
            return
        else:
            counters.unknown_id += 1
            return
        data = msg.data
        if len(data) != codec.length:
            counters.bad_dlc += 1
            return
        try:
            sig = codec.decode(bytes(data))
        except Exception:  # noqa: BLE001 - a bad frame is counted, never a traceback
            counters.decode_errors += 1
            return
        if codec is self._codec_status:
            if not 0.0 <= sig["Angle_deg"] < 360.0:
                counters.out_of_range += 1
                return
            counters.status_frames += 1
            self._on_status(sig, self.clock.now())
        else:
            if sig["Mode"] not in self._state_modes:
                counters.out_of_range += 1
                return
            counters.state_frames += 1
            self._on_state(sig, self.clock.now())

    def _on_status(self, sig: dict, now: float) -> None:
        device_s = self._unwrap_status(sig["TimeStamp_ms"] / 1000.0, now)
        mode, in_position, ack_counter = self._state_fields
        status = TableStatus(
            time_s=device_s,
            angle_rad=float(sig["Angle_deg"]) * _DEG,
            rate_rad_s=float(sig["Rate_dps"]) * _DEG,
            mode=mode,
            in_position=in_position,
            faults=self.faults,
            ack_counter=ack_counter,
        )
        self._status = status
        self._queue([status])

    @staticmethod
    def _mode_of(state: dict) -> TableMode:
        return _MODES.get(int(state.get("Mode", 0)), TableMode.OFF)  # a dict, not the enum's call (10 a second)

    def _on_state(self, sig: dict, now: float, keep_current: bool = True) -> None:
        """``keep_current`` False: ``status()`` is left as it was (a block sets it after its last frame)."""
        self._unwrap_state(sig["TimeStamp_ms"] / 1000.0, now)
        self._set_state(sig)
        self._state_serial += 1
        bits = 0
        for name, bit in _FAULT_BITS:  # plain ints: IntFlag operators cost ~1 us each
            if sig.get(name):
                bits |= bit
        if bits != int(self.faults):
            self._fault_bits(bits)
        if keep_current:
            self._keep_status_current(sig, self.faults)

    def _fault_bits(self, bits: int) -> None:
        """The faults a TT_State reports (``bits``, differing from ``self.faults``): set, and an event
        for what was raised and one for what was cleared."""
        faults = TableFault(bits)
        raised, cleared = faults & ~self.faults, self.faults & ~faults
        self.faults = faults
        if raised:
            self._event("fault_raised", faults, f"raised {raised!r}")
        if cleared:
            self._event("fault_cleared", faults, f"cleared {cleared!r}")

    def _keep_status_current(self, sig: dict, faults: TableFault) -> None:
        if self._status is not None:  # keep status() current between TT_Status frames
            s = self._status
            self._status = TableStatus(s.time_s, s.angle_rad, s.rate_rad_s, self._state_fields[0],
                                       bool(sig["InPosition"]), faults, int(sig["AckCounter"]))

    def _event(self, kind: str, faults: TableFault, detail: str = "") -> None:
        event = TableEvent(self.clock.now(), kind, faults, detail)
        self.events.append(event)
        if self.on_event is not None:
            self.on_event(event)

    # ----------------------------------------------------------------- send
    def _send(self, spec, signals: dict) -> bool:
        # the DBC-derived codec: the same bytes as cantools for the in-range values sent here
        # (a command is checked by cantools' strict encode before it gets this far)
        msg = can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=fast_codec(spec.name).encode(signals))
        try:
            self.bus.send(msg)
            for callback in self.on_frame:
                callback(msg, self.clock.now(), True)
            return True
        except can.CanError:
            self.counters.send_errors += 1
            return False

    # ----------------------------------------------------------------- limits
    def _check_rate(self, rate_rad_s: float, what: str, zero_allowed: bool) -> float:
        rate_dps = rate_rad_s / _DEG
        lim = self.limits
        if not math.isfinite(rate_dps):
            raise LimitError(f"{what} {rate_dps} °/s is not a finite number")
        magnitude = abs(rate_dps)
        if magnitude == 0.0 and zero_allowed:
            return 0.0
        if magnitude < lim.table_min_rate_dps:
            raise LimitError(f"{what} {_fmt(rate_dps)} °/s is below the table minimum rate {_fmt(lim.table_min_rate_dps)} °/s (Table 10)")
        if magnitude > lim.table_max_rate_dps:
            raise LimitError(f"{what} {_fmt(rate_dps)} °/s exceeds the table maximum rate {_fmt(lim.table_max_rate_dps)} °/s (Table 10)")
        if magnitude > lim.imu_max_rate_dps:
            raise LimitError(f"{what} {_fmt(rate_dps)} °/s exceeds the IMU range ±{_fmt(lim.imu_max_rate_dps)} °/s (Table 8)")
        return rate_dps

    def _check_accel(self, accel_rad_s2: float) -> float:
        accel_dps2 = accel_rad_s2 / _DEG
        lim = self.limits
        if not math.isfinite(accel_dps2) or accel_dps2 <= 0:
            raise LimitError(f"acceleration {accel_dps2} °/s² must be a positive finite number")
        if accel_dps2 < lim.min_accel_dps2:
            raise LimitError(f"acceleration {_fmt(accel_dps2)} °/s² is below the minimum acceleration {_fmt(lim.min_accel_dps2)} °/s²")
        if accel_dps2 > lim.max_accel_dps2:
            raise LimitError(f"acceleration {_fmt(accel_dps2)} °/s² exceeds the acceleration limit {_fmt(lim.max_accel_dps2)} °/s²")
        return accel_dps2

    # ----------------------------------------------------------------- commands
    def enable(self) -> None:
        """Reset latched faults whose cause has gone and hold (STOP with FaultReset).
        Raises TableFaultError if faults remain (e.g. the interlock is still open)."""
        if self._heartbeat_task is not None and not getattr(self._heartbeat_task, "lockstep", False):
            # The table clears a watchdog fault only with a live heartbeat. The periodic task's first
            # beat comes from its own thread, which a busy host may run after this command: one beat
            # here puts a heartbeat on the wire before the reset. (A lockstep task has no thread:
            # its beats are due on the clock, the first at the task's start.)
            self._beat()
        self._command(TableMode.STOP, accel_dps2=self.stop_accel_dps2, fault_reset=True, check_faults=False)
        if self.faults:
            raise TableFaultError(self.faults, f"enable: turntable faults remain after reset: {self.faults!r}")

    def disable(self) -> None:
        """Drive off (the table brakes first if moving)."""
        self._command(TableMode.OFF, check_faults=False)

    def rate_mode(self, rate_rad_s: float, accel_rad_s2: float) -> None:
        rate_dps = self._check_rate(rate_rad_s, "rate", zero_allowed=True)
        accel_dps2 = self._check_accel(accel_rad_s2)
        self._command(TableMode.RATE, rate_dps=rate_dps, accel_dps2=accel_dps2)

    def move_absolute(self, angle_rad: float, rate_rad_s: float, accel_rad_s2: float) -> None:
        """Go to ``angle_rad`` (wrapped to 0..2π) by the shortest way."""
        if not math.isfinite(angle_rad):
            raise LimitError(f"target angle {angle_rad} rad is not a finite number")
        rate_dps = self._check_rate(abs(rate_rad_s), "move speed", zero_allowed=False)
        accel_dps2 = self._check_accel(accel_rad_s2)
        angle_deg = round((angle_rad / _DEG) % 360.0, 4) % 360.0
        self._command(TableMode.POSITION, rate_dps=rate_dps, position_deg=angle_deg, accel_dps2=accel_dps2)

    def move_relative(self, delta_rad: float, rate_rad_s: float, accel_rad_s2: float) -> None:
        """Turn by ``delta_rad`` (signed, as commanded) from the current angle."""
        delta_deg = delta_rad / _DEG
        max_deg = self._msg_command.get_signal_by_name("PositionDemand_deg").maximum
        if not math.isfinite(delta_deg) or abs(delta_deg) > max_deg:
            raise LimitError(f"relative move {_fmt(delta_deg)}° exceeds the relative move range ±{_fmt(max_deg)}° (one command)")
        rate_dps = self._check_rate(abs(rate_rad_s), "move speed", zero_allowed=False)
        accel_dps2 = self._check_accel(accel_rad_s2)
        self._command(TableMode.RELATIVE, rate_dps=rate_dps, position_deg=delta_deg, accel_dps2=accel_dps2)

    def stop(self) -> None:
        """Controlled stop (always sent, also while faulted)."""
        self._command(TableMode.STOP, accel_dps2=self.stop_accel_dps2, check_faults=False)

    def emergency_stop(self) -> None:
        """Stop at the table's maximum deceleration (always sent)."""
        self._command(TableMode.ESTOP, check_faults=False)

    def _command(
        self,
        mode: TableMode,
        *,
        rate_dps: float = 0.0,
        position_deg: float = 0.0,
        accel_dps2: float = 0.0,
        fault_reset: bool = False,
        check_faults: bool = True,
    ) -> None:
        self._pump()
        if check_faults and self.faults:
            raise TableFaultError(self.faults, f"turntable faulted ({self.faults!r}); {mode.name} not sent, call enable() to reset")
        if self._next_counter is None:
            self._learn_counter()
        counter = self._next_counter
        signals = {
            "Mode": int(mode),
            "FaultReset": int(fault_reset),
            "Counter": counter,
            "RateDemand_dps": rate_dps,
            "PositionDemand_deg": position_deg,
            "AccelLimit_dps2": accel_dps2,
        }
        self._msg_command.encode(signals)  # raises before sending if a value is unrepresentable
        self.counters.commands += 1
        self._next_counter = (counter + 1) & 0xF  # also after a failure: the next command is new
        max_iterations = int(math.ceil(self.ack_timeout_s / max(self.poll_interval_s, 1e-6))) * 4 + 16
        for attempt in range(1 + self.ack_retries):
            if attempt:
                self.counters.retries += 1
                self._event("ack_retry", self.faults, f"{mode.name} counter {counter} attempt {attempt + 1}")
            self._send(self._msg_command, signals)  # the same counter on every attempt
            deadline = self.clock.now() + self.ack_timeout_s
            for _ in range(max_iterations):
                self._pump()
                st = self._state
                if st is not None:
                    if int(st["AckCounter"]) == counter:
                        return
                    if int(st["RejectReason"]) != 0 and int(st["RejectCounter"]) == counter:
                        self._rejected(mode, int(st["RejectReason"]))
                if self.clock.now() >= deadline:
                    break
                self.clock.sleep(self.poll_interval_s)
        self.counters.ack_timeouts += 1
        self._event("ack_timeout", self.faults, f"{mode.name} counter {counter}")
        raise AckTimeout(
            f"turntable did not acknowledge {mode.name} (counter {counter}) within "
            f"{1 + self.ack_retries} x {self.ack_timeout_s} s"
        )

    def _rejected(self, mode: TableMode, reason_code: int) -> None:
        reason = _REJECT_NAMES.get(reason_code, str(reason_code))
        self.counters.rejections += 1
        self._event("command_rejected", self.faults, f"{mode.name}: {reason}")
        if reason in ("FAULTED", "INTERLOCK") and self.faults:
            raise TableFaultError(self.faults, f"turntable rejected {mode.name}: {reason} ({self.faults!r})")
        raise CommandRejected(reason, f"turntable rejected {mode.name}: {reason}")

    def _learn_counter(self) -> None:
        """Start after the table's last accepted counter, so a fresh driver's
        first command is never mistaken for a retry."""
        deadline = self.clock.now() + self.state_timeout_s
        max_iterations = int(math.ceil(self.state_timeout_s / max(self.poll_interval_s, 1e-6))) * 4 + 16
        for _ in range(max_iterations):
            self._pump()
            if self._state is not None:
                self._next_counter = (int(self._state["AckCounter"]) + 1) & 0xF
                return
            if self.clock.now() >= deadline:
                break
            self.clock.sleep(self.poll_interval_s)
        raise AckTimeout(f"no TT_State from the turntable within {self.state_timeout_s} s (is it powered and on this bus?)")

    # ----------------------------------------------------------------- waiting helpers
    def wait_until(self, predicate: Callable[[TableStatus], bool], timeout_s: float, raise_on_fault: bool = True) -> bool:
        """Poll until ``predicate(status)`` holds; False on timeout. The waited-through
        status records stay available to ``poll()``."""
        deadline = self.clock.now() + timeout_s
        max_iterations = int(math.ceil(timeout_s / max(self.poll_interval_s, 1e-6))) * 4 + 16
        for _ in range(max_iterations):
            self._pump()
            if raise_on_fault and self.faults:
                raise TableFaultError(self.faults)
            if self._status is not None and predicate(self._status):
                return True
            if self.clock.now() >= deadline:
                return False
            self.clock.sleep(self.poll_interval_s)
        return False

    def wait_in_position(self, timeout_s: float) -> bool:
        return self.wait_until(lambda s: s.in_position, timeout_s)

    # ----------------------------------------------------------------- lifetime
    def close(self) -> None:
        self.stop_heartbeat()
        if self._owns_bus:
            self.bus.shutdown()

    def __enter__(self) -> "Turntable920E":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
