"""WGS-84 constants and formulas against published values (NIMA TR8350.2, 3rd ed.)."""
import math

import numpy as np
import pytest

from nav import earth


def test_normal_gravity_at_equator_pole_and_45_degrees():
    # TR8350.2 Table 3.4 / eq. 4-1: gamma_e, gamma_p; 9.8061992 m/s^2 at 45° (Moritz, GRS80 ~ WGS-84)
    assert earth.gravity(0.0, 0.0) == pytest.approx(9.7803253359, abs=1e-9)
    assert earth.gravity(math.pi / 2 - 1e-12, 0.0) == pytest.approx(9.8321849378, abs=1e-8)
    assert earth.gravity(math.radians(45.0), 0.0) == pytest.approx(9.8061992, abs=2e-6)


def test_free_air_gradient():
    # the free-air gradient of normal gravity is about -3.086e-6 s^-2 (Heiskanen & Moritz §2-14)
    g0 = earth.gravity(math.radians(45.7), 0.0)
    g1 = earth.gravity(math.radians(45.7), 1000.0)
    assert (g1 - g0) / 1000.0 == pytest.approx(-3.086e-6, rel=2e-3)


def test_radii_of_curvature():
    # equator: R_N = a, R_M = a (1 - e^2); pole: both a^2 / b (Groves eq. 2.105-2.106)
    r_m, r_n = earth.radii(0.0)
    assert r_n == pytest.approx(6378137.0, abs=1e-6)
    assert r_m == pytest.approx(6335439.327, abs=1e-3)
    r_m, r_n = earth.radii(math.pi / 2)
    assert r_m == pytest.approx(6399593.626, abs=1e-3)
    assert r_n == pytest.approx(6399593.626, abs=1e-3)
    assert earth.E2 == pytest.approx(6.69437999014e-3, rel=1e-11)


def test_transport_rate_of_an_eastward_ship():
    lat = math.radians(45.7)
    w = earth.transport_rate_n(lat, 0.0, 10.0, 0.0)
    r_m, r_n = earth.radii(lat)
    assert w[0] == 0.0
    assert w[1] == pytest.approx(10.0 / r_n)
    assert w[2] == pytest.approx(10.0 * math.tan(lat) / r_n)
    # a northward ship turns n about -east
    assert earth.transport_rate_n(lat, 0.0, 0.0, 10.0)[0] == pytest.approx(-10.0 / r_m)


def test_schuler_period_is_84_4_minutes():
    assert earth.schuler_period_s(math.radians(45.0)) / 60.0 == pytest.approx(84.4, rel=5e-3)


def test_position_error_of_a_known_offset():
    lat0, lon0 = math.radians(45.7), math.radians(126.6)
    r_m, r_n = earth.radii(lat0)
    north, east = earth.position_error_ne_m(lat0 + 100.0 / r_m, lon0 - 50.0 / (r_n * math.cos(lat0)), lat0, lon0)
    assert north == pytest.approx(100.0, abs=1e-9)
    assert east == pytest.approx(-50.0, abs=1e-9)


def _position_error_numpy(lat, lon, lat_ref, lon_ref, height_m=0.0):
    """The numpy form nav.earth had before the scalar kernel (and nav.loop inlined): the reference."""
    lat_ref = np.asarray(lat_ref, dtype=float)
    w2 = 1.0 - earth.E2 * np.sin(lat_ref) ** 2
    r_m = earth.A * (1.0 - earth.E2) / (w2 * np.sqrt(w2))
    r_n = earth.A / np.sqrt(w2)
    north = (np.asarray(lat) - lat_ref) * (r_m + height_m)
    dlon = (np.asarray(lon) - lon_ref + math.pi) % (2.0 * math.pi) - math.pi
    return north, dlon * (r_n + height_m) * np.cos(lat_ref)


def test_position_error_one_kernel_for_scalars_arrays_and_the_nav_loop():
    rng = np.random.default_rng(3)
    n = 2000
    lat_ref = rng.uniform(-1.5, 1.5, n)
    lon_ref = rng.uniform(-math.pi, math.pi, n)
    lat = lat_ref + rng.normal(0, 1e-3, n)
    lon = lon_ref + rng.normal(0, 1e-3, n) + rng.choice([0.0, 2 * math.pi, -2 * math.pi], n)  # across the wrap
    for h in (0.0, 150.0, rng.uniform(-100, 3000, n)):
        north, east = earth.position_error_ne_m(lat, lon, lat_ref, lon_ref, h)
        ref_n, ref_e = _position_error_numpy(lat, lon, lat_ref, lon_ref, h)
        # the same arithmetic in the same order: equal to 1e-12 relative (bit for bit where numpy's
        # sin/cos are libm's, as on the development machine)
        assert north == pytest.approx(ref_n, rel=1e-12, abs=0.0)
        assert east == pytest.approx(ref_e, rel=1e-12, abs=0.0)
    # scalars give floats, broadcasting works, and the kernel itself gives the same numbers
    n0, e0 = earth.position_error_ne_m(float(lat[0]), float(lon[0]), float(lat_ref[0]), float(lon_ref[0]))
    assert isinstance(n0, float) and isinstance(e0, float)
    assert (n0, e0) == earth.position_error_ne(lat[0], lon[0], lat_ref[0], lon_ref[0], 0.0)
    north, east = earth.position_error_ne_m(lat[:5], lon[:5], lat_ref[0], lon_ref[0])
    assert north.shape == east.shape == (5,)
