"""Ship mode of the truth world: the legs are sailed as specified, and the
increments are consistent with the trajectory (an error-free IMU navigates it)."""
import math

import numpy as np
import pytest

from nav import earth
from nav.imu_spec import load_imu_spec
from sim_backends.motion import RotationScheme, angle_rate_at
from sim_backends.fast_path import SimulationConfig, simulate
from sim_backends.trajectory import Leg, ShipTrajectory, Waves

LAT, LON = math.radians(45.7), math.radians(126.6)


def test_legs_are_sailed_with_smooth_turns():
    ship = ShipTrajectory(legs=(Leg(0, 5, 600), Leg(90, 8, 600), Leg(270, 3, 600)), lat_rad=LAT, lon_rad=LON,
                          turn_rate_dps=2.0, yaw_accel_dps2=0.5, speed_accel_mps2=0.1)
    heading, speed = ship.profiles()
    psi, psi_d = angle_rate_at(heading, np.array([300.0, 1150.0, 1750.0]))
    assert np.degrees(psi) == pytest.approx([0.0, 90.0, 270.0], abs=1e-9)
    t = np.arange(0.0, 1800.0, 0.01)
    _, rate = angle_rate_at(heading, t)
    assert np.max(np.abs(rate)) == pytest.approx(math.radians(2.0), rel=1e-9)  # the turn-rate limit
    i = np.searchsorted(speed[:, 0], [300.0, 1150.0, 1750.0], side="right") - 1
    v = speed[i, 1] + speed[i, 2] * (np.array([300.0, 1150.0, 1750.0]) - speed[i, 0])
    assert v == pytest.approx([5.0, 8.0, 3.0])


def test_a_northbound_leg_moves_the_truth_by_speed_times_time():
    ship = ShipTrajectory(legs=(Leg(0, 10, 3600),), lat_rad=LAT, lon_rad=LON)
    cfg = SimulationConfig(load_imu_spec("ideal"), RotationScheme("none", 0.0), 3600.0, imu_rate_hz=100.0, ship=ship)
    r = simulate(cfg)
    # meridian arc length from the start: integral of R_M dL (trapezoid over the 1 s output grid)
    lat = np.concatenate([[LAT], r.truth_lat_rad])
    r_m = np.array([earth.radii(x)[0] for x in lat])
    arc = np.sum(0.5 * (r_m[1:] + r_m[:-1]) * np.diff(lat))
    assert arc == pytest.approx(10.0 * 3600.0, abs=0.01)
    assert r.truth_lon_rad[-1] == pytest.approx(LON, abs=1e-12)
    assert np.max(r.position_error_m) < 0.05


@pytest.mark.parametrize("scheme", [RotationScheme("eight-sequence", math.radians(20), math.radians(5.6)),
                                    RotationScheme("continuous", math.radians(10))])
def test_ideal_imu_on_a_manoeuvring_rolling_ship_navigates_to_centimetres(scheme):
    ship = ShipTrajectory(legs=(Leg(30, 5, 1800), Leg(120, 8, 1800), Leg(300, 3, 3600)), lat_rad=LAT, lon_rad=LON,
                          waves=Waves(roll_amplitude_deg=5, pitch_amplitude_deg=2, heave_amplitude_m=0.5))
    cfg = SimulationConfig(load_imu_spec("ideal"), scheme, 7200.0, imu_rate_hz=200.0, ship=ship)
    r = simulate(cfg)
    assert np.max(r.position_error_m) < 0.5
    # attitude to better than 0.01 arcsec despite 5° roll, turns and table moves
    assert np.max(np.abs(r.attitude_error_enu_rad)) < 5e-8
    # the held vertical channel ignores heave (0.5 m at 8 s): its Coriolis leakage stays below 1 mm/s
    assert np.max(np.abs(r.velocity_error_enu_mps[:, :2])) < 1e-3


def test_bad_legs_name_the_field():
    with pytest.raises(ValueError, match=r"legs\[1\].duration_s"):
        ShipTrajectory(legs=(Leg(0, 5, 10), Leg(0, 5, 0)), lat_rad=LAT, lon_rad=LON)


# --------------------------------------------------------------------------------------------
# issue 15: yaw waves, the lever arm under way, moored / route / track, truth rows

from nav.rotation import body_to_nav_dcm  # noqa: E402
from sim_backends.imu_truth import StationaryBase  # noqa: E402
from sim_backends.trajectory import (  # noqa: E402
    TR_HEADING, TR_LAT, TR_LON, TR_PITCH, TR_ROLL, TR_T, TR_THETA, TR_VE, TR_VN, TR_WX, TR_WZ, TRUTH_COLUMNS,
    moored, rhumb, route, ship_increments, track, truth_rows)

DEG = math.pi / 180.0
KN = 1852.0 / 3600.0
SEA = Waves(roll_amplitude_deg=5, roll_period_s=8, pitch_amplitude_deg=3, pitch_period_s=6,
            yaw_amplitude_deg=2, yaw_period_s=10, heave_amplitude_m=0.5)


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _gauss(f, a, b, n=16):
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (b - a) * sum(wi * f(0.5 * (a + b) + 0.5 * (b - a) * xi) for xi, wi in zip(x, w))


def _increments(ship, seg, k0, dt, n, lever_arm=(0.0, 0.0, 0.0), pos=None, until_s=1e5):
    heading, speed = ship.profiles(until_s=until_s)
    pos = np.array([ship.lat_rad, ship.lon_rad]) if pos is None else pos
    dtheta, dv = np.empty((n, 3)), np.empty((n, 3))
    rows = np.empty((n + 1, len(TRUTH_COLUMNS)))
    r, _ = ship_increments(heading, speed, seg, ship.wave_params(), ship.height_m, k0, dt, pos, dtheta, dv, 1, 0,
                           rows, np.asarray(lever_arm, dtype=float))
    return dtheta, dv, rows[:r]


def _enu_offset_m(lat, lon, lat0, lon0):
    r_m, r_n = earth.radii(lat0)
    return (np.asarray(lon) - lon0) * r_n * math.cos(lat0), (np.asarray(lat) - lat0) * r_m


def test_truth_rows_have_the_documented_columns():
    assert len(TRUTH_COLUMNS) == 14 and TRUTH_COLUMNS[TR_HEADING] == "heading_rad"
    rows = truth_rows(moored(LAT, LON, 3.0, 0.5, SEA), 20.0, 100.0, 1.0)
    assert rows.shape == (20, 14)
    assert rows[:, TR_T] == pytest.approx(np.arange(1, 21))
    w = 2 * math.pi / 8.0  # roll (5°, 8 s) and heave (0.5 m, 8 s) at zero phase
    assert rows[:, TR_ROLL] == pytest.approx(5 * DEG * np.sin(w * rows[:, 0]), abs=1e-15)
    assert rows[:, 3] == pytest.approx(3.0 + 0.5 * np.sin(w * rows[:, 0]), abs=1e-12)
    assert rows[:, 6] == pytest.approx(0.5 * w * np.cos(w * rows[:, 0]), abs=1e-12)


def test_yaw_wave_turns_the_hull_and_not_the_track():
    """The course over ground stays the profile's: a northbound ship yawing ±2° keeps its longitude
    (v_E = 0) while the attitude heading in the truth rows swings with the wave."""
    ship = ShipTrajectory(legs=(Leg(0, 5, 600),), lat_rad=LAT, lon_rad=LON, waves=Waves(yaw_amplitude_deg=2))
    rows = truth_rows(ship, 600.0, 100.0, 10.0)
    assert np.all(rows[:, TR_VE] == 0.0) and np.all(rows[:, TR_LON] == LON)
    assert rows[:, TR_VN] == pytest.approx(5.0)
    t = rows[:, TR_T]
    assert rows[:, TR_HEADING] == pytest.approx(2 * DEG * np.sin(2 * math.pi / 10 * t), abs=1e-15)
    # omega_nb^b of a level yawing hull: -psi' about up
    assert rows[:, TR_WZ] == pytest.approx(-2 * DEG * 2 * math.pi / 10 * np.cos(2 * math.pi / 10 * t), abs=1e-15)


def test_moored_ship_with_yaw_waves_senses_the_derivative_of_its_attitude():
    """omega_is^s = omega_ns^s + C_n_s omega_ie^n (moored: omega_en = 0), with [omega_ns^s x] = C_n_s dC_s_n/dt
    (Groves 2013 §2.3.1 / §5.4) by Richardson central differences of C_s_n = Rz(-psi) Rx(p) Ry(r) Rz(theta),
    psi = heading + yaw wave, integrated over each sample (16-point Gauss-Legendre on each smooth part);
    the truth row's omega_nb^b is checked the same way on C_b_n."""
    heading0 = 40 * DEG
    ship = moored(LAT, LON, 0.0, heading0, SEA)
    scheme = RotationScheme("eight-sequence", 20 * DEG, 5.6 * DEG, 45.0037)  # a move starting inside a sample
    seg = scheme.segments(0.0, 100.0)
    dt, k0, n = 0.01, 4490, 400
    dtheta, _, rows = _increments(ship, seg, k0, dt, n)
    ar, wr, ap, wp, _, _, ay, wy = ship.wave_params()
    w_ie = np.array([0.0, earth.OMEGA_IE * math.cos(LAT), earth.OMEGA_IE * math.sin(LAT)])

    def c_b_n(t):
        return body_to_nav_dcm(ar * math.sin(wr * t), ap * math.sin(wp * t), heading0 + ay * math.sin(wy * t))

    def c_s_n(t, piece):
        p = seg[piece]
        tau = t - p[0]
        return c_b_n(t) @ _rz(p[1] + p[2] * tau + 0.5 * p[3] * tau * tau)

    def rate(c, t, h=1e-3):  # vee(C^T dC/dt), O(h^4)
        d = lambda s: (c(t + s) - c(t - s)) / (2 * s)  # noqa: E731
        dc = (4 * d(h / 2) - d(h)) / 3
        m = c(t).T @ dc
        return 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])

    def omega_is(t):
        piece = int(np.searchsorted(seg[:, 0], t, side="right") - 1)
        c = lambda s: c_s_n(s, piece)  # noqa: E731
        return rate(c, t) + c(t).T @ w_ie

    for i in (0, 7, 8, 9, 150, 399):
        ta, tb = (k0 + i) * dt, (k0 + i + 1) * dt
        edges = [ta, *[p for p in seg[:, 0] if ta < p < tb], tb]
        ref = sum(_gauss(omega_is, a, b) for a, b in zip(edges[:-1], edges[1:]))
        assert np.allclose(dtheta[i], ref, rtol=0, atol=2e-13), (i, dtheta[i] - ref)
        assert rows[i, TR_HEADING] == pytest.approx(heading0 + ay * math.sin(wy * tb), abs=1e-15)
        assert np.allclose(rows[i, TR_WX:TR_WZ + 1], rate(c_b_n, tb), rtol=0, atol=1e-11)


@pytest.mark.parametrize("accel", [5.6 * DEG, math.inf])
def test_lever_arm_on_a_ship_at_rest_matches_the_stationary_truth(accel):
    """Rigid-body acceleration a_P = a_O + omega_dot x r + omega x (omega x r) (Titterton & Weston §3.4)
    in the ship kernel, against imu_truth.lever_arm_increments' closed form for a base at rest, which
    leaves out u x (u x r) (u = the Earth rate in s, ~Omega^2 |r|): added here by quadrature. The
    difference must be rounding (1e-12 of the size effect), rate steps (accel = inf) included."""
    r = np.array([0.12, -0.07, 0.05])
    heading0 = 30 * DEG
    ship = moored(LAT, LON, 0.0, heading0, Waves())
    base, plain = (StationaryBase(LAT, LON, 0.0, heading0, lever_arm_m=arm) for arm in (r, None))
    scheme = RotationScheme("eight-sequence", 40 * DEG, accel, 0.5037)
    seg = scheme.segments(0.0, 60.0)
    dt, n = 0.01, 1200
    for k0 in (0, 37):  # from the start (the table at rest before t = 0) and from inside a run
        _, dv_arm, _ = _increments(ship, seg, k0, dt, n, r)
        _, dv0, _ = _increments(ship, seg, k0, dt, n)
        ship_extra = dv_arm - dv0
        stat_extra = base.increments(seg, k0, dt, n)[1] - plain.increments(seg, k0, dt, n)[1]
        # int u x (u x r) over each sample, u = Rz(-theta) omega_ib^b: 4-point Gauss-Legendre (the term is
        # 5e-12 m/s per sample, so its quadrature error is far below the rounding compared here)
        x, w = np.polynomial.legendre.leggauss(4)
        tq = (k0 + np.arange(n)[:, None] + 0.5 + 0.5 * x[None, :]) * dt
        th = angle_rate_at(seg, tq)[0]
        ub = base.omega_ib_b
        u = np.stack([np.cos(th) * ub[0] + np.sin(th) * ub[1], -np.sin(th) * ub[0] + np.cos(th) * ub[1],
                      np.full_like(th, ub[2])], axis=-1)
        uur = np.cross(u, np.cross(u, r))
        left_out = 0.5 * dt * np.einsum("q,nqi->ni", w, uur)
        scale = np.abs(stat_extra).max()
        assert scale > 1e-4  # the table does move in this window
        err = ship_extra - (stat_extra + left_out)
        print(f"lever arm at rest, accel {accel:g}, k0 {k0}: max |diff| / max |size effect| = "
              f"{np.abs(err).max() / scale:.2g}")
        assert np.abs(err).max() < 1e-12 * scale, np.abs(err).max() / scale
    # and the kernel carries omega across calls: a block split does not change a digit
    pos = np.array([LAT, LON])
    parts = [_increments(ship, seg, k, dt, 100, r, pos)[1] for k in range(0, 300, 100)]
    whole = _increments(ship, seg, 0, dt, 300, r)[1]
    assert np.array_equal(np.vstack(parts), whole)


def test_lever_arm_under_way_is_navigated_as_a_bounded_offset():
    """On a turning, heaving ship with the table turning, the ideal IMU at P navigates P: against the truth
    of O the error is the arm's swing |C(t) r - C(0) r| <= 2|r| and does not grow (a wrong omega_dot x r term
    would integrate into a velocity and a growing position error). No roll/pitch/yaw here: their rates at
    t = 0 would give P a velocity the initial state (O's) lacks, and a Schuler swing of v/omega_s; the
    hull's own rates enter the same omega that the moored derivative test checks."""
    r = [0.3, -0.2, 0.1]
    from nav.imu_spec import imu_errors_from_dict
    imu = imu_errors_from_dict({"mounting": {"lever_arm_m": r}}, name="ideal+arm")
    ship = ShipTrajectory(legs=(Leg(30, 5, 600), Leg(120, 8, 600), Leg(300, 3, 600)), lat_rad=LAT, lon_rad=LON,
                          waves=Waves(heave_amplitude_m=0.5))
    cfg = SimulationConfig(imu, RotationScheme("eight-sequence", 20 * DEG, 5.6 * DEG), 1800.0, imu_rate_hz=100.0,
                           ship=ship)
    res = simulate(cfg)
    arm = float(np.linalg.norm(r))
    assert np.max(res.position_error_m) < 2 * arm + 0.05
    assert np.max(np.abs(res.velocity_error_enu_mps[:, :2])) < 0.2  # |omega x r| with 20°/s table and waves


def test_moored_factory_and_its_errors():
    ship = moored(LAT, LON, 2.0, 1.0, SEA)
    heading, speed = ship.profiles()
    assert heading.tolist() == [[0.0, pytest.approx(1.0), 0.0, 0.0]] and speed.tolist() == [[0.0, 0.0, 0.0, 0.0]]
    rows = truth_rows(ship, 100.0)
    assert np.all(rows[:, TR_LAT] == LAT) and np.all(rows[:, TR_LON] == LON)
    for kwargs, field in (({"lat_rad": math.pi / 2}, "lat_rad"), ({"lon_rad": 4.0}, "lon_rad"),
                          ({"height_m": math.nan}, "height_m"), ({"heading_rad": math.inf}, "heading_rad"),
                          ({"duration_s": 0.0}, "duration_s")):
        args = dict(lat_rad=LAT, lon_rad=LON, height_m=0.0, heading_rad=0.0, waves=SEA) | kwargs
        with pytest.raises(ValueError, match=field):
            moored(**args)
    with pytest.raises(ValueError, match=r"waves.roll_period_s"):
        Waves(roll_period_s=0.0)


WPS = [(LAT, LON), (LAT + 2500 / 6.37e6, LON + 800 / 4.45e6), (LAT + 3000 / 6.37e6, LON + 3500 / 4.45e6),
       (LAT + 200 / 6.37e6, LON + 2800 / 4.45e6)]


def _closest_approach(rows, wp):
    """Closest distance (m) of the piecewise-linear truth track to a waypoint, and its time."""
    e, n = _enu_offset_m(rows[:, TR_LAT], rows[:, TR_LON], *wp)
    p = np.stack([e, n], axis=1)
    a, b = p[:-1], p[1:]
    ab = b - a
    s = np.clip(-np.sum(a * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-30), 0.0, 1.0)
    d = np.linalg.norm(a + s[:, None] * ab, axis=1)
    return d, rows[:-1, TR_T] + s * np.diff(rows[:, TR_T])


def test_route_sails_the_waypoints_in_order_and_back_again():
    """Dead reckoning along rhumb lines, turns planned on the profile's own pieces: the truth track
    passes every waypoint within 1e-5 of the turn radius V/omega (236 m at 8 kn, 1°/s), cycle after
    cycle, in the order 0 1 2 3 2 1 0 1 ... (measured: 4e-5 m over 4 h)."""
    v, turn = 8 * KN, 1.0
    radius = v / math.radians(turn)
    ship = route(WPS, v, turn, waves=SEA, moored_s=120.0)
    legs = ship.planned_legs(4 * 3600.0)
    assert legs[0].speed_mps == 0.0 and legs[0].duration_s == 120.0
    assert legs[0].heading_deg == pytest.approx(math.degrees(rhumb(*WPS[0], *WPS[1])[0]))
    rows = truth_rows(ship, 4 * 3600.0, 100.0, 10.0)
    assert np.all(rows[rows[:, TR_T] <= 120.0][:, TR_VN] == 0.0)  # moored for the alignment
    visits, worst = [], 0.0
    for i, wp in enumerate(WPS):
        d, t = _closest_approach(rows, wp)
        near = d < radius / 2
        # every separate pass (runs of 'near' samples): its closest point
        edges = np.flatnonzero(np.diff(near.astype(int))) + 1
        for run in np.split(np.arange(len(d)), edges):
            if near[run[0]]:
                j = run[np.argmin(d[run])]
                visits.append((t[j], i))
                worst = max(worst, d[j])
    order = [i for _, i in sorted(visits)]
    assert order[:13] == [0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 0]
    assert worst < 1e-5 * radius, worst  # 2.4 mm: planner and truth integrate the same pieces
    print(f"route: worst waypoint pass {worst:.3g} m (turn radius {radius:.0f} m), {len(order)} passes")


def test_route_shuttle_between_near_waypoints_reverses_and_still_passes_them():
    """Two waypoints 2.5 turn radii apart: each end is a reversal (split in two halves) and then a loop
    onto the next waypoint, which the bearing iteration cannot find (it cycles) and the bracketing
    search does. Every pass stays within 1e-5 V/omega."""
    v, turn = 8 * KN, 1.0
    radius = v / math.radians(turn)
    wps = [(LAT, LON), (LAT + 2.5 * radius / earth.radii(LAT)[0], LON)]
    rows = truth_rows(route(wps, v, turn), 2 * 3600.0, 100.0, 10.0)
    for wp in wps:
        d, t = _closest_approach(rows, wp)
        near = (d < radius / 4) & (t > 60.0)  # (not the departure from waypoint 0 at t = 0)
        runs = np.split(np.arange(len(d)), np.flatnonzero(np.diff(near.astype(int))) + 1)
        closest = [d[i].min() for i in runs[:-1] if near[i[0]]]  # (the last may be cut by the end)
        assert len(closest) >= 10
        assert max(closest) < 1e-5 * radius, max(closest)


def test_route_errors_name_the_field():
    ok = dict(waypoints_rad=WPS, speed_mps=4.0, turn_rate_dps=1.0)
    for kwargs, field in (({"waypoints_rad": WPS[:1]}, r"waypoints_rad: at least two"),
                          ({"waypoints_rad": [WPS[0], (math.pi / 2, 0.0)]}, r"waypoints_rad\[1\]"),
                          ({"waypoints_rad": [WPS[0], (0.1, -3.2)]}, r"waypoints_rad\[1\]"),
                          ({"waypoints_rad": [WPS[0], WPS[1], WPS[1]]}, r"waypoints_rad\[2\]: the same"),
                          ({"speed_mps": -1.0}, "speed_mps"), ({"speed_mps": math.inf}, "speed_mps"),
                          ({"speed_mps": math.nan}, "speed_mps"),
                          ({"turn_rate_dps": 0.0}, "turn_rate_dps"), ({"turn_rate_dps": -1.0}, "turn_rate_dps"),
                          ({"moored_s": -1.0}, "moored_s")):
        with pytest.raises(ValueError, match=field) as exc:
            route(**(ok | kwargs))
        assert "\n" not in str(exc.value)
    # speed 0: the ship stays moored at waypoint 0
    still = route(WPS, 0.0, 1.0)
    assert [leg.speed_mps for leg in still.planned_legs(1e5)] == [0.0]


def test_route_rhumb_line_bearing_and_length():
    """Constant heading on the ellipsoid: due east along a parallel is (R_N + h) cos L dlon; due north the
    meridian arc; and sailing the planned bearing for the planned length reaches the point."""
    b, s = rhumb(LAT, LON, LAT, LON + 1e-3, 10.0)
    assert b == pytest.approx(math.pi / 2) and s == pytest.approx((earth.radii(LAT)[1] + 10.0) * math.cos(LAT) * 1e-3)
    b, s = rhumb(LAT, LON, LAT + 1e-3, LON)
    assert b == pytest.approx(0.0, abs=1e-15)
    b, s = rhumb(*WPS[0], *WPS[2])
    ship = ShipTrajectory(legs=(Leg(math.degrees(b), 5.0, 1e6),), lat_rad=LAT, lon_rad=LON)
    rows = truth_rows(ship, s / 5.0 + 1.0, 100.0, 100.0)
    d, t = _closest_approach(rows, WPS[2])
    assert d.min() < 1e-3 and t[np.argmin(d)] == pytest.approx(s / 5.0, abs=1e-3)


def _fixes(ship, duration_s):
    rows = truth_rows(ship, duration_s, 100.0, 1.0)
    return (np.concatenate([[0.0], rows[:, TR_T]]), np.concatenate([[ship.lat_rad], rows[:, TR_LAT]]),
            np.concatenate([[ship.lon_rad], rows[:, TR_LON]]))


@pytest.mark.parametrize("kind", ["circle", "straight-turn-straight"])
def test_track_replays_a_recorded_track_within_metres(kind):
    """A 1 Hz track at 8 kn, replayed through the C1 quadratic-spline fit of speed and course: the truth
    path stays within a few metres of the fixes (the integrated fit residual)."""
    v = 8 * KN
    if kind == "circle":
        rec = ShipTrajectory(legs=(), lat_rad=LAT, lon_rad=LON,
                             pieces=(((0.0, 0.3, math.radians(1.0), 0.0),), ((0.0, v, 0.0, 0.0),)))
    else:
        rec = ShipTrajectory(legs=(Leg(0, v, 600), Leg(180, v, 200), Leg(0, v, 600)), lat_rad=LAT, lon_rad=LON)
    t, lat, lon = _fixes(rec, 1800.0)
    ship = track(t + 1000.0, lat, lon, waves=SEA)  # the time origin is the first fix
    rows = truth_rows(ship, 1800.0, 100.0, 1.0)
    e, n = _enu_offset_m(rows[:, TR_LAT], rows[:, TR_LON], LAT, LON)
    e0, n0 = _enu_offset_m(lat[1:], lon[1:], LAT, LON)
    miss = np.hypot(e - e0, n - n0)
    print(f"track {kind}: max {miss.max():.3f} m, rms {np.sqrt(np.mean(miss ** 2)):.3f} m")
    assert miss.max() < 3.0
    heading, speed = ship.profiles()
    # C1: value and rate continuous at every knot (the pieces are one spline)
    for p in (heading, speed):
        tau = np.diff(p[:-1, 0])
        assert np.allclose(p[:-2, 1] + p[:-2, 2] * tau + 0.5 * p[:-2, 3] * tau ** 2, p[1:-1, 1], rtol=0, atol=1e-9)
        assert np.allclose(p[:-2, 2] + p[:-2, 3] * tau, p[1:-1, 2], rtol=0, atol=1e-11)


def test_track_errors_name_the_field():
    t = np.arange(10.0)
    lat, lon = np.full(10, LAT), LON + np.arange(10) * 1e-6
    for args, field in (((t[:1], lat[:1], lon[:1]), "times_s: at least two"),
                        ((t[::-1], lat, lon), r"times_s\[1\]: times must be strictly increasing"),
                        ((np.r_[0.0, 0.0, t[2:]], lat, lon), r"times_s\[1\]"),
                        ((t, lat[:5], lon), "lat_rad/lon_rad"),
                        ((t, np.r_[2.0, lat[1:]], lon), r"lat_rad/lon_rad\[0\]")):
        with pytest.raises(ValueError, match=field):
            track(*args)
    with pytest.raises(ValueError, match="smoothing_s"):
        track(t, lat, lon, smoothing_s=0.0)
    ship = track(t, lat, lon)  # slow eastward drift, at rest-like speed: fitted and held
    assert ship.profiles()[1][0, 1] == pytest.approx(1e-6 * earth.radii(LAT)[1] * math.cos(LAT), rel=1e-6)


def test_ideal_imu_on_a_route_with_waves_keeps_the_floor_24h():
    """Issue 15's floor under way (asked: < 10 m in 24 h): 8 kn route, 5° roll / 8 s, 3° pitch / 6 s,
    2° yaw / 10 s, 0.5 m heave, the table turning, error-free IMU at 100 Hz (~12 s of CPU).
    Measured: 0.27 m, 0.008 arcsec, 0.3 mm/s."""
    ship = route(WPS, 8 * KN, 1.0, waves=SEA)
    cfg = SimulationConfig(load_imu_spec("ideal"), RotationScheme("eight-sequence", 20 * DEG, 5.6 * DEG),
                           24 * 3600.0, imu_rate_hz=100.0, ship=ship)
    r = simulate(cfg)
    assert r.samples == 24 * 3600 * 100
    assert np.max(r.position_error_m) < 1.0
    assert np.max(np.abs(r.attitude_error_enu_rad)) < 1e-7
    assert np.max(np.abs(r.velocity_error_enu_mps[:, :2])) < 2e-3
