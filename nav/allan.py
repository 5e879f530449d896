"""Allan-variance noise analysis of a rate sensor (gyro or accelerometer), IEEE Std 952-1997 Annex C.

Public API (stable; ``bench characterize`` calls it; fields may be added, none changed):

    allan_deviation(increments, dt_s, taus_s=None, points_per_decade=10) -> AllanDeviation
        increments: per-sample delta-angle (rad) or delta-velocity (m/s), shape (n,) or (n, k).
        AllanDeviation(tau_s, adev, edf, low, high, n_samples, dt_s, alpha, resolution); .axis(k)
            adev, edf, low, high: shape (len(tau),) for 1-D input, (len(tau), k) for (n, k) input;
            adev in the unit of the rate (rad/s or m/s^2); low/high the 95 % chi-square interval.
            alpha: the power-law noise type used for the edf at each tau (same shape as adev);
            resolution: the adev float64 rounding alone could make (a curve below 10x it measures nothing).
    fit_noise_terms(adev, axis=0, correlation_time_s=None) -> NoiseTerms
        NoiseTerms(random_walk, bias_instability, rate_random_walk, allan_floor, quantization,
                   correlation_time_s), each an Estimate(value, low, high, tau_s, identified), SI.
    gauss_markov_avar(tau_s, sigma, correlation_time_s) -> Allan variance of a first-order GM rate.

The estimator is the overlapping Allan variance of the phase x = cumsum(increments) (x[0] = 0):

    sigma^2(tau = m dt) = sum_i (x[i+2m] - 2 x[i+m] + x[i])^2 / (2 tau^2 (N - 2m)),  N = n + 1 phase points

(IEEE 952 Annex C; Riley, NIST SP 1065 eq. 13), the same numbers as allantools.oadev. The mean rate is
removed before the sum (a constant rate has no Allan variance; this keeps the phase small in float64).

Confidence intervals: sigma^2 edf / sigma_true^2 ~ chi^2(edf), with the equivalent degrees of freedom of
the overlapping estimator for the power-law noise dominant at that tau (NIST SP 1065 Table 5, the
simple formulas of Howe, Allan & Barnes). The dominant type is found by a non-negative least-squares fit
of sigma^2(tau) = sum_j c_j tau^(j-2) (j = 0..4: quantization/white PM, white rate noise, flicker,
rate random walk, rate ramp) to the curve itself, iterated twice with the edf as weights.

Noise terms (fit_noise_terms): a non-negative weighted fit of the IEEE 952 model

    sigma^2(tau) = 3 Q^2/tau^2 + N^2/tau + GM(tau; sigma_GM, T) + K^2 tau/3

decides which term dominates where; a term that is not identified (below) is dropped and the fit
redone, so that a term fitted only to the scatter is never subtracted from another. Each term is then READ at the one tau where the fit says it is
most precisely visible (its share of sigma^2 and that tau's edf), after subtracting the fitted other
terms there (a small correction by construction); its 95 % interval is the chi-square interval of
sigma^2 at that tau, carried through the same subtraction. So an interval is that of one Allan-variance
estimate (whose edf is honest), not a least-squares covariance, which would ignore that the
overlapping estimates at neighbouring taus share their data. A term whose share is below one half
everywhere, or whose lower bound is 0, or whose read does not stay above 0 at the one-sided chi-square
bound of level FALSE_POSITIVE / n_tau (Bonferroni over the taus searched: <= 5 % false identifications
per term), is not identified: identified=False, value = high = the upper
bound min over tau of sqrt(high^2 / shape(tau)) (the term can be no larger than the whole curve), low=0.

"Bias instability" here is OUR simulator's spec parameter (sim_backends/imu_errors.py,
nav/imu_spec.py): the 1-sigma of a first-order Gauss-Markov rate with correlation time T. Its Allan
variance (IEEE 952 Annex C.1.6 "correlated noise"; El-Sheimy, Hou & Niu 2008), derived from
the autocorrelation sigma^2 exp(-|t|/T) as Var(mean over tau) - Cov(adjacent means):

    sigma_A^2(tau) = sigma^2 (T/tau)^2 [2 tau/T - 3 + 4 exp(-tau/T) - exp(-2 tau/T)]

-> (2/3) sigma^2 tau / T for tau << T (a rate random walk with K^2 = 2 sigma^2/T) and 2 sigma^2 T / tau for
tau >> T (a white rate with N^2 = 2 sigma^2 T); the peak is 0.62 sigma at tau = 1.89 T. With T given
(correlation_time_s) sigma is read as above; with T None, T is fitted (log grid, then refined; the
weighted residual's minimum) and sigma is read at the tau nearest the fitted peak 1.89 T, where the
curve does not change with T to first order (the interval leaves T's uncertainty out; the benchmark
shows it still holds). A fitted T beyond the longest tau is no measurement: not identified. The
classical lab figure, the Allan floor B = min adev / 0.664 (IEEE 952 C.1.3, flicker-rate noise), is
``allan_floor``, identified only where the curve significantly falls to its minimum and rises from it.

Conventions: ARW N (rad/sqrt(s)) from sigma = N / sqrt(tau) (read at tau: N = sigma sqrt(tau));
RRW K (rad/s/sqrt(s)) from sigma = K sqrt(tau/3); quantization Q (rad) from sigma = sqrt(3) Q / tau.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.optimize import minimize_scalar, nnls
from scipy.stats import chi2

CONFIDENCE = 0.95
MIN_SHARE = 0.5  # a term is read only where it is at least this share of sigma^2
# A term is identified only if its read stays > 0 at the lower chi-square bound of level
# FALSE_POSITIVE / (number of taus): the read tau (or the fitted T) is searched over the whole curve,
# so a plain 95 % bound at the chosen tau would be passed by chance far more often than 5 % of the
# time (Bonferroni: the family-wise rate over all taus is <= FALSE_POSITIVE, whatever their correlation).
FALSE_POSITIVE = 0.05


# --------------------------------------------------------------------------- the kernel
@nb.njit(cache=True)
def _phase(y, k):
    """x[0] = 0, x[i] = sum_{j<i} (y[j, k] - mean) as float64 (N = n + 1 points), and max |y[:, k]|
    (read in place from the (n, axes) record: no column copy)."""
    n = y.shape[0]
    mean = 0.0
    ymax = 0.0
    for i in range(n):
        mean += y[i, k]
        ymax = max(ymax, abs(y[i, k]))
    mean /= max(n, 1)
    x = np.empty(n + 1)
    x[0] = 0.0
    acc = 0.0
    for i in range(n):
        acc += y[i, k] - mean
        x[i + 1] = acc
    return x, ymax


@nb.njit(cache=True, fastmath=True)
def _sum_sq_second_diffs(x, ms):
    """sum_i (x[i+2m] - 2 x[i+m] + x[i])^2 over i < N - 2m, for every m in ms.

    Blocked over i with all m inside a block: the block of x stays in cache for every m below the
    block size (two thirds of the taus), and the inner loop over three aligned slices has no bound
    test, so LLVM vectorises it (fastmath lets it reassociate the sum). Each block's partial sum is
    added to the total, so rounding grows with the number of blocks, not of samples. On 52 M samples
    each of the two steps (slices, then blocking over m) halved the CPU time of the one before."""
    n_phase = x.shape[0]
    totals = np.zeros(ms.shape[0])
    block = 8192
    for start in range(0, n_phase, block):
        for j in range(ms.shape[0]):
            m = ms[j]
            stop = min(start + block, n_phase - 2 * m)
            if stop <= start:
                continue
            aa, bb, cc = x[start:stop], x[start + m:stop + m], x[start + 2 * m:stop + 2 * m]
            s = 0.0
            for i in range(aa.shape[0]):
                d = cc[i] - 2.0 * bb[i] + aa[i]
                s += d * d
            totals[j] += s
    return totals


@nb.njit(cache=True)
def _oavar(y, k, ms, dt):
    """Overlapping Allan variance of the rate increments y[:, k] at averaging factors ms."""
    x, ymax = _phase(y, k)
    n_phase = x.shape[0]
    sums = _sum_sq_second_diffs(x, ms)
    out = np.empty(ms.shape[0])
    for j in range(ms.shape[0]):
        tau = ms[j] * dt
        out[j] = sums[j] / (2.0 * tau * tau * (n_phase - 2 * ms[j]))
    return out, np.max(np.abs(x)), ymax


# --------------------------------------------------------------------------- edf and noise type
def edf_overlapping(n_phase: int, m: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Equivalent degrees of freedom of the overlapping Allan variance, NIST SP 1065 Table 5
    (N phase points, averaging factor m, frequency-PSD exponent alpha in {2, 1, 0, -1, -2})."""
    N = float(n_phase)
    m = np.asarray(m, dtype=float)
    alpha = np.broadcast_to(np.asarray(alpha), m.shape)
    out = np.empty(m.shape)
    for idx in np.ndindex(m.shape):
        mm, a = m[idx], int(alpha[idx])
        if a >= 2:
            e = (N + 1) * (N - 2 * mm) / (2 * (N - mm))
        elif a == 1:
            e = math.exp(math.sqrt(math.log((N - 1) / (2 * mm)) * math.log((2 * mm + 1) * (N - 1) / 4)))
        elif a == 0:
            e = (3 * (N - 1) / (2 * mm) - 2 * (N - 2) / N) * (4 * mm**2 / (4 * mm**2 + 5))
        elif a == -1:
            # m = 1: 2 (N-2)^2 / (2.3 N - 4.9) (Howe, Allan & Barnes 1981); allantools 2024.6 drops the
            # square (0.87 instead of 0.87 N), Greenhall's exact edf agrees with the squared form
            e = 2 * (N - 2) ** 2 / (2.3 * N - 4.9) if mm == 1 else 5 * N**2 / (4 * mm * (N + 3 * mm))
        else:
            e = (N - 2) / (mm * (N - 3) ** 2) * ((N - 1) ** 2 - 3 * mm * (N - 1) + 4 * mm**2)
        out[idx] = e
    return np.maximum(out, 1.0)


def chi2_interval(avar: np.ndarray, edf: np.ndarray, confidence: float = CONFIDENCE):
    """The two-sided chi-square interval (low, high) of the true Allan VARIANCE."""
    a = (1.0 - confidence) / 2.0
    return avar * edf / chi2.ppf(1.0 - a, edf), avar * edf / chi2.ppf(a, edf)


_POWER_ALPHA = np.array([2, 0, -1, -2, -2])  # tau^-2 (white PM), tau^-1, tau^0, tau^1, tau^2 (ramp: ~RWFM)


def _powerlaw_noise_alpha(tau, avar, n_phase, ms):
    """alpha at each tau: the dominant term of an NNLS fit of sum_j c_j tau^(j-2), weighted by edf."""
    alpha = np.zeros(len(tau), dtype=int)
    ok = avar > 0
    if ok.sum() < 2:
        return alpha, edf_overlapping(n_phase, ms, alpha)
    basis = np.stack([tau ** (j - 2) for j in range(5)], axis=1)
    edf = edf_overlapping(n_phase, ms, alpha)
    for _ in range(2):
        w = np.sqrt(edf[ok]) / avar[ok]
        coef, _ = nnls(basis[ok] * w[:, None], w * avar[ok])
        parts = basis * coef
        alpha = _POWER_ALPHA[np.argmax(parts, axis=1)] if coef.any() else alpha
        edf = edf_overlapping(n_phase, ms, alpha)
    return alpha, edf


# --------------------------------------------------------------------------- allan_deviation
@dataclass(frozen=True)
class AllanDeviation:
    """Overlapping Allan deviation with its 95 % interval; arrays (len(tau),) or (len(tau), k)."""

    tau_s: np.ndarray   # averaging times
    adev: np.ndarray    # overlapping Allan deviation, in the unit of the rate (rad/s or m/s^2)
    edf: np.ndarray     # equivalent degrees of freedom per tau
    low: np.ndarray     # 95 % confidence interval of adev (chi-square with edf)
    high: np.ndarray
    n_samples: int
    dt_s: float
    alpha: np.ndarray | None = None  # power-law noise type used for the edf (2 white PM ... -2 RWFM)
    resolution: np.ndarray | None = None  # adev that float64 rounding alone can make (below: no signal)

    @property
    def m(self) -> np.ndarray:
        """Averaging factors tau / dt."""
        return np.rint(self.tau_s / self.dt_s).astype(np.int64)

    def axis(self, k: int) -> "AllanDeviation":
        """The 1-D curve of axis k."""
        if self.adev.ndim == 1:
            if k != 0:
                raise ValueError(f"axis: {k} out of range, the curve has 1 axis")
            return self
        if not 0 <= k < self.adev.shape[1]:
            raise ValueError(f"axis: {k} out of range, the curve has {self.adev.shape[1]} axes")
        col = lambda a: None if a is None else a[:, k]  # noqa: E731
        return AllanDeviation(self.tau_s, col(self.adev), col(self.edf), col(self.low), col(self.high),
                              self.n_samples, self.dt_s, col(self.alpha), col(self.resolution))


def averaging_factors(n_samples: int, points_per_decade: int = 10) -> np.ndarray:
    """Log-spaced unique integers m from 1 to (n-1)//2 (the largest with two second differences, as
    allantools keeps: one difference is no variance estimate)."""
    m_max = (n_samples - 1) // 2
    if m_max < 1:
        return np.zeros(0, dtype=np.int64)
    k = np.arange(0, int(math.floor(math.log10(m_max) * points_per_decade)) + 1)
    return np.unique(np.rint(10.0 ** (k / points_per_decade)).astype(np.int64))


def allan_deviation(increments: np.ndarray, dt_s: float, taus_s: np.ndarray | None = None,
                    points_per_decade: int = 10) -> AllanDeviation:
    """Overlapping Allan deviation of a rate sensor from its per-sample increments (delta-angle rad or
    delta-velocity m/s, shape (n,) or (n, k) for k axes -> adev shape (len(tau), k)).

    taus_s: averaging times (rounded to whole samples, duplicates dropped); default log-spaced,
    ``points_per_decade`` per decade from dt to (n-1) dt / 2. Raises ValueError naming the argument for
    bad input (non-finite samples, dt <= 0, fewer than 3 samples, a tau outside [dt, (n-1) dt / 2]).
    """
    if isinstance(dt_s, (bool, np.bool_)) or not (isinstance(dt_s, (int, float, np.integer, np.floating))
                                                    and math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s: must be a finite number > 0, got {dt_s!r}")
    try:
        y = np.asarray(increments, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("increments: expected an array of numbers") from None
    if y.ndim not in (1, 2):
        raise ValueError(f"increments: expected shape (n,) or (n, k), got {y.shape}")
    one_d = y.ndim == 1
    y2 = y[:, None] if one_d else y
    n = y2.shape[0]
    if n < 3:
        raise ValueError(f"increments: need at least 3 samples, got {n}")
    if not np.all(np.isfinite(y2)):
        bad = int(np.argwhere(~np.isfinite(y2))[0][0])
        raise ValueError(f"increments: sample {bad} is not finite")
    if taus_s is None:
        if not (isinstance(points_per_decade, (int, np.integer)) and 1 <= points_per_decade <= 1000):
            raise ValueError(f"points_per_decade: must be an integer in 1..1000, got {points_per_decade!r}")
        ms = averaging_factors(n, points_per_decade)
    else:
        try:
            t = np.atleast_1d(np.asarray(taus_s, dtype=float))
        except (TypeError, ValueError):
            raise ValueError("taus_s: expected an array of averaging times, s") from None
        if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)):
            raise ValueError("taus_s: expected finite averaging times")
        ms = np.unique(np.rint(t / dt_s).astype(np.int64))
        if ms[0] < 1 or ms[-1] > (n - 1) // 2:
            raise ValueError(f"taus_s: each must be within [{dt_s:g}, {(n - 1) // 2 * dt_s:g}] s "
                             f"(dt .. (n-1) dt / 2), got {t.min():g} .. {t.max():g}")
    ms = np.ascontiguousarray(ms, dtype=np.int64)
    tau = ms * float(dt_s)
    k = y2.shape[1]
    avar = np.empty((len(ms), k))
    res = np.empty((len(ms), k))
    eps = np.finfo(float).eps
    for j in range(k):
        avar[:, j], xmax, ymax = _oavar(y2, j, ms, float(dt_s))
        # rounding: each sample carries eps |y|, the running sum eps |x| per step (a random walk over
        # the 2m steps of a second difference); 4x that is the level below which nothing is measured
        res[:, j] = 4 * eps * (xmax * np.sqrt(2.0 * ms) + ms * ymax) / tau
    avar = np.maximum(avar, 0.0)
    n_phase = n + 1
    alpha = np.empty((len(ms), k), dtype=int)
    edf = np.empty((len(ms), k))
    for j in range(k):
        alpha[:, j], edf[:, j] = _powerlaw_noise_alpha(tau, avar[:, j], n_phase, ms)
    lo, hi = chi2_interval(avar, edf)
    sq = lambda a: a[:, 0] if one_d else a  # noqa: E731
    return AllanDeviation(tau, sq(np.sqrt(avar)), sq(edf), sq(np.sqrt(lo)), sq(np.sqrt(hi)), n, float(dt_s),
                          sq(alpha), sq(res))


# --------------------------------------------------------------------------- Gauss-Markov
def _gm_bracket(x: np.ndarray) -> np.ndarray:
    """2x - 3 + 4 e^-x - e^-2x, by its series sum_{n>=3} (-1)^n (4 - 2^n) x^n / n! below x = 1
    (the closed form cancels to nothing there)."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    out = 2 * x - 3 + 4 * np.exp(-x) - np.exp(-2 * x)
    small = x < 1.0
    if np.any(small):
        xs = x[small]
        s = np.zeros_like(xs)
        term_fact = 1.0
        for k in range(1, 31):
            term_fact *= k
            if k >= 3:
                s += (-1) ** k * (4 - 2.0**k) * xs**k / term_fact
        out[small] = s
    return out


def _gm_peak_x() -> float:
    return float(minimize_scalar(lambda x: -_gm_bracket(np.array([x]))[0] / x**2, bounds=(0.5, 5.0),
                                 method="bounded", options={"xatol": 1e-9}).x)


GM_PEAK_X = _gm_peak_x()  # the GM Allan deviation peaks at tau = 1.89 T (0.62 sigma there)


def gauss_markov_avar(tau_s, sigma: float, correlation_time_s: float) -> np.ndarray:
    """Allan variance of a stationary first-order Gauss-Markov rate (1-sigma ``sigma``, correlation
    time T): sigma^2 (T/tau)^2 [2 tau/T - 3 + 4 e^(-tau/T) - e^(-2 tau/T)] (IEEE 952 C.1.6)."""
    tau = np.asarray(tau_s, dtype=float)
    T = float(correlation_time_s)
    return (sigma**2 * (T / tau) ** 2 * _gm_bracket(tau / T).reshape(tau.shape))[()]


# --------------------------------------------------------------------------- noise terms
@dataclass(frozen=True)
class Estimate:
    value: float            # SI
    low: float              # 95 % interval
    high: float
    tau_s: float | None     # where it was read (None for a fit over a range)
    identified: bool        # False: not visible in this record (value is an upper bound = high)


@dataclass(frozen=True)
class NoiseTerms:
    random_walk: Estimate       # ARW rad/sqrt(s) (gyro) or VRW m/s/sqrt(s) (accel)
    bias_instability: Estimate  # rad/s or m/s^2: sigma of the Gauss-Markov bias (the simulator's spec)
    rate_random_walk: Estimate  # rad/s/sqrt(s) or m/s^2/sqrt(s)
    allan_floor: Estimate | None = None  # classical B = min adev / 0.664 (rad/s or m/s^2)
    quantization: Estimate | None = None  # Q, rad or m/s
    correlation_time_s: float | None = None  # T of the Gauss-Markov term (given or fitted)


FLOOR_FACTOR = math.sqrt(2 * math.log(2) / math.pi)  # 0.664: flicker floor sigma = 0.664 B (IEEE 952 C.1.3)

# term index -> (shape of sigma^2 per unit coefficient, coefficient -> parameter)
_Q, _N, _GM, _K = range(4)


def _shapes(tau, T):
    cols = [3.0 / tau**2, 1.0 / tau, gauss_markov_avar(tau, 1.0, T) if T else np.zeros_like(tau), tau / 3.0]
    return np.stack(cols, axis=1)


def _fit(tau, avar, edf, T, active):
    """Non-negative fit of the active model coefficients (Q^2, N^2, sigma_GM^2, K^2), weights edf / model^2
    (iterated: the weights from the model, not from the scattered estimates)."""
    A = _shapes(tau, T)
    coef = np.zeros(A.shape[1])
    ok = avar > 0
    cols = [j for j in active if A[:, j].any()]
    if not ok.any() or not cols:
        return coef, A, np.inf
    Aa = A[ok][:, cols]
    scale = Aa.max(axis=0)
    model = avar[ok].copy()
    for _ in range(3):
        w = np.sqrt(edf[ok]) / np.maximum(model, 1e-300)
        c, _ = nnls(Aa / scale * w[:, None], w * avar[ok])
        coef[cols] = c / scale
        new = Aa @ coef[cols]
        if not np.any(new > 0):
            break
        model = np.where(new > 0, new, avar[ok])
    resid = float(np.sum(edf[ok] * ((avar[ok] - model) / np.maximum(model, 1e-300)) ** 2))
    return coef, A, resid


def _identify_low2(avar, edf):
    """The Allan variance's lower bound at the identification level (one-sided FALSE_POSITIVE / n_tau)."""
    level = FALSE_POSITIVE / max(len(avar), 1)
    return avar * edf / chi2.ppf(1.0 - level, np.maximum(edf, 1e-9))


def _fit_visible(tau, avar, lo2, hi2, edf, T, terms):
    """Fit, then drop the term least visible until every term left is read as identified: a term the
    fit gives only to follow the scatter (a share below one half everywhere, or a read consistent with
    zero) would otherwise be subtracted where another term is read, biasing it."""
    active = list(terms)
    while True:
        coef, A, resid = _fit(tau, avar, edf, T, active)
        reads = {j: _read(j, coef, A, avar, lo2, hi2, tau, edf=edf) for j in active if coef[j] > 0}
        for j in active:
            if coef[j] == 0:
                reads.pop(j, None)
        weak = [j for j in active if coef[j] == 0 or not reads[j].identified]
        if not weak:
            return coef, A, resid
        parts = A * coef
        peak = {j: float(np.max(parts[:, j] / np.maximum(parts.sum(axis=1), 1e-300))) for j in weak}
        active.remove(min(weak, key=lambda j: peak[j]))


def _read(j, coef, A, avar, lo2, hi2, tau, to_param=math.sqrt, force_bound=False, near_tau=None, edf=None):
    """Read term j at its most precise tau (see the module doc), or at the visible tau nearest to
    ``near_tau`` (log scale) when given; to_param maps the coefficient. With ``edf`` the read must
    also stay > 0 at the identification level (FALSE_POSITIVE over all taus), else it is a bound."""
    parts = A * coef
    model = parts.sum(axis=1)
    share = np.divide(parts[:, j], model, out=np.zeros_like(model), where=model > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(A[:, j] > 0, hi2 / A[:, j], np.inf)
    ub = float(to_param(np.min(bound))) if np.isfinite(bound).any() else math.inf
    upper = Estimate(ub, 0.0, ub, None, False)
    cand = (share >= MIN_SHARE) & (coef[j] > 0) & (A[:, j] > 0)
    if force_bound or not cand.any():
        return upper
    rel = (hi2 - lo2) / np.maximum(avar, 1e-300)  # the chi-square factor's width at this tau
    score = np.where(cand, rel / np.maximum(share, 1e-12), np.inf)
    if near_tau is not None:
        score = np.where(cand, np.abs(np.log(tau / near_tau)), np.inf)
    i = int(np.argmin(score))
    others = model[i] - parts[i, j]
    value_c = (avar[i] - others) / A[i, j]
    low_c = (lo2[i] - others) / A[i, j]
    high_c = (hi2[i] - others) / A[i, j]
    if low_c <= 0 or value_c <= 0:
        return upper
    if edf is not None and (_identify_low2(avar, edf)[i] - others) <= 0:
        return upper  # visible at 95 % at this one tau, but not beyond the search over the curve
    return Estimate(float(to_param(value_c)), float(to_param(low_c)), float(to_param(high_c)),
                    float(tau[i]), True)


def fit_noise_terms(adev: AllanDeviation, axis: int = 0, correlation_time_s: float | None = None) -> NoiseTerms:
    """ARW/VRW, Gauss-Markov bias instability, RRW (and the Allan floor, quantization) of one axis.

    correlation_time_s: T of the Gauss-Markov bias (the spec's bias_instability_tau_s); None fits T on
    a log grid between the shortest and ten times the longest tau, refined between the best point's
    neighbours (bounded scalar search on log T). See the module doc for the method.
    """
    if correlation_time_s is not None and (
            isinstance(correlation_time_s, (bool, np.bool_))
            or not isinstance(correlation_time_s, (int, float, np.integer, np.floating))
            or not (math.isfinite(correlation_time_s) and correlation_time_s > 0)):
        raise ValueError(f"correlation_time_s: must be a finite number > 0, got {correlation_time_s!r}")
    if not isinstance(adev, AllanDeviation):
        raise ValueError(f"adev: expected an AllanDeviation (from allan_deviation), got {type(adev).__name__}")
    if isinstance(axis, (bool, np.bool_)) or not isinstance(axis, (int, np.integer)):
        raise ValueError(f"axis: expected an integer, got {axis!r}")
    a = adev.axis(int(axis))
    tau, s = a.tau_s, a.adev
    avar, lo2, hi2, edf = s**2, a.low**2, a.high**2, a.edf
    if a.resolution is not None:
        # at the rounding level the curve is no measurement: nothing there, bounded by 10x that level
        lost = s <= 10 * a.resolution
        avar, lo2 = np.where(lost, 0.0, avar), np.where(lost, 0.0, lo2)
        hi2 = np.where(lost, np.maximum(hi2, (10 * a.resolution) ** 2), hi2)
    if correlation_time_s is None:
        # without the GM term first: it must then improve the fit to be kept
        coef, A, resid = _fit_visible(tau, avar, lo2, hi2, edf, None, (_Q, _N, _K))
        best = (coef, A, resid, None)
        grid = np.geomspace(tau[0], 10 * tau[-1], 41)
        for T in grid:
            coef, A, resid = _fit_visible(tau, avar, lo2, hi2, edf, T, (_Q, _N, _GM, _K))
            if coef[_GM] > 0 and resid < best[2]:
                best = (coef, A, resid, T)
        if best[3] is not None:  # refine T between the grid neighbours of the best point
            step = grid[1] / grid[0]

            def cost(log_T):
                c, _, r = _fit_visible(tau, avar, lo2, hi2, edf, math.exp(log_T), (_Q, _N, _GM, _K))
                return r if c[_GM] > 0 else math.inf

            log_best = math.log(best[3])
            opt = minimize_scalar(cost, bounds=(log_best - math.log(step), log_best + math.log(step)),
                                  method="bounded", options={"xatol": 1e-3})
            if opt.fun < best[2]:
                T = math.exp(opt.x)
                coef, A, resid = _fit_visible(tau, avar, lo2, hi2, edf, T, (_Q, _N, _GM, _K))
                best = (coef, A, resid, T)
        coef, A, _, T = best
        # a T at the edge of the grid is no measurement of T: the GM term is then not identified
        gm_edge = T is None or T >= tau[-1]
        if T is None:  # no GM visible: bound it for T at the longest tau (any longer T is an RRW)
            T = float(tau[-1])
            A = _shapes(tau, T)
    else:
        T = float(correlation_time_s)
        coef, A, _ = _fit_visible(tau, avar, lo2, hi2, edf, T, (_Q, _N, _GM, _K))
        gm_edge = False
    arw = _read(_N, coef, A, avar, lo2, hi2, tau, edf=edf)
    # with T fitted, sigma is read at the GM peak, where the curve does not change with T (first order)
    gm = _read(_GM, coef, A, avar, lo2, hi2, tau, force_bound=gm_edge,
               near_tau=None if correlation_time_s else GM_PEAK_X * T, edf=edf)
    rrw = _read(_K, coef, A, avar, lo2, hi2, tau, edf=edf)
    quant = _read(_Q, coef, A, avar, lo2, hi2, tau, edf=edf)
    i = int(np.argmin(s))
    # a floor is a minimum the curve significantly falls to and rises from (white noise alone has none)
    lo = np.sqrt(lo2)
    seen = bool(avar[i] > 0 and np.any(lo[:i] > s[i]) and np.any(lo[i + 1:] > s[i]))
    floor = Estimate(float(s[i] / FLOOR_FACTOR) if seen else float(np.sqrt(hi2[i]) / FLOOR_FACTOR),
                     float(np.sqrt(lo2[i]) / FLOOR_FACTOR) if seen else 0.0,
                     float(np.sqrt(hi2[i]) / FLOOR_FACTOR), float(tau[i]) if seen else None, seen)
    return NoiseTerms(arw, gm, rrw, floor, quant, float(T) if (gm.identified or correlation_time_s) else None)


__all__ = ["AllanDeviation", "Estimate", "NoiseTerms", "allan_deviation", "fit_noise_terms",
           "gauss_markov_avar", "edf_overlapping", "chi2_interval", "averaging_factors", "FLOOR_FACTOR"]
