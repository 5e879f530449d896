"""FOG IMU emulator: increments from a source -> 40-byte frames -> a byte sink.

It speaks exactly the bytes of ``drivers.fog_imu.codec`` (it encodes through
it). The *source* is a callable ``source(n) -> (dtheta_rad (n, 3), dv_mps (n, 3))``
giving the next n samples' increments (the truth world plus the IMU error
model in the virtual bench; something synthetic in tests). The *sink* is
anything with ``write(bytes)``: a ``sim_backends.pty_link.PtyLink``, a pyserial
port, a ``LoopbackTcpSink`` (for ``socket://`` URLs) or a ``ByteSink``.

Time: sample k (k = 1, 2, ...) covers ((k-1)/rate, k/rate] after
``start_time_s`` and is stamped with its end, so device time = sample time.
``step(until_s)`` emits every frame whose sample time is <= until_s (lockstep
with a simulated clock); ``run_realtime`` does the same from a thread against
the wall clock.

Faults (``ImuFaults``), all deterministic for a seed:

* ``ber``: independent bit flips at this bit error rate on the bytes sent.
* ``drop_byte_probability``: each byte sent is dropped with this probability.
* ``stalls``: ``(start_s, duration_s)`` windows in which nothing is sent.
  With ``stall_sequence_advances=True`` (default) the device keeps sampling
  and the frames are lost: sequence counter and device time run on, so the
  driver sees a sequence gap. With ``False`` the device froze: the frames of
  the window are never numbered, the counter resumes where it stopped and
  only the device time jumps (no sequence gap). The source is called for
  every period either way, so the truth world stays in lockstep.
* ``garbage_bursts``: ``(time_s, n_bytes)``: n random bytes sent just before
  the first frame at or after time_s.
* ``port_outages``: ``(start_s, duration_s)``: the port goes away
  (``close_port``) at the first frame at or after start_s and comes back
  (``reopen_port``) before the first frame at or after start_s + duration_s;
  frames in between are lost (the sequence counter runs on).

Writes that the sink does not take at once (a full pty buffer) wait in a
bounded outbox and go out on the next step; beyond ``outbox_limit_bytes``
they are dropped and counted, as a UART FIFO would.
"""
from __future__ import annotations

import math
import socket
import threading
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from drivers.fog_imu.codec import FRAME_SIZE, STATUS_ALL_VALID, encode_frames
from drivers.interfaces import Clock, MonotonicClock
from nav import earth

RATE_RANGE_HZ = (100.0, 1000.0)
DEFAULT_RATE_HZ = 200.0

Source = Callable[[int], "tuple[np.ndarray, np.ndarray]"]


class ByteSink:
    """Collects everything written (tests, benchmarks)."""

    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, data: bytes) -> int:
        self.data += data
        return len(data)


class _Writable(Protocol):
    def write(self, data: bytes) -> int | None: ...


def _check_windows(name: str, windows) -> tuple[tuple[float, float], ...]:
    out = []
    for item in windows:
        try:
            start_s, value = (float(v) for v in item)
        except (TypeError, ValueError):
            raise ValueError(f"{name} entries must be (time_s, value) pairs, got {item!r}") from None
        if not (math.isfinite(start_s) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} entries need finite time and a value >= 0, got {item!r}")
        out.append((start_s, value))
    return tuple(out)


@dataclass(frozen=True)
class ImuFaults:
    ber: float = 0.0
    drop_byte_probability: float = 0.0
    stalls: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s)
    stall_sequence_advances: bool = True
    garbage_bursts: tuple[tuple[float, int], ...] = ()  # (time_s, n_bytes)
    port_outages: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s)
    seed: int = 0

    def __post_init__(self) -> None:
        if not (0.0 <= self.ber < 0.5):
            raise ValueError(f"ber must be within [0, 0.5), got {self.ber!r}")
        if not (0.0 <= self.drop_byte_probability < 1.0):
            raise ValueError(
                f"drop_byte_probability must be within [0, 1), got {self.drop_byte_probability!r}"
            )
        object.__setattr__(self, "stalls", _check_windows("stalls", self.stalls))
        object.__setattr__(self, "port_outages", _check_windows("port_outages", self.port_outages))
        bursts = _check_windows("garbage_bursts", self.garbage_bursts)
        object.__setattr__(self, "garbage_bursts", tuple((t, int(n)) for t, n in bursts))


@dataclass
class EmulatorStats:
    frames_sampled: int = 0  # sample periods processed (source calls cover these)
    frames_sent: int = 0  # frames handed to the port
    frames_lost: int = 0  # numbered frames never sent (stall with advancing counter, outage)
    frames_frozen: int = 0  # periods skipped by a frozen device (no sequence number used)
    bytes_written: int = 0
    bytes_overflowed: int = 0  # outbox full: dropped like a UART FIFO overrun
    bytes_dropped: int = 0  # dropped-byte fault
    bit_errors: int = 0
    garbage_bytes: int = 0
    port_closes: int = 0
    port_reopens: int = 0
    write_errors: int = 0


@dataclass(order=True)
class _Event:
    frame_index: int  # applies before this frame (1-based)
    order: int
    kind: str = field(compare=False)
    value: int = field(compare=False, default=0)


class FogImuEmulator:
    """Turns increments from ``source`` into frames on ``sink`` at ``rate_hz``."""

    def __init__(
        self,
        source: Source,
        sink: _Writable | None,
        *,
        rate_hz: float = DEFAULT_RATE_HZ,
        faults: ImuFaults | None = None,
        start_time_s: float = 0.0,
        first_sequence: int = 0,
        temperature_c: float = 25.0,
        temperature_drift_c_per_s: float = 0.0,
        status: int = STATUS_ALL_VALID,
        sink_factory: Callable[[], _Writable] | None = None,
        on_port_change: Callable[[_Writable | None], None] | None = None,
        outbox_limit_bytes: int = 1 << 20,
    ):
        if not callable(source):
            raise ValueError("source must be callable: source(n) -> (dtheta_rad, dv_mps)")
        if not (isinstance(rate_hz, (int, float)) and RATE_RANGE_HZ[0] <= rate_hz <= RATE_RANGE_HZ[1]):
            raise ValueError(
                f"rate_hz must be within {RATE_RANGE_HZ[0]:g}-{RATE_RANGE_HZ[1]:g} Hz, got {rate_hz!r}"
            )
        if not (isinstance(start_time_s, (int, float)) and math.isfinite(start_time_s) and start_time_s >= 0):
            raise ValueError(f"start_time_s must be finite and >= 0, got {start_time_s!r}")
        if not (isinstance(temperature_c, (int, float)) and -40.0 <= temperature_c <= 85.0):
            raise ValueError(f"temperature_c must be within -40..85 degC, got {temperature_c!r}")
        if not (0 <= int(status) <= 0xFF) or int(status) & 0x88:
            raise ValueError(f"status must be a byte with bits 3 and 7 clear, got {status!r}")
        if not isinstance(outbox_limit_bytes, int) or outbox_limit_bytes < FRAME_SIZE:
            raise ValueError(f"outbox_limit_bytes must be an integer >= 40, got {outbox_limit_bytes!r}")
        self.source = source
        self.sink = sink
        self.sink_factory = sink_factory
        self.on_port_change = on_port_change
        self.rate_hz = float(rate_hz)
        self.faults = faults if faults is not None else ImuFaults()
        self.start_time_s = float(start_time_s)
        self.temperature_c = float(temperature_c)
        self.temperature_drift_c_per_s = float(temperature_drift_c_per_s)
        self.status = int(status)
        self.outbox_limit_bytes = outbox_limit_bytes
        self.stats = EmulatorStats()
        self.port_open = sink is not None

        self._rng = np.random.default_rng(self.faults.seed)
        self._frame_index = 0  # last sampled frame (1-based; 0 = none yet)
        self._next_sequence = int(first_sequence) % 128
        self._outbox = bytearray()
        self._stall_depth = 0
        self._outage_depth = 0
        self._events = self._build_events()
        self._lock = threading.RLock()  # step() from run_realtime vs. tests poking close/reopen

    # ------------------------------------------------------------------ time
    def _index_at_or_after(self, time_s: float) -> int:
        """First frame index whose sample time is >= time_s."""
        return max(1, math.ceil((time_s - self.start_time_s) * self.rate_hz - 1e-6))

    def _index_until(self, time_s: float) -> int:
        """Last frame index whose sample time is <= time_s."""
        return math.floor((time_s - self.start_time_s) * self.rate_hz + 1e-6)

    def sample_index_until(self, time_s: float) -> int:
        """The last frame index (1-based) whose sample time is <= ``time_s``: what ``step(time_s)`` emits up to."""
        return self._index_until(time_s)

    def sample_time_s(self, frame_index) -> np.ndarray | float:
        return self.start_time_s + np.asarray(frame_index) / self.rate_hz

    def frame_time_s(self, frame_index: float) -> float:
        """``sample_time_s`` of one index as a float (the same IEEE sum and quotient, without numpy's
        scalar round trip: it runs per sensor batch)."""
        return float(self.start_time_s + float(frame_index) / self.rate_hz)

    @property
    def time_s(self) -> float:
        """Sample time of the last frame sampled."""
        return float(self.sample_time_s(self._frame_index))

    def next_port_cut_s(self, after_s: float) -> float:
        """The first time after ``after_s`` at which a reader should drain the line to see a port
        outage as a reader in real time does: the last frame before the port goes (closing the pty
        drops whatever is unread in it, as unplugging a device does), the moment it goes (the
        reader's next read fails), and the moment it comes back. inf: none pending."""
        for event in self._events:
            if event.kind == "port_close":
                candidates = (event.frame_index - 1, event.frame_index)
            elif event.kind == "port_reopen":
                candidates = (event.frame_index,)
            else:
                continue
            for index in candidates:
                t = float(self.sample_time_s(index))
                if t > after_s + 1e-9:
                    return t
        return math.inf

    @property
    def outbox_bytes(self) -> int:
        """Bytes waiting for the sink to take them (a full pty)."""
        return len(self._outbox)

    @property
    def sequence(self) -> int:
        """Sequence number the next numbered frame gets."""
        return self._next_sequence

    def _build_events(self) -> list[_Event]:
        f = self.faults
        events: list[_Event] = []
        for start_s, duration_s in f.stalls:
            events.append(_Event(self._index_at_or_after(start_s), 0, "stall_start"))
            events.append(_Event(self._index_at_or_after(start_s + duration_s), 1, "stall_end"))
        for start_s, duration_s in f.port_outages:
            events.append(_Event(self._index_at_or_after(start_s), 0, "port_close"))
            events.append(_Event(self._index_at_or_after(start_s + duration_s), 1, "port_reopen"))
        for time_s, n_bytes in f.garbage_bursts:
            events.append(_Event(self._index_at_or_after(time_s), 2, "garbage", n_bytes))
        events.sort()
        return events

    # ------------------------------------------------------------------ lockstep
    def step(self, until_s: float) -> int:
        """Emit all frames whose sample time is <= ``until_s``; returns frames sent."""
        with self._lock:
            last = self._index_until(until_s)
            sent_before = self.stats.frames_sent
            while self._frame_index < last:
                upto = last
                while self._events and self._events[0].frame_index <= self._frame_index + 1:
                    self._apply(self._events.pop(0))
                if self._events:
                    upto = min(upto, self._events[0].frame_index - 1)
                self._emit(upto - self._frame_index)
            self._flush_outbox()
            return self.stats.frames_sent - sent_before

    def flush(self) -> None:
        """Retry bytes the sink did not take yet (e.g. a full pty)."""
        with self._lock:
            self._flush_outbox()

    def _apply(self, event: _Event) -> None:
        # Depth counters, so overlapping or zero-length windows nest correctly.
        if event.kind == "stall_start":
            self._stall_depth += 1
        elif event.kind == "stall_end":
            self._stall_depth -= 1
        elif event.kind == "port_close":
            self._outage_depth += 1
            if self._outage_depth == 1:
                self.close_port()
        elif event.kind == "port_reopen":
            self._outage_depth -= 1
            if self._outage_depth == 0:
                self.reopen_port()
        elif event.kind == "garbage":
            garbage = self._rng.integers(0, 256, event.value, dtype=np.uint8).tobytes()
            self.stats.garbage_bytes += len(garbage)
            self._send(garbage, corrupt=False)

    def _emit(self, n: int) -> None:
        if n <= 0:
            return
        dtheta, dv = self.source(n)
        dtheta = np.asarray(dtheta, dtype=np.float64).reshape(n, 3)
        dv = np.asarray(dv, dtype=np.float64).reshape(n, 3)
        index = self._frame_index + 1 + np.arange(n)
        self._frame_index += n
        self.stats.frames_sampled += n
        stalled = self._stall_depth > 0
        if stalled and not self.faults.stall_sequence_advances:
            self.stats.frames_frozen += n  # frozen device: no numbers used
            return
        sequence = self._next_sequence + np.arange(n)
        self._next_sequence = int(self._next_sequence + n) % 128
        if stalled or not self.port_open:
            self.stats.frames_lost += n
            return
        t_s = self.sample_time_s(index)
        device_time_us = np.rint(t_s * 1e6).astype(np.int64)
        temperature = self.temperature_c + self.temperature_drift_c_per_s * t_s
        frames = encode_frames(dtheta, dv, sequence, device_time_us, self.status, temperature)
        self.stats.frames_sent += n
        self._send(frames, corrupt=True)

    # ------------------------------------------------------------------ bytes out
    def _send(self, data: bytes, corrupt: bool) -> None:
        if not self.port_open:
            return
        f = self.faults
        if corrupt and (f.ber > 0 or f.drop_byte_probability > 0):
            buf = np.frombuffer(data, np.uint8).copy()
            if f.ber > 0:
                n_bits = buf.size * 8
                n_err = int(self._rng.binomial(n_bits, f.ber))
                if n_err:
                    bits = self._rng.choice(n_bits, size=n_err, replace=False)
                    np.bitwise_xor.at(buf, bits // 8, (1 << (bits % 8)).astype(np.uint8))
                    self.stats.bit_errors += n_err
            if f.drop_byte_probability > 0:
                keep = self._rng.random(buf.size) >= f.drop_byte_probability
                self.stats.bytes_dropped += int(buf.size - keep.sum())
                buf = buf[keep]
            data = buf.tobytes()
        room = self.outbox_limit_bytes - len(self._outbox)
        if len(data) > room:
            self.stats.bytes_overflowed += len(data) - room
            data = data[:room]
        self._outbox += data
        self._flush_outbox()

    def _flush_outbox(self) -> None:
        if not self._outbox or not self.port_open or self.sink is None:
            return
        try:
            written = self.sink.write(bytes(self._outbox))
        except Exception:  # OSError, pyserial's SerialException: the sink died, bytes are lost
            self.stats.write_errors += 1
            self.stats.bytes_overflowed += len(self._outbox)
            self._outbox.clear()
            return
        written = len(self._outbox) if written is None else int(written)
        self.stats.bytes_written += written
        del self._outbox[:written]

    # ------------------------------------------------------------------ port control
    def close_port(self) -> None:
        """The port goes away: the sink is closed, unsent bytes and new frames are lost."""
        with self._lock:
            if not self.port_open:
                return
            self.port_open = False
            self.stats.port_closes += 1
            self.stats.bytes_overflowed += len(self._outbox)
            self._outbox.clear()
            close = getattr(self.sink, "close", None)
            if callable(close):
                try:
                    close()
                except Exception:
                    pass
            if self.sink_factory is not None:
                self.sink = None
            if self.on_port_change is not None:
                self.on_port_change(None)

    def reopen_port(self) -> None:
        """The port comes back: a new sink from ``sink_factory``, or ``sink.reopen()``."""
        with self._lock:
            if self.port_open:
                return
            if self.sink_factory is not None:
                self.sink = self.sink_factory()
            else:
                reopen = getattr(self.sink, "reopen", None)
                if callable(reopen):
                    reopen()
            self.port_open = self.sink is not None
            self.stats.port_reopens += 1
            if self.on_port_change is not None:
                self.on_port_change(self.sink)

    # ------------------------------------------------------------------ real time
    def run_realtime(
        self,
        stop_event: threading.Event,
        duration_s: float | None = None,
        clock: Clock | None = None,
        tick_s: float = 0.001,
    ) -> None:
        """Emit frames in real time (from a thread) until ``stop_event`` or ``duration_s``.

        Emulator time continues from ``time_s``: emulator time = time_s at start
        + wall time elapsed. Frames go out every ``tick_s``.
        """
        clock = clock if clock is not None else MonotonicClock()
        wall0 = clock.now()
        sim0 = self.time_s
        while not stop_event.is_set():
            elapsed = clock.now() - wall0
            if duration_s is not None and elapsed >= duration_s:
                self.step(sim0 + duration_s)
                break
            self.step(sim0 + elapsed)
            stop_event.wait(tick_s)


class LoopbackTcpSink:
    """A TCP server on 127.0.0.1 that the driver reaches as ``socket://127.0.0.1:PORT``.

    One client at a time; bytes written while nobody is connected are lost
    (nobody on the line). ``close``/``reopen`` take the server away and back
    on the same port, for the reconnect fault.
    """

    def __init__(self, port: int = 0):
        self._server: socket.socket | None = None
        self._client: socket.socket | None = None
        self.port = port
        self.bytes_unheard = 0  # written while no client was connected: lost, like an open line
        self._listen()

    def _listen(self) -> None:
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind(("127.0.0.1", self.port))
        server.listen(1)
        server.setblocking(False)
        self.port = server.getsockname()[1]
        self._server = server

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def _accept(self) -> None:
        if self._client is None and self._server is not None:
            try:
                client, _ = self._server.accept()
            except (BlockingIOError, OSError):
                return
            client.setblocking(False)
            client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._client = client

    def write(self, data: bytes) -> int:
        self._accept()
        if self._client is None:
            self.bytes_unheard += len(data)
            return len(data)
        try:
            return self._client.send(data)
        except BlockingIOError:
            return 0
        except OSError:  # peer went away
            self._drop_client()
            self.bytes_unheard += len(data)
            return len(data)

    def _drop_client(self) -> None:
        if self._client is not None:
            try:
                self._client.close()
            except OSError:
                pass
            self._client = None

    def close(self) -> None:
        self._drop_client()
        if self._server is not None:
            self._server.close()
            self._server = None

    def reopen(self) -> None:
        if self._server is None:
            self._listen()


def constant_source(
    dtheta_rad_per_sample=(0.0, 0.0, 0.0), dv_mps_per_sample=(0.0, 0.0, 0.0)
) -> Source:
    """A source that returns the same increments every sample (tests, benchmarks)."""
    dtheta = np.asarray(dtheta_rad_per_sample, np.float64).reshape(1, 3)
    dv = np.asarray(dv_mps_per_sample, np.float64).reshape(1, 3)

    def source(n: int):
        return np.repeat(dtheta, n, axis=0), np.repeat(dv, n, axis=0)

    return source


def earth_rate_gravity_source(rate_hz: float, latitude_rad: float = math.radians(30.0)) -> Source:
    """Static level IMU (x east, y north, z up): Earth rate and gravity reaction, per sample."""
    earth_rate_rad_s = earth.OMEGA_IE
    gravity_mps2 = earth.gravity(latitude_rad, 0.0)
    dt = 1.0 / rate_hz
    return constant_source(
        (0.0, earth_rate_rad_s * math.cos(latitude_rad) * dt, earth_rate_rad_s * math.sin(latitude_rad) * dt),
        (0.0, 0.0, gravity_mps2 * dt),
    )
