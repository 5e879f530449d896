"""A pyserial POSIX port read straight from its descriptor, as the IMU and GPS drivers read their lines.

pyserial's ``read`` costs a ``select`` and its own bookkeeping per chunk (a pty hands out ~4 kB a read), about
as much again as the read itself. What this gives is the same as its ``read`` loop: ``os.read`` until the line
is empty (pyserial sets VMIN = VTIME = 0: an empty read returns at once), then one ``select``; a line that
selects readable but gives nothing is a port gone, an I/O error too, both raised as pyserial's
``SerialException`` with its words.
"""
from __future__ import annotations

import os
import select

import serial

try:
    import fcntl
    from serial.serialposix import Serial as _POSIX_SERIAL
except ImportError:  # not POSIX: pyserial's read only
    fcntl = None
    _POSIX_SERIAL = None


class PortDescriptor:
    """The descriptor of a port that may be read directly: pyserial's POSIX port (not a URL handler such as
    ``loop://``, not a test's stand-in) opened non-blocking, as pyserial opens them. Checked once a port."""

    def __init__(self):
        self._port: serial.SerialBase | None = None
        self._ok = False

    def of(self, port: serial.SerialBase | None) -> int | None:
        if port is None or type(port) is not _POSIX_SERIAL or port.fd is None:
            return None
        if self._port is not port:
            self._ok = bool(fcntl.fcntl(port.fd, fcntl.F_GETFL) & os.O_NONBLOCK)
            self._port = port
        return port.fd if self._ok else None


def read_available(fd: int, chunks: list, limit_bytes: int, chunk_bytes: int = 65536) -> int:
    """What the line holds now, at most ``limit_bytes``, appended to ``chunks`` (kept if a read then fails);
    returns the bytes read."""
    got = 0
    read = os.read
    while got < limit_bytes:
        try:
            chunk = read(fd, min(chunk_bytes, limit_bytes - got))
        except BlockingIOError:
            chunk = b""
        except OSError as exc:
            raise serial.SerialException(f"read failed: {exc}") from exc
        if chunk:
            chunks.append(chunk)
            got += len(chunk)
            continue
        ready, _, _ = select.select([fd], [], [], 0)
        if not ready:
            break
        try:
            chunk = read(fd, min(chunk_bytes, limit_bytes - got))
        except BlockingIOError:
            break  # readable, then taken by someone else: nothing now
        except OSError as exc:
            raise serial.SerialException(f"read failed: {exc}") from exc
        if not chunk:
            raise serial.SerialException("device reports readiness to read but returned no data "
                                         "(device disconnected or multiple access on port?)")
        chunks.append(chunk)
        got += len(chunk)
    return got
