"""Ship mode of the truth world: heading/speed legs with smooth turns, and
roll/pitch/heave waves, with the IMU turned on the ship's table.

Kinematics (n = ENU, b = right-forward-up, heading psi clockwise from north):

  v^n       = [V sin psi, V cos psi, dh/dt]
  C_b_n     = Rz(-psi) Rx(pitch) Ry(roll)
  omega_nb^b = [cr p' - sr cp A', r' + sp A', sr p' + cr cp A'],  A = -psi
  omega_is^s = Rz(-theta) (C_n_b (omega_ie^n + omega_en^n) + omega_nb^b) + [0, 0, theta']
  f^s        = Rz(-theta) C_n_b (dv^n/dt + (2 omega_ie^n + omega_en^n) x v^n - g^n)

(Groves §5.4 for the ENU specific-force equation). Heading and speed are
piecewise-constant second derivative, like the table (turns use the same
trapezoidal profile at a turn rate and yaw acceleration), so every sample is
split at every breakpoint and integrated with 3-point Gauss-Legendre on each
smooth part; the waves are sinusoids. Truth latitude/longitude integrate the
velocity with the same quadrature (their change inside a sample,
~1e-9 rad, makes the radii constant there to 1e-11).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba as nb
import numpy as np

from nav import earth
from sim_backends.motion import move_duration_s, move_pieces

_GL_X = np.array([-math.sqrt(0.6), 0.0, math.sqrt(0.6)])
_GL_W = np.array([5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0])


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


@dataclass(frozen=True)
class ShipTrajectory:
    legs: tuple[Leg, ...]
    lat_rad: float
    lon_rad: float
    height_m: float = 0.0
    turn_rate_dps: float = 1.0
    yaw_accel_dps2: float = 0.2
    speed_accel_mps2: float = 0.05
    waves: Waves = field(default_factory=Waves)

    def __post_init__(self):
        if not self.legs:
            raise ValueError("legs: at least one leg")
        for i, leg in enumerate(self.legs):
            if leg.speed_mps < 0:
                raise ValueError(f"legs[{i}].speed_mps: must be >= 0")
            if not leg.duration_s > 0:
                raise ValueError(f"legs[{i}].duration_s: must be > 0")
        for name in ("turn_rate_dps", "yaw_accel_dps2", "speed_accel_mps2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")

    def profiles(self) -> tuple[np.ndarray, np.ndarray]:
        """Heading pieces [t, psi, psi', psi''] (rad, clockwise) and speed pieces [t, V, V', 0].

        Each leg's change of heading (the shorter way round) and speed starts at the
        end of the previous leg; the last leg lasts for ever.
        """
        heading = [(0.0, math.radians(self.legs[0].heading_deg), 0.0, 0.0)]
        speed = [(0.0, self.legs[0].speed_mps, 0.0, 0.0)]
        t = 0.0
        psi, v = heading[0][1], speed[0][1]
        for prev, leg in zip(self.legs, self.legs[1:]):
            t += prev.duration_s
            d_psi = (math.radians(leg.heading_deg) - psi + math.pi) % (2 * math.pi) - math.pi
            rate, accel = math.radians(self.turn_rate_dps), math.radians(self.yaw_accel_dps2)
            heading += move_pieces(t, psi, d_psi, rate, accel)
            if d_psi:
                heading.append((t + move_duration_s(d_psi, rate, accel), psi + d_psi, 0.0, 0.0))
            psi += d_psi
            dv = leg.speed_mps - v
            if dv:
                ramp = abs(dv) / self.speed_accel_mps2
                speed.append((t, v, math.copysign(self.speed_accel_mps2, dv), 0.0))
                speed.append((t + ramp, leg.speed_mps, 0.0, 0.0))
            v = leg.speed_mps
        return np.array(heading), np.array(speed)

    def wave_params(self) -> np.ndarray:
        w = self.waves
        return np.array([
            math.radians(w.roll_amplitude_deg), 2 * math.pi / w.roll_period_s,
            math.radians(w.pitch_amplitude_deg), 2 * math.pi / w.pitch_period_s,
            w.heave_amplitude_m, 2 * math.pi / w.heave_period_s,
        ])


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


@nb.njit(cache=True)
def _node(t, lat, h0, heading, jh, speed, jv, table, jt, waves):
    """omega_is^s, f^s, v^n and the table angle at one instant."""
    psi, psi_d, _ = _piece_value(heading, jh, t)
    vel, acc, _ = _piece_value(speed, jv, t)
    theta, theta_d, _ = _piece_value(table, jt, t)
    ar, wr, ap, wp, ah, wh = waves[0], waves[1], waves[2], waves[3], waves[4], waves[5]
    roll, roll_d = ar * math.sin(wr * t), ar * wr * math.cos(wr * t)
    pitch, pitch_d = ap * math.sin(wp * t), ap * wp * math.cos(wp * t)
    h = h0 + ah * math.sin(wh * t)
    vu, au = ah * wh * math.cos(wh * t), -ah * wh * wh * math.sin(wh * t)

    sps, cps = math.sin(psi), math.cos(psi)
    ve, vn = vel * sps, vel * cps
    ae = acc * sps + vel * cps * psi_d
    an = acc * cps - vel * sps * psi_d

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
def ship_increments(heading, speed, table, waves, h0, k0, dt, pos, dtheta, dv, out_every, phase, truth_out):
    """Increments for samples k0 .. k0+N-1 on a moving ship; ``pos`` = [lat, lon] is advanced in place.

    Every ``out_every`` samples (phase as in nav.strapdown.strapdown_block) one truth row
    [t, lat, lon, v_E, v_N, psi, pitch, roll, theta] is written. Returns (rows, phase).
    """
    n = dtheta.shape[0]
    lat, lon = pos[0], pos[1]
    jh = _advance(heading, 0, k0 * dt)
    jv = _advance(speed, 0, k0 * dt)
    jt = _advance(table, 0, k0 * dt)
    rows = 0
    for k in range(n):
        ta = (k0 + k) * dt
        tb = (k0 + k + 1) * dt
        s0 = s1 = s2 = u0 = u1 = u2 = 0.0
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
            if t_end >= tb:
                break
            t = t_end
            jh = _advance(heading, jh, t)
            jv = _advance(speed, jv, t)
            jt = _advance(table, jt, t)
        dtheta[k, 0], dtheta[k, 1], dtheta[k, 2] = s0, s1, s2
        dv[k, 0], dv[k, 1], dv[k, 2] = u0, u1, u2
        lat += d_lat
        lon += d_lon
        phase += 1
        if phase >= out_every:
            phase = 0
            psi, _, _ = _piece_value(heading, jh, tb)
            vel, _, _ = _piece_value(speed, jv, tb)
            theta, _, _ = _piece_value(table, jt, tb)
            truth_out[rows, 0] = tb
            truth_out[rows, 1] = lat
            truth_out[rows, 2] = lon
            truth_out[rows, 3] = vel * math.sin(psi)
            truth_out[rows, 4] = vel * math.cos(psi)
            truth_out[rows, 5] = psi
            truth_out[rows, 6] = waves[2] * math.sin(waves[3] * tb)
            truth_out[rows, 7] = waves[0] * math.sin(waves[1] * tb)
            truth_out[rows, 8] = theta
            rows += 1
    pos[0], pos[1] = lat, lon
    return rows, phase
