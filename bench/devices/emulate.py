"""`bench devices emulate`: the three device emulators as one real-time process on ptys.

The turntable sits behind an slcan adapter on its own pty, the IMU and GPS on pty pairs;
symlinks at fixed paths point at the three pty slaves, so another process opens them
exactly as it would open ``/dev/ttyACM0`` or ``/dev/ttyUSB0``."""
from __future__ import annotations

import fcntl
import os
import select
import signal
import struct
import sys
import termios
import threading
import time
from pathlib import Path
from typing import Any, Callable


from bench.rig import realtime
from bench.rig.device_config import DeviceConfig, load_device_config_file
from bench.rig.faults import parse_faults


DEFAULT_LINK_DIR = Path("/tmp/rsins-bench")  # fixed, so the shipped devices-emulated.toml points at it
DEFAULT_LINKS = {"turntable": DEFAULT_LINK_DIR / "turntable-can",
                 "imu": DEFAULT_LINK_DIR / "imu",
                 "gps": DEFAULT_LINK_DIR / "gps"}
EXAMPLE_CONFIG = Path(__file__).parent.parent / "campaigns" / "devices-emulated.toml"
DEFAULT_IMU_SPEC = "harbin-fog"
DEFAULT_IMU_RATE_HZ = 200.0
CAN_BITRATE = 1_000_000

TICK_S = 0.002  # real-time runner period; the CAN link wakes it at once when the host writes
STALE_AFTER_S = 2.0  # a serial queue nobody has read from for this long is flushed (see _StaleQueueFlusher)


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

    from nav.imu_spec import load_imu_spec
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
