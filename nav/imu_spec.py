"""IMU error specification: the numbers a datasheet or a calibration gives, validated.

Field names carry their units (issue 2 conventions). A scalar means the same
value on every axis; missing keys are zero; unknown keys, wrong types and
wrong units are errors naming the field. Everything is converted to SI on
construction (``ImuErrors``).

Gyro installation errors follow the paper's eqs. (7)-(8): the small angle
d_ij between sensor axis i and body axis j enters the sensed rate as

    omega~ = omega + D omega,   D = [[ 0,   -d_xz,  d_xy],
                                     [ d_yz,  0,   -d_yx],
                                     [-d_zy,  d_zx,  0  ]]

(the signs read off the paper's eq. (8) expansion; its eq. (8) matrix prints
d_yz where the expansion needs d_zy). The accelerometer misalignment uses
the same matrix form.

Two optional tables describe the installation rather than the sensors:

    [mounting] lever_arm_m = [x, y, z]   IMU centre from the table's rotation axis, sensor frame, m
    [table]    angle_offset_arcsec       constant encoder zero error of the reported table angle
               angle_cyclic_arcsec       once-per-revolution encoder error amplitude (a sin(theta))
               time_offset_ms            how late the table status is against the IMU samples

The lever arm changes what the accelerometers sense (the size effect, in the
truth); the table terms only change the table angle the navigation is told,
so they bias the ship attitude derived from it, not the sensor-frame solution.
"""
from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

DEG_PER_H = math.radians(1.0) / 3600.0  # rad/s
ARCSEC = math.radians(1.0 / 3600.0)
G0 = 9.80665  # standard gravity, for µg
UG = G0 * 1e-6

_PAIRS = ("xy", "xz", "yx", "yz", "zx", "zy")

GYRO_FIELDS = {
    "bias_dph", "scale_factor_ppm", "scale_factor_asym_ppm", "installation_arcsec", "arw_dpsh",
    "bias_instability_dph", "bias_instability_tau_s", "quantization_urad", "range_dps",
}
ACCEL_FIELDS = {
    "bias_ug", "scale_factor_ppm", "misalignment_arcsec", "vrw_ugpsqrthz",
    "bias_instability_ug", "bias_instability_tau_s", "quantization_umps", "range_g",
}
MOUNTING_FIELDS = {"lever_arm_m"}
TABLE_FIELDS = {"angle_offset_arcsec", "angle_cyclic_arcsec", "time_offset_ms"}
TOP_FIELDS = {"name", "description", "gyro", "accel", "mounting", "table"}

# Keys that users commonly write with another unit: point them at the right one.
_UNIT_HINTS = {
    "bias": "bias_dph (gyro, °/h) or bias_ug (accel, µg)",
    "bias_radps": "bias_dph (°/h)",
    "bias_mps2": "bias_ug (µg)",
    "bias_dps": "bias_dph (°/h)",
    "scale_factor": "scale_factor_ppm",
    "installation_rad": "installation_arcsec",
    "misalignment_rad": "misalignment_arcsec",
    "arw": "arw_dpsh (°/√h)",
    "vrw": "vrw_ugpsqrthz (µg/√Hz)",
}


class SpecError(ValueError):
    """An invalid IMU spec; the message names the field."""


def _finite_float(name: str, value) -> float:
    try:
        v = float(value)
    except OverflowError:  # a TOML integer beyond float range
        v = math.inf
    if not math.isfinite(v):
        raise SpecError(f"{name}: must be finite")
    return v


def _vector3(section: str, key: str, value) -> np.ndarray:
    name = f"{section}.{key}"
    if isinstance(value, bool):
        raise SpecError(f"{name}: expected a number or a list of 3 numbers, got a boolean")
    if isinstance(value, (int, float)):
        arr = np.full(3, _finite_float(name, value))
    elif isinstance(value, (list, tuple)):
        if len(value) != 3 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise SpecError(f"{name}: expected 3 numbers (x, y, z), got {value!r}")
        arr = np.array([_finite_float(name, v) for v in value])
    else:
        raise SpecError(f"{name}: expected a number or a list of 3 numbers, got {type(value).__name__}")
    return arr


def _scalar(section: str, key: str, value, minimum: float | None = 0.0, positive: bool = False) -> float:
    name = f"{section}.{key}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"{name}: expected a number, got {type(value).__name__}")
    v = _finite_float(name, value)
    if positive and v <= 0:
        raise SpecError(f"{name}: must be > 0, got {v}")
    if minimum is not None and v < minimum:
        raise SpecError(f"{name}: must be >= {minimum}, got {v}")
    return v


def _pairs(section: str, key: str, value) -> np.ndarray:
    """Installation/misalignment table {xy, xz, ...} (arcsec) -> D matrix of eq. (8), rad."""
    name = f"{section}.{key}"
    if isinstance(value, bool):
        raise SpecError(f"{name}: expected a table {{xy, xz, yx, yz, zx, zy}} or a number")
    if isinstance(value, (int, float)):
        value = {p: value for p in _PAIRS}
    if not isinstance(value, dict):
        raise SpecError(f"{name}: expected a table {{xy, xz, yx, yz, zx, zy}} or a number")
    d = {}
    for p, v in value.items():
        if p not in _PAIRS:
            raise SpecError(f"{name}.{p}: unknown axis pair; use {', '.join(_PAIRS)}")
        d[p] = _scalar(name, p, v, minimum=None) * ARCSEC
    g = lambda p: d.get(p, 0.0)  # noqa: E731
    return np.array([
        [0.0, -g("xz"), g("xy")],
        [g("yz"), 0.0, -g("yx")],
        [-g("zy"), g("zx"), 0.0],
    ])


@dataclass(frozen=True)
class ImuErrors:
    """An IMU error spec in SI (rad/s, m/s^2, dimensionless, rad)."""

    name: str = "ideal"
    gyro_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_scale_factor: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_scale_factor_asym: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_installation: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    gyro_arw: float = 0.0  # rad/sqrt(s)
    gyro_bias_instability: float = 0.0  # rad/s, 1 sigma of the Gauss-Markov state
    gyro_bias_instability_tau_s: float = 3600.0
    gyro_quantization: float = 0.0  # rad
    gyro_range: float = math.radians(100.0)  # rad/s
    accel_bias: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_scale_factor: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_misalignment: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    accel_vrw: float = 0.0  # m/s/sqrt(s)
    accel_bias_instability: float = 0.0  # m/s^2
    accel_bias_instability_tau_s: float = 3600.0
    accel_quantization: float = 0.0  # m/s
    accel_range: float = 4.0 * G0  # m/s^2
    lever_arm: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, sensor frame
    table_angle_offset: float = 0.0  # rad, reported minus true table angle
    table_angle_cyclic: float = 0.0  # rad, amplitude of the once-per-revolution encoder error
    table_time_offset: float = 0.0  # s, reported table angle is the angle this long before the IMU sample
    description: str = ""

    @property
    def has_lever_arm(self) -> bool:
        return bool(np.any(self.lever_arm))

    @property
    def has_table_errors(self) -> bool:
        return bool(self.table_angle_offset or self.table_angle_cyclic or self.table_time_offset)

    @property
    def is_ideal(self) -> bool:
        """No sensor errors (the lever arm and the table terms are not sensor errors: see the module doc)."""
        arrays = (self.gyro_bias, self.gyro_scale_factor, self.gyro_scale_factor_asym, self.gyro_installation,
                  self.accel_bias, self.accel_scale_factor, self.accel_misalignment)
        scalars = (self.gyro_arw, self.gyro_bias_instability, self.gyro_quantization, self.accel_vrw,
                   self.accel_bias_instability, self.accel_quantization)
        return not any(np.any(a) for a in arrays) and not any(scalars)

    def replace(self, **changes) -> "ImuErrors":
        from dataclasses import replace
        return replace(self, **changes)


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def toml_key(key) -> str:
    """A key as TOML writes it, for the field path of a message: bare (``0name``, ``rate_dps``)
    when TOML allows it, else a quoted string (``"a b"``), so an unknown key holding a dot, a
    colon or a space cannot be mistaken for a path. The campaign and device loaders use it too."""
    key = str(key)
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key, ensure_ascii=False)


def imu_errors_from_dict(doc: dict, name: str = "custom") -> ImuErrors:
    """Validate a parsed spec document (TOML tables) and convert it to SI."""
    if not isinstance(doc, dict):
        raise SpecError("spec: expected a table")
    for key in doc:
        if key not in TOP_FIELDS:
            raise SpecError(f"{toml_key(key)}: unknown key; expected [gyro], [accel], [mounting] and [table] tables")
    out: dict = {"name": str(doc.get("name", name)), "description": str(doc.get("description", ""))}
    for section, allowed in (("gyro", GYRO_FIELDS), ("accel", ACCEL_FIELDS), ("mounting", MOUNTING_FIELDS),
                             ("table", TABLE_FIELDS)):
        table = doc.get(section, {})
        if not isinstance(table, dict):
            raise SpecError(f"{section}: expected a table")
        for key in table:
            if key not in allowed:
                hint = _UNIT_HINTS.get(key)
                why = f"; did you mean {hint}?" if hint else f"; known fields: {', '.join(sorted(allowed))}"
                raise SpecError(f"{section}.{toml_key(key)}: unknown key{why}")
    g = doc.get("gyro", {})
    a = doc.get("accel", {})
    if "bias_dph" in g:
        out["gyro_bias"] = _vector3("gyro", "bias_dph", g["bias_dph"]) * DEG_PER_H
    if "scale_factor_ppm" in g:
        out["gyro_scale_factor"] = _vector3("gyro", "scale_factor_ppm", g["scale_factor_ppm"]) * 1e-6
    if "scale_factor_asym_ppm" in g:
        out["gyro_scale_factor_asym"] = _vector3("gyro", "scale_factor_asym_ppm", g["scale_factor_asym_ppm"]) * 1e-6
    if "installation_arcsec" in g:
        out["gyro_installation"] = _pairs("gyro", "installation_arcsec", g["installation_arcsec"])
    if "arw_dpsh" in g:
        out["gyro_arw"] = _scalar("gyro", "arw_dpsh", g["arw_dpsh"]) * math.radians(1.0) / 60.0
    if "bias_instability_dph" in g:
        out["gyro_bias_instability"] = _scalar("gyro", "bias_instability_dph", g["bias_instability_dph"]) * DEG_PER_H
    if "bias_instability_tau_s" in g:
        out["gyro_bias_instability_tau_s"] = _scalar("gyro", "bias_instability_tau_s", g["bias_instability_tau_s"], positive=True)
    if "quantization_urad" in g:
        out["gyro_quantization"] = _scalar("gyro", "quantization_urad", g["quantization_urad"]) * 1e-6
    if "range_dps" in g:
        out["gyro_range"] = math.radians(_scalar("gyro", "range_dps", g["range_dps"], positive=True))
    if "bias_ug" in a:
        out["accel_bias"] = _vector3("accel", "bias_ug", a["bias_ug"]) * UG
    if "scale_factor_ppm" in a:
        out["accel_scale_factor"] = _vector3("accel", "scale_factor_ppm", a["scale_factor_ppm"]) * 1e-6
    if "misalignment_arcsec" in a:
        out["accel_misalignment"] = _pairs("accel", "misalignment_arcsec", a["misalignment_arcsec"])
    if "vrw_ugpsqrthz" in a:
        out["accel_vrw"] = _scalar("accel", "vrw_ugpsqrthz", a["vrw_ugpsqrthz"]) * UG
    if "bias_instability_ug" in a:
        out["accel_bias_instability"] = _scalar("accel", "bias_instability_ug", a["bias_instability_ug"]) * UG
    if "bias_instability_tau_s" in a:
        out["accel_bias_instability_tau_s"] = _scalar("accel", "bias_instability_tau_s", a["bias_instability_tau_s"], positive=True)
    if "quantization_umps" in a:
        out["accel_quantization"] = _scalar("accel", "quantization_umps", a["quantization_umps"]) * 1e-6
    if "range_g" in a:
        out["accel_range"] = _scalar("accel", "range_g", a["range_g"], positive=True) * G0
    m = doc.get("mounting", {})
    if "lever_arm_m" in m:
        if not isinstance(m["lever_arm_m"], (list, tuple)):
            raise SpecError(f"mounting.lever_arm_m: expected 3 numbers (x, y, z), got {m['lever_arm_m']!r}")
        arm = _vector3("mounting", "lever_arm_m", m["lever_arm_m"])
        if np.any(np.abs(arm) > 10.0):
            raise SpecError(f"mounting.lever_arm_m: each component must be within ±10 m, got {list(arm)}")
        out["lever_arm"] = arm
    t = doc.get("table", {})
    if "angle_offset_arcsec" in t:
        out["table_angle_offset"] = _scalar("table", "angle_offset_arcsec", t["angle_offset_arcsec"], minimum=None) * ARCSEC
    if "angle_cyclic_arcsec" in t:
        out["table_angle_cyclic"] = _scalar("table", "angle_cyclic_arcsec", t["angle_cyclic_arcsec"], minimum=None) * ARCSEC
    if "time_offset_ms" in t:
        dt_ms = _scalar("table", "time_offset_ms", t["time_offset_ms"], minimum=None)
        if abs(dt_ms) > 1000.0:
            raise SpecError(f"table.time_offset_ms: must be within ±1000 ms, got {dt_ms:g}")
        out["table_time_offset"] = dt_ms * 1e-3
    return ImuErrors(**out)


# --------------------------------------------------------------------------- presets and files
def read_toml(path: str | Path, where: str) -> tuple[str, dict]:
    """(text, document) of a TOML file; any reason it cannot be had is one SpecError line that
    begins with ``where`` (the IMU spec, a calibration, a campaign and a device file all read so)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"{where}: cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"{where}: {path} is not UTF-8 text (byte {exc.start})") from None
    except ValueError as exc:  # e.g. a NUL in the path
        raise SpecError(f"{where}: cannot read {str(path)!r}: {exc}") from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{where}: {path} is not valid TOML: {exc}") from None


PRESETS = ("ideal", "paper-group1", "paper-group2", "paper-group3", "harbin-fog")


def load_imu_spec(spec: str | Path) -> ImuErrors:
    """A preset name or a TOML path -> ImuErrors. Raises SpecError naming the field."""
    spec = str(spec)
    if spec in PRESETS:
        text = resources.files("nav.imu_presets").joinpath(f"{spec}.toml").read_text()
        name = spec
    else:
        path = Path(spec)
        if "\x00" in spec:
            raise SpecError(f"imu: {spec!r} is not a file name (NUL byte)")
        if not path.suffix == ".toml" and not path.exists():
            raise SpecError(f"imu: unknown preset {spec!r}; presets are {', '.join(PRESETS)}, or give a .toml path")
        _, doc = read_toml(path, "imu")
        return imu_errors_from_dict(doc, name=path.stem)
    return imu_errors_from_dict(tomllib.loads(text), name=name)
