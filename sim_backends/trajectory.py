"""Ship mode of the truth world: heading/speed legs with smooth turns, roll/pitch/yaw/heave
waves, the IMU turned on the ship's table, optionally off the table axis by a lever arm.

Kinematics (n = ENU, b = right-forward-up, course over ground chi clockwise from north,
attitude heading psi = chi + yaw wave):

  v^n        = [V sin chi, V cos chi, dh/dt]        (the yaw wave turns the hull, not the track)
  C_b_n      = Rz(-psi) Rx(pitch) Ry(roll)
  omega_nb^b = [cr p' - sr cp A', r' + sp A', sr p' + cr cp A'],  A = -psi
  omega_is^s = Rz(-theta) (C_n_b (omega_ie^n + omega_en^n) + omega_nb^b) + [0, 0, theta']
  f^s        = Rz(-theta) C_n_b (dv^n/dt + (2 omega_ie^n + omega_en^n) x v^n - g^n)

(Groves 2013 §5.4 for the ENU specific-force equation). Course and speed are
piecewise-constant second derivative, like the table (turns use the same
trapezoidal profile at a turn rate and yaw acceleration), so every sample is
split at every breakpoint and integrated with 3-point Gauss-Legendre on each
smooth part; the waves are sinusoids starting at zero phase. Truth latitude/longitude
integrate the velocity with the same quadrature (their change inside a sample,
~1e-9 rad, makes the radii constant there to 1e-11).

Lever arm: the IMU point P is fixed in s at r^s from the point O on the table axis (O is the
ship's reference point, fixed in b, and the truth position/velocity are O's). Rigid-body
acceleration (Titterton & Weston 2004 §3.4; Savage, Strapdown Analytics §6.1.1):

  a_P = a_O + omega_dot x r + omega x (omega x r),  omega = omega_is^s,

so each sample's dv gains (omega(t_b+) - omega(t_a+)) x r (exact, rate steps of the table
included; the table is at rest before t = 0, as in imu_truth.lever_arm_increments) plus the
Gauss-Legendre quadrature of omega x (omega x r) at the same nodes. Unlike the stationary
model this keeps the Earth-rate term u x (u x r) (~Omega^2 |r|, 5e-10 m/s^2 at 0.1 m). Gravity
is taken at O (its gradient over 0.1 m is 3e-8 m/s^2).

Profiles come from three factories besides plain legs: ``moored`` (waves only), ``route``
(waypoints in order and back again, planned by dead reckoning along rhumb lines on the
ellipsoid) and ``track`` (a recorded GNSS track replayed through C1 quadratic splines).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from nav import earth
from sim_backends.motion import angle_rate_at, move_duration_s, move_pieces

_GL_X = np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
_GL_W = np.array([5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0])

# Columns of the truth rows ``ship_increments`` writes (all of point O, the ship's reference point).
TRUTH_COLUMNS = (
    "t_s", "lat_rad", "lon_rad", "height_m",
    "v_east_mps", "v_north_mps", "v_up_mps",
    "heading_rad",  # attitude heading, clockwise from north: course over ground + yaw wave
    "pitch_rad", "roll_rad",
    "table_angle_rad",  # unwrapped
    "omega_nb_b_x_rad_s", "omega_nb_b_y_rad_s", "omega_nb_b_z_rad_s",  # the hull's rate over n, in b
)
(TR_T, TR_LAT, TR_LON, TR_H, TR_VE, TR_VN, TR_VU, TR_HEADING, TR_PITCH, TR_ROLL, TR_THETA,
 TR_WX, TR_WY, TR_WZ) = range(len(TRUTH_COLUMNS))


@dataclass(frozen=True)
class Leg:
    heading_deg: float
    speed_mps: float
    duration_s: float


@dataclass(frozen=True)
class Waves:
    roll_amplitude_deg: float = 0.0
    roll_period_s: float = 10.0
    pitch_amplitude_deg: float = 0.0
    pitch_period_s: float = 7.0
    heave_amplitude_m: float = 0.0
    heave_period_s: float = 8.0
    yaw_amplitude_deg: float = 0.0  # the hull's attitude only: the course over ground is the profile's
    yaw_period_s: float = 10.0

    def __post_init__(self):
        for name in ("roll", "pitch", "heave", "yaw"):
            amp = getattr(self, f"{name}_amplitude_{'m' if name == 'heave' else 'deg'}")
            period = getattr(self, f"{name}_period_s")
            if not math.isfinite(amp):
                raise ValueError(f"waves.{name}_amplitude: must be a finite number, got {amp}")
            if not (math.isfinite(period) and period > 0):
                raise ValueError(f"waves.{name}_period_s: must be a finite number > 0, got {period}")


@dataclass(frozen=True)
class RoutePlan:
    """What ``route`` was asked for; the legs are planned from it as far as a run needs."""
    waypoints_rad: tuple[tuple[float, float], ...]
    speed_mps: float
    moored_s: float = 0.0


@dataclass(frozen=True)
class ShipTrajectory:
    """A ship's course/speed profile (one of: ``legs``, ``pieces``, ``route``) and its waves.

    ``pieces``: precomputed (course pieces, speed pieces) as tuples of [t, value, rate, accel]
    rows (rad, clockwise; m/s), as ``track`` builds them. ``route``: planned into legs by
    ``planned_legs`` up to the run's length.
    """
    legs: tuple[Leg, ...]
    lat_rad: float
    lon_rad: float
    height_m: float = 0.0
    turn_rate_dps: float = 1.0
    yaw_accel_dps2: float = 0.2
    speed_accel_mps2: float = 0.05
    waves: Waves = field(default_factory=Waves)
    pieces: tuple[tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...]] | None = None
    route: RoutePlan | None = None

    def __post_init__(self):
        given = sum((bool(self.legs), self.pieces is not None, self.route is not None))
        if given == 0:
            raise ValueError("legs: at least one leg")
        if given > 1:
            raise ValueError("legs: give exactly one of legs, pieces, route")
        for i, leg in enumerate(self.legs):
            if leg.speed_mps < 0:
                raise ValueError(f"legs[{i}].speed_mps: must be >= 0")
            if not leg.duration_s > 0:
                raise ValueError(f"legs[{i}].duration_s: must be > 0")
        for name in ("turn_rate_dps", "yaw_accel_dps2", "speed_accel_mps2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        if self.pieces is not None:
            for name, p in zip(("course", "speed"), self.pieces):
                a = np.asarray(p, dtype=float)
                if a.ndim != 2 or a.shape[1] != 4 or len(a) == 0 or a[0, 0] != 0.0 or np.any(np.diff(a[:, 0]) <= 0):
                    raise ValueError(f"pieces: {name} pieces must be rows [t, value, rate, accel] from t = 0, "
                                     "times strictly increasing")

    def planned_legs(self, until_s: float | None = None) -> tuple[Leg, ...]:
        """The legs sailed: ``legs``, or a route's legs planned until ``until_s`` (default: one
        cycle out and back); the last leg lasts for ever."""
        if self.route is None:
            return self.legs
        return _plan_route(self, until_s)

    def profiles(self, until_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Course pieces [t, chi, chi', chi''] (rad, clockwise) and speed pieces [t, V, V', 0].

        Each leg's change of heading (the shorter way round) and speed starts at the
        end of the previous leg; the last leg lasts for ever. ``until_s``: how long the run
        is (a route is planned that far; plain legs and pieces ignore it).
        """
        if self.pieces is not None:
            return np.array(self.pieces[0], dtype=float), np.array(self.pieces[1], dtype=float)
        legs = self.planned_legs(until_s)
        return _leg_profiles(legs, self.turn_rate_dps, self.yaw_accel_dps2, self.speed_accel_mps2)

    def wave_params(self) -> np.ndarray:
        w = self.waves
        return np.array([
            math.radians(w.roll_amplitude_deg), 2 * math.pi / w.roll_period_s,
            math.radians(w.pitch_amplitude_deg), 2 * math.pi / w.pitch_period_s,
            w.heave_amplitude_m, 2 * math.pi / w.heave_period_s,
            math.radians(w.yaw_amplitude_deg), 2 * math.pi / w.yaw_period_s,
        ])


def _leg_profiles(legs, turn_rate_dps, yaw_accel_dps2, speed_accel_mps2) -> tuple[np.ndarray, np.ndarray]:
    heading = [(0.0, math.radians(legs[0].heading_deg), 0.0, 0.0)]
    speed = [(0.0, legs[0].speed_mps, 0.0, 0.0)]
    t = 0.0
    psi, v = heading[0][1], speed[0][1]
    for prev, leg in zip(legs, legs[1:]):
        t += prev.duration_s
        d_psi = (math.radians(leg.heading_deg) - psi + math.pi) % (2 * math.pi) - math.pi
        rate, accel = math.radians(turn_rate_dps), math.radians(yaw_accel_dps2)
        heading += move_pieces(t, psi, d_psi, rate, accel)
        if d_psi:
            heading.append((t + move_duration_s(d_psi, rate, accel), psi + d_psi, 0.0, 0.0))
        psi += d_psi
        dv = leg.speed_mps - v
        if dv:
            ramp = abs(dv) / speed_accel_mps2
            speed.append((t, v, math.copysign(speed_accel_mps2, dv), 0.0))
            speed.append((t + ramp, leg.speed_mps, 0.0, 0.0))
        v = leg.speed_mps
    return np.array(heading), np.array(speed)


# ---------------------------------------------------------------------------------------------
# factories

def _check_position(name: str, lat: float, lon: float) -> None:
    if not (math.isfinite(lat) and abs(lat) < math.pi / 2):
        raise ValueError(f"{name}: latitude must be strictly between -90 and 90 degrees, got {lat!r} rad")
    if not (math.isfinite(lon) and abs(lon) <= math.pi):
        raise ValueError(f"{name}: longitude must be within ±180 degrees, got {lon!r} rad")


def _check_finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name}: must be a finite number, got {value!r}")


def moored(lat_rad: float, lon_rad: float, height_m: float, heading_rad: float, waves: Waves,
           duration_s: float | None = None) -> ShipTrajectory:
    """A ship at rest on the water (speed 0) at a heading, moving with the waves only.

    ``duration_s``: how long it lies there (None: for ever; a single leg lasts for ever anyway,
    the value only matters when its legs are extended).
    """
    _check_position("lat_rad/lon_rad", lat_rad, lon_rad)
    _check_finite("height_m", height_m)
    _check_finite("heading_rad", heading_rad)
    if duration_s is not None and not (duration_s > 0):
        raise ValueError(f"duration_s: must be > 0, got {duration_s!r}")
    if not isinstance(waves, Waves):
        raise ValueError(f"waves: expected a Waves, got {type(waves).__name__}")
    leg = Leg(math.degrees(heading_rad), 0.0, math.inf if duration_s is None else float(duration_s))
    return ShipTrajectory(legs=(leg,), lat_rad=lat_rad, lon_rad=lon_rad, height_m=height_m, waves=waves)


def route(waypoints_rad, speed_mps: float, turn_rate_dps: float, height_m: float = 0.0,
          waves: Waves = Waves(), moored_s: float = 0.0, yaw_accel_dps2: float = 0.2,
          speed_accel_mps2: float = 0.05) -> ShipTrajectory:
    """Sail waypoint 0 -> 1 -> ... -> last -> ... -> 0, and again, for as long as the run lasts.

    The ship lies at waypoint 0 for ``moored_s`` (speed 0, heading toward waypoint 1: the
    alignment), then gets under way (speed ramp at ``speed_accel_mps2``; with ``moored_s`` = 0 it
    is under way at ``speed_mps`` from t = 0). Every leg starts at a waypoint with the profile's
    smooth turn (``turn_rate_dps``, ``yaw_accel_dps2``) toward the next one; the course after the
    turn is the rhumb-line bearing from where the turn ends to the next waypoint, found by
    iterating the turn's dead reckoning (WGS-84 radii at height_m), and the leg lasts until the
    rhumb-line distance is sailed. So the planned track passes through every waypoint, and the
    truth (which integrates the same profile) passes within 1e-5 V/omega of it (measured 4e-5 m
    at 8 kn, 1 deg/s, 236 m turn radius, over 4 h; tests/sim_backends/test_trajectory.py): the
    planner integrates each turn on the pieces ``profiles`` builds, Gauss-Legendre on 1 s steps,
    and each straight in closed form. The ship cuts no corners: a turn of D ends up to
    (V/omega)(1 - cos D) <= 2 V/omega off the line between the waypoints, and the leg heads from
    there straight for the next one.
    ``speed_mps`` = 0 leaves the ship moored at waypoint 0. Waypoints a few turn radii apart make
    the ship loop onto them (found by a bracketing search, seconds for 72 h instead of
    milliseconds); where no course after the turn reaches the next waypoint the planning raises.
    """
    wps = [tuple(float(x) for x in wp) for wp in waypoints_rad]
    if len(wps) < 2:
        raise ValueError(f"waypoints_rad: at least two waypoints, got {len(wps)}")
    for i, wp in enumerate(wps):
        if len(wp) != 2:
            raise ValueError(f"waypoints_rad[{i}]: expected (lat_rad, lon_rad), got {wp!r}")
        _check_position(f"waypoints_rad[{i}]", *wp)
    for i in range(1, len(wps)):
        if wps[i] == wps[i - 1]:
            raise ValueError(f"waypoints_rad[{i}]: the same as waypoint {i - 1}")
    if not (math.isfinite(speed_mps) and speed_mps >= 0):
        raise ValueError(f"speed_mps: must be a finite number >= 0, got {speed_mps!r}")
    if not (math.isfinite(turn_rate_dps) and turn_rate_dps > 0):
        raise ValueError(f"turn_rate_dps: must be a finite number > 0, got {turn_rate_dps!r}")
    _check_finite("height_m", height_m)
    if not (math.isfinite(moored_s) and moored_s >= 0):
        raise ValueError(f"moored_s: must be a finite number >= 0, got {moored_s!r}")
    for name, value in (("yaw_accel_dps2", yaw_accel_dps2), ("speed_accel_mps2", speed_accel_mps2)):
        if not (value > 0):
            raise ValueError(f"{name}: must be > 0, got {value!r}")
    ship = ShipTrajectory(legs=(), lat_rad=wps[0][0], lon_rad=wps[0][1], height_m=height_m,
                          turn_rate_dps=turn_rate_dps, yaw_accel_dps2=yaw_accel_dps2,
                          speed_accel_mps2=speed_accel_mps2, waves=waves,
                          route=RoutePlan(tuple(wps), float(speed_mps), float(moored_s)))
    # plan now, so impossible geometry is an error here: two cycles, as the second arrives at
    # waypoint 0 from waypoint 1's side (not from the mooring) and every later one repeats it
    _plan_route(ship, None, cycles=2)
    return ship


def _radii_h(lat, h):
    r_m, r_n = earth.radii(lat)
    return r_m + h, r_n + h


_GL8_X, _GL8_W = np.polynomial.legendre.leggauss(8)


def rhumb(lat1: float, lon1: float, lat2: float, lon2: float, height_m: float = 0.0) -> tuple[float, float]:
    """Bearing (rad, clockwise from north) and length (m) of the constant-heading line on the
    ellipsoid (at height_m) from point 1 to point 2, the shorter way in longitude.

    Along a constant heading b: dL/ds = cos b / (R_M + h), dlon/ds = sin b / ((R_N + h) cos L), so
    tan b = dlon / Q with Q = int (R_M + h) / ((R_N + h) cos L) dL and s = hypot(M, k dlon),
    M = int (R_M + h) dL, k = M / Q (8-point Gauss-Legendre in L: exact to rounding here).
    """
    d_lon = (lon2 - lon1 + math.pi) % (2 * math.pi) - math.pi
    d_lat = lat2 - lat1
    if d_lat == 0.0:
        k = _radii_h(lat1, height_m)[1] * math.cos(lat1)
        m = 0.0
    else:
        lats = 0.5 * (lat1 + lat2) + 0.5 * d_lat * _GL8_X
        r_m = np.array([_radii_h(x, height_m)[0] for x in lats])
        r_n = np.array([_radii_h(x, height_m)[1] for x in lats])
        m = 0.5 * d_lat * float(np.dot(_GL8_W, r_m))
        q = 0.5 * d_lat * float(np.dot(_GL8_W, r_m / (r_n * np.cos(lats))))
        k = m / q
    east = k * d_lon
    return math.atan2(east, m) % (2 * math.pi), math.hypot(east, m)


_GL5_X, _GL5_W = np.polynomial.legendre.leggauss(5)


def _radii_h_vec(lat, h):
    s = np.sin(lat)
    w2 = 1.0 - earth.E2 * s * s
    w = np.sqrt(w2)
    return earth.A * (1.0 - earth.E2) / (w2 * w) + h, earth.A / w + h


def _dead_reckon(lat, lon, h, heading, speed, t0, t1):
    """Position after sailing the course/speed pieces from t0 to t1: Gauss-Legendre (5 nodes) on
    <= 1 s steps between the pieces' breakpoints, WGS-84 radii at the running latitude."""
    if t1 <= t0:
        return lat, lon
    breaks = sorted({t0, t1, *[float(x) for x in heading[:, 0] if t0 < x < t1],
                     *[float(x) for x in speed[:, 0] if t0 < x < t1]})
    edges = [np.linspace(a, b, max(1, math.ceil(b - a)) + 1)[:-1] for a, b in zip(breaks[:-1], breaks[1:])]
    edges = np.concatenate(edges + [[t1]])
    left, right = edges[:-1], edges[1:]
    half = 0.5 * (right - left)
    tq = (0.5 * (left + right))[:, None] + half[:, None] * _GL5_X[None, :]
    # no node sits on a breakpoint, so the piece found for each node is the one active there
    chi, _ = angle_rate_at(heading, tq)
    i = np.clip(np.searchsorted(speed[:, 0], tq, side="right") - 1, 0, len(speed) - 1)
    v = speed[i, 1] + speed[i, 2] * (tq - speed[i, 0])
    d_n = np.sum(_GL5_W * v * np.cos(chi), axis=1) * half
    d_e = np.sum(_GL5_W * v * np.sin(chi), axis=1) * half
    lat_mid = np.full(len(d_n), float(lat))
    for _ in range(2):  # the second pass takes the radii at the first pass's latitudes
        d_lat = d_n / _radii_h_vec(lat_mid, h)[0]
        lat_mid = lat + np.concatenate([[0.0], np.cumsum(d_lat)[:-1]]) + 0.5 * d_lat
    r_m, r_n = _radii_h_vec(lat_mid, h)
    return lat + float(np.sum(d_n / r_m)), lon + float(np.sum(d_e / (r_n * np.cos(lat_mid))))


def _plan_route(ship: ShipTrajectory, until_s: float | None, cycles: int = 1) -> tuple[Leg, ...]:
    """Legs toward each waypoint in turn (see ``route``), planned from where the plan says the ship is.

    The turn and speed ramp are dead-reckoned on the very pieces ``profiles`` will build from
    the legs (``_leg_profiles`` of the legs so far), so the plan and the truth differ only by
    quadrature. A turn of more than 0.9 pi (the reversal at the route's end) is split into two
    halves with 1 s straight between them: the legs' shorter-way rule cannot say which way a
    half-circle goes, and the bearing iteration would flip between the two.
    """
    plan = ship.route
    wps = plan.waypoints_rad
    n = len(wps)
    cycle = list(range(1, n)) + list(range(n - 2, -1, -1))  # 0 -> 1 .. last -> .. 0
    h, v_ship = ship.height_m, plan.speed_mps
    rates = (ship.turn_rate_dps, ship.yaw_accel_dps2, ship.speed_accel_mps2)
    rate, accel = math.radians(ship.turn_rate_dps), math.radians(ship.yaw_accel_dps2)
    radius = v_ship / rate if v_ship else 0.0
    chi, _ = rhumb(*wps[0], *wps[1], h)
    if v_ship == 0.0:
        return (Leg(math.degrees(chi), 0.0, plan.moored_s or math.inf),)
    legs: list[Leg] = []
    t, v = 0.0, v_ship
    if plan.moored_s > 0:
        legs.append(Leg(math.degrees(chi), 0.0, plan.moored_s))
        t, v = plan.moored_s, 0.0
    lat, lon = wps[0]
    k = 0
    # from the second cycle on the legs start from (nearly) the states met before: plan each once.
    # Keyed on the start course to 1e-10 rad: a reused turn differs by that angle, 2e-8 m at 236 m radius.
    memo = {}
    while True:
        target = cycle[k % len(cycle)]
        tgt = wps[target]
        now = Leg(math.degrees(chi), v, 1.0)  # stands for the leg being ended (not emitted)
        key = (target, lat, lon, round(chi, 10), v)

        def settle(d, split):
            """Turn by d (signed, rad) toward the target: the new legs, and where the turn leaves the ship."""
            if split:
                t_half = move_duration_s(0.5 * d, rate, accel) + 1.0
                new = [Leg(math.degrees(chi + 0.5 * d), v_ship, t_half), Leg(math.degrees(chi + d), v_ship, 1.0)]
            else:
                t_half = 0.0
                new = [Leg(math.degrees(chi + d), v_ship, 1.0)]
            heading, speed = _leg_profiles([now, *new], *rates)
            t_settle = max(float(heading[-1, 0]), float(speed[-1, 0]), 1.0)
            lat_s, lon_s = _dead_reckon(lat, lon, h, heading, speed, 1.0, t_settle)
            bearing, dist = rhumb(lat_s, lon_s, *tgt, h)
            miss = (bearing - (chi + d) + math.pi) % (2 * math.pi) - math.pi
            return miss, new, t_half, t_settle, dist

        # fixed-point iteration on the bearing: fast, and enough when the next waypoint is far
        bearing, _ = rhumb(lat, lon, *tgt, h)
        d0 = (bearing - chi + math.pi) % (2 * math.pi) - math.pi
        split = abs(d0) > 0.9 * math.pi
        sign = 1.0 if d0 >= 0 else -1.0
        found = memo.get(key)
        for _ in range(0 if found else 60):
            d = sign * ((sign * (bearing - chi)) % (2 * math.pi)) if split else \
                (bearing - chi + math.pi) % (2 * math.pi) - math.pi
            miss, new, t_half, t_settle, dist = settle(d, split)
            bearing = chi + d + miss
            if abs(miss) < 1e-13:
                found = (new, t_half, t_settle, dist)
                break
        if found is None:
            # near waypoints (a few turn radii): the iteration can cycle; bracket the turn angle
            # instead (either way round, the smallest turn first) and solve with Brent's method
            from scipy.optimize import brentq

            def f(d):
                return settle(d, abs(d) > 0.9 * math.pi)[0]

            for sgn in (sign, -sign):
                grid = sgn * np.linspace(0.0, 1.999 * math.pi, 37)  # 10° steps
                vals = [f(x) for x in grid]
                for x0, x1, f0, f1 in zip(grid[:-1], grid[1:], vals[:-1], vals[1:]):
                    if f0 * f1 <= 0 and abs(f0 - f1) < math.pi:  # a crossing, not the wrap at ±pi
                        root = brentq(f, x0, x1, xtol=1e-15, rtol=1e-15)
                        miss, new, t_half, t_settle, dist = settle(root, abs(root) > 0.9 * math.pi)
                        if abs(miss) < 1e-9:  # not the small step where a turn gets split
                            found = (new, t_half, t_settle, dist)
                            break
                if found is not None:
                    break
        if found is None:
            raise ValueError(f"waypoints_rad[{target}]: too close to waypoint {cycle[k % len(cycle) - 1]} "
                             f"for the turn (turn radius V/omega = {radius:.0f} m): no course reaches it")
        memo[key] = found
        new, t_half, t_settle, dist = found
        new = list(new)
        bearing = math.radians(new[-1].heading_deg) % (2 * math.pi)
        last = t_settle - 1.0 - t_half + dist / v_ship
        new[-1] = Leg(new[-1].heading_deg, v_ship, last)
        legs += new
        t += t_half + last
        lat, lon = tgt
        chi, v = bearing, v_ship
        k += 1
        if (k >= cycles * len(cycle)) if until_s is None else (t >= until_s):
            break
    return tuple(legs)


def track(times_s, lat_rad, lon_rad, height_m: float = 0.0, waves: Waves = Waves(),
          smoothing_s: float = 30.0) -> ShipTrajectory:
    """A recorded GNSS track replayed as the truth path (t = 0 at the first fix, which is where
    the ship starts).

    Between consecutive fixes the rhumb-line chord gives a mean speed and course over ground at
    the interval's midpoint; speed and (unwrapped) course are fitted with least-squares quadratic
    splines (C1, knots every ``smoothing_s``; the course weighted by speed, so fixes taken at rest
    do not steer), whose pieces are exactly the kernel's [t, value, rate, accel]. Position, the
    integral of the fitted velocity, is then twice differentiable. It drifts from the recorded
    fixes by the integrated fit residual; at 8 kn, 1 Hz, 30 s knots (tests/sim_backends/test_trajectory.py):
    a steady 1 deg/s circle to 6 mm, straight - 180 deg turn at 1 deg/s - straight to 2.4 m max
    (0.4 m rms), the spline's smoothing of the turn's onset (5 s yaw acceleration) integrated into a
    lasting offset. Manoeuvres shorter than ``smoothing_s`` are smoothed out. After the last fix the ship keeps its last
    course and speed (the turn rate steps to zero there).
    """
    from scipy.interpolate import make_lsq_spline

    t = np.asarray(times_s, dtype=float).ravel()
    lat = np.asarray(lat_rad, dtype=float).ravel()
    lon = np.asarray(lon_rad, dtype=float).ravel()
    if len(t) < 2:
        raise ValueError(f"times_s: at least two fixes, got {len(t)}")
    if len(lat) != len(t) or len(lon) != len(t):
        raise ValueError(f"lat_rad/lon_rad: one per fix ({len(t)}), got {len(lat)} and {len(lon)}")
    if not np.all(np.isfinite(t)):
        raise ValueError("times_s: must be finite numbers")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 1
        raise ValueError(f"times_s[{i}]: times must be strictly increasing, {t[i]!r} after {t[i - 1]!r}")
    for i in range(len(t)):
        _check_position(f"lat_rad/lon_rad[{i}]", lat[i], lon[i])
    _check_finite("height_m", height_m)
    if not (math.isfinite(smoothing_s) and smoothing_s > 0):
        raise ValueError(f"smoothing_s: must be a finite number > 0, got {smoothing_s!r}")
    t = t - t[0]
    t_end = float(t[-1])
    tm = 0.5 * (t[1:] + t[:-1])
    course = np.empty(len(tm))
    speed = np.empty(len(tm))
    for i in range(len(tm)):
        b, d = rhumb(lat[i], lon[i], lat[i + 1], lon[i + 1], height_m)
        course[i], speed[i] = b, d / (t[i + 1] - t[i])
    moving = speed > 0
    if np.any(moving):  # a fix repeated at rest has no course: carry the nearest one
        idx = np.where(moving, np.arange(len(tm)), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.argmax(moving))
        idx[:first] = first
        course = course[idx]
    course = np.unwrap(course)
    w_course = speed + 1e-6 * (speed.max() + 1e-9)

    def fit(y, w):
        if len(tm) < 3:  # too few chords for a quadratic: hold their (weighted) mean
            return ((0.0, float(np.average(y, weights=w)), 0.0, 0.0),)
        interior = np.arange(smoothing_s, t_end, smoothing_s)
        interior = interior[interior < t_end - 1e-9 * max(t_end, 1.0)]
        knots = np.concatenate([[0.0] * 3, interior, [t_end] * 3])
        try:
            spl = make_lsq_spline(tm, y, knots, k=2, w=w)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ValueError(f"smoothing_s: {smoothing_s:g} s is too short for fixes this sparse ({exc})") from None
        edges = np.concatenate([[0.0], interior])
        ends = np.concatenate([interior, [t_end]])
        d1, d2 = spl.derivative(1), spl.derivative(2)
        mid = 0.5 * (edges + ends)
        rows = [(float(a), float(spl(a)), float(d1(a)), float(d2(m))) for a, m in zip(edges, mid)]
        rows.append((t_end, float(spl(t_end)), 0.0, 0.0))  # after the last fix: hold
        return tuple(rows)

    pieces = (fit(course, w_course), fit(speed, np.ones_like(speed)))
    return ShipTrajectory(legs=(), lat_rad=float(lat[0]), lon_rad=float(lon[0]), height_m=height_m,
                          waves=waves, pieces=pieces)


def truth_rows(ship: ShipTrajectory, duration_s: float, rate_hz: float = 100.0, output_rate_hz: float = 1.0,
               table_segments: np.ndarray | None = None) -> np.ndarray:
    """The truth rows (``TRUTH_COLUMNS``) of a ship over [0, duration], every 1/output_rate_hz,
    integrated at rate_hz (the table at rest at 0 unless segments are given)."""
    dt = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz))
    out_every = int(round(rate_hz / output_rate_hz))
    heading, speed = ship.profiles(until_s=duration_s)
    table = np.zeros((1, 4)) if table_segments is None else np.asarray(table_segments, dtype=float)
    pos = np.array([ship.lat_rad, ship.lon_rad])
    rows = np.empty((n // out_every + 1, len(TRUTH_COLUMNS)))
    dtheta, dv = np.empty((n, 3)), np.empty((n, 3))
    r, _ = ship_increments(heading, speed, table, ship.wave_params(), ship.height_m, 0, dt, pos, dtheta, dv,
                           out_every, 0, rows, np.zeros(3))
    return rows[:r]


# ---------------------------------------------------------------------------------------------
# kernel

@nb.njit(cache=True, inline="always")
def _piece_value(p, j, t):
    tau = t - p[j, 0]
    return p[j, 1] + p[j, 2] * tau + 0.5 * p[j, 3] * tau * tau, p[j, 2] + p[j, 3] * tau, p[j, 3]


@nb.njit(cache=True, inline="always")
def _advance(p, j, t):
    while j + 1 < p.shape[0] and p[j + 1, 0] <= t:
        j += 1
    return j


@nb.njit(cache=True, inline="always")
def _next_break(p, j, t_end):
    if j + 1 < p.shape[0] and p[j + 1, 0] < t_end:
        return p[j + 1, 0]
    return t_end


@nb.njit(cache=True, inline="always")
def _attitude(t, heading, jh, waves):
    """Course chi, chi', attitude heading psi, psi', roll, roll', pitch, pitch' at t."""
    chi, chi_d, _ = _piece_value(heading, jh, t)
    ar, wr, ap, wp, ay, wy = waves[0], waves[1], waves[2], waves[3], waves[6], waves[7]
    roll, roll_d = ar * math.sin(wr * t), ar * wr * math.cos(wr * t)
    pitch, pitch_d = ap * math.sin(wp * t), ap * wp * math.cos(wp * t)
    psi = chi + ay * math.sin(wy * t)
    psi_d = chi_d + ay * wy * math.cos(wy * t)
    return chi, chi_d, psi, psi_d, roll, roll_d, pitch, pitch_d


@nb.njit(cache=True, inline="always")
def _omega_nb_b(roll, roll_d, pitch, pitch_d, psi_d):
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    a_d = -psi_d
    return cr * pitch_d - sr * cp * a_d, roll_d + sp * a_d, sr * pitch_d + cr * cp * a_d


@nb.njit(cache=True)
def _node(t, lat, h0, heading, jh, speed, jv, table, jt, waves):
    """omega_is^s, f^s, v^n and the table angle at one instant."""
    chi, chi_d, psi, psi_d, roll, roll_d, pitch, pitch_d = _attitude(t, heading, jh, waves)
    vel, acc, _ = _piece_value(speed, jv, t)
    theta, theta_d, _ = _piece_value(table, jt, t)
    ah, wh = waves[4], waves[5]
    h = h0 + ah * math.sin(wh * t)
    vu, au = ah * wh * math.cos(wh * t), -ah * wh * wh * math.sin(wh * t)

    scx, ccx = math.sin(chi), math.cos(chi)
    ve, vn = vel * scx, vel * ccx
    ae = acc * scx + vel * ccx * chi_d
    an = acc * ccx - vel * scx * chi_d

    sl, cl = math.sin(lat), math.cos(lat)
    w2 = 1.0 - earth.E2 * sl * sl
    r_n = earth.A / math.sqrt(w2) + h
    r_m = earth.A * (1.0 - earth.E2) / (w2 * math.sqrt(w2)) + h
    wie_n, wie_u = earth.OMEGA_IE * cl, earth.OMEGA_IE * sl
    wen_e, wen_n, wen_u = -vn / r_m, ve / r_n, ve * sl / (cl * r_n)
    g = earth.gravity(lat, h)
    # f^n = dv/dt + (2 w_ie + w_en) x v - g^n
    oe, on, ou = wen_e, 2.0 * wie_n + wen_n, 2.0 * wie_u + wen_u
    fe = ae + (on * vu - ou * vn)
    fn = an + (ou * ve - oe * vu)
    fu = au + (oe * vn - on * ve) + g
    # C_n_b = (Rz(-psi) Rx(p) Ry(r))^T applied to n vectors: Rz(psi) first, then Rx(-p), then Ry(-r)
    sps, cps = math.sin(psi), math.cos(psi)
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)

    def to_body(xe, xn, xu):
        # Rz(-psi)^T = Rz(psi): [cps x_e - sps x_n, sps x_e + cps x_n, x_u]
        a0 = cps * xe - sps * xn
        a1 = sps * xe + cps * xn
        a2 = xu
        # Rx(p)^T
        b0 = a0
        b1 = cp * a1 + sp * a2
        b2 = -sp * a1 + cp * a2
        # Ry(r)^T
        return cr * b0 - sr * b2, b1, sr * b0 + cr * b2

    wb0, wb1, wb2 = to_body(wen_e, wie_n + wen_n, wie_u + wen_u)
    a_d = -psi_d
    wb0 += cr * pitch_d - sr * cp * a_d
    wb1 += roll_d + sp * a_d
    wb2 += sr * pitch_d + cr * cp * a_d
    fb0, fb1, fb2 = to_body(fe, fn, fu)
    ct, st = math.cos(theta), math.sin(theta)
    return (ct * wb0 + st * wb1, -st * wb0 + ct * wb1, wb2 + theta_d,
            ct * fb0 + st * fb1, -st * fb0 + ct * fb1, fb2,
            ve, vn, r_m, r_n, cl)


@nb.njit(cache=True)
def _omega_after(t, lat, h0, heading, jh, speed, jv, table, jt, waves):
    """omega_is^s just after t (right limits of the pieces: a table rate step at t counts)."""
    jh = _advance(heading, jh, t)
    jv = _advance(speed, jv, t)
    jt = _advance(table, jt, t)
    w0, w1, w2, _, _, _, _, _, _, _, _ = _node(t, lat, h0, heading, jh, speed, jv, table, jt, waves)
    return w0, w1, w2


@nb.njit(cache=True)
def ship_increments(heading, speed, table, waves, h0, k0, dt, pos, dtheta, dv, out_every, phase, truth_out,
                    lever_arm):
    """Increments for samples k0 .. k0+N-1 on a moving ship; ``pos`` = [lat, lon] is advanced in place.

    ``lever_arm``: r^s (m) of the IMU point from the table axis (zeros: none). Every
    ``out_every`` samples (phase as in nav.strapdown.strapdown_block) one truth row
    (``TRUTH_COLUMNS``, of the reference point O) is written. Returns (rows, phase).
    """
    n = dtheta.shape[0]
    lat, lon = pos[0], pos[1]
    jh = _advance(heading, 0, k0 * dt)
    jv = _advance(speed, 0, k0 * dt)
    jt = _advance(table, 0, k0 * dt)
    rx, ry, rz = lever_arm[0], lever_arm[1], lever_arm[2]
    has_arm = rx != 0.0 or ry != 0.0 or rz != 0.0
    wp0 = wp1 = wp2 = 0.0
    if has_arm:
        wp0, wp1, wp2 = _omega_after(k0 * dt, lat, h0, heading, jh, speed, jv, table, jt, waves)
        if k0 == 0:  # the table is at rest before t = 0 (imu_truth.lever_arm_increments' convention)
            _, th_d, _ = _piece_value(table, _advance(table, jt, 0.0), 0.0)
            wp2 -= th_d
    rows = 0
    for k in range(n):
        ta = (k0 + k) * dt
        tb = (k0 + k + 1) * dt
        s0 = s1 = s2 = u0 = u1 = u2 = 0.0
        c0 = c1 = c2 = 0.0
        d_lat = d_lon = 0.0
        t = ta
        while True:
            t_end = _next_break(heading, jh, tb)
            t_end = _next_break(speed, jv, t_end)
            t_end = _next_break(table, jt, t_end)
            half = 0.5 * (t_end - t)
            centre = 0.5 * (t_end + t)
            for q in range(3):
                tq = centre + half * _GL_X[q]
                wq = _GL_W[q] * half
                w0, w1, w2, f0, f1, f2, ve, vn, r_m, r_n, cl = _node(tq, lat, h0, heading, jh, speed, jv, table, jt, waves)
                s0 += wq * w0
                s1 += wq * w1
                s2 += wq * w2
                u0 += wq * f0
                u1 += wq * f1
                u2 += wq * f2
                d_lat += wq * vn / r_m
                d_lon += wq * ve / (r_n * cl)
                if has_arm:
                    # omega x (omega x r) = omega (omega.r) - r |omega|^2
                    wr = w0 * rx + w1 * ry + w2 * rz
                    ww = w0 * w0 + w1 * w1 + w2 * w2
                    c0 += wq * (w0 * wr - rx * ww)
                    c1 += wq * (w1 * wr - ry * ww)
                    c2 += wq * (w2 * wr - rz * ww)
            if t_end >= tb:
                break
            t = t_end
            jh = _advance(heading, jh, t)
            jv = _advance(speed, jv, t)
            jt = _advance(table, jt, t)
        lat += d_lat
        lon += d_lon
        if has_arm:
            # int omega_dot x r = (omega(tb+) - omega(ta+)) x r (telescoping: each omega is used by
            # the two samples it separates, also across calls, which start from pos)
            wn0, wn1, wn2 = _omega_after(tb, lat, h0, heading, jh, speed, jv, table, jt, waves)
            e0, e1, e2 = wn0 - wp0, wn1 - wp1, wn2 - wp2
            wp0, wp1, wp2 = wn0, wn1, wn2
            u0 += c0 + (e1 * rz - e2 * ry)
            u1 += c1 + (e2 * rx - e0 * rz)
            u2 += c2 + (e0 * ry - e1 * rx)
        dtheta[k, 0], dtheta[k, 1], dtheta[k, 2] = s0, s1, s2
        dv[k, 0], dv[k, 1], dv[k, 2] = u0, u1, u2
        phase += 1
        if phase >= out_every:
            phase = 0
            chi, _, psi, psi_d, roll, roll_d, pitch, pitch_d = _attitude(tb, heading, jh, waves)
            vel, _, _ = _piece_value(speed, jv, tb)
            theta, _, _ = _piece_value(table, jt, tb)
            wx, wy, wz = _omega_nb_b(roll, roll_d, pitch, pitch_d, psi_d)
            truth_out[rows, 0] = tb
            truth_out[rows, 1] = lat
            truth_out[rows, 2] = lon
            truth_out[rows, 3] = h0 + waves[4] * math.sin(waves[5] * tb)
            truth_out[rows, 4] = vel * math.sin(chi)
            truth_out[rows, 5] = vel * math.cos(chi)
            truth_out[rows, 6] = waves[4] * waves[5] * math.cos(waves[5] * tb)
            truth_out[rows, 7] = psi
            truth_out[rows, 8] = pitch
            truth_out[rows, 9] = roll
            truth_out[rows, 10] = theta
            truth_out[rows, 11] = wx
            truth_out[rows, 12] = wy
            truth_out[rows, 13] = wz
            rows += 1
    pos[0], pos[1] = lat, lon
    return rows, phase
