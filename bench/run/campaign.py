"""Campaign files: site, devices, IMU, alignment, logging and a list of legs (TOML, validated on load).

Every error is one line naming the field and the reason, raised before any
device is touched. Example: ``bench/campaigns/paper-experiment.toml``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from bench import checks
from bench.rig.ship import ShipSpec, ship_from_table
from bench.run.record import check_run_name
from nav.calibration import ImuCalibration
from nav.imu_spec import ImuErrors, SpecError, read_toml
from nav.paper import HARBIN_HEIGHT_M, HARBIN_LAT_DEG, HARBIN_LON_DEG
from nav.imu_spec import load_imu_spec
from sim_backends.motion import SCHEMES
from sim_backends.fast_path import IMU_RATE_MAX_HZ, IMU_RATE_MIN_HZ, TABLE_RATE_MAX_DPS, TABLE_RATE_MIN_DPS

TABLE_MAX_ACCEL_DPS2 = 100.0  # the driver's acceleration limit (drivers/turntable_920e TurntableLimits)
TABLE_MIN_ACCEL_DPS2 = 0.1
DEFAULT_POSITIONS_DEG = (0.0, 90.0, 180.0, 270.0)
MAX_LEG_DURATION_S = 30 * 86400.0  # a month: longer than any trial, short of a typo's 10^6 h
MIN_ALIGNMENT_S = 10.0  # the coarse alignment averages the first half: below this it is noise
MAX_ALIGNMENT_S = 86400.0
DEFAULT_MAX_HEADING_SIGMA_DEG = 0.5  # an alignment that ends less sure than this leaves the leg degraded
ON_FAULT = ("abort", "skip-leg", "retry")


class CampaignError(ValueError):
    """Invalid campaign file; the message names the field."""


@dataclass(frozen=True)
class Leg:
    index: int
    rate_dps: float
    accel_dps2: float
    dwell_s: float
    duration_s: float
    scheme: str = "eight-sequence"
    positions_deg: tuple[float, ...] = DEFAULT_POSITIONS_DEG
    imu: ImuErrors | None = None  # error spec for the virtual bench
    imu_spec: str = ""

    def first_turn_s(self) -> float:
        """The first dwell and the first move: a leg shorter than this never turns the table."""
        from sim_backends.motion import RotationScheme, move_duration_s

        scheme = RotationScheme(self.scheme, math.radians(self.rate_dps), math.radians(self.accel_dps2), self.dwell_s)
        return self.dwell_s + move_duration_s(scheme.moves_rad[0], scheme.rate_rad_s, scheme.accel_rad_s2)

    @property
    def label(self) -> str:
        return f"leg {self.index + 1} ({self.rate_dps:g} °/s)"


@dataclass(frozen=True)
class Campaign:
    name: str
    path: str
    text: str  # the file as loaded, for the log's metadata
    lat_deg: float
    lon_deg: float
    height_m: float
    heading_deg: float
    imu_rate_hz: float
    alignment_s: float
    legs: tuple[Leg, ...]
    on_fault: str = "abort"
    retries: int = 1
    raw_serial_log: bool = False
    devices: dict = field(default_factory=dict)
    description: str = ""
    max_heading_sigma_deg: float = DEFAULT_MAX_HEADING_SIGMA_DEG
    calibration: ImuCalibration | None = None  # [imu] calibration: the nav loop compensates these errors
    ship: ShipSpec | None = None  # [ship]: the virtual bench sails (None: a base at rest at the site)
    antenna_lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [gps], ship frame (right, forward, up)
    gps_heading_sentences: tuple[str, ...] = ()  # [gps] heading_sentences: a dual-antenna receiver's
    align_method: str = "zero-velocity"  # [alignment] method

    def start_deg(self) -> tuple[float, float]:
        """Where the legs begin: a route's first waypoint, a track's first fix, else the site."""
        start = None if self.ship is None else self.ship.start_deg()
        return start if start is not None else (self.lat_deg, self.lon_deg)

    def check_duration(self, duration_s: float, name: str) -> None:
        """A navigation duration (a leg's, or --duration-override for every leg): one line naming ``name``."""
        if not 0 < duration_s <= MAX_LEG_DURATION_S:
            raise CampaignError(f"{name}: {duration_s:g} s; a leg navigates for more than 0 and at most "
                                f"{MAX_LEG_DURATION_S / 86400:g} days")
        for leg in self.legs:
            if duration_s < leg.first_turn_s():
                raise CampaignError(f"{name}: {duration_s:g} s is shorter than leg {leg.index + 1}'s first dwell "
                                    f"and move ({leg.first_turn_s():.1f} s): the table would never turn")


_TOP = {"name", "description", "on_fault", "retries", "site", "imu", "alignment", "logging", "devices", "legs", "ship",
        "gps"}
_GPS = {"antenna_lever_arm_m", "heading_sentences"}
GPS_HEADING_SENTENCES = ("HDT", "THS", "PASHR")
ALIGN_METHODS = ("zero-velocity", "gnss-velocity")
MAX_LEVER_ARM_M = 200.0  # a ship's length
_SITE = {"lat_deg", "lon_deg", "height_m", "heading_deg"}
_IMU = {"rate_hz", "spec", "calibration"}
_ALIGN = {"duration", "max_heading_sigma_deg", "method"}
_LOG = {"raw_serial"}
_LEG = {"rate_dps", "accel_dps2", "dwell_s", "duration", "scheme", "positions_deg", "imu_spec"}


def _check_keys(section, allowed: set, where: str) -> None:
    checks.table(section, where or "campaign")
    checks.reject_unknown(section, allowed, where)


def _number(section: dict, key: str, where: str, default=None, **limits) -> float:
    name = f"{where}.{key}"
    if key not in section:
        if default is None:
            raise CampaignError(f"{name}: missing")
        return default
    return checks.number(section[key], name, **limits)


def _duration(section: dict, key: str, where: str, default: str | None = None) -> float:
    name = f"{where}.{key}"
    if key not in section and default is None:
        raise CampaignError(f"{name}: missing (e.g. \"72h\")")
    return checks.duration_s(section.get(key, default), name)


def _imu(spec_text: str, name: str, base_dir: Path) -> ImuErrors:
    path = Path(spec_text)
    if not path.is_absolute() and path.suffix == ".toml":
        path = base_dir / path
    try:
        return load_imu_spec(path if path.suffix == ".toml" else spec_text)
    except SpecError as exc:
        raise CampaignError(f"{name}: {exc}") from None


def calibration_from_table(imu: dict, base_dir: Path) -> ImuCalibration | None:
    """``[imu] calibration``: a TOML in the IMU-spec form, relative to the campaign file."""
    if "calibration" not in imu:
        return None
    text = imu["calibration"]
    if not isinstance(text, str) or not text:
        raise CampaignError("imu.calibration: expected the path of a .toml file in the IMU-spec form")
    path = Path(text)
    if not path.is_absolute():
        path = base_dir / path
    try:
        return ImuCalibration.from_toml(path)
    except SpecError as exc:  # its read errors already begin with "calibration: "
        raise CampaignError(f"imu.calibration: {str(exc).removeprefix('calibration: ')}") from None


def load_campaign(path: str | Path) -> Campaign:
    path = Path(path)
    try:
        text, doc = read_toml(path, "campaign")
    except SpecError as exc:
        raise CampaignError(str(exc)) from None
    return campaign_from_dict(doc, str(path), text, path.parent)


def campaign_from_dict(doc: dict, path: str = "<campaign>", text: str = "", base_dir: Path = Path(".")) -> Campaign:
    try:
        return _campaign_from_dict(doc, path, text, base_dir)
    except CampaignError:
        raise
    except ValueError as exc:  # a value check's one line (bench.checks), as a campaign error
        raise CampaignError(str(exc)) from None


def _campaign_from_dict(doc: dict, path: str, text: str, base_dir: Path) -> Campaign:
    _check_keys(doc, _TOP, "")
    site = doc.get("site", {})
    _check_keys(site, _SITE, "site")
    imu = doc.get("imu", {})
    _check_keys(imu, _IMU, "imu")
    align = doc.get("alignment", {})
    _check_keys(align, _ALIGN, "alignment")
    logging = doc.get("logging", {})
    _check_keys(logging, _LOG, "logging")
    gps = doc.get("gps", {})
    _check_keys(gps, _GPS, "gps")
    ship = ship_from_table(doc["ship"], "ship", base_dir) if "ship" in doc else None
    lever_arm = _lever_arm(gps.get("antenna_lever_arm_m", [0.0, 0.0, 0.0]), "gps.antenna_lever_arm_m")
    heading_sentences = _heading_sentences(gps.get("heading_sentences", []), "gps.heading_sentences")
    align_method = _align_method(align.get("method"), ship)
    on_fault = doc.get("on_fault", "abort")
    if on_fault not in ON_FAULT:
        raise CampaignError(f"on_fault: {on_fault!r}; choose one of {', '.join(ON_FAULT)}")
    retries = checks.integer(doc.get("retries", 1), "retries", minimum=0)
    raw_serial = checks.boolean(logging.get("raw_serial", False), "logging.raw_serial")
    devices = checks.table(doc.get("devices", {}), "devices")
    if devices:
        from bench.rig.device_config import DeviceConfigError, load_devices
        try:
            load_devices(devices)
        except DeviceConfigError as exc:
            raise CampaignError(str(exc)) from None

    lat = _number(site, "lat_deg", "site", default=HARBIN_LAT_DEG, minimum=-89.9, maximum=89.9)
    default_spec = imu.get("spec", "harbin-fog")
    if not isinstance(default_spec, str):
        raise CampaignError("imu.spec: expected a preset name or a .toml path")
    imu_rate = _number(imu, "rate_hz", "imu", default=200.0, minimum=IMU_RATE_MIN_HZ, maximum=IMU_RATE_MAX_HZ)
    default_imu = _imu(default_spec, "imu.spec", base_dir)
    calibration = calibration_from_table(imu, base_dir)

    raw_legs = doc.get("legs")
    if not isinstance(raw_legs, list) or not raw_legs:
        raise CampaignError("legs: expected at least one [[legs]] table")
    legs = []
    for i, leg in enumerate(raw_legs):
        where = f"legs[{i}]"
        _check_keys(leg, _LEG, where)
        spec_text = leg.get("imu_spec", default_spec)
        if not isinstance(spec_text, str):
            raise CampaignError(f"{where}.imu_spec: expected a preset name or a .toml path")
        leg_imu = _imu(spec_text, f"{where}.imu_spec", base_dir) if "imu_spec" in leg else default_imu
        rate = _number(leg, "rate_dps", where, minimum=TABLE_RATE_MIN_DPS, maximum=TABLE_RATE_MAX_DPS)
        imu_range = math.degrees(leg_imu.gyro_range)
        if rate > imu_range:
            raise CampaignError(f"{where}.rate_dps: {rate:g} °/s beyond the IMU's ±{imu_range:g} °/s range")
        accel = _number(leg, "accel_dps2", where, minimum=TABLE_MIN_ACCEL_DPS2, maximum=TABLE_MAX_ACCEL_DPS2)
        dwell = _number(leg, "dwell_s", where, default=45.0, positive=True)
        duration = _duration(leg, "duration", where)
        scheme = leg.get("scheme", "eight-sequence")
        if scheme not in SCHEMES or scheme in ("none", "continuous"):
            raise CampaignError(f"{where}.scheme: {scheme!r}; choose eight-sequence or back-and-forth")
        positions = leg.get("positions_deg", list(DEFAULT_POSITIONS_DEG))
        if (not isinstance(positions, list)
                or [p if isinstance(p, (int, float)) and not isinstance(p, bool) else None
                    for p in positions] != list(DEFAULT_POSITIONS_DEG)):
            raise CampaignError(f"{where}.positions_deg: only the four orthogonal positions [0, 90, 180, 270] "
                                "are supported")
        if not duration <= MAX_LEG_DURATION_S:
            raise CampaignError(f"{where}.duration: {duration / 3600:g} h is beyond "
                                f"{MAX_LEG_DURATION_S / 86400:g} days")
        new_leg = Leg(i, rate, accel, dwell, duration, scheme, DEFAULT_POSITIONS_DEG, leg_imu, spec_text)
        if duration < new_leg.first_turn_s():
            raise CampaignError(f"{where}.dwell_s: {dwell:g} s leaves no time to turn in a {duration:g} s leg "
                                f"(first dwell and move take {new_leg.first_turn_s():.1f} s)")
        legs.append(new_leg)
    alignment_s = _duration(align, "duration", "alignment", default="10m")
    if not MIN_ALIGNMENT_S <= alignment_s <= MAX_ALIGNMENT_S:
        raise CampaignError(f"alignment.duration: {alignment_s:g} s; must be {MIN_ALIGNMENT_S:g} s to "
                            f"{MAX_ALIGNMENT_S / 3600:g} h")
    max_sigma = _number(align, "max_heading_sigma_deg", "alignment", default=DEFAULT_MAX_HEADING_SIGMA_DEG,
                        positive=True, maximum=180.0)
    name = checks.string(doc.get("name", Path(path).stem), "name")
    check_run_name(name)
    return Campaign(
        name=name, path=path, text=text,
        lat_deg=lat, lon_deg=_number(site, "lon_deg", "site", default=HARBIN_LON_DEG, minimum=-180.0, maximum=360.0),
        height_m=_number(site, "height_m", "site", default=HARBIN_HEIGHT_M, minimum=-500.0, maximum=10000.0),
        heading_deg=_number(site, "heading_deg", "site", default=0.0, minimum=-360.0, maximum=360.0),
        imu_rate_hz=imu_rate, alignment_s=alignment_s, max_heading_sigma_deg=max_sigma,
        legs=tuple(legs), on_fault=on_fault, retries=retries, raw_serial_log=raw_serial, devices=devices,
        description=str(doc.get("description", "")), calibration=calibration,
        ship=ship, antenna_lever_arm_m=lever_arm, gps_heading_sentences=heading_sentences, align_method=align_method,
    )


def _lever_arm(value, where: str) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise CampaignError(f"{where}: expected [x, y, z] in metres (ship frame: right, forward, up)")
    arm = tuple(checks.number(v, f"{where}[{i}]", minimum=-MAX_LEVER_ARM_M, maximum=MAX_LEVER_ARM_M, unit=" m")
                for i, v in enumerate(value))
    return arm


def _heading_sentences(value, where: str) -> tuple[str, ...]:
    if not isinstance(value, list):
        raise CampaignError(f"{where}: expected a list, e.g. [\"HDT\"] (of {', '.join(GPS_HEADING_SENTENCES)})")
    for i, name in enumerate(value):
        if name not in GPS_HEADING_SENTENCES:
            raise CampaignError(f"{where}[{i}]: {name!r}; one of {', '.join(GPS_HEADING_SENTENCES)}")
    if len(set(value)) != len(value):
        raise CampaignError(f"{where}: a sentence is listed twice")
    return tuple(value)


def _align_method(value, ship: ShipSpec | None) -> str:
    """The campaign's choice, or the one its base needs: a ship's deck sways, so GNSS velocity."""
    if value is None:
        return "gnss-velocity" if ship is not None else "zero-velocity"
    if value not in ALIGN_METHODS:
        raise CampaignError(f"alignment.method: {value!r}; one of {', '.join(ALIGN_METHODS)}")
    if value == "zero-velocity" and ship is not None and ship.moving:
        raise CampaignError(f"alignment.method: zero-velocity cannot align a ship under way (ship.mode = "
                            f"{ship.mode!r}); use gnss-velocity")
    return value
