"""The ship the virtual bench sails on: the ``[ship]`` table of a campaign (and of ``bench simulate
--ship FILE``), checked on load, made into a ``sim_backends.trajectory.ShipTrajectory``.

    [ship]
    mode = "moored"          # waves only, at the site of [site]
    mode = "route"           # waypoints = [[lat_deg, lon_deg], ...], speed_kn, turn_rate_dps:
                             # sailed in order and back again, moored at the first for the alignment
    mode = "track"           # file = "trip.nmea" | "trip.gpx" (relative to the TOML), smoothing_s:
                             # a recorded GNSS track replayed as the truth path
    [ship.waves]             # sinusoids; a missing one is zero
    roll_deg, roll_period_s, pitch_deg, pitch_period_s, yaw_deg, yaw_period_s, heave_m, heave_period_s

A route or a track starts where it starts (its first waypoint or fix): ``[site]`` then gives only
the heading of a moored ship. Every error is one line naming the field.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from bench import checks
from drivers.gps_nmea.codec import KNOT_MPS
from sim_backends import trajectory
from sim_backends.trajectory import ShipTrajectory, Waves

MODES = ("moored", "route", "track")
_KEYS = {"moored": {"mode"}, "route": {"mode", "waypoints", "speed_kn", "turn_rate_dps"},
         "track": {"mode", "file", "smoothing_s"}}
_WAVES = (("roll", "roll_deg", "roll_period_s"), ("pitch", "pitch_deg", "pitch_period_s"),
          ("yaw", "yaw_deg", "yaw_period_s"), ("heave", "heave_m", "heave_period_s"))
MAX_SPEED_KN = 60.0  # a fast patrol boat; beyond it a typo (m/s for kn, or km/h)
MAX_TURN_RATE_DPS = 20.0
DEFAULT_TURN_RATE_DPS = 1.0
DEFAULT_SMOOTHING_S = 30.0


@dataclass(frozen=True)
class ShipSpec:
    """A checked ``[ship]`` table: what it says, before it is bound to a site and an alignment."""

    mode: str
    waves: Waves
    waypoints_deg: tuple[tuple[float, float], ...] = ()
    speed_mps: float = 0.0
    turn_rate_dps: float = DEFAULT_TURN_RATE_DPS
    track_file: Path | None = None
    smoothing_s: float = DEFAULT_SMOOTHING_S

    @property
    def moving(self) -> bool:
        return self.mode != "moored"

    def start_deg(self) -> tuple[float, float] | None:
        """Where a route or a track begins (lat, lon in degrees); None for a moored ship (the site)."""
        if self.mode == "route":
            return self.waypoints_deg[0]
        if self.mode == "track":
            track = read_track(self.track_file)
            return math.degrees(track[1][0]), math.degrees(track[2][0])
        return None

    def trajectory(self, lat_rad: float, lon_rad: float, height_m: float, heading_rad: float,
                   moored_s: float) -> ShipTrajectory:
        """The ship as the truth world sails it; a moored ship lies at (lat, lon, heading); a route
        waits ``moored_s`` (the alignment) at its first waypoint."""
        if self.mode == "moored":
            return trajectory.moored(lat_rad, lon_rad, height_m, heading_rad, self.waves)
        if self.mode == "route":
            points = [(math.radians(a), math.radians(b)) for a, b in self.waypoints_deg]
            return trajectory.route(points, self.speed_mps, self.turn_rate_dps, height_m=height_m,
                                    waves=self.waves, moored_s=moored_s)
        times_s, lat, lon = read_track(self.track_file)
        return trajectory.track(times_s, lat, lon, height_m=height_m, waves=self.waves,
                                smoothing_s=self.smoothing_s)


def ship_from_table(section, where: str = "ship", base_dir: Path = Path(".")) -> ShipSpec:
    """Check a parsed ``[ship]`` table (one ValueError line naming the field) into a ShipSpec."""
    checks.table(section, where)
    if "mode" not in section:
        raise ValueError(f"{where}.mode: missing; one of {', '.join(MODES)}")
    mode = checks.string(section["mode"], f"{where}.mode")
    if mode not in MODES:
        raise ValueError(f"{where}.mode: {mode!r}; one of {', '.join(MODES)}")
    checks.reject_unknown(section, _KEYS[mode] | {"waves"}, where)
    waves = _waves(section.get("waves", {}), f"{where}.waves")
    if mode == "moored":
        return ShipSpec(mode, waves)
    if mode == "route":
        if "waypoints" not in section:
            raise ValueError(f"{where}.waypoints: missing (a route needs at least two [lat_deg, lon_deg])")
        waypoints = _waypoints(section["waypoints"], f"{where}.waypoints")
        if "speed_kn" not in section:
            raise ValueError(f"{where}.speed_kn: missing")
        speed_kn = checks.number(section["speed_kn"], f"{where}.speed_kn", minimum=0.0, maximum=MAX_SPEED_KN,
                                 unit=" kn")
        turn = checks.number(section.get("turn_rate_dps", DEFAULT_TURN_RATE_DPS), f"{where}.turn_rate_dps",
                             maximum=MAX_TURN_RATE_DPS, unit=" °/s")
        if not turn > 0:
            raise ValueError(f"{where}.turn_rate_dps: must be > 0 to sail between waypoints, got {turn:g}")
        return ShipSpec(mode, waves, waypoints, speed_kn * KNOT_MPS, turn)
    if "file" not in section:
        raise ValueError(f"{where}.file: missing (an NMEA file of GGA/RMC, or a GPX file)")
    path = Path(checks.string(section["file"], f"{where}.file"))
    path = path if path.is_absolute() else base_dir / path
    smoothing = checks.number(section.get("smoothing_s", DEFAULT_SMOOTHING_S), f"{where}.smoothing_s",
                              positive=True, maximum=3600.0, unit=" s")
    read_track(path, f"{where}.file")  # now: a bad file is an error before anything runs
    return ShipSpec(mode, waves, track_file=path, smoothing_s=smoothing)


def load_ship_file(path: str | Path) -> ShipSpec:
    """``bench simulate --ship FILE``: a TOML file with a ``[ship]`` table, as in a campaign."""
    from nav.imu_spec import read_toml

    path = Path(path)
    _, doc = read_toml(path, "ship")
    checks.reject_unknown(doc, ("ship",), "")
    if "ship" not in doc:
        raise ValueError(f"ship: {path} has no [ship] table")
    return ship_from_table(doc["ship"], "ship", path.parent)


def _waves(section, where: str) -> Waves:
    checks.table(section, where)
    checks.reject_unknown(section, [key for _, a, p in _WAVES for key in (a, p)], where)
    values = {}
    for name, amplitude_key, period_key in _WAVES:
        amplitude = checks.number(section.get(amplitude_key, 0.0), f"{where}.{amplitude_key}", minimum=0.0,
                                  maximum=10.0 if name == "heave" else 45.0)
        period = None
        if period_key in section:
            period = checks.number(section[period_key], f"{where}.{period_key}", minimum=1.0, maximum=600.0,
                                   unit=" s")
        elif amplitude:
            raise ValueError(f"{where}.{period_key}: missing (a {name} of {amplitude:g} needs its period)")
        values[name] = (amplitude, period)
    kwargs = {}
    for name, (amplitude, period) in values.items():
        amp_field = "heave_amplitude_m" if name == "heave" else f"{name}_amplitude_deg"
        kwargs[amp_field] = amplitude
        if period is not None:
            kwargs[f"{name}_period_s"] = period
    return Waves(**kwargs)


def _waypoints(value, where: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(value, list) or len(value) < 2:
        raise ValueError(f"{where}: expected at least two [lat_deg, lon_deg] points")
    points = []
    for i, point in enumerate(value):
        if not isinstance(point, list) or len(point) != 2:
            raise ValueError(f"{where}[{i}]: expected [lat_deg, lon_deg], got {point!r}")
        lat = checks.number(point[0], f"{where}[{i}][0]")
        lon = checks.number(point[1], f"{where}[{i}][1]")
        if not -90.0 < lat < 90.0:
            raise ValueError(f"{where}[{i}]: latitude {lat:g}° is off the globe (|lat| < 90°)")
        if not -180.0 <= lon <= 180.0:
            raise ValueError(f"{where}[{i}]: longitude {lon:g}° is off the globe (-180° to 180°)")
        if points and (lat, lon) == points[-1]:
            raise ValueError(f"{where}[{i}]: the same point as the one before it")
        points.append((lat, lon))
    if points[0] == points[-1] and len(points) == 2:
        raise ValueError(f"{where}: the two points are the same")
    return tuple(points)


# --------------------------------------------------------------------------- recorded tracks
def read_track(path: Path, where: str = "ship.file"):
    """(times_s from the first fix, lat_rad, lon_rad) of the valid fixes in an NMEA (GGA/RMC) or GPX
    file, in time order, one per epoch; lines that do not parse are skipped (a recorded track has
    some). Fewer than two valid fixes is an error."""
    import numpy as np

    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ValueError(f"{where}: cannot read {path}: {exc.strerror or exc}") from None
    fixes = _gpx_fixes(data, where) if data.lstrip()[:5] in (b"<?xml", b"<gpx ", b"<gpx>") else _nmea_fixes(data)
    by_time: dict[float, tuple[float, float]] = {}
    for t, lat, lon in fixes:
        by_time.setdefault(t, (lat, lon))  # GGA and RMC of one epoch: one fix
    if len(by_time) < 2:
        raise ValueError(f"{where}: {path} holds {len(by_time)} valid fix(es); a track needs at least two")
    times = np.array(sorted(by_time))
    lat = np.radians([by_time[t][0] for t in times])
    lon = np.radians([by_time[t][1] for t in times])
    return times - times[0], lat, lon


def _nmea_fixes(data: bytes) -> list[tuple[float, float, float]]:
    """(seconds, lat_deg, lon_deg) from GGA and RMC. Both carry the time of day; a step back by
    more than 12 h is a midnight crossing (a track is replayed relative to its first fix, so the
    date itself does not matter)."""
    from pynmeagps import NMEAReader

    fixes, last_tod, day = [], None, 0
    for raw in data.splitlines():
        line = raw.strip()
        if not line.startswith(b"$"):
            continue
        try:
            msg = NMEAReader.parse(line.decode("ascii"))
            identity = getattr(msg, "msgID", "")
            if identity not in ("GGA", "RMC") or msg.lat == "" or msg.time == "":
                continue
            if (identity == "RMC" and msg.status != "A") or (identity == "GGA" and msg.quality in (0, "")):
                continue  # a receiver's "no fix"
            tod = msg.time.hour * 3600 + msg.time.minute * 60 + msg.time.second + msg.time.microsecond * 1e-6
            lat, lon = float(msg.lat), float(msg.lon)
        except Exception:  # noqa: BLE001 - a corrupt line in a recording: skipped, as a receiver would
            continue
        if last_tod is not None and tod < last_tod - 43200.0:
            day += 1
        last_tod = tod
        fixes.append((day * 86400.0 + tod, lat, lon))
    return fixes


def _gpx_fixes(data: bytes, where: str) -> list[tuple[float, float, float]]:
    try:
        root = ElementTree.fromstring(data)
    except ElementTree.ParseError as exc:
        raise ValueError(f"{where}: not a GPX file ({exc})") from None
    fixes = []
    for point in root.iter():
        if not point.tag.endswith("trkpt"):
            continue
        when = next((child.text for child in point if child.tag.endswith("time")), None)
        try:
            lat, lon = float(point.attrib["lat"]), float(point.attrib["lon"])
            t = datetime.fromisoformat((when or "").strip().replace("Z", "+00:00"))
        except (KeyError, ValueError):
            continue  # a point without a position or a time cannot be replayed
        if t.tzinfo is None:
            t = t.replace(tzinfo=timezone.utc)
        fixes.append((t.timestamp(), lat, lon))
    return fixes
