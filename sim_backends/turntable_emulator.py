"""920E-class turntable emulator on a python-can bus, speaking the DBC protocol.

The emulator is the truth of the table's motion: the IMU emulator integrates
``motion_segments()``, the driver only ever sees the encoder through CAN.

Motion is piecewise-constant angular acceleration, planned analytically when a
command (or a fault) arrives and evaluated exactly at each frame time, so a
lockstep run is deterministic for a seed and independent of the step size.

Behaviour (the protocol is ``drivers/turntable_920e/turntable_920e.dbc``):

- RATE: ramp from the current rate to the demand at the acceleration limit,
  then hold it. The held rate carries the Table 10 rate error (relative, drawn
  once per command, |error| <= 5e-5).
- POSITION (absolute) goes the shortest way round (a 180 deg tie goes
  positive); RELATIVE turns by the signed displacement as commanded, from the
  angle at the moment the command is accepted. If the table is moving it first
  brakes to rest at the move's acceleration, then runs a rest-to-rest
  trapezoid (triangle when too short to reach the speed limit). The end point
  carries the Table 10 settling error (|error| < 3 arcsec).
- STOP: controlled ramp to rest at the command's acceleration (0: default).
  ESTOP, interlock, overspeed, encoder and amplifier faults: ramp to rest at
  the emergency deceleration. OFF: brake like ESTOP, then drive disabled.
- Watchdog: after the first heartbeat, 0.5 s without one decelerates the table
  to rest (emergency deceleration) and latches WATCHDOG. Motion commands are
  only accepted while a heartbeat is alive and no fault is latched; OFF, STOP
  and ESTOP are always accepted. ``FaultReset`` clears latched faults whose
  cause has gone (the interlock only once closed, the watchdog only with a
  live heartbeat).
- A command whose counter equals the last accepted counter is a retry: it is
  acknowledged again and not executed again.
- Commands are processed at the start of ``step`` (at the previous step's
  time); each accepted or rejected command is answered by an immediate
  TT_State besides the periodic one.
"""
from __future__ import annotations

import bisect
import heapq
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import can
import numba as nb
import numpy as np

from drivers.interfaces import CanFrameBlock, CanFrameRun, TableFault, TableMode
from drivers.turntable_920e.codec import REJECT_REASONS, fast_codec, load_dbc
from sim_backends.motion import move_pieces

_DEG = math.pi / 180.0
_ARCSEC = _DEG / 3600.0
_MOTION_MODES = (TableMode.RATE, TableMode.POSITION, TableMode.RELATIVE)
_INTERLOCK_OPEN, _OVERSPEED, _WATCHDOG, _ENCODER, _AMPLIFIER = (
    int(f) for f in (TableFault.INTERLOCK_OPEN, TableFault.OVERSPEED, TableFault.WATCHDOG, TableFault.ENCODER,
                     TableFault.AMPLIFIER))
# TT_State's signals in the order _send_state gives them
_STATE_SIGNALS = ("Mode", "InPosition", "Fault_InterlockOpen", "Fault_Overspeed", "Fault_Watchdog", "Fault_Encoder",
                  "Fault_Amplifier", "HeartbeatAlive", "Moving", "AckCounter", "RejectCounter", "RejectReason",
                  "StateCounter", "TimeStamp_ms")


_RUN_COMPLETE, _RUN_BUFFER_FULL, _RUN_UNENCODABLE = 0, 1, 2


@nb.njit(cache=True)
def _status_word(t_now, seg_t, seg, res, glitch_until, glitch_offset, modulus, wire, layout, conversion, values):
    """One TT_Status payload as a little-endian word: ``_send_status`` and its encode, expression
    for expression (numba's ``round`` and float ``%`` are Python's: half to even, sign of the
    divisor), so the bytes are the same. Returns (ok, word); not ok: a value the signal cannot
    hold (NaN, out of range), which the Python path decides."""
    i = np.searchsorted(seg_t, t_now, side="right") - 1
    if i < 0:
        i = 0
    t0, a0, w0, acc = seg[i, 0], seg[i, 1], seg[i, 2], seg[i, 3]
    tau = t_now - t0
    angle, rate = a0 + w0 * tau + 0.5 * acc * tau * tau, w0 + acc * tau
    angle_deg = angle / _DEG
    if t_now < glitch_until:
        angle_deg += glitch_offset
    if not math.isfinite(angle_deg) or not math.isfinite(rate) or not math.isfinite(t_now):
        return False, np.int64(0)
    q = round(angle_deg / res)
    angle_deg = (q * res) % 360.0
    if angle_deg > wire[0]:
        angle_deg = 0.0
    values[0] = angle_deg
    values[1] = max(wire[1], min(wire[2], rate / _DEG))
    values[2] = (round(t_now * wire[3]) % modulus) * wire[4]
    bits = np.int64(0)
    for j in range(3):
        raw = round((values[j] - conversion[j, 1]) / conversion[j, 0])
        if raw < layout[j, 2] or raw > layout[j, 3]:
            return False, np.int64(0)
        bits |= (raw & layout[j, 1]) << layout[j, 0]
    return True, bits


@nb.njit(cache=True)
def _status_frames(k, period, until_s, stop_before_s, now, seg_t, seg, res, glitch_until, glitch_offset, modulus,
                   wire, layout, conversion, out):
    """TT_Status payloads of a run into ``out`` (n, length) uint8, for ``_send_status_run``.

    Each frame is ``_status_word``; tests compare the bytes with the per-frame path and with
    cantools. Every number of the wire comes from the codec (``_status_layout``,
    ``_status_wire``): ``layout`` rows (start bit, mask, lo, hi) and ``conversion`` rows
    (scale, offset) of the DBC's three linear signals (angle, rate, time stamp), ``wire`` =
    (angle maximum, rate minimum, rate maximum, time-stamp ticks per second, time-stamp scale)
    and ``modulus`` (time-stamp ticks before it wraps). Stops at the run's end, when ``out`` is
    full, or before a value the signal cannot hold (NaN, out of range: the Python path decides).
    Returns (frames, k, now, why stopped).
    """
    n = 0
    values = np.empty(3)
    while True:
        t = k * period
        if t > until_s or t >= stop_before_s:
            return n, k, now, _RUN_COMPLETE
        if n == out.shape[0]:
            return n, k, now, _RUN_BUFFER_FULL
        t_now = t if t > now else now
        ok, bits = _status_word(t_now, seg_t, seg, res, glitch_until, glitch_offset, modulus, wire, layout,
                                conversion, values)
        if not ok:
            return n, k, now, _RUN_UNENCODABLE
        for b in range(out.shape[1]):
            out[n, b] = (bits >> (8 * b)) & 0xFF
        n += 1
        k += 1
        now = t_now


_STEP_COMPLETE, _STEP_BUFFER_FULL, _STEP_TO_PYTHON = 0, 1, 2


@nb.njit(cache=True)
def _step_frames(until_s, now, k_status, status_period, k_state, state_period, t_timer, rx_times, i_rx, last_hb,
                 hb_armed, wd_tripped, wd_timeout, seg_t, seg, res, glitch_until, glitch_offset, modulus, wire, layout,
                 conversion, state_values, state_layout, state_conversion, in_position_mode, arrival_s, state_counter,
                 status_id, state_id, ids, out):
    """A plain step of ``TurntableEmulator._step``'s event loop, compiled: status frames, state
    frames and the heartbeats the bus scheduled (``rx_times``, from ``i_rx``), in the loop's
    order (a heartbeat before a frame due after it; at the same instant the frame first; a
    status before a state frame), each at its time. Plain: no transmit or receive fault armed,
    no command, every scheduled frame a heartbeat (the caller checked). Hands back to Python
    (``_STEP_TO_PYTHON``) before anything else (the watchdog, a timer, a value a signal cannot
    hold); ``_STEP_BUFFER_FULL`` when ``out`` is full. Status frames are ``_status_word``; a state
    frame is ``_send_state``'s values (``state_values``: its constants, the rest filled here)
    through the codec's encode (``state_layout`` rows: start bit, mask, lo, hi, kind 1 linear /
    2 identity; ``state_conversion``: scale, offset). Frames go into ``ids`` / ``out`` (n, 8).
    Returns (n, k_status, k_state, now, i_rx, last_hb, hb_armed, wd_tripped, state_counter,
    heartbeats, why)."""
    n, heartbeats = 0, 0
    values = np.empty(3)
    n_rx = len(rx_times)
    while True:
        t_status = k_status * status_period
        t_state = k_state * state_period
        t_wd = last_hb + wd_timeout if hb_armed and not wd_tripped else math.inf
        t_next = min(t_status, t_state, t_wd, t_timer)
        t_rx = rx_times[i_rx] if i_rx < n_rx else math.inf
        if t_rx < t_next and t_rx <= until_s:  # a heartbeat: what _rx_one does with it
            now = max(now, t_rx)
            heartbeats += 1
            last_hb = now
            hb_armed = True
            wd_tripped = False
            i_rx += 1
            continue
        if t_next > until_s:
            return n, k_status, k_state, now, i_rx, last_hb, hb_armed, wd_tripped, state_counter, heartbeats, \
                _STEP_COMPLETE
        if t_wd <= t_next or t_timer <= t_next:
            return n, k_status, k_state, now, i_rx, last_hb, hb_armed, wd_tripped, state_counter, heartbeats, \
                _STEP_TO_PYTHON
        if n == out.shape[0]:
            return n, k_status, k_state, now, i_rx, last_hb, hb_armed, wd_tripped, state_counter, heartbeats, \
                _STEP_BUFFER_FULL
        t_now = max(now, t_next)
        if t_status <= t_next:
            ok, bits = _status_word(t_now, seg_t, seg, res, glitch_until, glitch_offset, modulus, wire, layout,
                                    conversion, values)
            if not ok:
                return n, k_status, k_state, now, i_rx, last_hb, hb_armed, wd_tripped, state_counter, heartbeats, \
                    _STEP_TO_PYTHON
            ids[n] = status_id
            k_status += 1
        else:  # _send_state at t_now
            i = np.searchsorted(seg_t, t_now, side="right") - 1
            if i < 0:
                i = 0
            rate = seg[i, 2] + seg[i, 3] * (t_now - seg[i, 0])
            counter = (state_counter + 1) & 0xFF
            state_values[1] = 1.0 if in_position_mode and t_now >= arrival_s else 0.0
            state_values[7] = 1.0 if hb_armed and t_now - last_hb < wd_timeout else 0.0
            state_values[8] = 1.0 if rate != 0.0 else 0.0
            state_values[12] = counter
            state_values[13] = (round(t_now * wire[3]) % modulus) * wire[4]
            bits = np.int64(0)
            for j in range(state_layout.shape[0]):
                v = state_values[j]
                raw = round((v - state_conversion[j, 1]) / state_conversion[j, 0]) if state_layout[j, 4] == 1 \
                    else round(v)
                if raw < state_layout[j, 2] or raw > state_layout[j, 3]:
                    return n, k_status, k_state, now, i_rx, last_hb, hb_armed, wd_tripped, state_counter, \
                        heartbeats, _STEP_TO_PYTHON
                bits |= (raw & state_layout[j, 1]) << state_layout[j, 0]
            ids[n] = state_id
            state_counter = counter
            k_state += 1
        for b in range(out.shape[1]):
            out[n, b] = (bits >> (8 * b)) & 0xFF
        n += 1
        now = t_now


@nb.njit(cache=True)
def _step_frames_packed(fs, i, seg_t, seg, wire, layout, conversion, state_layout, state_conversion, ids, out):
    """``_step_frames`` with its scalars in two arrays (a dispatch of 11 arguments instead of 32).
    ``fs``: (until, now, status period, state period, next timer, last heartbeat, watchdog timeout,
    encoder resolution, glitch end, glitch offset, arrival), then the 14 state values, then the
    scheduled frames' times; ``i``: (status k, state k, next scheduled frame, heartbeat armed,
    watchdog tripped, time-stamp modulus, in-position mode, state counter, status id, state id).
    The state it hands back is written into them. Returns (frames, heartbeats, why)."""
    f, state_values, rx_times = fs[:11], fs[11:25], fs[25:]
    (n, k_status, k_state, now, i_rx, last_hb, hb_armed, wd_tripped, state_counter, heartbeats,
     why) = _step_frames(f[0], f[1], i[0], f[2], i[1], f[3], f[4], rx_times, i[2], f[5], i[3] != 0, i[4] != 0, f[6],
                         seg_t, seg, f[7], f[8], f[9], i[5], wire, layout, conversion, state_values, state_layout,
                         state_conversion, i[6] != 0, f[10], i[7], i[8], i[9], ids, out)
    f[1], f[5] = now, last_hb
    i[0], i[1], i[2], i[3], i[4], i[7] = k_status, k_state, i_rx, 1 if hb_armed else 0, 1 if wd_tripped else 0, \
        state_counter
    return n, heartbeats, why


def warm_up_status_kernel() -> None:
    """Compile ``_status_frames`` (or load it from numba's cache) now. Its first call in a process
    takes from a fraction of a second (cache) to seconds (compile): a real-time emulator must not
    spend that while a host waits for its frames and heartbeat acknowledgements, so a server calls
    this before it publishes a link. Argument types are those ``_send_status_run`` passes."""
    _status_frames(0, 0.01, -1.0, 0.0, 0.0, np.zeros(1), np.zeros((1, 4)), 0.001, -math.inf, 0.0, 1, np.ones(5),
                   np.zeros((3, 4), np.int64), np.ones((3, 2)), np.zeros((1, 8), np.uint8))


def _state_layout(codec) -> tuple[np.ndarray, np.ndarray] | None:
    """``_step_frames``' layout of TT_State: every signal a plain integer (linear or identity) in
    one 8-byte little-endian word, as rows (start bit, mask, lo, hi, kind) and (scale, offset);
    else None (state frames go the Python way)."""
    if not codec.fast or codec.length != 8 or any(e[4] not in (1, 2) for e in codec._enc):
        return None
    layout = np.array([(start, mask, lo, hi, kind) for start, mask, lo, hi, kind, *_ in codec._enc], np.int64)
    conversion = np.array([(scale, offset) for *_, scale, offset, _ in codec._enc], np.float64)
    return layout, conversion


def _status_layout(codec) -> tuple[np.ndarray, np.ndarray] | None:
    """``_status_frames``' layout of TT_Status: three linear signals (angle, rate, time stamp) in
    one little-endian word of at most 8 bytes, else None (the Python loop sends)."""
    signals = codec.linear_layout()
    if signals is None or codec.length > 8 or codec.signal_names != ("Angle_deg", "Rate_dps", "TimeStamp_ms"):
        return None
    layout = np.array([(start, mask, lo, hi) for start, mask, lo, hi, _, _ in signals], np.int64)
    conversion = np.array([(scale, offset) for _, _, _, _, scale, offset in signals], np.float64)
    return layout, conversion


def _status_wire(codec) -> tuple[np.ndarray, int]:
    """What the DBC's TT_Status can carry, for ``_send_status`` and ``_status_frames``:
    (angle maximum (deg: an angle quantised above it is reported as 0), rate minimum and
    maximum (deg/s: the reported rate saturates there), time-stamp ticks per second and
    scale (ms per tick)) as float64, and the time stamp's modulus in ticks (it wraps there)."""
    angle, rate, stamp = (codec.message.get_signal_by_name(name) for name in ("Angle_deg", "Rate_dps", "TimeStamp_ms"))
    wire = np.array([angle.maximum, rate.minimum, rate.maximum, 1000.0 / stamp.scale, stamp.scale], np.float64)
    return wire, 2**stamp.length


@dataclass
class EmulatorCounters:
    rx_frames: int = 0
    rx_unknown_id: int = 0  # ids not in the DBC (other traffic on the bus)
    rx_bad_dlc: int = 0
    rx_dropped: int = 0  # injected drops and frames lost while bus-off
    commands_accepted: int = 0
    commands_rejected: int = 0
    command_retries: int = 0  # repeated counter: re-acked, not re-executed
    heartbeats: int = 0
    tx_frames: int = 0
    tx_dropped: int = 0  # injected drops and bus-off
    tx_delayed: int = 0
    tx_errors: int = 0  # bus.send raised


@dataclass(frozen=True)
class ExecutedCommand:
    time_s: float
    mode: TableMode
    counter: int
    rate_dps: float
    position_deg: float
    accel_dps2: float


@dataclass
class _FrameFaults:
    """Per-message injected drop/delay budgets (message name -> count)."""

    drop: dict = field(default_factory=dict)
    delay: dict = field(default_factory=dict)  # name -> [delay_s, count]


class TurntableEmulator:
    """The table on ``bus`` (any python-can bus). Drive it with ``step`` (lockstep)
    or ``run_realtime`` (a thread)."""

    def __init__(
        self,
        bus: can.BusABC,
        *,
        seed: int = 0,
        start_time_s: float = 0.0,
        initial_angle_deg: float = 0.0,
        status_rate_hz: float = 100.0,
        state_rate_hz: float = 10.0,
        max_rate_dps: float = 200.0,
        max_accel_dps2: float = 200.0,
        default_accel_dps2: float = 50.0,
        emergency_decel_dps2: float = 200.0,
        overspeed_dps: float = 220.0,
        watchdog_timeout_s: float = 0.5,
        rate_accuracy_rel: float = 5e-5,
        position_accuracy_arcsec: float = 2.5,  # Table 10 ±3": margin for encoder quantisation
        encoder_resolution_deg: float = 1e-4,
        max_history_s: float = 600.0,
    ):
        self.bus = bus
        self._send_run = getattr(bus, "send_run", None)  # a bus with a bulk send takes a status run whole
        # a bus that takes a block of mixed frames (sim_backends.world.LockstepCanBus) gets a step's
        # frames as one record at the step's end: nobody reads the bus in the middle of a step
        self._send_block = getattr(bus, "send_block", None)
        self._stepping = False
        self._outbox_ids: list = []  # the step's ids in parts: arrays (the compiled step's) and lists of ints
        self._outbox_data: list[bytes] = []
        self._take_scheduled = getattr(bus, "take_scheduled", None)  # periodic frames on simulated time
        self.db = load_dbc()
        self._msg_command = self.db.get_message_by_name("TT_Command")
        self._msg_heartbeat = self.db.get_message_by_name("TT_Heartbeat")
        self._msg_status = self.db.get_message_by_name("TT_Status")
        self._msg_state = self.db.get_message_by_name("TT_State")
        # frames go through the DBC-derived fast codecs (byte-identical with cantools' encode/decode)
        self._codecs = {m.name: fast_codec(m.name) for m in (self._msg_command, self._msg_heartbeat, self._msg_status,
                                                            self._msg_state)}
        status_codec = self._codecs["TT_Status"]
        # the wire's numbers (angle range, rate range, time-stamp resolution and wrap), all from the DBC
        self._status_wire, self._ts_modulus_ticks = _status_wire(status_codec)
        (self._angle_max_deg, self._rate_min_dps, self._rate_max_dps, self._ts_ticks_per_s,
         self._ts_scale_ms) = (float(x) for x in self._status_wire)
        self._state_positional = self._codecs["TT_State"].signal_names == _STATE_SIGNALS
        # status runs come from the compiled loop (same bytes as the per-frame path)
        self._status_kernel = _status_layout(status_codec)
        self._status_buffer = np.empty((256, status_codec.length), np.uint8)
        self._outbox_dlc = status_codec.length  # a frame of another length goes alone, after the block
        # a plain step (status, state and heartbeat frames only) runs in the compiled loop (_step_frames)
        self._state_kernel = _state_layout(self._codecs["TT_State"]) if self._state_positional else None
        self._step_ids = np.empty(len(self._status_buffer), np.int64)
        self._seg_version = 0  # bumped whenever the motion pieces change
        self._seg_arrays: tuple[int, np.ndarray, np.ndarray] | None = None
        self.rng = np.random.default_rng(seed)
        self.counters = EmulatorCounters()
        self.executed: deque[ExecutedCommand] = deque(maxlen=1000)

        self.status_period_s = 1.0 / status_rate_hz
        self.state_period_s = 1.0 / state_rate_hz
        self.max_rate = max_rate_dps * _DEG
        self.max_accel = max_accel_dps2 * _DEG
        self.default_accel = default_accel_dps2 * _DEG
        self.emergency_decel = emergency_decel_dps2 * _DEG
        self.overspeed = overspeed_dps * _DEG
        self.watchdog_timeout_s = watchdog_timeout_s
        self.rate_accuracy_rel = rate_accuracy_rel
        self.position_accuracy = position_accuracy_arcsec * _ARCSEC
        self.encoder_resolution_deg = encoder_resolution_deg
        self.max_history_s = max_history_s

        self._t = float(start_time_s)
        # motion pieces [t_start, angle, rate, accel] (rad); the last one runs on forever
        self._seg_t: list[float] = [self._t]
        self._seg: list[tuple[float, float, float, float]] = [(self._t, initial_angle_deg * _DEG, 0.0, 0.0)]
        self._history_floor_s = self._t  # motion_segments may not ask before this
        self._arrival_s = math.inf  # end of the current position move

        self.mode = TableMode.OFF
        self.faults = TableFault.NONE
        self.interlock_open = False
        self._ack_counter = 0
        self._accepted_any = False
        self._reject_counter = 0
        self._reject_reason = 0
        self._state_counter = 0
        self._last_heartbeat_s = -math.inf
        self._heartbeat_armed = False
        self._watchdog_tripped = False

        self._k_status = math.floor(self._t / self.status_period_s) + 1
        self._k_state = math.floor(self._t / self.state_period_s) + 1
        self._timers: list[tuple[float, int, object]] = []  # heap (time, seq, callback)
        self._timer_seq = 0
        self._bus_off_until_s = -math.inf
        self._encoder_offset_deg = 0.0
        self._encoder_glitch_until_s = -math.inf
        self.tx_faults = _FrameFaults()
        self.rx_faults = _FrameFaults()
        self.tx_drop_probability = 0.0
        self.rx_drop_probability = 0.0

    # ----------------------------------------------------------------- queries
    @property
    def time_s(self) -> float:
        return self._t

    @property
    def heartbeat_alive(self) -> bool:
        return self._heartbeat_armed and self._t - self._last_heartbeat_s < self.watchdog_timeout_s

    @property
    def in_position(self) -> bool:
        return self.mode in (TableMode.POSITION, TableMode.RELATIVE) and self._t >= self._arrival_s

    def angle_rate(self, t_s: float | None = None) -> tuple[float, float]:
        """True (continuous, unwrapped) angle in rad and rate in rad/s at ``t_s`` (default now)."""
        t = self._t if t_s is None else t_s
        i = max(bisect.bisect_right(self._seg_t, t) - 1, 0)
        t0, a0, w0, acc = self._seg[i]
        tau = t - t0
        return a0 + w0 * tau + 0.5 * acc * tau * tau, w0 + acc * tau

    def motion_segments(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Truth motion over [t0, t1] as (K, 4) float64 rows
        [t_start_s, angle_rad, rate_rad_s, accel_rad_s2]; the first row starts at or
        before t0, rows are sorted, the last starts at or before t1. Angles are
        continuous (not wrapped). Only the past is truth: t1 must not exceed
        ``time_s``. History older than t0 is trimmed afterwards."""
        if t1_s < t0_s:
            raise ValueError(f"motion_segments: t1 {t1_s} before t0 {t0_s}")
        if t1_s > self._t + 1e-9:
            raise ValueError(f"motion_segments: t1 {t1_s} s is beyond the emulator time {self._t} s (step first)")
        if t0_s < self._history_floor_s - 1e-12:
            raise ValueError(f"motion_segments: t0 {t0_s} s is older than the kept history ({self._history_floor_s} s)")
        first = max(bisect.bisect_right(self._seg_t, t0_s) - 1, 0)
        last = bisect.bisect_right(self._seg_t, t1_s)
        out = np.array(self._seg[first:last], dtype=np.float64).reshape(-1, 4)
        self._trim(t0_s)
        return out

    # ----------------------------------------------------------------- fault injection
    def set_interlock(self, open_: bool) -> None:
        """Open (True) or close the safety interlock now. Opening stops the table."""
        self.interlock_open = bool(open_)
        if open_:
            self._trip(TableFault.INTERLOCK_OPEN)

    def inject_overspeed(self, runaway_accel_dps2: float | None = None) -> None:
        """The drive runs away from now: the rate grows until the overspeed
        monitor trips (OVERSPEED latched, emergency stop)."""
        accel = (runaway_accel_dps2 * _DEG) if runaway_accel_dps2 else self.emergency_decel
        _, w = self.angle_rate()
        sign = 1.0 if w >= 0 else -1.0
        if abs(w) >= self.overspeed:
            self._trip(TableFault.OVERSPEED)
            return
        target = sign * (self.overspeed + 10 * _DEG)
        self._replan_rate(target, accel)
        t_cross = self._t + (self.overspeed - abs(w)) / accel
        self._add_timer(t_cross, lambda: self._trip(TableFault.OVERSPEED))

    def inject_encoder_glitch(self, offset_deg: float = 0.5, duration_s: float = 0.05) -> None:
        """Reported angle jumps by ``offset_deg`` for ``duration_s``; the drive
        detects it, latches ENCODER and stops."""
        self._encoder_offset_deg = offset_deg
        self._encoder_glitch_until_s = self._t + duration_s
        self._trip(TableFault.ENCODER)

    def inject_amplifier_fault(self) -> None:
        self._trip(TableFault.AMPLIFIER)

    def inject_bus_off(self, duration_s: float) -> None:
        """Neither send nor receive for ``duration_s`` (received frames are lost). Overlapping
        bus-offs add up: a short one inside a long one does not end it early."""
        self._bus_off_until_s = max(self._bus_off_until_s, self._t + duration_s)

    def drop_tx(self, message_name: str, count: int = 1) -> None:
        """Drop the next ``count`` frames of ``message_name`` the table sends."""
        self.tx_faults.drop[message_name] = self.tx_faults.drop.get(message_name, 0) + count

    def drop_rx(self, message_name: str, count: int = 1) -> None:
        """Lose the next ``count`` received frames of ``message_name``."""
        self.rx_faults.drop[message_name] = self.rx_faults.drop.get(message_name, 0) + count

    def delay_tx(self, message_name: str, delay_s: float, count: int = 1) -> None:
        """Send the next ``count`` frames of ``message_name`` ``delay_s`` late."""
        self.tx_faults.delay[message_name] = [delay_s, count]

    # ----------------------------------------------------------------- lockstep
    def step(self, until_s: float) -> None:
        """Process received frames, then advance to ``until_s`` emitting every
        frame due on the way, stamped with its exact simulated time. On a bus
        with ``send_block`` the step's frames go out as one ``CanFrameBlock``
        when it ends (the same frames in the same order)."""
        self._stepping = self._send_block is not None
        try:
            self._step(until_s)
        finally:
            self._stepping = False
            self._flush_outbox()

    def _flush_outbox(self) -> None:
        parts = self._outbox_ids
        if not parts:
            return
        ids = parts[0] if len(parts) == 1 and type(parts[0]) is np.ndarray else np.concatenate(
            [np.asarray(part, np.int64) for part in parts])
        block = CanFrameBlock(ids, self._outbox_dlc, b"".join(self._outbox_data))
        self._outbox_ids, self._outbox_data = [], []
        try:
            self._send_block(block, timeout=0)
            self.counters.tx_frames += block.count
        except can.CanError:
            self.counters.tx_errors += block.count

    def _outbox_id_list(self) -> list:
        """The list part at the outbox's end, for ids the Python path adds one by one."""
        parts = self._outbox_ids
        if not parts or type(parts[-1]) is not list:
            parts.append([])
        return parts[-1]

    def _step(self, until_s: float) -> None:
        self._process_rx()
        if until_s < self._t:
            return
        # periodic frames the bus holds for simulated time (the driver's heartbeat on a lockstep
        # bus): each is handled at its due time, after the frames due at the same instant (as a
        # frame sent at a step's end is handled at the start of the next step)
        scheduled = self._take_scheduled(until_s) if self._take_scheduled is not None else ()
        i_rx, n_rx = 0, len(scheduled)
        if self._plain_step(scheduled):  # the common case, compiled; the loop below takes what it leaves
            i_rx, complete = self._step_compiled(until_s, scheduled)
            if complete:  # nothing is due before until_s: the loop below would end at once
                self._end_step(until_s)
                return
        for _ in range(10_000_000):  # bounded: each pass consumes one due item
            t_status = self._k_status * self.status_period_s
            t_state = self._k_state * self.state_period_s
            t_watchdog = (
                self._last_heartbeat_s + self.watchdog_timeout_s
                if self._heartbeat_armed and not self._watchdog_tripped
                else math.inf
            )
            t_timer = self._timers[0][0] if self._timers else math.inf
            t_next = min(t_status, t_state, t_watchdog, t_timer)
            t_rx = scheduled[i_rx][0] if i_rx < n_rx else math.inf
            if t_rx < t_next and t_rx <= until_s:
                self._t = max(self._t, t_rx)
                self._rx_one(scheduled[i_rx][1])
                i_rx += 1
                continue
            if t_next > until_s:
                break
            self._t = max(self._t, t_next)
            if t_watchdog <= t_next:  # faults first, so frames at the same instant show them
                self._watchdog_tripped = True
                self._trip(TableFault.WATCHDOG, mode=TableMode.STOP)
            elif t_timer <= t_next:
                _, _, callback = heapq.heappop(self._timers)
                callback()
            elif t_status <= t_next:
                if self._tx_plain():  # the common case: a run of status frames in one pass
                    self._send_status_run(min(until_s, t_state, t_rx), min(t_watchdog, t_timer))
                else:
                    self._k_status += 1
                    self._send_status()
            else:
                self._k_state += 1
                self._send_state()
        self._end_step(until_s)

    def _end_step(self, until_s: float) -> None:
        self._t = until_s
        if self._history_floor_s < self._t - self.max_history_s:
            self._trim(self._t - self.max_history_s)

    def _plain_step(self, scheduled) -> bool:
        """Can ``_step_frames`` take this step: a block bus, both layouts, no transmit or receive
        fault armed, and nothing but heartbeats scheduled (``_rx_one``'s checks all pass)?"""
        if not (self._stepping and self._state_kernel is not None and self._status_kernel is not None
                and self._tx_plain() and not self.rx_drop_probability and not any(self.rx_faults.drop.values())):
            return False
        if not scheduled:
            return True
        heartbeat_id, length = self._msg_heartbeat.frame_id, self._msg_heartbeat.length
        return all(msg.arbitration_id == heartbeat_id and len(msg.data) == length and not (
            msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame) for _, msg in scheduled)

    def _step_compiled(self, until_s: float, scheduled) -> int:
        """Run ``_step_frames`` to ``until_s`` (or to what it hands back); returns how many of the
        scheduled frames it took and whether it went all the way (nothing left for the Python loop)."""
        layout, conversion = self._status_kernel
        state_layout, state_conversion = self._state_kernel
        seg_t, seg = self._segment_arrays()
        f = int(self.faults)
        # the 14 values of a state frame that the step does not change (the rest filled in the loop)
        state_values = (int(self.mode), 0, bool(f & _INTERLOCK_OPEN), bool(f & _OVERSPEED), bool(f & _WATCHDOG),
                        bool(f & _ENCODER), bool(f & _AMPLIFIER), 0, 0, self._ack_counter, self._reject_counter,
                        self._reject_reason, 0, 0)
        rx_times = [t for t, _ in scheduled]
        t_timer = self._timers[0][0] if self._timers else math.inf
        in_position_mode = self.mode in (TableMode.POSITION, TableMode.RELATIVE)
        ids, out, counters = self._step_ids, self._status_buffer, self.counters
        i_rx = 0
        while True:
            fs = np.array((until_s, self._t, self.status_period_s, self.state_period_s, t_timer,
                           self._last_heartbeat_s, self.watchdog_timeout_s, self.encoder_resolution_deg,
                           self._encoder_glitch_until_s, self._encoder_offset_deg, self._arrival_s, *state_values,
                           *rx_times), np.float64)
            i = np.array((self._k_status, self._k_state, i_rx, self._heartbeat_armed, self._watchdog_tripped,
                          self._ts_modulus_ticks, in_position_mode, self._state_counter, self._msg_status.frame_id,
                          self._msg_state.frame_id), np.int64)
            n, heartbeats, why = _step_frames_packed(fs, i, seg_t, seg, self._status_wire, layout, conversion,
                                                     state_layout, state_conversion, ids, out)
            self._t, self._last_heartbeat_s = float(fs[1]), float(fs[5])
            self._k_status, self._k_state, i_rx, armed, tripped, _, _, self._state_counter = i[:8].tolist()
            self._heartbeat_armed, self._watchdog_tripped = bool(armed), bool(tripped)
            counters.heartbeats += heartbeats
            counters.rx_frames += heartbeats
            if n:
                self._outbox_ids.append(ids[:n].copy())  # a part of the step's block (an array of ids)
                self._outbox_data.append(out[:n].tobytes())
            if why != _STEP_BUFFER_FULL:
                return i_rx, why == _STEP_COMPLETE

    def run_realtime(self, stop_event: threading.Event, tick_s: float = 0.001) -> None:
        """Run against the wall clock until ``stop_event`` is set (for a thread)."""
        wall0 = time.monotonic()
        sim0 = self._t
        while not stop_event.is_set():
            self.step(sim0 + time.monotonic() - wall0)
            stop_event.wait(tick_s)

    # ----------------------------------------------------------------- receive
    def _process_rx(self) -> None:
        for _ in range(100_000):  # bounded drain
            try:
                msg = self.bus.recv(timeout=0)
            except can.CanError:
                self.counters.rx_dropped += 1
                continue
            if msg is None:
                return
            self._rx_one(msg)

    def _rx_one(self, msg: can.Message) -> None:
        """One received frame, at the emulator's time now."""
        self.counters.rx_frames += 1
        if self._t < self._bus_off_until_s:
            self.counters.rx_dropped += 1
            return
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.counters.rx_unknown_id += 1
            return
        if msg.arbitration_id == self._msg_command.frame_id:
            spec = self._msg_command
        elif msg.arbitration_id == self._msg_heartbeat.frame_id:
            spec = self._msg_heartbeat
        else:
            self.counters.rx_unknown_id += 1
            return
        if len(msg.data) != spec.length:
            self.counters.rx_bad_dlc += 1
            return
        if self._consume_fault(self.rx_faults.drop, spec.name) or (
            self.rx_drop_probability and self.rng.random() < self.rx_drop_probability
        ):
            self.counters.rx_dropped += 1
            return
        if spec is self._msg_heartbeat:  # its rolling counter is not checked: no decode (10 a second)
            self.counters.heartbeats += 1
            self._last_heartbeat_s = self._t
            self._heartbeat_armed = True
            self._watchdog_tripped = False
        else:
            self._on_command(self._codecs[spec.name].decode(bytes(msg.data)))

    def _on_command(self, sig: dict) -> None:
        counter = int(sig["Counter"])
        if self._accepted_any and counter == self._ack_counter:
            self.counters.command_retries += 1  # a retry of what we already did: ack again only
            self._send_state()
            return
        try:
            mode = TableMode(int(sig["Mode"]))
        except ValueError:
            self._reject(counter, "BAD_MODE")
            return
        if sig["FaultReset"]:
            self._reset_faults()
        rate = float(sig["RateDemand_dps"]) * _DEG
        position = float(sig["PositionDemand_deg"]) * _DEG
        accel = float(sig["AccelLimit_dps2"]) * _DEG or self.default_accel
        if mode in _MOTION_MODES:
            if self.interlock_open:
                self._reject(counter, "INTERLOCK")
                return
            if self.faults:
                self._reject(counter, "FAULTED")
                return
            if not self.heartbeat_alive:
                self._reject(counter, "NO_HEARTBEAT")
                return
            if abs(rate) > self.max_rate + 1e-12 or accel > self.max_accel + 1e-12:
                self._reject(counter, "OUT_OF_RANGE")
                return
            if mode != TableMode.RATE and abs(rate) == 0.0:
                self._reject(counter, "OUT_OF_RANGE")
                return
        self._accepted_any = True
        self._ack_counter = counter
        self._reject_reason = 0
        self.counters.commands_accepted += 1
        self.executed.append(
            ExecutedCommand(self._t, mode, counter, rate / _DEG, position / _DEG, accel / _DEG)
        )
        self._execute(mode, rate, position, accel)
        self._send_state()

    def _reject(self, counter: int, reason: str) -> None:
        self.counters.commands_rejected += 1
        self._reject_counter = counter
        self._reject_reason = REJECT_REASONS[reason]
        self._send_state()

    def _reset_faults(self) -> None:
        keep = TableFault.NONE
        if self.interlock_open:
            keep |= TableFault.INTERLOCK_OPEN
        if (self.faults & TableFault.WATCHDOG) and not self.heartbeat_alive:
            keep |= TableFault.WATCHDOG
        self.faults &= keep

    # ----------------------------------------------------------------- motion planning
    def _execute(self, mode: TableMode, rate: float, position: float, accel: float) -> None:
        self.mode = mode
        self._arrival_s = math.inf
        if mode == TableMode.RATE:
            self._replan_rate(rate * (1.0 + self._draw(self.rate_accuracy_rel)), accel)
        elif mode == TableMode.STOP:
            self._replan_rate(0.0, accel)
        elif mode in (TableMode.ESTOP, TableMode.OFF):
            self._replan_rate(0.0, self.emergency_decel)
        else:
            angle_now, _ = self.angle_rate()
            pieces, t, angle_rest = self._brake_pieces(accel)
            if mode == TableMode.POSITION:
                # shortest way from where the table comes to rest; a 180° tie goes positive
                delta = math.remainder(position - angle_rest, 2.0 * math.pi)
                if delta == -math.pi:
                    delta = math.pi
            else:
                delta = angle_now + position - angle_rest
            delta += self._draw(self.position_accuracy)
            pieces += move_pieces(t, angle_rest, delta, abs(rate), accel, rest_piece=True)
            self._arrival_s = pieces[-1][0]
            self._replace_future(pieces)

    def _draw(self, limit: float) -> float:
        """A Table 10 error: normal with sigma = limit/3, clipped at ±limit."""
        if limit <= 0:
            return 0.0
        return float(np.clip(self.rng.normal(0.0, limit / 3.0), -limit, limit))

    def _replan_rate(self, target_rate: float, accel: float) -> None:
        angle, w = self.angle_rate()
        pieces = [(self._t, angle, w, 0.0)]
        dw = target_rate - w
        if abs(dw) > 0:
            duration = abs(dw) / accel
            a = math.copysign(accel, dw)
            pieces = [(self._t, angle, w, a)]
            t_end = self._t + duration
            pieces.append((t_end, angle + w * duration + 0.5 * a * duration * duration, target_rate, 0.0))
        self._replace_future(pieces)

    def _brake_pieces(self, accel: float) -> tuple[list, float, float]:
        """Pieces bringing the table to rest from now; returns (pieces, t_rest, angle_rest)."""
        angle, w = self.angle_rate()
        if w == 0.0:
            return [], self._t, angle
        duration = abs(w) / accel
        a = -math.copysign(accel, w)
        angle_rest = angle + w * duration + 0.5 * a * duration * duration
        return [(self._t, angle, w, a)], self._t + duration, angle_rest

    def _replace_future(self, pieces: list) -> None:
        """Replace the plan from now on by ``pieces`` (the first starts now)."""
        self._seg_version += 1
        cut = bisect.bisect_left(self._seg_t, self._t)
        del self._seg[cut:], self._seg_t[cut:]
        for p in pieces:
            if self._seg_t and p[0] <= self._seg_t[-1]:
                self._seg.pop()
                self._seg_t.pop()
            if self._seg and p[2] == 0.0 and p[3] == 0.0 and self._seg[-1][2:] == (0.0, 0.0) and p[1] == self._seg[-1][1]:
                continue  # still at rest at the same angle: one piece, not two
            self._seg.append(tuple(float(x) for x in p))
            self._seg_t.append(float(p[0]))

    def _trim(self, t_keep_s: float) -> None:
        """Forget pieces that end before ``t_keep_s`` (never the one in effect now)."""
        t_keep_s = min(t_keep_s, self._t)
        idx = bisect.bisect_right(self._seg_t, t_keep_s) - 1
        if idx > 0:
            del self._seg[:idx], self._seg_t[:idx]
            self._seg_version += 1
        self._history_floor_s = self._seg_t[0]  # any t0 from here on still has its piece

    def _trip(self, fault: TableFault, mode: TableMode = TableMode.ESTOP) -> None:
        """Latch ``fault`` and bring the table to rest at the emergency deceleration."""
        self.faults |= fault
        self.mode = mode
        self._arrival_s = math.inf
        # drop pending runaway timers: the stop supersedes them
        self._timers = [tm for tm in self._timers if getattr(tm[2], "keep", False)]
        heapq.heapify(self._timers)
        self._replan_rate(0.0, self.emergency_decel)
        self._send_state()

    def _add_timer(self, t_s: float, callback, keep: bool = False) -> None:
        if keep:
            callback.keep = True
        self._timer_seq += 1
        heapq.heappush(self._timers, (t_s, self._timer_seq, callback))

    # ----------------------------------------------------------------- transmit
    def _timestamp_ms(self) -> float:
        ticks = round(self._t * self._ts_ticks_per_s) % self._ts_modulus_ticks
        return ticks * self._ts_scale_ms

    def _send_status(self) -> None:
        # angle_rate() inlined (this runs 100 times a second of simulated time)
        t = self._t
        seg_t = self._seg_t
        i = bisect.bisect_right(seg_t, t) - 1
        t0, a0, w0, acc = self._seg[i if i > 0 else 0]
        tau = t - t0
        angle, rate = a0 + w0 * tau + 0.5 * acc * tau * tau, w0 + acc * tau
        angle_deg = angle / _DEG
        if self._t < self._encoder_glitch_until_s:
            angle_deg += self._encoder_offset_deg
        q = round(angle_deg / self.encoder_resolution_deg)  # encoder quantisation
        angle_deg = (q * self.encoder_resolution_deg) % 360.0
        if angle_deg > self._angle_max_deg:  # rounding at the wrap
            angle_deg = 0.0
        rate_dps = max(self._rate_min_dps, min(self._rate_max_dps, rate / _DEG))
        self._transmit(
            self._msg_status,
            {"Angle_deg": angle_deg, "Rate_dps": rate_dps, "TimeStamp_ms": self._timestamp_ms()},
        )

    def _tx_plain(self) -> bool:
        """No transmit fault is armed now: frames go out exactly as ``_send_now`` sends them."""
        f = self.tx_faults
        return (self._t >= self._bus_off_until_s and not self.tx_drop_probability
                and not any(f.drop.values()) and not any(d[1] > 0 for d in f.delay.values()))

    def _segment_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The motion pieces as arrays (rebuilt only after they changed)."""
        if self._seg_arrays is None or self._seg_arrays[0] != self._seg_version:
            self._seg_arrays = (self._seg_version, np.array(self._seg_t, np.float64),
                                np.array(self._seg, np.float64).reshape(-1, 4))
        return self._seg_arrays[1], self._seg_arrays[2]

    def _send_status_run(self, until_s: float, stop_before_s: float) -> None:
        """Every status frame due at or before ``until_s`` and before ``stop_before_s``.

        The caller checked that nothing else is due in between and that no
        transmit fault is armed. The payloads come from the compiled loop
        (``_status_frames``: ``_send_status``'s arithmetic, so the same bytes);
        a bus with a bulk send (``send_run``) gets them as one ``CanFrameRun``,
        any other bus frame by frame. A frame the compiled loop cannot encode,
        and every frame of a DBC whose TT_Status it does not know, goes the
        per-frame way (``_send_status``: cantools decides).
        """
        period = self.status_period_s
        if self._status_kernel is None:
            while (t := self._k_status * period) <= until_s and t < stop_before_s:
                self._t = max(self._t, t)
                self._k_status += 1
                self._send_status()
            return
        layout, conversion = self._status_kernel
        seg_t, seg = self._segment_arrays()
        buffer = self._status_buffer
        chunks: list[bytes] = []
        while True:
            # scalars cast to the types warm_up_status_kernel compiled for (a config's int would be a new compile)
            n, self._k_status, self._t, stopped = _status_frames(
                int(self._k_status), float(period), float(until_s), float(stop_before_s), float(self._t), seg_t, seg,
                float(self.encoder_resolution_deg), float(self._encoder_glitch_until_s),
                float(self._encoder_offset_deg), int(self._ts_modulus_ticks), self._status_wire, layout, conversion,
                buffer)
            if n:
                chunks.append(buffer[:n].tobytes())  # n payloads end to end
            if stopped == _RUN_COMPLETE:
                break
            if stopped == _RUN_UNENCODABLE:
                self._emit_status_payloads(chunks)  # the frames before it go first
                chunks = []
                self._t = max(self._t, self._k_status * period)
                self._k_status += 1
                self._send_status()
        self._emit_status_payloads(chunks)

    def _emit_status_payloads(self, chunks: list[bytes]) -> None:
        if not chunks:
            return
        data, frame_id, length = b"".join(chunks), self._msg_status.frame_id, self._msg_status.length
        counters = self.counters
        if self._stepping and length == self._outbox_dlc:
            self._outbox_id_list().extend([frame_id] * (len(data) // length))
            self._outbox_data.append(data)
            return
        if self._send_run is not None:
            run = CanFrameRun(frame_id, length, data)
            try:
                self._send_run(run, timeout=0)
                counters.tx_frames += run.count
            except can.CanError:
                counters.tx_errors += run.count
            return
        send, message = self.bus.send, can.Message
        for i in range(0, len(data), length):
            try:
                send(message(arbitration_id=frame_id, is_extended_id=False, data=data[i:i + length]), timeout=0)
                counters.tx_frames += 1
            except can.CanError:
                counters.tx_errors += 1

    def _send_state(self) -> None:
        _, rate = self.angle_rate()
        self._state_counter = (self._state_counter + 1) & 0xFF
        f = int(self.faults)  # plain int bit tests: IntFlag operators cost ~1 us each
        self._transmit(
            self._msg_state,
            (
                int(self.mode),
                int(self.in_position),
                int(bool(f & _INTERLOCK_OPEN)),
                int(bool(f & _OVERSPEED)),
                int(bool(f & _WATCHDOG)),
                int(bool(f & _ENCODER)),
                int(bool(f & _AMPLIFIER)),
                int(self.heartbeat_alive),
                int(rate != 0.0),
                self._ack_counter,
                self._reject_counter,
                self._reject_reason,
                self._state_counter,
                self._timestamp_ms(),
            ),
        )

    @staticmethod
    def _consume_fault(budget: dict, name: str) -> bool:
        n = budget.get(name, 0)
        if n > 0:
            budget[name] = n - 1
            return True
        return False

    def _transmit(self, spec, signals: dict) -> None:
        if self._t < self._bus_off_until_s:
            self.counters.tx_dropped += 1
            return
        name = spec.name
        if (self.tx_faults.drop and self._consume_fault(self.tx_faults.drop, name)) or (
            self.tx_drop_probability and self.rng.random() < self.tx_drop_probability
        ):
            self.counters.tx_dropped += 1
            return
        codec = self._codecs[name]
        if isinstance(signals, tuple):  # values in _STATE_SIGNALS order
            data = codec.encode_values(signals) if self._state_positional else codec.encode(
                dict(zip(_STATE_SIGNALS, signals)))
        else:
            data = codec.encode(signals)
        msg = can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=data)
        delay = self.tx_faults.delay.get(name) if self.tx_faults.delay else None
        if delay and delay[1] > 0:
            delay[1] -= 1
            self.counters.tx_delayed += 1
            self._add_timer(self._t + delay[0], lambda m=msg: self._send_now(m), keep=True)
            return
        self._send_now(msg)

    def _send_now(self, msg: can.Message) -> None:
        if self._t < self._bus_off_until_s:
            self.counters.tx_dropped += 1
            return
        if self._stepping:
            if len(msg.data) == self._outbox_dlc:
                self._outbox_id_list().append(msg.arbitration_id)
                self._outbox_data.append(bytes(msg.data))
                return
            self._flush_outbox()  # the frames before it go first
        try:
            self.bus.send(msg, timeout=0)  # never block the simulated world on a slow reader
            self.counters.tx_frames += 1
        except can.CanError:
            self.counters.tx_errors += 1
