"""`bench devices emulate|check` (being written)."""
from __future__ import annotations


def add_parser(subparsers) -> None:
    devices = subparsers.add_parser("devices", help="run the device emulators, or check real devices")
    verbs = devices.add_subparsers(dest="devices_verb", required=True, parser_class=type(subparsers._parser_class)
                                   if False else subparsers._parser_class)
    for name in ("emulate", "check"):
        p = verbs.add_parser(name)
        p.set_defaults(func=lambda args: (_ for _ in ()).throw(NotImplementedError("devices: not available yet")))
