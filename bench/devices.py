"""`bench devices emulate|check`: the three device emulators as one real-time
process, and a quick check that configured devices are alive.

``emulate`` runs a ``VirtualWorld`` (truth, IMU error model, turntable, IMU
and GPS emulators) against the wall clock. The turntable sits behind an slcan
adapter on its own pty, the IMU and GPS on pty pairs; symlinks at fixed paths
point at the three pty slaves, so another process opens them exactly as it
would open ``/dev/ttyACM0`` or ``/dev/ttyUSB0``.

``check`` opens the configured devices read-only (no commands, no heartbeat:
checking must never move the table or arm its watchdog), listens for a
bounded time and prints one status line per device.
"""
from __future__ import annotations

import argparse
import fcntl
import json
import math
import os
import re
import select
import signal
import struct
import sys
import termios
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bench import realtime
from bench.device_config import (
    IMU_RATE_RANGE_HZ,
    DeviceConfig,
    DeviceConfigError,
    load_device_config_file,
)
from bench.units import UnitError, parse_duration_s

DEFAULT_LINK_DIR = Path("/tmp/rsins-bench")  # fixed, so the shipped devices-emulated.toml points at it
DEFAULT_LINKS = {"turntable": DEFAULT_LINK_DIR / "turntable-can",
                 "imu": DEFAULT_LINK_DIR / "imu",
                 "gps": DEFAULT_LINK_DIR / "gps"}
EXAMPLE_CONFIG = Path(__file__).with_name("campaigns") / "devices-emulated.toml"
DEFAULT_IMU_SPEC = "harbin-fog"
DEFAULT_IMU_RATE_HZ = 200.0
CAN_BITRATE = 1_000_000

TICK_S = 0.002  # real-time runner period; the CAN link wakes it at once when the host writes
STALE_AFTER_S = 2.0  # a serial queue nobody has read from for this long is flushed (see _StaleQueueFlusher)

# check: bounded waits (s)
LISTEN_S = 1.0  # at least this long, to measure rates
TABLE_TIMEOUT_S = 2.0  # TT_State comes at 10 Hz
IMU_TIMEOUT_S = 2.0
GPS_TIMEOUT_S = 3.5  # 1 Hz receivers; the first epoch completes when the second begins
RATE_TOLERANCE = 0.05  # measured IMU rate vs configured


# --------------------------------------------------------------------------- argument types
def _duration(text: str) -> float:
    try:
        return parse_duration_s(text)
    except UnitError as exc:
        raise argparse.ArgumentTypeError(f"duration: {exc}") from None


def _gps_rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"gps-rate: expected a number of Hz, got {text!r}") from None
    if not 1.0 <= value <= 10.0:
        raise argparse.ArgumentTypeError(f"gps-rate: must be within 1-10 Hz, got {text}")
    return value


def _realtime_priority(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"realtime-priority: expected an integer, got {text!r}") from None
    if not 0 <= value <= realtime.MAX_PRIORITY:
        raise argparse.ArgumentTypeError(f"realtime-priority: must be 0-{realtime.MAX_PRIORITY}, got {text}")
    return value


def _imu_rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"imu-rate: expected a number of Hz, got {text!r}") from None
    if not IMU_RATE_RANGE_HZ[0] <= value <= IMU_RATE_RANGE_HZ[1]:
        raise argparse.ArgumentTypeError(
            f"imu-rate: must be within {IMU_RATE_RANGE_HZ[0]:g}-{IMU_RATE_RANGE_HZ[1]:g} Hz, got {text}")
    return value


# =========================================================================== faults
@dataclass(order=True)
class TableAction:
    """A turntable fault injected at a simulated time."""

    time_s: float
    order: int
    description: str = field(compare=False)
    apply: Callable[[Any], None] = field(compare=False)  # apply(TurntableEmulator)


@dataclass
class EmulatorFaults:
    imu: Any = None  # sim_backends.fog_imu_emulator.ImuFaults
    gps: Any = None  # sim_backends.gps_emulator.GpsFaults
    table_settings: dict[str, float] = field(default_factory=dict)  # emulator attributes set at start
    table_actions: list[TableAction] = field(default_factory=list)
    summary: list[str] = field(default_factory=list)  # "imu.ber=1e-06", ... for the banner


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _probability(key: str, value: Any) -> float:
    if not _is_number(value) or not 0.0 <= value <= 1.0:
        raise ValueError(f"faults: {key}: expected a probability 0..1, got {value!r}")
    return float(value)


def _boolean(key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"faults: {key}: expected true or false, got {value!r}")
    return value


def _count(key: str, value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ValueError(f"faults: {key}: expected an integer >= 0, got {value!r}")
    return value


def _rows(key: str, value: Any, shape: str, width: int) -> list[list[Any]]:
    """A list of rows; one bare row is accepted as a list of one (handy inline)."""
    if not isinstance(value, list):
        raise ValueError(f"faults: {key}: expected {shape}, got {value!r}")
    if value and not isinstance(value[0], list):
        value = [value]
    for row in value:
        if not isinstance(row, list) or len(row) != width:
            raise ValueError(f"faults: {key}: expected {shape}, got {row!r}")
    return value


def _windows(key: str, value: Any) -> tuple[tuple[float, float], ...]:
    shape = "[[start_s, duration_s], ...]"
    rows = _rows(key, value, shape, 2)
    for row in rows:
        if not all(_is_number(x) and x >= 0 for x in row):
            raise ValueError(f"faults: {key}: expected {shape} with times >= 0, got {row!r}")
    return tuple((float(a), float(b)) for a, b in rows)


def _times(key: str, value: Any) -> tuple[float, ...]:
    values = value if isinstance(value, list) else [value]
    if not all(_is_number(x) and x >= 0 for x in values):
        raise ValueError(f"faults: {key}: expected a time in s or a list of them, got {value!r}")
    return tuple(float(x) for x in values)


def _bursts(key: str, value: Any) -> tuple[tuple[float, int], ...]:
    shape = "[[time_s, n_bytes], ...]"
    rows = _rows(key, value, shape, 2)
    for t, n in rows:
        if not (_is_number(t) and t >= 0 and isinstance(n, int) and not isinstance(n, bool) and n > 0):
            raise ValueError(f"faults: {key}: expected {shape}, got {[t, n]!r}")
    return tuple((float(t), int(n)) for t, n in rows)


_IMU_KEYS = {
    "ber": _probability,
    "drop_byte_probability": _probability,
    "stalls": _windows,
    "stall_sequence_advances": _boolean,
    "garbage_bursts": _bursts,
    "port_outages": _windows,
    "seed": _count,
}
_GPS_KEYS = {
    "outages": _windows,
    "outage_silent": _boolean,
    "bad_checksum_probability": _probability,
    "garbage_probability": _probability,
    "garbage_max_bytes": _count,
}
_TABLE_KEYS = ("tx_drop_probability", "rx_drop_probability", "bus_off", "interlock_open", "overspeed",
               "encoder_glitch", "amplifier_fault", "drop_tx", "drop_rx", "delay_tx")


def _table_message(key: str, name: Any) -> str:
    from drivers.turntable_920e.driver import load_dbc

    names = [m.name for m in load_dbc().messages]
    if name not in names:
        raise ValueError(f"faults: {key}: unknown CAN message {name!r} (one of {', '.join(names)})")
    return name


def _table_faults(section: dict, out: EmulatorFaults) -> None:
    actions: list[tuple[float, str, Callable]] = []
    for key, value in section.items():
        full = f"turntable.{key}"
        if key in ("tx_drop_probability", "rx_drop_probability"):
            out.table_settings[key] = _probability(full, value)
        elif key == "bus_off":
            for start, duration in _windows(full, value):
                actions.append((start, f"turntable bus-off for {duration:g} s",
                                lambda emu, d=duration: emu.inject_bus_off(d)))
        elif key == "interlock_open":
            for start, duration in _windows(full, value):
                actions.append((start, "turntable interlock opened", lambda emu: emu.set_interlock(True)))
                actions.append((start + duration, "turntable interlock closed", lambda emu: emu.set_interlock(False)))
        elif key == "overspeed":
            for t in _times(full, value):
                actions.append((t, "turntable drive runs away (overspeed)", lambda emu: emu.inject_overspeed()))
        elif key == "encoder_glitch":
            for t in _times(full, value):
                actions.append((t, "turntable encoder glitch", lambda emu: emu.inject_encoder_glitch()))
        elif key == "amplifier_fault":
            for t in _times(full, value):
                actions.append((t, "turntable amplifier fault", lambda emu: emu.inject_amplifier_fault()))
        elif key in ("drop_tx", "drop_rx"):
            shape = "[[time_s, message, count], ...]"
            for t, name, n in _rows(full, value, shape, 3):
                if not (_is_number(t) and t >= 0):
                    raise ValueError(f"faults: {full}: expected {shape} with time >= 0, got {[t, name, n]!r}")
                name, n = _table_message(full, name), _count(full, n)
                verb = "sends" if key == "drop_tx" else "receives"
                method = "drop_tx" if key == "drop_tx" else "drop_rx"
                actions.append((float(t), f"turntable drops the next {n} {name} it {verb}",
                                lambda emu, m=method, nm=name, c=n: getattr(emu, m)(nm, c)))
        elif key == "delay_tx":
            shape = "[[time_s, message, delay_s, count], ...]"
            for t, name, delay, n in _rows(full, value, shape, 4):
                if not (_is_number(t) and t >= 0 and _is_number(delay) and delay >= 0):
                    raise ValueError(f"faults: {full}: expected {shape}, got {[t, name, delay, n]!r}")
                name, n = _table_message(full, name), _count(full, n)
                actions.append((float(t), f"turntable delays the next {n} {name} by {delay:g} s",
                                lambda emu, nm=name, d=float(delay), c=n: emu.delay_tx(nm, d, c)))
        else:
            raise ValueError(f"faults: {full}: unknown key (known: {', '.join('turntable.' + k for k in _TABLE_KEYS)})")
        out.summary.append(f"{full}={json.dumps(value)}")
    out.table_actions = sorted(TableAction(t, i, what, fn) for i, (t, what, fn) in enumerate(actions))


def build_faults(doc: dict, default_seed: int = 0) -> EmulatorFaults:
    """``{"imu": {...}, "gps": {...}, "turntable": {...}}`` -> validated faults."""
    from sim_backends.fog_imu_emulator import ImuFaults
    from sim_backends.gps_emulator import GpsFaults

    if set(doc) == {"faults"} and isinstance(doc["faults"], dict):  # a [faults] table, as in a campaign file
        doc = doc["faults"]
    out = EmulatorFaults()
    for device, section in doc.items():
        if device not in ("imu", "gps", "turntable"):
            raise ValueError(f"faults: {device}: unknown key (known: imu, gps, turntable)")
        if not isinstance(section, dict):
            raise ValueError(f"faults: {device}: expected a table of key = value")
        if device == "turntable":
            _table_faults(section, out)
            continue
        schema = _IMU_KEYS if device == "imu" else _GPS_KEYS
        kwargs = {}
        for key, value in section.items():
            if key not in schema:
                known = ", ".join(f"{device}.{k}" for k in schema)
                raise ValueError(f"faults: {device}.{key}: unknown key (known: {known})")
            kwargs[key] = schema[key](f"{device}.{key}", value)
            out.summary.append(f"{device}.{key}={json.dumps(value)}")
        try:
            if device == "imu":
                kwargs.setdefault("seed", default_seed)
                out.imu = ImuFaults(**kwargs)
            else:
                out.gps = GpsFaults(**kwargs)
        except ValueError as exc:  # the emulators' own range checks name the field: "ber must be ..."
            message = str(exc)
            for key in kwargs:
                if message.startswith(key + " "):
                    message = f"{key}: {message[len(key) + 1:]}"
            raise ValueError(f"faults: {device}.{message}") from None
    return out


def _split_top_level(text: str) -> list[str]:
    """Split on commas outside brackets and quotes: 'a=[1,2],b=3' -> ['a=[1,2]', 'b=3']."""
    parts, depth, quote, current = [], 0, "", []
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(current))
            current = []
            continue
        current.append(ch)
    parts.append("".join(current))
    return [p.strip() for p in parts if p.strip()]


_BARE_WORD = re.compile(r"(?<![\w.\"'+-])([A-Za-z_][A-Za-z0-9_]*)(?![\w\"'])")
_TOML_WORDS = {"true", "false", "inf", "nan"}


def _inline_value(key: str, text: str) -> Any:
    """A TOML value; bare words (message names such as TT_Status) need no quotes on the command line."""
    quoted = _BARE_WORD.sub(lambda m: m.group(1) if m.group(1) in _TOML_WORDS else f'"{m.group(1)}"', text)
    for candidate in (text, quoted):
        try:
            return tomllib.loads(f"v = {candidate}")["v"]
        except tomllib.TOMLDecodeError:
            continue
    raise ValueError(f"faults: {key}: cannot read value {text!r} (use TOML syntax, e.g. [[5, 1]])")


def parse_faults(spec: str | None, default_seed: int = 0) -> EmulatorFaults:
    """``--faults``: a TOML file (``[imu]``, ``[gps]``, ``[turntable]`` tables) or inline
    ``device.key=value,...`` with TOML values, e.g. ``imu.ber=1e-6,turntable.bus_off=[3,0.5]``."""
    if not spec:
        return EmulatorFaults()
    path = Path(spec)
    if spec.endswith(".toml") or path.is_file():
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise ValueError(f"faults: cannot read {spec}: {exc.strerror or exc}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"faults: {spec} is not valid TOML: {exc}") from None
        return build_faults(doc, default_seed)
    doc: dict[str, dict[str, Any]] = {}
    for item in _split_top_level(spec):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not value.strip():
            raise ValueError(f"faults: {key or item}: expected device.key=value")
        device, dot, name = key.partition(".")
        if not dot or not name:
            raise ValueError(f"faults: {key}: unknown key (write imu.KEY, gps.KEY or turntable.KEY)")
        doc.setdefault(device, {})[name] = _inline_value(key, value.strip())
    return build_faults(doc, default_seed)


# =========================================================================== emulate
class _StaleQueueFlusher:
    """Flushes a pty's input queue that nobody has read for ``STALE_AFTER_S``.

    A real serial line nobody listens to loses its bytes (the FIFO overruns);
    a pty keeps them, so a driver connecting minutes later would first read
    minutes-old frames and fixes. Any fall of the queued byte count means a
    reader took bytes, so an active reader (even a slow one) is never flushed.
    """

    def __init__(self, get_link: Callable[[], Any]):
        self.get_link = get_link
        self.flushes = 0
        self._last_level = 0
        self._last_read_s = time.monotonic()

    def check(self, now_s: float) -> None:
        link = self.get_link()
        fd = getattr(link, "_slave_fd", -1)
        if fd is None or fd < 0:
            return
        try:
            level = struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
        except OSError:
            return
        if level < self._last_level or level == 0:
            self._last_read_s = now_s
        elif now_s - self._last_read_s > STALE_AFTER_S:
            termios.tcflush(fd, termios.TCIFLUSH)
            self.flushes += 1
            self._last_read_s, level = now_s, 0
        self._last_level = level


class RealTimeRunner:
    """Steps a VirtualWorld against the wall clock: simulated time = start + wall time elapsed.

    Turntable faults are injected at their simulated times (the world is first
    stepped to that instant). Between steps it sleeps in ``select`` on
    ``wake_fds`` so a command on the CAN link is answered at once, not a tick later.
    """

    def __init__(self, world, table_actions=(), wake_fds=(), flushers=(), tick_s: float = TICK_S,
                 log: Callable[[str], None] | None = None):
        self.world = world
        self.actions = list(table_actions)
        self.wake_fds = list(wake_fds)
        self.flushers = list(flushers)
        self.tick_s = tick_s
        self.log = log or (lambda line: None)
        self.elapsed_s = 0.0

    def _advance(self, until_s: float) -> None:
        while self.actions and self.actions[0].time_s <= until_s:
            action = self.actions.pop(0)
            self.world.step(action.time_s)
            action.apply(self.world.turntable)
            self.log(f"fault at {action.time_s:.3f} s: {action.description}")
        self.world.step(until_s)

    def run(self, stop: threading.Event, duration_s: float | None = None) -> float:
        """Run until ``stop`` is set or ``duration_s`` of wall time passed; returns the wall time run."""
        wall0 = time.monotonic()
        sim0 = self.world.time_s
        next_flush_check_s = wall0
        while not stop.is_set():
            now = time.monotonic()
            self.elapsed_s = now - wall0
            if duration_s is not None and self.elapsed_s >= duration_s:
                self.elapsed_s = duration_s
                self._advance(sim0 + duration_s)
                break
            self._advance(sim0 + self.elapsed_s)
            if now >= next_flush_check_s:
                for flusher in self.flushers:
                    flusher.check(now)
                next_flush_check_s = now + 0.1
            fds = [fd for fd in self.wake_fds if fd >= 0]
            if fds:
                select.select(fds, [], [], self.tick_s)
            else:
                stop.wait(self.tick_s)
        return self.elapsed_s


def _check_link_path(what: str, path: Path) -> None:
    if not path.parent.is_dir():
        raise ValueError(f"{what}: directory {path.parent} does not exist")
    if os.path.lexists(path) and not path.is_symlink():
        raise ValueError(f"{what}: {path} exists and is not a symlink; not replacing it")


def _link_paths(args, config: DeviceConfig | None) -> dict[str, Path]:
    """CLI paths, else the config's ports (when they are plain paths), else the defaults."""
    from_config: dict[str, str | None] = {"turntable": None, "imu": None, "gps": None}
    if config is not None:
        table = config.turntable
        if table is not None and table.interface == "slcan" and isinstance(table.channel, str):
            from_config["turntable"] = table.channel
        for name, section in (("imu", config.imu), ("gps", config.gps)):
            if section is not None and "://" not in section.port:
                from_config[name] = section.port
    given = {"turntable": args.can_link, "imu": args.imu_link, "gps": args.gps_link}
    paths: dict[str, Path] = {}
    for name in ("turntable", "imu", "gps"):
        chosen = given[name] or from_config[name]
        paths[name] = DEFAULT_LINKS[name] if chosen is None else Path(chosen).expanduser().absolute()
        if paths[name].parent == DEFAULT_LINK_DIR:  # ours to create (the shipped config points there too)
            DEFAULT_LINK_DIR.mkdir(parents=True, exist_ok=True)
    flag = {"turntable": "can-link", "imu": "imu-link", "gps": "gps-link"}
    for name, path in paths.items():
        _check_link_path(flag[name], path)
    if len(set(paths.values())) != 3:
        raise ValueError("can-link, imu-link, gps-link: the three link paths must differ")
    return paths


def cmd_emulate(args) -> int:
    # Validate everything before creating a single pty.
    config = load_device_config_file(args.config) if args.config else None
    faults = parse_faults(args.faults, default_seed=args.seed)
    imu_rate_hz = args.imu_rate
    if imu_rate_hz is None:
        imu_rate_hz = (config.imu.rate_hz if config and config.imu and config.imu.rate_hz else DEFAULT_IMU_RATE_HZ)
    links = _link_paths(args, config)

    from sim_backends.imu_errors import load_imu_spec
    from sim_backends.pty_link import open_pty
    from sim_backends.slcan_server import SlcanPtyBus
    from sim_backends.turntable_emulator import warm_up_status_kernel
    from sim_backends.world import VirtualWorld, WorldConfig

    imu_spec = load_imu_spec(args.imu)
    for path in links.values():
        if path.is_symlink():
            print(f"bench devices emulate: replacing existing link {path} -> {os.readlink(path)}", file=sys.stderr)

    stop = threading.Event()
    stop_reason = ["duration"]

    def on_signal(signum, _frame):
        stop_reason[0] = signal.Signals(signum).name
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    can_bus = world = rt_session = None
    try:
        warm_up_status_kernel()  # before the links exist: a host that opens one finds a responsive table
        can_bus = SlcanPtyBus(open_pty(str(links["turntable"])))
        world = VirtualWorld(
            WorldConfig(imu=imu_spec, imu_rate_hz=imu_rate_hz, seed=args.seed, gps_rate_hz=args.gps_rate,
                        imu_link=str(links["imu"]), gps_link=str(links["gps"]),
                        imu_faults=faults.imu, gps_faults=faults.gps),
            table_bus=can_bus,
        )
        for key, value in faults.table_settings.items():
            setattr(world.turntable, key, value)
        world.step(1.0 / imu_rate_hz)  # warm up (JIT, first frames) before announcing the links

        gps_rate_hz = world.cfg.gps_rate_hz
        print(f"bench devices emulate: turntable, IMU ({imu_spec.name}, {imu_rate_hz:g} Hz) and GPS "
              f"({gps_rate_hz:g} Hz) emulators in real time, seed {args.seed}"
              + (f", for {args.duration:g} s" if args.duration else "") + "; Ctrl-C or SIGTERM stops")
        print(f"turntable: {links['turntable']} -> {can_bus.link.slave_path} "
              f"(slcan adapter, CAN {CAN_BITRATE // 1000} kbit/s)")
        print(f"imu: {links['imu']} -> {world.imu_link.slave_path} (921600 baud, 40-byte frames at {imu_rate_hz:g} Hz)")
        print(f"gps: {links['gps']} -> {world.gps_link.slave_path} (NMEA 0183 at {gps_rate_hz:g} Hz, any baud)")
        if faults.summary:
            print("faults: " + ", ".join(faults.summary))
        print("use them:")
        print(f"  python -m can.viewer -i slcan -c {links['turntable']} -b {CAN_BITRATE}")
        print(f"  python -m can.logger -i slcan -c {links['turntable']} -b {CAN_BITRATE}")
        print(f"  minicom -D {links['gps']} -b 115200")
        if links == DEFAULT_LINKS:
            print(f"  bench devices check --config {EXAMPLE_CONFIG}")
        else:
            print("  bench devices check --config FILE   # with [devices.*] ports set to the paths above")
        sys.stdout.flush()

        def log(line: str) -> None:
            print(f"bench devices emulate: {line}", file=sys.stderr, flush=True)

        flushers = [_StaleQueueFlusher(lambda: world.imu_link),  # a port outage replaces the pty
                    _StaleQueueFlusher(lambda: world.gps_link),
                    _StaleQueueFlusher(lambda: can_bus.link)]
        runner = RealTimeRunner(world, faults.table_actions, wake_fds=[can_bus.link.master_fd],
                                flushers=flushers, log=log)
        if args.realtime_priority:
            # devices keep their own time on hardware; an emulator that a busy host delays would not
            rt_session = realtime.enter(args.realtime_priority, lock_memory=False)
            log(rt_session.describe())
        ran_s = runner.run(stop, args.duration)
        tt = world.turntable.counters
        print(f"bench devices emulate: stopped ({stop_reason[0]}) after {ran_s:.1f} s: "
              f"imu {world.imu.stats.frames_sent} frames, gps {world.gps.counters.epochs} epochs, "
              f"turntable {tt.tx_frames} frames sent, {tt.commands_accepted} commands accepted, "
              f"{tt.commands_rejected} rejected; links removed", flush=True)
        return 0
    finally:
        if rt_session is not None:
            rt_session.leave()
        if world is not None:
            world.close()  # closes the IMU's current pty (earlier ones closed at their outage)
        if can_bus is not None:
            can_bus.shutdown()  # closes its pty and removes the link
        for path in links.values():  # whatever failed above, leave no link behind
            if path.is_symlink():
                path.unlink()
        for signum, handler in previous.items():
            signal.signal(signum, handler)


# =========================================================================== check
@dataclass
class ProbeResult:
    device: str
    ok: bool
    line: str
    details: dict[str, Any] = field(default_factory=dict)


def _fmt_deg(x_rad: float) -> str:
    return f"{math.degrees(x_rad):.4f}°"


class _TableProbe:
    name = "turntable"

    def __init__(self, cfg):
        self.cfg = cfg
        self.driver = None
        self.records: list = []

    def open(self) -> None:
        from drivers.turntable_920e.driver import Turntable920E

        # Listen only: no heartbeat, no command (a check must not arm the table's watchdog or move it).
        self.driver = Turntable920E.from_config(self.cfg.driver_options(), heartbeat="off")

    def poll(self) -> None:
        self.records += self.driver.poll()

    def ready(self) -> bool:
        return self.driver.counters.state_frames > 0 and len(self.records) > 1

    def result(self, listened_s: float) -> ProbeResult:
        d = self.driver
        where = self.cfg.describe()
        if d.counters.state_frames == 0:
            heard = f" (heard {d.counters.frames} other frames)" if d.counters.frames else ""
            return ProbeResult(self.name, False, f"{self.name}: no TT_State from {where} within {listened_s:.1f} s{heard}")
        st = d.status()
        if st is None or len(self.records) < 2:
            return ProbeResult(self.name, False, f"{self.name}: no TT_Status from {where} within {listened_s:.1f} s")
        span_s = self.records[-1].time_s - self.records[0].time_s
        status_rate_hz = (len(self.records) - 1) / span_s if span_s > 0 else float("nan")
        faults = "none" if not st.faults else str(st.faults).split(".", 1)[-1]
        line = (f"{self.name}: mode {st.mode.name}, angle {_fmt_deg(st.angle_rad)}, rate "
                f"{math.degrees(st.rate_rad_s):.4f} °/s, in position {'yes' if st.in_position else 'no'}, "
                f"faults {faults}, status {status_rate_hz:.0f} Hz ({where})")
        return ProbeResult(self.name, True, line, {
            "mode": st.mode.name, "angle_deg": math.degrees(st.angle_rad), "rate_dps": math.degrees(st.rate_rad_s),
            "in_position": st.in_position, "faults": faults, "status_rate_hz": status_rate_hz,
            "frames": d.counters.frames})

    def close(self) -> None:
        if self.driver is not None:
            self.driver.close()


class _ImuProbe:
    name = "imu"

    def __init__(self, cfg):
        self.cfg = cfg
        self.imu = None
        self.frames = 0
        self.device_times_s: list = []  # arrays of device time stamps, for the rate

    def open(self) -> None:
        from drivers.fog_imu.driver import FogImu

        self.imu = FogImu(self.cfg.port, self.cfg.baudrate, read_timeout_s=0.0, reconnect=False)
        self.imu.open()

    def poll(self) -> None:
        block = self.imu.read_block()
        if len(block):
            self.device_times_s.append(block.device_time_s.copy())
            self.frames += len(block)

    def ready(self) -> bool:
        return self.frames > 10

    def result(self, listened_s: float) -> ProbeResult:
        c = self.imu.counters
        if self.frames == 0:
            junk = f" ({c.discarded_bytes} bytes without a valid frame, {c.crc_errors} CRC errors)" if c.discarded_bytes else ""
            return ProbeResult(self.name, False,
                               f"{self.name}: no frames from {self.cfg.port} within {listened_s:.1f} s{junk}")
        # The median device-time step: immune to host jitter, to a backlog read in one burst and to lost frames.
        steps_s = np.diff(np.concatenate(self.device_times_s))
        steps_s = steps_s[steps_s > 0]
        rate_hz = 1.0 / float(np.median(steps_s)) if steps_s.size else float("nan")
        counters = (f"{self.frames} frames, CRC errors {c.crc_errors}, resyncs {c.resyncs}, "
                    f"sequence gaps {c.sequence_gaps}, discarded bytes {c.discarded_bytes}")
        details = {"rate_hz": rate_hz, "frames": self.frames, "crc_errors": c.crc_errors, "resyncs": c.resyncs,
                   "sequence_gaps": c.sequence_gaps, "discarded_bytes": c.discarded_bytes,
                   "configured_rate_hz": self.cfg.rate_hz}
        expected = self.cfg.rate_hz
        if expected and not abs(rate_hz - expected) <= RATE_TOLERANCE * expected:
            return ProbeResult(self.name, False, f"{self.name}: rate {rate_hz:.1f} Hz, configured {expected:g} Hz "
                                                 f"({counters}; {self.cfg.port})", details)
        return ProbeResult(self.name, True, f"{self.name}: {rate_hz:.1f} Hz, {counters} ({self.cfg.port})", details)

    def close(self) -> None:
        if self.imu is not None:
            self.imu.close()


class _GpsProbe:
    name = "gps"

    def __init__(self, cfg):
        self.cfg = cfg
        self.gps = None

    def open(self) -> None:
        from drivers.gps_nmea.driver import NmeaGps

        from drivers.gps_nmea.driver import GpsLinkError

        self.gps = NmeaGps(self.cfg.port, self.cfg.baud, reconnect_attempts=0)
        try:
            self.gps.open()
        except GpsLinkError as exc:  # its message repeats the port; keep the cause only
            raise OSError(str(exc.__cause__ or exc)) from None

    def poll(self) -> None:
        self.gps.read_fixes()

    def ready(self) -> bool:
        return self.gps.last_valid_fix is not None

    def result(self, listened_s: float) -> ProbeResult:
        g, c = self.gps, self.gps.counters
        counts = f"{c.sentences} sentences, {c.bad_checksums} bad checksums"
        if c.sentences == 0:
            return ProbeResult(self.name, False, f"{self.name}: no NMEA sentences from {self.cfg.port} within "
                                                 f"{listened_s:.1f} s ({c.unparsed} unparsed lines)")
        fix = g.last_valid_fix
        if fix is None:
            quality = g.last_quality.name
            return ProbeResult(self.name, False, f"{self.name}: no valid fix from {self.cfg.port} within "
                                                 f"{listened_s:.1f} s (quality {quality}, {counts})")
        lat, lon = math.degrees(fix.lat_rad), math.degrees(fix.lon_rad)
        age_s = g.age_s()
        line = (f"{self.name}: fix {fix.quality.name}, {abs(lat):.6f}° {'N' if lat >= 0 else 'S'} "
                f"{abs(lon):.6f}° {'E' if lon >= 0 else 'W'}, height {fix.height_m:.1f} m, {fix.satellites} satellites, "
                f"HDOP {fix.hdop:.1f}, age {age_s:.1f} s, {counts} ({self.cfg.port})")
        return ProbeResult(self.name, True, line, {
            "quality": fix.quality.name, "lat_deg": lat, "lon_deg": lon, "height_m": fix.height_m,
            "satellites": fix.satellites, "hdop": fix.hdop, "age_s": age_s, "sentences": c.sentences,
            "bad_checksums": c.bad_checksums})

    def close(self) -> None:
        if self.gps is not None:
            self.gps.close()


_TIMEOUTS_S = {"turntable": TABLE_TIMEOUT_S, "imu": IMU_TIMEOUT_S, "gps": GPS_TIMEOUT_S}


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text


def check_devices(config: DeviceConfig) -> list[ProbeResult]:
    """Open the configured devices, listen (bounded) and return one result per device."""
    probes = []
    for cls, cfg in ((_TableProbe, config.turntable), (_ImuProbe, config.imu), (_GpsProbe, config.gps)):
        if cfg is not None:
            probes.append(cls(cfg))
    results: dict[str, ProbeResult] = {}
    live = []
    for probe in probes:
        try:
            probe.open()
            live.append(probe)
        except Exception as exc:  # noqa: BLE001 - any backend's failure is reported as one line
            where = probe.cfg.describe() if probe.name == "turntable" else probe.cfg.port
            results[probe.name] = ProbeResult(probe.name, False, f"{probe.name}: cannot open {where}: {_one_line(exc)}")
    start = time.monotonic()
    pending = list(live)
    try:
        while pending:
            now = time.monotonic()
            elapsed = now - start
            for probe in list(pending):
                try:
                    probe.poll()
                except Exception as exc:  # noqa: BLE001 - a link that dies mid-check is that device's failure
                    results[probe.name] = ProbeResult(probe.name, False, f"{probe.name}: lost: {_one_line(exc)}")
                    pending.remove(probe)
                    continue
                if (elapsed >= LISTEN_S and probe.ready()) or elapsed >= _TIMEOUTS_S[probe.name]:
                    results[probe.name] = probe.result(elapsed)
                    pending.remove(probe)
            time.sleep(0.005)
    finally:
        for probe in probes:
            try:
                probe.close()
            except Exception:  # noqa: BLE001 - closing a dead link; it is gone either way
                pass
    return [results[p.name] for p in probes]


def cmd_check(args) -> int:
    path = Path(args.config) if args.config else EXAMPLE_CONFIG
    config = load_device_config_file(path)
    if config.turntable is None and config.imu is None and config.gps is None:
        raise DeviceConfigError(f"config: {path} configures no device ([devices.turntable], [devices.imu], [devices.gps])")
    results = check_devices(config)
    failed = [r.device for r in results if not r.ok]
    missing = [name for name in ("turntable", "imu", "gps") if getattr(config, name) is None]
    if args.json:
        print(json.dumps({"ok": not failed, "config": str(path), "failed": failed, "not_configured": missing,
                          "devices": {r.device: {"ok": r.ok, "line": r.line, **r.details} for r in results}}))
    else:
        for r in results:
            print(r.line)
        for name in missing:
            print(f"{name}: not configured in {path}")
    if failed:
        print(f"bench devices check: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


# =========================================================================== parser
def add_parser(subparsers) -> None:
    devices = subparsers.add_parser("devices", help="run the device emulators, or check real devices")
    verbs = devices.add_subparsers(dest="devices_verb", required=True, parser_class=type(devices))

    emulate = verbs.add_parser(
        "emulate", help="turntable (slcan), IMU and GPS emulators on ptys, in real time",
        description="Run the turntable, FOG IMU and GPS emulators in real time as one process. "
                    f"Links (symlinks to ptys) default to {DEFAULT_LINK_DIR}/{{turntable-can,imu,gps}}.")
    emulate.add_argument("--config", help="device TOML; its ports give the link paths and imu.rate_hz the rate")
    emulate.add_argument("--imu-link", help=f"symlink to create for the IMU pty (default {DEFAULT_LINKS['imu']})")
    emulate.add_argument("--gps-link", help=f"symlink to create for the GPS pty (default {DEFAULT_LINKS['gps']})")
    emulate.add_argument("--can-link", help="symlink to create for the turntable's slcan pty "
                                            f"(default {DEFAULT_LINKS['turntable']})")
    emulate.add_argument("--imu-rate", type=_imu_rate, help="IMU output rate, Hz, 100-1000 (default 200)")
    emulate.add_argument("--gps-rate", type=_gps_rate, default=1.0, help="GPS fix rate, Hz, 1-10 (default 1)")
    emulate.add_argument("--imu", default=DEFAULT_IMU_SPEC,
                         help=f"IMU error preset or TOML path (default {DEFAULT_IMU_SPEC})")
    emulate.add_argument("--duration", type=_duration, help="stop after this long, e.g. 30s, 10m (default: until SIGINT)")
    emulate.add_argument("--faults", help="fault TOML file, or inline device.key=value,... "
                                          "e.g. imu.ber=1e-6,turntable.bus_off=[3,0.5]")
    emulate.add_argument("--seed", type=int, default=0, help="random seed (noise, faults)")
    emulate.add_argument("--realtime-priority", type=_realtime_priority, default=0,
                         help="SCHED_FIFO priority 1-99 for the emulators, as real devices keep time (default 0: off)")
    emulate.set_defaults(func=cmd_emulate)

    check = verbs.add_parser("check", help="open the configured devices and print one status line each",
                             description="Listen to the configured devices for a few seconds (no commands sent).")
    check.add_argument("--config", help=f"device TOML (default {EXAMPLE_CONFIG})")
    check.add_argument("--json", action="store_true", help="print one JSON object")
    check.set_defaults(func=cmd_check)
