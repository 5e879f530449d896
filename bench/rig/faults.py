"""The fault-spec language of the virtual devices: `--faults FILE | device.key=value,...`,
checked on load (one line naming the key), built into the ``EmulatorFaults`` the world applies."""
from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from bench import checks
from nav.imu_spec import read_toml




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
    p = checks.number(value, f"faults: {key}")
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"faults: {key}: expected a probability 0..1, got {value!r}")
    return p


def _boolean(key: str, value: Any) -> bool:
    return checks.boolean(value, f"faults: {key}")


def _count(key: str, value: Any) -> int:
    return checks.integer(value, f"faults: {key}", minimum=0)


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
    from drivers.turntable_920e.codec import load_dbc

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
        _, doc = read_toml(path, "faults")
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
