"""IMU error model: turns ideal increments into what the sensor outputs.

Per axis, on each sample interval dt (SI, spec from ``nav.imu_spec``):

  dtheta~ = (I + D_g) (1 + K_g + K_ga sign(dtheta)) dtheta + (b_g + b_gm) dt + n_arw
  dv~     = (I + D_a) (1 + K_a) dv + (b_a + b_am) dt + n_vrw

with D the installation / misalignment matrix (paper eq. 7-8), K the
symmetric and K_a the asymmetric scale factor (the rate-sign-dependent part),
b the constant bias, b_m a first-order Gauss-Markov bias instability whose
transition exp(-dt/tau) and driving variance sigma^2 (1 - exp(-2 dt/tau)) are
exact for any dt, so its statistics do not depend on the sample rate; white
noise increments n ~ N(0, N^2 dt) for ARW/VRW density N; and quantization
of the accumulated output (residual carried, so it never drifts).

Random numbers come from numpy's PCG64 seeded per run, drawn in fixed chunks
of 8192 samples x 12 streams, so a seed gives the same sample-by-sample noise
whatever block sizes the caller uses (the fast path and the emulator agree).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from nav.imu_spec import ImuErrors

@nb.njit(cache=True)
def _apply(x, dt, scale, D, bias, gm, gm_phi, resid, quantum, noise, drive):
    """Corrupt one sensor triad in place: x is dtheta (gyro) or dv (accel), (N, 3).

    scale: (2, 3) rows [symmetric, asymmetric] scale factor; D: (3, 3) axis
    misalignment; gm, resid: (3,) states carried across blocks.
    """
    k0s, k1s, k2s = 1.0 + scale[0, 0], 1.0 + scale[0, 1], 1.0 + scale[0, 2]
    a0, a1, a2 = scale[1, 0], scale[1, 1], scale[1, 2]
    b0, b1, b2 = bias[0] * dt, bias[1] * dt, bias[2] * dt
    m00, m01, m02 = 1.0 + D[0, 0], D[0, 1], D[0, 2]
    m10, m11, m12 = D[1, 0], 1.0 + D[1, 1], D[1, 2]
    m20, m21, m22 = D[2, 0], D[2, 1], 1.0 + D[2, 2]
    g0, g1, g2 = gm[0], gm[1], gm[2]
    r0, r1, r2 = resid[0], resid[1], resid[2]
    has_noise = noise.shape[0] > 0
    has_drive = drive.shape[0] > 0
    for k in range(x.shape[0]):
        x0, x1, x2 = x[k, 0], x[k, 1], x[k, 2]
        y0 = x0 * (k0s + (a0 if x0 >= 0.0 else -a0))
        y1 = x1 * (k1s + (a1 if x1 >= 0.0 else -a1))
        y2 = x2 * (k2s + (a2 if x2 >= 0.0 else -a2))
        z0 = m00 * y0 + m01 * y1 + m02 * y2 + b0 + g0 * dt
        z1 = m10 * y0 + m11 * y1 + m12 * y2 + b1 + g1 * dt
        z2 = m20 * y0 + m21 * y1 + m22 * y2 + b2 + g2 * dt
        if has_noise:
            z0 += noise[k, 0]
            z1 += noise[k, 1]
            z2 += noise[k, 2]
        if has_drive:
            g0 = gm_phi * g0 + drive[k, 0]
            g1 = gm_phi * g1 + drive[k, 1]
            g2 = gm_phi * g2 + drive[k, 2]
        if quantum > 0.0:
            # quantize the running sum so the rounding never accumulates
            acc0, acc1, acc2 = r0 + z0, r1 + z1, r2 + z2
            z0 = math.floor(acc0 / quantum + 0.5) * quantum
            z1 = math.floor(acc1 / quantum + 0.5) * quantum
            z2 = math.floor(acc2 / quantum + 0.5) * quantum
            r0, r1, r2 = acc0 - z0, acc1 - z1, acc2 - z2
        x[k, 0], x[k, 1], x[k, 2] = z0, z1, z2
    gm[0], gm[1], gm[2] = g0, g1, g2
    resid[0], resid[1], resid[2] = r0, r1, r2


class ImuErrorModel:
    """Stateful error injection over consecutive blocks (bias-instability states, quantization residuals)."""

    def __init__(self, spec: ImuErrors, dt: float, seed: int = 0):
        self.spec, self.dt = spec, dt
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x1A5])))
        s = spec
        self._g_phi = math.exp(-dt / s.gyro_bias_instability_tau_s)
        self._a_phi = math.exp(-dt / s.accel_bias_instability_tau_s)
        self._g_drive = s.gyro_bias_instability * math.sqrt(1.0 - self._g_phi**2)
        self._a_drive = s.accel_bias_instability * math.sqrt(1.0 - self._a_phi**2)
        # the Gauss-Markov states start in their stationary distribution
        self.g_gm = self.rng.standard_normal(3) * s.gyro_bias_instability if self._g_drive else np.zeros(3)
        self.a_gm = self.rng.standard_normal(3) * s.accel_bias_instability if self._a_drive else np.zeros(3)
        self.g_resid = np.zeros(3)
        self.a_resid = np.zeros(3)
        self._none = np.zeros((0, 3))
        self._buf = np.zeros((0, 12))
        self._buf_pos = 0
        self._g_scale = np.vstack([s.gyro_scale_factor, s.gyro_scale_factor_asym])
        self._a_scale = np.vstack([s.accel_scale_factor, np.zeros(3)])

    _CHUNK = 8192

    def _standard_normals(self, n: int) -> np.ndarray:
        """The next n rows of the 12-column noise stream (gyro white, accel white, gyro GM, accel GM)."""
        parts, need = [], n
        while need:
            if self._buf_pos == len(self._buf):
                self._buf = self.rng.standard_normal((self._CHUNK, 12))
                self._buf_pos = 0
            k = min(need, len(self._buf) - self._buf_pos)
            parts.append(self._buf[self._buf_pos : self._buf_pos + k])
            self._buf_pos += k
            need -= k
        return parts[0] if len(parts) == 1 else np.vstack(parts)

    def apply(self, dtheta: np.ndarray, dv: np.ndarray) -> None:
        """Corrupt a block of ideal increments in place."""
        s, n = self.spec, dtheta.shape[0]
        sqdt = math.sqrt(self.dt)
        sigmas = (s.gyro_arw * sqdt, s.accel_vrw * sqdt, self._g_drive, self._a_drive)
        if any(sigmas):
            z = self._standard_normals(n)
            g_white, a_white, g_drive, a_drive = (
                np.ascontiguousarray(z[:, 3 * i : 3 * i + 3]) * sig if sig > 0 else self._none
                for i, sig in enumerate(sigmas))
        else:
            g_white = a_white = g_drive = a_drive = self._none
        _apply(dtheta, self.dt, self._g_scale, s.gyro_installation, s.gyro_bias, self.g_gm, self._g_phi,
               self.g_resid, s.gyro_quantization, g_white, g_drive)
        _apply(dv, self.dt, self._a_scale, s.accel_misalignment, s.accel_bias, self.a_gm, self._a_phi,
               self.a_resid, s.accel_quantization, a_white, a_drive)


__all__ = ["ImuErrorModel"]
