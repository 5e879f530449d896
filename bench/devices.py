"""`bench devices emulate|check` (being written)."""
from __future__ import annotations


def _not_yet(args) -> int:
    raise ValueError(f"devices {args.devices_verb}: not available yet")


def add_parser(subparsers) -> None:
    devices = subparsers.add_parser("devices", help="run the device emulators, or check real devices")
    verbs = devices.add_subparsers(dest="devices_verb", required=True)
    for name in ("emulate", "check"):
        verbs.add_parser(name).set_defaults(func=_not_yet)
