"""Characterizing an IMU on a single-axis table: the pure math (no I/O but the spec TOML's text).

The campaign (``bench characterize``) holds the IMU at four table angles and spins it at ± a
ladder of rates; this module turns the logged increments into the error terms of the spec
(``nav.imu_spec``) with 95 % intervals. Frames and signs are the bench's (docs/physics.md): the
table axis is the sensor z axis, vertical; a positive table angle turns s right-handed about up.

Every estimate is a ``Measured`` (value, standard uncertainty, degrees of freedom) and its 95 %
interval is value ± t(0.975, dof) · u (GUM, JCGM 100:2008 §G: Welch–Satterthwaite for the
effective degrees of freedom of a linear combination).

**One step's mean rate** (``step_mean``): the per-sample rates split into ``n_batches``
consecutive batches; the scatter of the batch means gives the Type A uncertainty with
``n_batches - 1`` degrees of freedom (the method of batch means: right for white noise and for
correlated noise much shorter than a batch). The IMU frame carries float32 increments, so a
steady noiseless input is rounded the same way every sample: half an ulp of the mean increment,
uniform, is the Type B floor (u = ulp / √12), with infinite degrees of freedom. Where the
sensor's own per-sample scatter is an ulp or more the rounding is dithered (independent per
sample, in the batch scatter already) and no floor is added.

**Four positions** (``multi_position``): at table angle θ the horizontal sensors read

    x(θ) = b_x + P sin θ + Q cos θ,     y(θ) = b_y + P cos θ − Q sin θ

with (P, Q) = H (cos φ0, sin φ0) the horizontal Earth rate (gyros, H = Ω cos L) or gravity's
projection on the tilted table plane (accelerometers, H = g · tilt), φ0 = −heading at θ = 0.
Weighted least squares over the four positions gives b_x, b_y, P, Q without knowing the
heading; H is the check against Ω cos L, atan2 gives the heading.

**Rate ladder** (``rate_fit``), IEEE Std 952-1997 §A (scale factor, asymmetry, nonlinearity
from a rate-table test) with the error model of ``sim_backends.imu_errors``:
y = x (1 + K + K_a sign x) + b, so y − x = K x + K_a |x| + b, linear in (K, K_a, b) with
x = table rate + Ω sin L (the supplied latitude) at every step and x = Ω sin L for the static
positions. Weighted least squares; the standard errors from the residuals (s² = χ²/(n − p),
t with n − p degrees of freedom), so unmodelled nonlinearity widens the intervals instead of
hiding in them. The residuals are the nonlinearity (ppm of the rate and ppm of full scale).

**Cross-axis** (``cross_axis_fit``): the x gyro sees + δxy ω_z and the y gyro − δyx ω_z
(nav.imu_spec's D matrix), so their means over the rate steps (after the rotating horizontal
Earth rate is taken out with the P, Q of the positions) regress on the z rate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats


COVERAGE = 0.95


@dataclass(frozen=True)
class Measured:
    """An estimate: value, standard uncertainty u, effective degrees of freedom (inf: u known)."""

    value: float
    u: float
    dof: float = math.inf
    u_common: float = 0.0  # the part of u shared with other estimates (a resolution): not averaged down

    @property
    def k(self) -> float:
        """The coverage factor of the 95 % interval (Student's t; 1.96 for infinite dof)."""
        return float(stats.t.ppf(0.5 + COVERAGE / 2, self.dof)) if math.isfinite(self.dof) else \
            float(stats.norm.ppf(0.5 + COVERAGE / 2))

    @property
    def low(self) -> float:
        return self.value - self.k * self.u

    @property
    def high(self) -> float:
        return self.value + self.k * self.u

    def holds(self, truth: float) -> bool:
        return self.low <= truth <= self.high

    def scaled(self, factor: float, offset: float = 0.0) -> "Measured":
        """In other units: factor · value + offset (an exact offset changes nothing else)."""
        return Measured(factor * self.value + offset, abs(factor) * self.u, self.dof, abs(factor) * self.u_common)

    def as_dict(self, unit: str = "") -> dict:
        out = {"value": self.value, "u": self.u, "dof": self.dof if math.isfinite(self.dof) else None,
               "low": self.low, "high": self.high}
        return out | ({"unit": unit} if unit else {})


def welch_satterthwaite(parts: list[tuple[float, float]]) -> float:
    """Effective dof of a sum of contributions (u_i, dof_i): u⁴ / Σ u_i⁴ / dof_i (GUM eq. G.2b)."""
    u2 = sum(u * u for u, _ in parts)
    denom = sum(u**4 / d for u, d in parts if math.isfinite(d) and d > 0 and u > 0)
    if denom == 0.0:
        return math.inf
    return u2 * u2 / denom


def float32_resolution(mean_increment: float) -> float:
    """One ulp of a float32 at the mean increment: the IMU frame's resolution there."""
    return float(np.spacing(np.float32(abs(mean_increment))))


def step_mean(increments: np.ndarray, dt_s: float, n_batches: int = 10) -> Measured:
    """The mean rate (increment / dt) of one step, with batch-means Type A and float32 Type B."""
    x = np.asarray(increments, dtype=float)
    if x.ndim != 1 or len(x) < 2 * n_batches:
        raise ValueError(f"step: {len(x)} samples; at least {2 * n_batches} are needed for {n_batches} batches")
    m = len(x) // n_batches
    batches = x[: m * n_batches].reshape(n_batches, m).mean(axis=1) / dt_s
    mean = float(x.mean() / dt_s)
    u_a = float(batches.std(ddof=1) / math.sqrt(n_batches))
    ulp = float32_resolution(x.mean())
    if float(x.std()) >= ulp:
        # the sensor's own noise spans an ulp or more: the rounding is dithered, an independent
        # uniform error per sample (Widrow's quantization theorem; for a Gaussian of sigma = q the
        # error's law differs from uniform by e^(-2 pi^2) ~ 3e-9), already in the batch scatter and
        # averaged down like the noise. Counting it as a floor common to the steps overstated the
        # high-rate steps' u (at 100 °/s the ulp is 1.5x the ARW over 16 s) and biased the ladder's
        # weights: see docs/characterization.md, the z gyro bias
        return Measured(mean, u_a, n_batches - 1.0, 0.0)
    u_b = ulp / math.sqrt(12.0) / dt_s
    u = math.hypot(u_a, u_b)
    # a steady (noiseless) input is rounded alike in every step at that value: the floor is common to them
    return Measured(mean, u, welch_satterthwaite([(u_a, n_batches - 1), (u_b, math.inf)]), u_b)


def pooled(values: list[Measured]) -> list[Measured]:
    """Replicates of one noise process (the four positions of a sensor, the steps of the ladder,
    each as long as the others): every one's independent uncertainty replaced by the pooled one,
    √(mean u²) with the degrees of freedom summed. Weighting each by its own noisy batch-means
    estimate would favour the steps whose scatter happened to come out small and understate the
    combination's uncertainty (with 9 dof per step, by ~1.5× for a mean of four)."""
    ua = [math.sqrt(max(m.u**2 - m.u_common**2, 0.0)) for m in values]
    dofs = [m.dof for m in values]
    u_pool = math.sqrt(sum(u * u for u in ua) / len(ua))
    dof = sum(dofs) if all(math.isfinite(d) for d in dofs) else math.inf
    return [Measured(m.value, math.hypot(u_pool, m.u_common),
                     welch_satterthwaite([(u_pool, dof), (m.u_common, math.inf)]), m.u_common) for m in values]


def linear_estimate(X: np.ndarray, y, u, dof, u_common=None) -> list[Measured]:
    """Weighted least squares with the inputs' uncertainties propagated (not the residuals'):
    β = C y with C = (XᵀWX)⁻¹XᵀW, W = diag(1/u²). The independent parts add in quadrature,
    u(β_j)² = Σ C_ji² (u_i² − uc_i²), with Welch–Satterthwaite dof; the common parts ``u_common``
    (a resolution shared by the inputs) add linearly, Σ |C_ji| uc_i (fully correlated, any sign)."""
    X, y, u, dof = (np.asarray(a, dtype=float) for a in (X, y, u, dof))
    uc = np.zeros_like(u) if u_common is None else np.asarray(u_common, dtype=float)
    ui = np.sqrt(np.maximum(u**2 - uc**2, 0.0))
    w = 1.0 / u**2
    C = np.linalg.solve(X.T @ (X * w[:, None]), (X * w[:, None]).T)
    beta = C @ y
    out = []
    for j in range(X.shape[1]):
        parts = [(abs(C[j, i]) * ui[i], dof[i]) for i in range(len(y))]
        u_ind = math.sqrt(sum(p[0] ** 2 for p in parts))
        u_com = float(np.sum(np.abs(C[j]) * uc))
        total = math.hypot(u_ind, u_com)
        out.append(Measured(float(beta[j]), total, welch_satterthwaite(parts + [(u_com, math.inf)]), u_com))
    return out


def mean_of(values: list[Measured]) -> Measured:
    """The mean of estimates of one quantity (equal weights, as the positions are symmetric)."""
    n = len(values)
    return linear_estimate(np.ones((n, 1)), [m.value for m in values], [m.u for m in values],
                           [m.dof for m in values], [m.u_common for m in values])[0]


@dataclass(frozen=True)
class PositionSolution:
    """The horizontal pair's biases and the horizontal vector (Earth rate or gravity's tilt projection)."""

    bias_x: Measured
    bias_y: Measured
    p: Measured  # H cos φ0
    q: Measured  # H sin φ0
    horizontal: Measured  # H = hypot(P, Q)
    heading_deg: float  # the table's heading at θ = 0 (from φ0 = −heading), meaningful for the gyros


def multi_position(theta_rad, x: list[Measured], y: list[Measured], u_theta_rad: float = 0.0) -> PositionSolution:
    """Biases of the horizontal pair from positions at table angles ``theta_rad`` (see the module doc).

    ``u_theta_rad``: the standard uncertainty of each measured table angle (the encoder's
    resolution): an angle error δθ moves a reading by up to H δθ, so a first solution's H adds
    H u_θ to every reading's independent uncertainty and the solution is made again."""
    th = np.asarray(theta_rad, dtype=float)
    n = len(th)
    if n < 3 or len(x) != n or len(y) != n:
        raise ValueError("positions: at least 3 positions, each with an x and a y mean")
    s, c, one, zero = np.sin(th), np.cos(th), np.ones(n), np.zeros(n)
    X = np.vstack([np.column_stack([one, zero, s, c]), np.column_stack([zero, one, c, -s])])
    meas = list(x) + list(y)
    vals, uc = [m.value for m in meas], [m.u_common for m in meas]
    dof = [m.dof for m in meas]
    bx, by, p, q = linear_estimate(X, vals, [m.u for m in meas], dof, uc)
    if u_theta_rad > 0:
        extra = math.hypot(p.value, q.value) * u_theta_rad
        u2 = [math.hypot(m.u, extra) for m in meas]
        dof = [welch_satterthwaite([(math.sqrt(max(m.u**2 - m.u_common**2, 0.0)), m.dof), (extra, math.inf)])
               for m in meas]
        bx, by, p, q = linear_estimate(X, vals, u2, dof, uc)
    h = math.hypot(p.value, q.value)
    # first order: u(H)² = (P u_P)²/H² + (Q u_Q)²/H² (P, Q estimates are uncorrelated for symmetric positions)
    u_h = math.hypot(p.value * p.u, q.value * q.u) / h if h > 0 else math.hypot(p.u, q.u)
    dof_h = welch_satterthwaite([(abs(p.value) * p.u / h if h else p.u, p.dof),
                                 (abs(q.value) * q.u / h if h else q.u, q.dof)])
    heading = (-math.degrees(math.atan2(q.value, p.value))) % 360.0
    return PositionSolution(bx, by, p, q, Measured(h, u_h, dof_h), heading)


@dataclass(frozen=True)
class LinearFit:
    """A weighted least-squares fit with residual-based standard errors."""

    params: list[Measured]
    residuals: np.ndarray  # y − model, input units
    dof: int
    chi2: float
    residual_u: np.ndarray | None = None  # standard uncertainty of each residual: s u_i √(1 − h_ii)


def residual_fit(X: np.ndarray, y: np.ndarray, u: np.ndarray) -> LinearFit:
    """Weighted least squares (weights 1/u², relative); cov = s² (XᵀWX)⁻¹ with s² = χ²/(n − p),
    t with n − p degrees of freedom (the standard errors from the residuals)."""
    X, y, u = (np.asarray(a, dtype=float) for a in (X, y, u))
    n, p = X.shape
    if n <= p:
        raise ValueError(f"fit: {n} points for {p} parameters; the ladder needs more rates")
    w = 1.0 / u**2
    A = X.T @ (X * w[:, None])
    beta = np.linalg.solve(A, (X * w[:, None]).T @ y)
    r = y - X @ beta
    chi2 = float(np.sum(w * r * r))
    dof = n - p
    cov = np.linalg.inv(A) * (chi2 / dof)
    params = [Measured(float(beta[j]), float(math.sqrt(max(cov[j, j], 0.0))), float(dof)) for j in range(p)]
    # leverage of the weighted fit: Var(r_i) = σ_i² (1 − h_ii), h = diag(X (XᵀWX)⁻¹ Xᵀ W)
    h = np.einsum("ij,jk,ik->i", X, np.linalg.inv(A), X) * w
    r_u = np.sqrt(chi2 / dof) * u * np.sqrt(np.clip(1.0 - h, 0.0, None))
    return LinearFit(params, r, dof, chi2, r_u)


@dataclass(frozen=True)
class RateFit:
    scale_factor: Measured  # K, dimensionless
    asymmetry: Measured  # K_a, dimensionless
    bias: Measured  # b_z, rad/s (with the supplied latitude)
    residuals_radps: np.ndarray  # per point, the order of the inputs
    nonlinearity_ppm_of_rate: np.ndarray  # rate steps only: residual / |x| · 1e6 (nan at the static point)
    nonlinearity_ppm_fs: float  # max |residual| over the rate steps / full scale · 1e6
    dof: int
    residual_u_radps: np.ndarray | None = None  # each residual's standard uncertainty (residual_fit)
    nonlinearity_u_ppm_fs: float = math.nan  # that of the largest residual, ppm of full scale
    nonlinearity_bound_ppm_fs: float = math.nan  # 95 % upper bound: max_i (|r_i| + t u(r_i)) / FS


def rate_fit(true_rate_radps, measured: list[Measured], full_scale_radps: float) -> RateFit:
    """K, K_a, b of the vertical gyro: y − x = K x + K_a |x| + b over the steps (module doc).
    ``true_rate_radps``: x per step (table rate + Ω sin L; Ω sin L for the static positions)."""
    x = np.asarray(true_rate_radps, dtype=float)
    y = np.array([m.value for m in measured])
    u = np.array([m.u for m in measured])
    X = np.column_stack([x, np.abs(x), np.ones_like(x)])
    fit = residual_fit(X, y - x, u)
    k, ka, b = fit.params
    moving = np.abs(x) > 1e-3  # above 0.06 °/s: a rate step, not Earth rate alone
    ppm_rate = np.where(moving, fit.residuals / np.where(moving, np.abs(x), 1.0) * 1e6, np.nan)
    ppm_fs = u_fs = bound_fs = math.nan
    if moving.any():
        r, ru = np.abs(fit.residuals[moving]), fit.residual_u[moving]
        i = int(np.argmax(r))
        t = float(stats.t.ppf(0.5 + COVERAGE / 2, fit.dof))
        ppm_fs, u_fs = (float(v / full_scale_radps * 1e6) for v in (r[i], ru[i]))
        bound_fs = float(np.max(r + t * ru) / full_scale_radps * 1e6)
    return RateFit(k, ka, b, fit.residuals, ppm_rate, ppm_fs, fit.dof, fit.residual_u, u_fs, bound_fs)


def cross_axis_fit(z_rate_radps, measured: list[Measured]) -> tuple[Measured, Measured, np.ndarray]:
    """(slope, intercept, residuals) of a horizontal gyro's corrected mean against the z rate."""
    z = np.asarray(z_rate_radps, dtype=float)
    X = np.column_stack([z, np.ones_like(z)])
    fit = residual_fit(X, [m.value for m in measured], [m.u for m in measured])
    return fit.params[0], fit.params[1], fit.residuals


# --------------------------------------------------------------------------- the spec TOML
def _num(v: float) -> str:
    return repr(float(v)) if v == v else "nan"


def spec_toml(name: str, description: str, gyro: dict, accel: dict, comments: dict[str, str],
              notes: dict[str, list[str]] | None = None) -> str:
    """The spec in nav.imu_spec's schema. ``gyro`` / ``accel``: field -> value (a float, a list of 3,
    or a dict of axis pairs); ``comments``: "gyro.bias_dph" -> the comment written after it;
    ``notes``: section -> comment-only lines at the section's end (values the schema has no field for)."""
    lines = [f"name = {_string(name)}", f"description = {_string(description)}", ""]
    for section, fields in (("gyro", gyro), ("accel", accel)):
        lines.append(f"[{section}]")
        for key, value in fields.items():
            if isinstance(value, dict):
                text = "{ " + ", ".join(f"{p} = {_num(v)}" for p, v in value.items()) + " }"
            elif isinstance(value, (list, tuple, np.ndarray)):
                text = "[" + ", ".join(_num(v) for v in value) + "]"
            else:
                text = _num(value)
            note = comments.get(f"{section}.{key}")
            lines.append(f"{key} = {text}" + (f"  # {note}" if note else ""))
        lines += [f"# {line}" for line in (notes or {}).get(section, [])]
        lines.append("")
    return "\n".join(lines)


def _string(text: str) -> str:
    import json
    return json.dumps(text, ensure_ascii=False)  # a TOML basic string is a JSON string


__all__ = ["Measured", "step_mean", "multi_position", "rate_fit", "cross_axis_fit", "linear_estimate",
           "residual_fit", "mean_of", "pooled", "spec_toml", "welch_satterthwaite", "float32_resolution"]
