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

from bench import checks
from bench.checks import argument
from bench.devices.check import cmd_check
from bench.devices.emulate import DEFAULT_IMU_SPEC, DEFAULT_LINK_DIR, DEFAULT_LINKS, EXAMPLE_CONFIG, cmd_emulate
from bench.rig import realtime
from bench.rig.device_config import IMU_RATE_RANGE_HZ


def _realtime_priority(text: str) -> int:
    value = argument(checks.integer, "realtime-priority")(text)
    if not 0 <= value <= realtime.MAX_PRIORITY:
        raise argparse.ArgumentTypeError(f"realtime-priority: must be 0-{realtime.MAX_PRIORITY}, got {text}")
    return value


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
    emulate.add_argument("--imu-rate", type=argument(checks.number, "imu-rate", minimum=IMU_RATE_RANGE_HZ[0], maximum=IMU_RATE_RANGE_HZ[1], unit=" Hz"), help="IMU output rate, Hz, 100-1000 (default 200)")
    emulate.add_argument("--gps-rate", type=argument(checks.number, "gps-rate", minimum=1.0, maximum=10.0, unit=" Hz"), default=1.0, help="GPS fix rate, Hz, 1-10 (default 1)")
    emulate.add_argument("--imu", default=DEFAULT_IMU_SPEC,
                         help=f"IMU error preset or TOML path (default {DEFAULT_IMU_SPEC})")
    emulate.add_argument("--duration", type=argument(checks.duration_s, "duration"), help="stop after this long, e.g. 30s, 10m (default: until SIGINT)")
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
