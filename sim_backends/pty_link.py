"""Pseudo-terminal links: an emulator holds the master end, a driver opens the
slave path exactly as it would open ``/dev/ttyUSB0``.

Used by the IMU and GPS emulators (serial) and by the turntable's slcan
adapter emulation (CAN over a serial line), so separate processes can share
devices without kernel support.
"""
from __future__ import annotations

import errno
import os
import pty
import termios
import tty
from dataclasses import dataclass


@dataclass
class PtyLink:
    master_fd: int
    slave_path: str
    link_path: str | None = None
    _slave_fd: int = -1
    bytes_written: int = 0  # accepted by the pty since it opened (a lockstep reader waits for them all)

    def write(self, data: bytes) -> int:
        """Write all of ``data``; returns bytes written (0 if nobody reads and the buffer is full)."""
        view = memoryview(data)
        written = 0
        while written < len(view):
            try:
                n = os.write(self.master_fd, view[written:])
            except BlockingIOError:
                break
            except OSError as exc:  # EIO: slave side closed
                if exc.errno == errno.EIO:
                    break
                raise
            written += n
        self.bytes_written += written
        return written

    def read(self, max_bytes: int = 65536) -> bytes:
        try:
            return os.read(self.master_fd, max_bytes)
        except (BlockingIOError, OSError):
            return b""

    def close(self) -> None:
        for fd in (self.master_fd, self._slave_fd):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master_fd = self._slave_fd = -1
        if self.link_path and os.path.islink(self.link_path):
            os.unlink(self.link_path)


def open_pty(link_path: str | None = None, blocking: bool = False) -> PtyLink:
    """Open a raw pty pair. If ``link_path`` is given, symlink it to the slave.

    The slave fd is kept open by us too, so the master never sees EIO while a
    driver reconnects.
    """
    master_fd, slave_fd = pty.openpty()
    tty.setraw(slave_fd)
    attrs = termios.tcgetattr(slave_fd)
    attrs[3] &= ~termios.ECHO
    termios.tcsetattr(slave_fd, termios.TCSANOW, attrs)
    os.set_blocking(master_fd, blocking)
    slave_path = os.ttyname(slave_fd)
    if link_path:
        if os.path.islink(link_path) or os.path.exists(link_path):
            os.unlink(link_path)
        os.symlink(slave_path, link_path)
    return PtyLink(master_fd, slave_path, link_path, slave_fd)
