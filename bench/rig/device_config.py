"""The device configuration: which turntable, IMU and GPS the bench talks to.

TOML, validated on load; every error is one line naming the field, e.g.
``devices.imu.baudrate: expected an integer, got "fast"``::

    [devices.turntable]          # python-can options, as for python-can's own tools
    interface = "slcan"          # any python-can interface; omit to use python-can's config / CAN_* env
    channel = "/tmp/rsins-bench/turntable-can"
    bitrate = 1000000
    bus_options = { sleep_after_open = 0 }   # passed to can.Bus as they are
    imu_max_rate_dps = 100.0     # driver limits (TurntableLimits), optional
    max_accel_dps2 = 100.0
    ack_timeout_s = 0.2

    [devices.imu]
    port = "/tmp/rsins-bench/imu"    # any pyserial port or URL
    baudrate = 921600
    rate_hz = 200                    # the rate the IMU is set to (100-1000 Hz)

    [devices.gps]
    port = "/tmp/rsins-bench/gps"
    baud = 115200

    [devices.host]                   # the bench computer, for --hardware runs (see bench/rig/realtime.py)
    realtime_priority = 20           # SCHED_FIFO priority 1-99; 0 = normal scheduling
    lock_memory = true               # mlockall: no page fault waits for the disk

``load_devices(table)`` takes the already parsed ``devices`` table, so a
campaign file that carries a ``[devices]`` section reuses it;
``load_device_config_file(path)`` reads a file and uses only its ``devices``
table (other top-level tables, such as a campaign's, are left to their owners).
Each device section is optional here; the command that needs a device says so.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from nav.imu_spec import toml_key

IMU_RATE_RANGE_HZ = (100.0, 1000.0)
GPS_BAUD_RATES = (9600, 19200, 38400, 57600, 115200)
_LIMIT_KEYS = ("table_min_rate_dps", "table_max_rate_dps", "imu_max_rate_dps", "max_accel_dps2", "min_accel_dps2")


class DeviceConfigError(ValueError):
    """A bad device configuration; the message names the field."""


@dataclass(frozen=True)
class TurntableConfig:
    interface: str | None = None  # None: python-can's config file / CAN_INTERFACE decides
    channel: str | int | None = None
    bitrate: int | None = None
    limits: dict[str, float] = field(default_factory=dict)  # TurntableLimits fields, engineering units
    ack_timeout_s: float | None = None
    bus_options: dict[str, Any] = field(default_factory=dict)

    def driver_options(self) -> dict[str, Any]:
        """Keyword arguments for ``Turntable920E.from_config``."""
        options: dict[str, Any] = {k: v for k, v in (("interface", self.interface), ("channel", self.channel),
                                                      ("bitrate", self.bitrate)) if v is not None}
        options.update(self.bus_options)
        options.update(self.limits)
        if self.ack_timeout_s is not None:
            options["ack_timeout_s"] = self.ack_timeout_s
        return options

    def describe(self) -> str:
        return f"{self.interface or 'python-can default'} {self.channel if self.channel is not None else ''}".strip()


@dataclass(frozen=True)
class ImuConfig:
    port: str
    baudrate: int = 921600
    rate_hz: float | None = None  # the configured output rate; check compares against it


@dataclass(frozen=True)
class GpsConfig:
    port: str
    baud: int = 115200


@dataclass(frozen=True)
class HostConfig:
    realtime_priority: int = 20
    lock_memory: bool = True


@dataclass(frozen=True)
class DeviceConfig:
    turntable: TurntableConfig | None = None
    imu: ImuConfig | None = None
    gps: GpsConfig | None = None
    host: HostConfig = HostConfig()
    source: str = ""  # where it came from, for messages


# --------------------------------------------------------------------------- field checks
def _type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


def _table(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise DeviceConfigError(f"{where}: expected a table, got {_type_name(value)}")
    return value


def _reject_unknown(table: Mapping[str, Any], known: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in known:
            raise DeviceConfigError(f"{where}.{toml_key(key)}: unknown key (known: {', '.join(known)})")


def _string(table: Mapping[str, Any], key: str, where: str, required: bool = False) -> str | None:
    if key not in table:
        if required:
            raise DeviceConfigError(f"{where}.{key}: missing (required)")
        return None
    value = table[key]
    if not isinstance(value, str):
        raise DeviceConfigError(f"{where}.{key}: expected a string, got {_type_name(value)}")
    if not value:
        raise DeviceConfigError(f"{where}.{key}: must not be empty")
    return value


def _integer(table: Mapping[str, Any], key: str, where: str) -> int | None:
    if key not in table:
        return None
    value = table[key]
    if not isinstance(value, int) or isinstance(value, bool):  # TOML 1.0 is an integer, 1.0 is not
        raise DeviceConfigError(f"{where}.{key}: expected an integer, got {_type_name(value)}")
    if value <= 0:
        raise DeviceConfigError(f"{where}.{key}: must be > 0, got {value}")
    return value


def _number(table: Mapping[str, Any], key: str, where: str) -> float | None:
    if key not in table:
        return None
    value = table[key]
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise DeviceConfigError(f"{where}.{key}: expected a number, got {_type_name(value)}")
    if not math.isfinite(value) or value <= 0:
        raise DeviceConfigError(f"{where}.{key}: must be a finite number > 0, got {value}")
    return float(value)


# --------------------------------------------------------------------------- sections
def _turntable(table: Mapping[str, Any], where: str) -> TurntableConfig:
    known = ("interface", "channel", "bitrate", "bus_options", "ack_timeout_s", *_LIMIT_KEYS)
    _reject_unknown(table, known, where)
    interface = _string(table, "interface", where)
    if interface is not None:
        import can  # only here: loading a config without a turntable needs no python-can

        if interface not in can.VALID_INTERFACES:
            raise DeviceConfigError(f"{where}.interface: unknown python-can interface {interface!r} "
                                    f"(one of {', '.join(sorted(can.VALID_INTERFACES))})")
    channel = table.get("channel")
    if channel is not None and (not isinstance(channel, (str, int)) or isinstance(channel, bool) or channel == ""):
        raise DeviceConfigError(f"{where}.channel: expected a string or an integer, got {_type_name(channel)}")
    bus_options = dict(_table(table.get("bus_options", {}), f"{where}.bus_options"))
    for key, value in bus_options.items():
        if key in ("interface", "channel", "bitrate"):
            raise DeviceConfigError(f"{where}.bus_options.{key}: set it as {where}.{key}")
        if isinstance(value, (dict, list)):
            raise DeviceConfigError(f"{where}.bus_options.{key}: expected a string, number or boolean")
    limits = {key: value for key in _LIMIT_KEYS if (value := _number(table, key, where)) is not None}
    ack_timeout_s = _number(table, "ack_timeout_s", where)
    if ack_timeout_s is not None and ack_timeout_s > 10.0:
        raise DeviceConfigError(f"{where}.ack_timeout_s: must be <= 10 s, got {ack_timeout_s:g}")
    return TurntableConfig(interface=interface, channel=channel, bitrate=_integer(table, "bitrate", where),
                           limits=limits, ack_timeout_s=ack_timeout_s, bus_options=bus_options)


def _imu(table: Mapping[str, Any], where: str) -> ImuConfig:
    _reject_unknown(table, ("port", "baudrate", "rate_hz"), where)
    rate_hz = _number(table, "rate_hz", where)
    if rate_hz is not None and not IMU_RATE_RANGE_HZ[0] <= rate_hz <= IMU_RATE_RANGE_HZ[1]:
        raise DeviceConfigError(f"{where}.rate_hz: must be within {IMU_RATE_RANGE_HZ[0]:g}-"
                                f"{IMU_RATE_RANGE_HZ[1]:g} Hz, got {rate_hz:g}")
    baudrate = _integer(table, "baudrate", where)
    return ImuConfig(port=_string(table, "port", where, required=True),
                     baudrate=921600 if baudrate is None else baudrate, rate_hz=rate_hz)


def _gps(table: Mapping[str, Any], where: str) -> GpsConfig:
    _reject_unknown(table, ("port", "baud"), where)
    baud = _integer(table, "baud", where)
    if baud is not None and baud not in GPS_BAUD_RATES:
        raise DeviceConfigError(f"{where}.baud: must be one of {', '.join(map(str, GPS_BAUD_RATES))}, got {baud}")
    return GpsConfig(port=_string(table, "port", where, required=True), baud=115200 if baud is None else baud)


def _host(table: Mapping[str, Any], where: str) -> HostConfig:
    _reject_unknown(table, ("realtime_priority", "lock_memory"), where)
    priority = table.get("realtime_priority", HostConfig.realtime_priority)
    if not isinstance(priority, int) or isinstance(priority, bool):
        raise DeviceConfigError(f"{where}.realtime_priority: expected an integer, got {_type_name(priority)}")
    if not 0 <= priority <= 99:
        raise DeviceConfigError(f"{where}.realtime_priority: must be 0-99 (0 = normal scheduling), got {priority}")
    lock_memory = table.get("lock_memory", HostConfig.lock_memory)
    if not isinstance(lock_memory, bool):
        raise DeviceConfigError(f"{where}.lock_memory: expected a boolean, got {_type_name(lock_memory)}")
    return HostConfig(priority, lock_memory)


def load_devices(devices: Any, where: str = "devices", source: str = "") -> DeviceConfig:
    """Validate a parsed ``devices`` table (a dict from tomllib) into a ``DeviceConfig``."""
    devices = _table(devices, where)
    _reject_unknown(devices, ("turntable", "imu", "gps", "host"), where)
    sections: dict[str, Any] = {}
    for name, build in (("turntable", _turntable), ("imu", _imu), ("gps", _gps), ("host", _host)):
        if name in devices:
            sections[name] = build(_table(devices[name], f"{where}.{name}"), f"{where}.{name}")
    return DeviceConfig(**sections, source=source)


def load_device_config_file(path: str | Path) -> DeviceConfig:
    """Read a TOML file and validate its ``[devices]`` table."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise DeviceConfigError(f"config: cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise DeviceConfigError(f"config: {path} is not UTF-8 text") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DeviceConfigError(f"config: {path} is not valid TOML: {exc}") from None
    if "devices" not in doc:
        raise DeviceConfigError(f"config: {path} has no [devices] table")
    return load_devices(doc["devices"], source=str(path))
