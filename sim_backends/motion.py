"""Turntable motion of the rotation schemes (paper Fig. 8) as piecewise-constant
angular acceleration.

Motion is an array of pieces, shape (K, 4), columns
[t_start_s, angle_rad, rate_rad_s, accel_rad_s2]; inside a piece
angle(t) = angle + rate*tau + accel*tau^2/2 with tau = t - t_start. The same
representation comes out of the turntable emulator, so the truth IMU sees
either a scheme or the emulated table.

Schemes (issue 2 conventions), each move followed by a dwell at the new position:
  eight-sequence   +180, +90, -180, -90, -180, -90, +180, +90 (balanced; default)
  back-and-forth   0->90->180->270->180->90->0 ...  (+90 x3, -90 x3)
  continuous       one direction at constant rate
  none             the table at rest at 0
Every cycle begins with a dwell at 0. A move at rate w with angular
acceleration a has a trapezoidal rate profile (triangular when the move is
too short to reach w); a = inf gives the paper's instantaneous rate steps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SCHEMES = ("eight-sequence", "back-and-forth", "continuous", "none")

_MOVES_DEG = {
    "eight-sequence": (180.0, 90.0, -180.0, -90.0, -180.0, -90.0, 180.0, 90.0),
    "back-and-forth": (90.0, 90.0, 90.0, -90.0, -90.0, -90.0),
}

T, ANGLE, RATE, ACCEL = range(4)


def move_pieces(t0: float, angle0: float, delta: float, rate: float, accel: float, *,
                rest_piece: bool = False) -> list[tuple]:
    """Rest-to-rest move of ``delta`` rad (signed) from ``angle0`` at ``t0``: the one trapezoid.

    A trapezoidal rate profile at speed ``rate`` and acceleration ``accel`` (a triangle when the
    move is too short to reach ``rate``; ``accel`` = inf: an instantaneous rate step). The
    schemes, the ship's turns and the turntable emulator all plan their moves here. Returns the
    pieces from ``t0``; with ``rest_piece`` they end with the piece at rest at the exact end point
    ``angle0 + delta`` (a zero move is that piece alone), without it they end with the last
    moving piece and the caller's next piece (a dwell at ``t0 + move_duration_s(...)``) follows.
    """
    distance = abs(delta)
    sign = 1.0 if delta >= 0 else -1.0
    if distance == 0.0:
        return [(t0, angle0, 0.0, 0.0)] if rest_piece else []
    if math.isinf(accel):
        pieces = [(t0, angle0, sign * rate, 0.0)]
        t = t0 + distance / rate
    else:
        if distance >= rate * rate / accel:
            t_acc = rate / accel
            t_cruise = (distance - rate * rate / accel) / rate
            peak = rate
        else:
            t_acc = math.sqrt(distance / accel)
            t_cruise = 0.0
            peak = accel * t_acc
        d_acc = 0.5 * accel * t_acc * t_acc
        pieces = [(t0, angle0, 0.0, sign * accel)]
        t = t0 + t_acc
        if t_cruise > 0:
            pieces.append((t, angle0 + sign * d_acc, sign * peak, 0.0))
            t += t_cruise
        pieces.append((t, angle0 + sign * (distance - d_acc), sign * peak, -sign * accel))
        t += t_acc
    if rest_piece:
        pieces.append((t, angle0 + delta, 0.0, 0.0))  # exact end point
    return pieces


def move_duration_s(delta: float, rate: float, accel: float) -> float:
    """How long ``move_pieces``' move of ``delta`` rad lasts, in closed form (its pieces end at
    ``t0`` plus this, to rounding): |delta|/rate + rate/accel, or 2 sqrt(|delta|/accel) for a
    triangle."""
    dist = abs(delta)
    if math.isinf(accel):
        return dist / rate
    if dist >= rate * rate / accel:
        return dist / rate + rate / accel
    return 2.0 * math.sqrt(dist / accel)


@dataclass(frozen=True)
class RotationScheme:
    name: str = "eight-sequence"
    rate_rad_s: float = math.radians(10.0)
    accel_rad_s2: float = math.inf
    dwell_s: float = 45.0

    def __post_init__(self):
        if self.name not in SCHEMES:
            raise ValueError(f"scheme: unknown {self.name!r}; choose one of {', '.join(SCHEMES)}")
        if self.name != "none":
            if not self.rate_rad_s > 0:
                raise ValueError("rate: must be > 0 for a rotating scheme")
            if not self.accel_rad_s2 > 0:
                raise ValueError("accel: must be > 0 (inf for instantaneous rate steps)")
        if self.name in _MOVES_DEG and not self.dwell_s > 0:
            raise ValueError("dwell: must be > 0 s")

    @property
    def moves_rad(self) -> tuple[float, ...]:
        return tuple(math.radians(m) for m in _MOVES_DEG.get(self.name, ()))

    def cycle(self) -> tuple[np.ndarray, float]:
        """Pieces of one cycle from t = 0 (angle 0) and the cycle period.

        Continuous rotation and no rotation return a single piece and period inf
        (continuous spins up once at t = 0 and then keeps its rate).
        """
        if self.name == "none":
            return np.array([[0.0, 0.0, 0.0, 0.0]]), math.inf
        if self.name == "continuous":
            pieces = []
            if math.isinf(self.accel_rad_s2):
                pieces.append((0.0, 0.0, self.rate_rad_s, 0.0))
            else:
                t_acc = self.rate_rad_s / self.accel_rad_s2
                pieces.append((0.0, 0.0, 0.0, self.accel_rad_s2))
                pieces.append((t_acc, 0.5 * self.rate_rad_s * t_acc, self.rate_rad_s, 0.0))
            return np.array(pieces), math.inf
        pieces, t, angle = [], 0.0, 0.0
        for delta in self.moves_rad:
            pieces.append((t, angle, 0.0, 0.0))  # dwell
            t += self.dwell_s
            pieces += move_pieces(t, angle, delta, self.rate_rad_s, self.accel_rad_s2)
            t += move_duration_s(delta, self.rate_rad_s, self.accel_rad_s2)
            angle += delta
        assert abs(angle) < 1e-9, "scheme cycles must return to their start angle"
        return np.array(pieces), t

    def segments(self, t0_s: float, t1_s: float) -> np.ndarray:
        """Pieces covering [t0, t1]: the first starts at or before t0."""
        pieces, period = self.cycle()
        if math.isinf(period):
            if self.name == "continuous":
                # re-base the cruise piece at t0 with its angle wrapped, so the angle stays small
                i = int(np.searchsorted(pieces[:, T], t0_s, side="right") - 1)
                p = pieces[i].copy()
                if p[ACCEL] == 0.0:
                    p[ANGLE] = (p[ANGLE] + p[RATE] * (t0_s - p[T])) % (2.0 * math.pi)
                    p[T] = t0_s
                return np.vstack([p[None, :], pieces[i + 1 :]])
            return pieces
        c0 = math.floor(t0_s / period)
        c1 = math.floor(t1_s / period)
        out = []
        for c in range(c0, c1 + 1):
            shifted = pieces.copy()
            shifted[:, T] += c * period
            out.append(shifted)
        allp = np.vstack(out)
        first = max(int(np.searchsorted(allp[:, T], t0_s, side="right")) - 1, 0)
        last = int(np.searchsorted(allp[:, T], t1_s, side="right"))
        return allp[first:last]


def angle_rate_at(segments: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Table angle (wrapped to [0, 2pi)) and rate at times t, from pieces covering them."""
    t_s = np.asarray(t_s, dtype=float)
    i = np.clip(np.searchsorted(segments[:, T], t_s, side="right") - 1, 0, len(segments) - 1)
    p = segments[i]
    tau = t_s - p[..., T]
    angle = p[..., ANGLE] + p[..., RATE] * tau + 0.5 * p[..., ACCEL] * tau * tau
    rate = p[..., RATE] + p[..., ACCEL] * tau
    return np.mod(angle, 2.0 * math.pi), rate
