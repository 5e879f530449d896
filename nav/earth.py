"""WGS-84 Earth model: ellipsoid, rotation, normal gravity, radii, transport rate.

Navigation frame n = east-north-up. All functions are numba-compiled scalar
kernels so the strapdown loop can call them per sample; they also work from
plain Python.

References: NIMA TR8350.2 (WGS-84, 3rd ed.), Groves "Principles of GNSS,
Inertial, and Multisensor Integrated Navigation Systems" 2nd ed. §2.4, §2.4.7.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

A = 6378137.0  # semi-major axis, m
F = 1.0 / 298.257223563  # flattening
B = A * (1.0 - F)  # semi-minor axis, m
E2 = F * (2.0 - F)  # first eccentricity squared
OMEGA_IE = 7.292115e-5  # Earth rotation rate, rad/s
GM = 3.986004418e14  # m^3/s^2

# Somigliana normal gravity (TR8350.2 eq. 4-1)
GAMMA_E = 9.7803253359  # at the equator, m/s^2
GAMMA_P = 9.8321849378  # at the poles, m/s^2
SOMIGLIANA_K = (B * GAMMA_P) / (A * GAMMA_E) - 1.0
M_RATIO = OMEGA_IE**2 * A**2 * B / GM  # "m" of the free-air height correction

NMI_M = 1852.0  # one (international) nautical mile, m
# The Schuler period as the paper quotes it (Section 5.2: "84.4 min"), for fitting and plotting;
# schuler_period_s() gives it at a latitude and height (84.4-84.6 min).
SCHULER_PERIOD_S = 84.4 * 60.0


@nb.njit(cache=True, fastmath=False)
def radii(lat_rad):
    """Meridian (north-south) and transverse (east-west) radii of curvature, m."""
    s = math.sin(lat_rad)
    w2 = 1.0 - E2 * s * s
    w = math.sqrt(w2)
    r_n = A / w  # transverse, R_E in Groves
    r_m = A * (1.0 - E2) / (w2 * w)  # meridian, R_N in Groves
    return r_m, r_n


@nb.njit(cache=True, fastmath=False)
def gravity(lat_rad, height_m):
    """Normal gravity magnitude (gravitation + centrifugal), m/s^2, down along the ellipsoid normal.

    Somigliana's closed formula on the ellipsoid, then the second-order free-air
    correction of TR8350.2 eq. (4-3) for height.
    """
    s2 = math.sin(lat_rad) ** 2
    g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / math.sqrt(1.0 - E2 * s2)
    h = height_m
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) * h + 3.0 / (A * A) * h * h)


@nb.njit(cache=True, fastmath=False)
def earth_rate_n(lat_rad):
    """Earth rotation rate resolved in n (ENU), rad/s."""
    return np.array([0.0, OMEGA_IE * math.cos(lat_rad), OMEGA_IE * math.sin(lat_rad)])


@nb.njit(cache=True, fastmath=False)
def transport_rate_n(lat_rad, height_m, v_east, v_north):
    """Rotation rate of n with respect to the Earth frame, in n (ENU), rad/s.

    omega_en = [-v_N/(R_M+h), v_E/(R_N+h), v_E tan(L)/(R_N+h)].
    """
    r_m, r_n = radii(lat_rad)
    return np.array(
        [
            -v_north / (r_m + height_m),
            v_east / (r_n + height_m),
            v_east * math.tan(lat_rad) / (r_n + height_m),
        ]
    )


def schuler_period_s(lat_rad: float = 0.0, height_m: float = 0.0) -> float:
    """2*pi*sqrt(R/g) with R the geometric mean radius at the latitude."""
    r_m, r_n = radii(lat_rad)
    return 2.0 * math.pi * math.sqrt(math.sqrt(r_m * r_n) / gravity(lat_rad, height_m))


@nb.njit(cache=True, fastmath=False, inline="always")
def position_error_ne(lat_rad, lon_rad, lat_ref_rad, lon_ref_rad, height_m):
    """North and east position error (m) of (lat, lon) against a reference: the scalar kernel.

    Small-difference form on the local radii of the reference (meridian R_M and transverse
    R_N at the reference latitude, plus the height); exact to far below a millimetre for
    errors of tens of kilometres. The longitude difference is wrapped to [-pi, pi).
    """
    s = math.sin(lat_ref_rad)
    w2 = 1.0 - E2 * (s * s)
    r_m = A * (1.0 - E2) / (w2 * math.sqrt(w2))
    r_n = A / math.sqrt(w2)
    north = (lat_rad - lat_ref_rad) * (r_m + height_m)
    dlon = (lon_rad - lon_ref_rad + math.pi) % (2.0 * math.pi) - math.pi
    east = dlon * (r_n + height_m) * math.cos(lat_ref_rad)
    return north, east


@nb.njit(cache=True, fastmath=False)
def _position_error_rows(lat, lon, lat_ref, lon_ref, height, north, east):
    for i in range(lat.shape[0]):
        north[i], east[i] = position_error_ne(lat[i], lon[i], lat_ref[i], lon_ref[i], height[i])


def position_error_ne_m(lat_rad, lon_rad, lat_ref_rad, lon_ref_rad, height_m=0.0):
    """North and east position error (m) of (lat, lon) against a reference, for scalars or arrays.

    ``position_error_ne`` element by element over the broadcast arguments (the nav loop calls the
    kernel itself from its compiled solution loop). Scalars in, floats out.
    """
    args = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (lat_rad, lon_rad, lat_ref_rad, lon_ref_rad,
                                                                      height_m)))
    shape = args[0].shape
    if not shape:
        return position_error_ne(*(float(a) for a in args))
    flat = [np.ascontiguousarray(a).reshape(-1) for a in args]
    north, east = np.empty(flat[0].size), np.empty(flat[0].size)
    _position_error_rows(*flat, north, east)
    return north.reshape(shape), east.reshape(shape)
