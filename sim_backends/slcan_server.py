"""The turntable emulator as an slcan (LAWICEL) USB-CAN adapter on a pty.

Another process opens the pty slave with python-can's own interface,
``can.Bus(interface="slcan", channel="/dev/pts/N", bitrate=1000000)``, exactly
as it would open a CANable on ``/dev/ttyACM0``; no kernel vcan is needed.

``SlcanPtyBus`` is a python-can bus whose far side is the serial line: frames
the emulator sends go out as ``tIIILDD..\\r`` lines once the host has opened
the channel (``O``), and ``t``/``T`` lines the host writes come back as
received frames. Commands answered (what python-can 4.6.1's ``slcan.py``
sends, plus the common LAWICEL queries):

  ``S0``-``S8`` bitrate, ``sxxyy`` BTR, ``O`` open, ``L`` listen-only open,
  ``C`` close, ``V`` version, ``v`` firmware version, ``N`` serial number,
  ``F`` status flags, ``Z0``/``Z1`` time stamps, ``M``/``m`` acceptance
  mask/code, ``Q`` auto-start, ``X``, ``U``, ``W`` accepted and ignored,
  ``t``/``T``/``r``/``R`` transmit (answered ``z``/``Z``), an empty line (OK).
  FD frames (``d``/``D``/``b``/``B``) and anything else get BELL: classic CAN.

OK is ``\\r``, error is BELL ``\\a``, as python-can expects. Output the host
does not read is buffered and, past ``max_backlog_bytes``, whole lines are
dropped (counted), never half a line.

Run standalone: ``python -m sim_backends.slcan_server --link /tmp/tt-can``.
"""
from __future__ import annotations

import argparse
import select
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import can

from sim_backends.pty_link import PtyLink, open_pty
from sim_backends.turntable_emulator import TurntableEmulator, warm_up_status_kernel

_OK = b"\r"
_BELL = b"\a"
_BITRATES = {"S0": 10_000, "S1": 20_000, "S2": 50_000, "S3": 100_000, "S4": 125_000,
             "S5": 250_000, "S6": 500_000, "S7": 750_000, "S8": 1_000_000}
_MAX_LINE = 64  # longest classic line is 27 characters (T + 8 id + dlc + 16 data + 4 stamp)


@dataclass
class SlcanCounters:
    lines: int = 0
    frames_in: int = 0
    frames_out: int = 0
    errors: int = 0  # malformed or unsupported lines (answered BELL)
    overflow_bytes: int = 0  # junk without a terminator, discarded
    frames_dropped_closed: int = 0  # emulator sent while the channel was closed
    frames_dropped_backlog: int = 0  # host not reading


class SlcanPtyBus(can.BusABC):
    """A python-can bus that is the adapter side of an slcan serial line."""

    def __init__(self, link: PtyLink, max_backlog_bytes: int = 65536, **kwargs: Any):
        self.link = link
        self.max_backlog_bytes = max_backlog_bytes
        self.counters = SlcanCounters()
        self.channel_open = False
        self.listen_only = False
        self.bitrate: int | None = None
        self.timestamps = False
        self._in = bytearray()
        self._out = bytearray()
        self._rx: deque[can.Message] = deque()
        self.channel_info = f"slcan adapter on {link.slave_path}"
        super().__init__(channel=link.slave_path, **kwargs)

    # python-can bus API
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.channel_open:
            self.counters.frames_dropped_closed += 1
            return
        if msg.is_extended_id:
            line = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
        else:
            line = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
        if not msg.is_remote_frame:
            line += bytes(msg.data).hex().upper()
        if self.timestamps:
            line += f"{int(time.monotonic() * 1000) % 60000:04X}"
        if len(self._out) > self.max_backlog_bytes:
            self.counters.frames_dropped_backlog += 1
            return
        self.counters.frames_out += 1
        self._queue_out(line.encode() + _OK)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._service()
        if not self._rx and timeout:
            select.select([self.link.master_fd], [], [], timeout)
            self._service()
        if self._rx:
            return self._rx.popleft(), False
        return None, False

    def shutdown(self) -> None:
        super().shutdown()
        self.link.close()

    # the serial line
    def _queue_out(self, data: bytes) -> None:
        self._out += data
        self._flush()

    def _flush(self) -> None:
        if self._out and self.link.master_fd >= 0:
            n = self.link.write(bytes(self._out))
            del self._out[:n]

    def _service(self) -> None:
        self._flush()
        for _ in range(1000):  # bounded: at most 64 KiB per call
            data = self.link.read(65536)
            if not data:
                break
            self._in += data
        while True:
            end = self._in.find(b"\r")
            if end < 0:
                if len(self._in) > _MAX_LINE:
                    self.counters.overflow_bytes += len(self._in)
                    self._in.clear()
                break
            line = bytes(self._in[:end]).strip(b"\n")
            del self._in[: end + 1]
            self.counters.lines += 1
            self._queue_out(self._answer(line))

    def _answer(self, raw: bytes) -> bytes:
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            self.counters.errors += 1
            return _BELL
        if not line:
            return _OK
        cmd = line[0]
        try:
            if cmd in "tTrR":
                return self._frame_line(line)
            if cmd == "S" and line in _BITRATES:
                if self.channel_open:
                    raise ValueError("bitrate while open")
                self.bitrate = _BITRATES[line]
                return _OK
            if cmd == "s" and len(line) == 5:
                int(line[1:], 16)
                return _OK
            if line in ("O", "L"):
                self.channel_open, self.listen_only = True, line == "L"
                return _OK
            if line == "C":
                self.channel_open = False
                return _OK
            if line == "V":
                return b"V1013\r"  # hardware 10, software 13
            if line == "v":
                return b"v0113\r"
            if line == "N":
                return b"NTT92\r"
            if line == "F":
                return b"F00\r"
            if line in ("Z0", "Z1"):
                self.timestamps = line == "Z1"
                return _OK
            if cmd in "MmQXUW":
                return _OK
        except ValueError:
            pass
        self.counters.errors += 1
        return _BELL

    def _frame_line(self, line: str) -> bytes:
        extended = line[0] in "TR"
        remote = line[0] in "rR"
        id_len = 8 if extended else 3
        if not self.channel_open or self.listen_only:
            raise ValueError("channel closed")
        arbitration_id = int(line[1 : 1 + id_len], 16)
        dlc = int(line[1 + id_len])
        if dlc > 8 or arbitration_id > (0x1FFFFFFF if extended else 0x7FF):
            raise ValueError("bad id or dlc")
        data = b""
        if not remote:
            hex_data = line[2 + id_len : 2 + id_len + 2 * dlc]
            if len(hex_data) != 2 * dlc:
                raise ValueError("short data")
            data = bytes.fromhex(hex_data)
        self._rx.append(
            can.Message(timestamp=time.time(), arbitration_id=arbitration_id, is_extended_id=extended,
                        is_remote_frame=remote, dlc=dlc, data=data)
        )
        self.counters.frames_in += 1
        return b"Z\r" if extended else b"z\r"


class SlcanServer:
    """A turntable emulator behind an slcan adapter on a pty, run in a thread."""

    def __init__(self, link_path: str | None = None, **emulator_kwargs: Any):
        warm_up_status_kernel()  # before the link exists: a host that opens it finds a responsive table
        self.link = open_pty(link_path)
        self.bus = SlcanPtyBus(self.link)
        self.emulator = TurntableEmulator(self.bus, **emulator_kwargs)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def path(self) -> str:
        """What a host opens: the symlink if one was asked for, else the pty slave."""
        return self.link.link_path or self.link.slave_path

    def start(self) -> "SlcanServer":
        self._thread = threading.Thread(target=self.emulator.run_realtime, args=(self._stop,),
                                        name="slcan-turntable", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.bus.shutdown()

    def __enter__(self) -> "SlcanServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="920E turntable emulator as an slcan adapter on a pty")
    parser.add_argument("--link", help="create this symlink to the pty slave")
    parser.add_argument("--duration", type=float, default=None, help="seconds to run (default: until SIGINT/SIGTERM)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    server = SlcanServer(args.link, seed=args.seed)
    print(f"slcan turntable on {server.link.slave_path}" + (f" (link {args.link})" if args.link else ""), flush=True)
    server.start()
    try:
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            stop.wait(0.05)
    finally:
        server.stop()
        print(f"slcan turntable stopped: {server.emulator.counters} {server.bus.counters}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
