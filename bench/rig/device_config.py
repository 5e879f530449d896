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

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from bench import checks
from nav.imu_spec import SpecError, read_toml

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
def _string(section: Mapping[str, Any], key: str, where: str, required: bool = False) -> str | None:
    if key not in section:
        if required:
            raise DeviceConfigError(f"{where}.{key}: missing (required)")
        return None
    return checks.string(section[key], f"{where}.{key}")


def _integer(section: Mapping[str, Any], key: str, where: str) -> int | None:
    return None if key not in section else checks.integer(section[key], f"{where}.{key}", minimum=1)


def _number(section: Mapping[str, Any], key: str, where: str) -> float | None:
    return None if key not in section else checks.number(section[key], f"{where}.{key}", positive=True)


# --------------------------------------------------------------------------- sections
def _turntable(table: Mapping[str, Any], where: str) -> TurntableConfig:
    known = ("interface", "channel", "bitrate", "bus_options", "ack_timeout_s", *_LIMIT_KEYS)
    checks.reject_unknown(table, known, where)
    interface = _string(table, "interface", where)
    if interface is not None:
        import can  # only here: loading a config without a turntable needs no python-can

        if interface not in can.VALID_INTERFACES:
            raise DeviceConfigError(f"{where}.interface: unknown python-can interface {interface!r} "
                                    f"(one of {', '.join(sorted(can.VALID_INTERFACES))})")
    channel = table.get("channel")
    if channel is not None and (not isinstance(channel, (str, int)) or isinstance(channel, bool) or channel == ""):
        raise DeviceConfigError(f"{where}.channel: expected a string or an integer, got {checks.type_name(channel)}")
    bus_options = dict(checks.table(table.get("bus_options", {}), f"{where}.bus_options"))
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
    checks.reject_unknown(table, ("port", "baudrate", "rate_hz"), where)
    rate_hz = _number(table, "rate_hz", where)
    if rate_hz is not None and not IMU_RATE_RANGE_HZ[0] <= rate_hz <= IMU_RATE_RANGE_HZ[1]:
        raise DeviceConfigError(f"{where}.rate_hz: must be within {IMU_RATE_RANGE_HZ[0]:g}-"
                                f"{IMU_RATE_RANGE_HZ[1]:g} Hz, got {rate_hz:g}")
    baudrate = _integer(table, "baudrate", where)
    return ImuConfig(port=_string(table, "port", where, required=True),
                     baudrate=921600 if baudrate is None else baudrate, rate_hz=rate_hz)


def _gps(table: Mapping[str, Any], where: str) -> GpsConfig:
    checks.reject_unknown(table, ("port", "baud"), where)
    baud = _integer(table, "baud", where)
    if baud is not None and baud not in GPS_BAUD_RATES:
        raise DeviceConfigError(f"{where}.baud: must be one of {', '.join(map(str, GPS_BAUD_RATES))}, got {baud}")
    return GpsConfig(port=_string(table, "port", where, required=True), baud=115200 if baud is None else baud)


def _host(table: Mapping[str, Any], where: str) -> HostConfig:
    checks.reject_unknown(table, ("realtime_priority", "lock_memory"), where)
    priority = checks.integer(table.get("realtime_priority", HostConfig.realtime_priority), f"{where}.realtime_priority")
    if not 0 <= priority <= 99:
        raise DeviceConfigError(f"{where}.realtime_priority: must be 0-99 (0 = normal scheduling), got {priority}")
    lock_memory = checks.boolean(table.get("lock_memory", HostConfig.lock_memory), f"{where}.lock_memory")
    return HostConfig(priority, lock_memory)


def load_devices(devices: Any, where: str = "devices", source: str = "") -> DeviceConfig:
    """Validate a parsed ``devices`` table (a dict from tomllib) into a ``DeviceConfig``."""
    try:
        return _load_devices(devices, where, source)
    except DeviceConfigError:
        raise
    except ValueError as exc:  # a value check's one line (bench.checks)
        raise DeviceConfigError(str(exc)) from None


def _load_devices(devices: Any, where: str, source: str) -> DeviceConfig:
    devices = checks.table(devices, where)
    checks.reject_unknown(devices, ("turntable", "imu", "gps", "host"), where)
    sections: dict[str, Any] = {}
    for name, build in (("turntable", _turntable), ("imu", _imu), ("gps", _gps), ("host", _host)):
        if name in devices:
            sections[name] = build(checks.table(devices[name], f"{where}.{name}"), f"{where}.{name}")
    return DeviceConfig(**sections, source=source)


def load_device_config_file(path: str | Path) -> DeviceConfig:
    """Read a TOML file and validate its ``[devices]`` table."""
    path = Path(path)
    try:
        _, doc = read_toml(path, "config")
    except SpecError as exc:
        raise DeviceConfigError(str(exc)) from None
    if "devices" not in doc:
        raise DeviceConfigError(f"config: {path} has no [devices] table")
    return load_devices(doc["devices"], source=str(path))
