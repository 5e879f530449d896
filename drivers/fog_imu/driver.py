"""FOG IMU driver: any pyserial port or URL -> decoded ``ImuBlock``s.

The port is configuration: ``/dev/ttyUSB0``, a pty path such as ``/dev/pts/7``
(or a symlink to it), ``socket://127.0.0.1:PORT``, ``rfc2217://...``,
``loop://``. ``read_block`` never waits longer than ``read_timeout_s``; when
the port closes or errors the driver keeps returning (possibly empty) blocks
and reopens it with a capped exponential backoff, counting each successful
reopen in ``counters.reconnects``. Reconnection is attempted from
``read_block``, so the caller's read loop drives it.
"""
from __future__ import annotations

import math

import numpy as np
import serial

from drivers.fog_imu.codec import FrameDecoder, concat_samples, warm_up
from drivers.serial_fd import PortDescriptor, read_available
from drivers.interfaces import IMU_SAMPLE_DTYPE, Clock, ImuBlock, ImuCounters, MonotonicClock

DEFAULT_BAUDRATE = 921600
RATE_RANGE_HZ = (100.0, 1000.0)


class FogImu:
    """``drivers.interfaces.InertialSensor`` for the FOG IMU's 40-byte binary frames.

    Parameters
    ----------
    port: pyserial port name or URL (opened with ``serial.serial_for_url``).
    baudrate: line rate, default 921600.
    rate_hz: nominal output rate (100-1000 Hz); optional, used for sanity and reporting.
    read_timeout_s: longest ``read_block`` waits when nothing is buffered (0 = never wait).
    reconnect: reopen the port after it closes or errors.
    reconnect_min_s / reconnect_max_s: backoff between reopen attempts (doubling, capped);
        the cap bounds how long after the port comes back the driver notices it.
    max_read_bytes: bytes taken from the port per ``read_block`` at most, so one call stays short.
    clock: time source for timeouts and backoff (default wall clock).
    """

    def __init__(
        self,
        port: str,
        baudrate: int = DEFAULT_BAUDRATE,
        *,
        rate_hz: float | None = None,
        read_timeout_s: float = 0.005,
        reconnect: bool = True,
        reconnect_min_s: float = 0.05,
        reconnect_max_s: float = 0.5,
        max_read_bytes: int = 1 << 20,
        clock: Clock | None = None,
    ):
        if not isinstance(port, str) or not port:
            raise ValueError(f"port must be a non-empty port name or URL, got {port!r}")
        if not isinstance(baudrate, int) or isinstance(baudrate, bool) or baudrate <= 0:
            raise ValueError(f"baudrate must be a positive integer, got {baudrate!r}")
        if rate_hz is not None and not (
            isinstance(rate_hz, (int, float)) and RATE_RANGE_HZ[0] <= rate_hz <= RATE_RANGE_HZ[1]
        ):
            raise ValueError(
                f"rate_hz must be within {RATE_RANGE_HZ[0]:g}-{RATE_RANGE_HZ[1]:g} Hz, got {rate_hz!r}"
            )
        if not (isinstance(read_timeout_s, (int, float)) and 0.0 <= read_timeout_s <= 1.0):
            raise ValueError(f"read_timeout_s must be within 0-1 s, got {read_timeout_s!r}")
        if not (isinstance(reconnect_min_s, (int, float)) and 0.0 < reconnect_min_s <= 10.0):
            raise ValueError(f"reconnect_min_s must be within (0, 10] s, got {reconnect_min_s!r}")
        if not (
            isinstance(reconnect_max_s, (int, float)) and reconnect_min_s <= reconnect_max_s <= 60.0
        ):
            raise ValueError(
                f"reconnect_max_s must be within [reconnect_min_s, 60] s, got {reconnect_max_s!r}"
            )
        if not isinstance(max_read_bytes, int) or max_read_bytes < 64:
            raise ValueError(f"max_read_bytes must be an integer >= 64, got {max_read_bytes!r}")

        self.port_name = port
        self.baudrate = baudrate
        self.rate_hz = None if rate_hz is None else float(rate_hz)
        self.read_timeout_s = float(read_timeout_s)
        self.reconnect = reconnect
        self.reconnect_min_s = float(reconnect_min_s)
        self.reconnect_max_s = float(reconnect_max_s)
        self.max_read_bytes = max_read_bytes
        self.clock: Clock = clock if clock is not None else MonotonicClock()

        self.counters = ImuCounters()
        # raw bytes as read, for forensics logging: callback(data: bytes, clock_time_s: float)
        self.on_bytes: list = []
        self._decoder = FrameDecoder(self.counters)
        self._serial: serial.SerialBase | None = None
        self._wanted_open = False
        self._ever_opened = False
        self._backoff_s = self.reconnect_min_s
        self._next_attempt_s = -math.inf
        self._backlog = np.zeros(0, IMU_SAMPLE_DTYPE)  # decoded but beyond max_samples
        self._descriptor = PortDescriptor()
        self.last_error: str | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open the port; raises ``serial.SerialException`` if the first open fails."""
        self._wanted_open = True
        if self._serial is None:
            warm_up()  # before the port opens, so no frames wait for the compiler
            self._serial = self._open_port()
            self._ever_opened = True

    def close(self) -> None:
        self._wanted_open = False
        self._drop_port()

    def __enter__(self) -> "FogImu":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._serial is not None

    @property
    def port(self) -> serial.SerialBase | None:
        """The underlying pyserial object (``None`` while disconnected)."""
        return self._serial

    @property
    def decoder(self) -> FrameDecoder:
        return self._decoder

    # ------------------------------------------------------------------ reading
    def read_block(self, max_samples: int | None = None) -> ImuBlock:
        """Samples decoded from what the port holds now (waits at most ``read_timeout_s``).

        With ``max_samples`` the rest is kept for the next call. Never raises
        for a port that went away: it returns what it has and reconnects later.
        """
        if max_samples is not None and max_samples < 0:
            raise ValueError(f"max_samples must be >= 0, got {max_samples!r}")
        if not self._wanted_open:
            raise RuntimeError("FogImu.read_block called before open()")
        want = math.inf if max_samples is None else max_samples
        if self._backlog.size < want:
            if self._serial is None:
                self._try_reconnect()
            if self._serial is not None:
                data = self._read_available(wait=self._backlog.size == 0)
                if data:
                    for callback in self.on_bytes:
                        callback(data, self.clock.now())
                if data:
                    block = self._decoder.feed(data)
                    if len(block):
                        self._backlog = (
                            block.samples
                            if self._backlog.size == 0
                            else concat_samples([self._backlog, block.samples])
                        )
        if max_samples is None or self._backlog.size <= max_samples:
            out, self._backlog = self._backlog, np.zeros(0, IMU_SAMPLE_DTYPE)
        else:
            out, self._backlog = self._backlog[:max_samples], self._backlog[max_samples:]
        return ImuBlock(out)

    def _read_available(self, wait: bool) -> bytes:
        chunks: list[bytes] = []
        got = 0
        deadline = self.clock.now() + (self.read_timeout_s if wait else 0.0)
        try:
            fd = self._fd
            while got < self.max_read_bytes:
                if fd is not None:  # all the line holds now, up to the limit
                    got += read_available(fd, chunks, self.max_read_bytes - got)
                else:
                    chunk = self._serial.read(min(65536, self.max_read_bytes - got))
                    if chunk:
                        chunks.append(chunk)
                        got += len(chunk)
                        continue
                if chunks or self.clock.now() >= deadline:
                    break
                # Nothing yet: poll in short naps until the deadline.
                self.clock.sleep(min(0.0005, max(deadline - self.clock.now(), 0.0)))
        except (serial.SerialException, OSError, ValueError, TypeError, AttributeError) as exc:
            # Port closed under us (EOF/EIO on a pty, socket reset, USB unplugged).
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._drop_port()
            self._schedule_reconnect(immediate=True)
        return b"".join(chunks)

    # ------------------------------------------------------------------ reconnect
    def _open_port(self) -> serial.SerialBase:
        # timeout=0: reads return what is buffered at once; waiting is ours to bound.
        return serial.serial_for_url(self.port_name, baudrate=self.baudrate, timeout=0)

    @property
    def _fd(self) -> int | None:
        """The port's descriptor where it may be read directly (``drivers.serial_fd``), else None."""
        return self._descriptor.of(self._serial)

    def _drop_port(self) -> None:
        port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except Exception:  # closing a dead port may fail; it is gone either way
                pass

    def _schedule_reconnect(self, immediate: bool = False) -> None:
        now = self.clock.now()
        if immediate:
            self._backoff_s = self.reconnect_min_s
            self._next_attempt_s = now
        else:
            self._next_attempt_s = now + self._backoff_s
            self._backoff_s = min(self._backoff_s * 2.0, self.reconnect_max_s)

    def _try_reconnect(self) -> None:
        if not self.reconnect or self.clock.now() < self._next_attempt_s:
            return
        try:
            port = self._open_port()
        except (serial.SerialException, OSError, ValueError) as exc:
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._schedule_reconnect()
            return
        self._serial = port
        self._backoff_s = self.reconnect_min_s
        # A partial frame from before the outage can never be completed.
        self._decoder.drop_partial()
        if self._ever_opened:
            self.counters.reconnects += 1
        self._ever_opened = True
