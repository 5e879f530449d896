"""Analytic design of the rotation rate of a single-axis RSINS (the paper's Section 3).

Physics only, no I/O. See docs/rate_design.md for the derivation and the
differences from the paper's printed equations.

Model (paper eq. 11; stationary, spherical Earth of radius R, vertical channel
ignored), state X = [dV_E, dV_N, dL, phi_E, phi_N, phi_U], textbook attitude
error phi (C_nav = (I - [phi x]) C_true, Titterton & Weston §12.3), n = ENU:

    dV_E' =  2 W sL dV_N - g phi_N + grad_E
    dV_N' = -2 W sL dV_E + g phi_E + grad_N
    dL'   =  dV_N / R
    phi_E' = -dV_N/R              + W sL phi_N - W cL phi_U - eps_E
    phi_N' =  dV_E/R   - W sL dL  - W sL phi_E              - eps_N
    phi_U' =  dV_E tanL/R + W cL dL + W cL phi_E            - eps_U

(W = Earth rate, sL/cL = sin/cos latitude; ``coriolis=False`` drops the two
2 W sL terms, which is the model the paper's printed denominators imply).
The inputs are the sensor errors of the IMU rotating at w_r about up
(theta = w_r t, C_s_n = Rz(theta)), in the s frame

    e^s = b + diag(K) w^s + D w^s,   w^s = [W cL sin th, W cL cos th, W sL + w_r]
    eps^n = Rz(theta) e^s,           grad^n = Rz(theta) [b_ax, b_ay]

(D the installation matrix of nav.imu_spec / paper eqs. 7-8). Each input is a
trigonometric polynomial u(t) = sum_k c_k exp(i k w_r t), k = -2..2, whose
Laplace transform is W(s) = sum_k c_k / (s - i k w_r).

The velocity transfer functions M_i(s) = rows 1-2 of (sI - A)^-1 are derived
symbolically with sympy (once per process, cached) and lambdified. The time
response is the exact inverse Laplace transform of M(s) W(s) by residues:

    dV(t) = sum_k M(i k w_r) c_k e^{i k w_r t}            (forced: constant, w_r, 2 w_r)
          + sum_p adj(pI - A) W(p) / Delta'(p) e^{p t}     (natural: Schuler +- Foucault, 24 h)

with the six simple poles p of Delta(s) = (s^2 + W^2)((s^2 + ws^2)^2 + 4 s^2 W^2 sL^2).
``simulate_linear`` solves the same model independently in the time domain
(scipy solve_ivp) from the raw s-frame error model.

Amplitude definitions (all for the horizontal velocity error |dV_h| =
sqrt(dV_E^2 + dV_N^2), zero initial error, rotation starting at theta = 0):

* ``peak``: max of |dV_h(t)| over the window [0, T_w] (default 72 h). The
  slow part (constant + natural modes) is evaluated exactly on a 60 s grid;
  when the grid resolves the rotation (period of 2 w_r >= 24 grid steps) the
  rotation-frequency part is summed in on the same grid (exact sampled peak),
  otherwise its cycle peak is added (max |slow| + max |rotation|), an upper
  bound that is tight to O(ws/w_r) - checked against a brute-force sample.
* ``omega_r``: the semi-major axis of the w_r-frequency component (the
  amplitude of the rotation-frequency term of the forced response).
* ``rotation``: the cycle peak of the w_r and 2 w_r components together.

Two design objectives, each minimised over the modulating regime (rate >= 2 w_s,
0.142 °/s at 45.7°; MODULATION_MARGIN): the ``peak`` of the total (all sources
superposed with their signs, the linear model's eq. 38: the paper's) and the
root-sum-square of each term's own peak (sign-independent). A lower minimum below
the regime is reported, flagged, by ``sub_schuler_minimum`` (``design_rates``).

Beyond the paper (docs/rate_design.md, "Installation and rate-dependent sources"):

* lever arm r (IMU centre off the axis, sensor frame): the accelerometers sense
  -(w_r^2 + 2 w_r W sL) [r_x, r_y] (centripetal plus the table-rate x Earth-rate
  term, sim_backends.imu_truth), a rotating accelerometer error, and the spin-up
  at t = 0 gives the tangential impulse w_r z x r. Both enter the linear model as
  inputs (the impulse as an initial velocity); together they give a pure
  rotation-frequency velocity of amplitude ~(w_r + 2 W sL)|r_h| — proportional to
  the rate, the speed of the IMU point on its circle, not a drift.
* asymmetric gyro scale factor K_a: under constant rotation the z gyro's sensed
  rate W sL + w_r never changes sign (w_r >= 0.005 °/s > W), so K_a,z acts exactly
  like K_z. K_a,x/y see W cL |sin(theta)|: <= K_a W cL, below 1e-10 rad/s for
  ppm-class K_a — left out. In reversing schemes it rectifies instead of
  cancelling (``reversing_asym_drift``).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from nav import earth
from nav.paper import PAPER_RATES_DPS

RATE_MIN_DPS = 0.005
RATE_MAX_DPS = 100.0
DEFAULT_WINDOW_S = 72 * 3600.0
GRID_STEP_S = 60.0
MIN_ABS_LAT_RAD = math.radians(0.05)
_THETA_SAMPLES = 64
KS = (-2, -1, 0, 1, 2)

TERMS = (
    "gyro_bias_x", "gyro_bias_y", "gyro_bias_z",
    "accel_bias_x", "accel_bias_y",
    "gyro_sf_x", "gyro_sf_y", "gyro_sf_z",
    "gyro_inst_xy", "gyro_inst_xz", "gyro_inst_yx", "gyro_inst_yz", "gyro_inst_zx", "gyro_inst_zy",
    "gyro_sf_asym_z", "lever_arm_x", "lever_arm_y",
)
GROUPS = {
    "gyro_bias": TERMS[0:3],
    "accel_bias": TERMS[3:5],
    "gyro_scale_factor": TERMS[5:8],
    "gyro_installation": TERMS[8:14],
    "gyro_scale_factor_asym": TERMS[14:15],
    "lever_arm": TERMS[15:17],
}
# groups that are reported only when the spec has them (the paper's four always are)
OPTIONAL_GROUPS = ("gyro_scale_factor_asym", "lever_arm")

AMPLITUDE_DEFINITION = (
    "peak of |dV_h| = sqrt(dV_E^2 + dV_N^2) over [0, window] of the linear 6-state model "
    "(paper eq. 11, Coriolis included) for constant rotation at w_r from theta = 0 and zero initial error; "
    "slow part (constant + Schuler/Foucault/24 h natural modes) exact on a 60 s grid, rotation-frequency "
    "part (w_r, 2 w_r) summed on the grid when resolved, else its cycle peak added (tight to O(w_s/w_r)). "
    "Total = peak of all sources superposed with their signs (eq. 38); 'omega_r' = semi-major axis of the "
    "w_r-frequency component."
)


# --------------------------------------------------------------------------- symbolic derivation
@functools.lru_cache(maxsize=None)
def symbolic_model(coriolis: bool = True):
    """Symbols, A, Delta(s), adj rows 0-1 of (sI - A) and the per-term Fourier coefficients (sympy)."""
    import sympy as sp

    s, R, Om, ws, wr, L = sp.symbols("s R Omega omega_s omega_r L", positive=True)
    sl, cl = sp.sin(L), sp.cos(L)
    g = R * ws**2
    c = 1 if coriolis else 0
    A = sp.Matrix([
        [0, 2 * c * Om * sl, 0, 0, -g, 0],
        [-2 * c * Om * sl, 0, 0, g, 0, 0],
        [0, 1 / R, 0, 0, 0, 0],
        [0, -1 / R, 0, 0, Om * sl, -Om * cl],
        [1 / R, 0, -Om * sl, -Om * sl, 0, 0],
        [sl / (cl * R), 0, Om * cl, Om * cl, 0, 0],
    ])
    P = s * sp.eye(6) - A
    delta = sp.expand(P.det(method="berkowitz"))
    adj = sp.zeros(2, 6)
    for i in range(2):
        for j in (0, 1, 3, 4, 5):
            # adj[i, j] = cofactor C[j, i]
            minor = P.minor_submatrix(j, i)
            adj[i, j] = sp.expand((-1) ** (i + j) * minor.det(method="berkowitz"))

    # modulated inputs: u = [grad_E, grad_N, 0, -eps_E, -eps_N, -eps_U] per unit term coefficient
    z = sp.Symbol("z")  # z = exp(i theta)
    sin_t, cos_t = (z - 1 / z) / (2 * sp.I), (z + 1 / z) / 2
    wsens = sp.Matrix([Om * cl * sin_t, Om * cl * cos_t, Om * sl + wr])
    Rz = sp.Matrix([[cos_t, -sin_t, 0], [sin_t, cos_t, 0], [0, 0, 1]])

    def gyro(e_s):
        en = Rz * e_s
        return sp.Matrix([0, 0, 0, -en[0], -en[1], -en[2]])

    def accel(a_s):
        an = Rz * a_s
        return sp.Matrix([an[0], an[1], 0, 0, 0, 0])

    E = sp.eye(3)

    def dmat(pair):
        # D of nav.imu_spec: [[0, -xz, xy], [yz, 0, -yx], [-zy, zx, 0]]
        D = sp.zeros(3, 3)
        where = {"xy": (0, 2, 1), "xz": (0, 1, -1), "yz": (1, 0, 1), "yx": (1, 2, -1), "zy": (2, 0, -1), "zx": (2, 1, 1)}
        r_, c_, sign = where[pair]
        D[r_, c_] = sign
        return D

    inputs = {
        "gyro_bias_x": gyro(E[:, 0]), "gyro_bias_y": gyro(E[:, 1]), "gyro_bias_z": gyro(E[:, 2]),
        "accel_bias_x": accel(E[:, 0]), "accel_bias_y": accel(E[:, 1]),
        "gyro_sf_x": gyro(sp.diag(1, 0, 0) * wsens), "gyro_sf_y": gyro(sp.diag(0, 1, 0) * wsens),
        "gyro_sf_z": gyro(sp.diag(0, 0, 1) * wsens),
    }
    for pair in ("xy", "xz", "yx", "yz", "zx", "zy"):
        inputs[f"gyro_inst_{pair}"] = gyro(dmat(pair) * wsens)
    coeffs = {}
    for name, u in inputs.items():
        table = []
        for comp in u:
            poly = sp.Poly(sp.expand(comp * z**2), z)
            table.append([sp.simplify(poly.coeff_monomial(z ** (k + 2))) for k in KS])
        coeffs[name] = table  # [component][k]
    return {"symbols": (s, R, Om, ws, wr, L), "A": A, "delta": delta, "adj": adj, "coeffs": coeffs,
            "z": z}


@functools.lru_cache(maxsize=None)
def _lambdified(coriolis: bool = True):
    import sympy as sp

    m = symbolic_model(coriolis)
    s, R, Om, ws, wr, L = m["symbols"]
    args = (s, R, Om, ws, L)
    adj_f = sp.lambdify(args, list(m["adj"]), "numpy")
    delta_f = sp.lambdify(args, m["delta"], "numpy")
    ddelta_f = sp.lambdify(args, sp.diff(m["delta"], s), "numpy")
    coeff_f = {name: sp.lambdify((wr, Om, L), tab, "numpy") for name, tab in m["coeffs"].items()}
    return adj_f, delta_f, ddelta_f, coeff_f


def velocity_transfer_functions(coriolis: bool = True, simplify: bool = True) -> dict:
    """Symbolic dV_E(s), dV_N(s) = M_i W_j(s) per unit term (the paper's eqs. 14-35), for documentation."""
    import sympy as sp

    m = symbolic_model(coriolis)
    s, R, Om, ws, wr, L = m["symbols"]
    out = {}
    for name, tab in m["coeffs"].items():
        W = sp.Matrix([sum(c / (s - sp.I * k * wr) for c, k in zip(row, KS)) for row in tab])
        row_e, row_n = (sum(m["adj"][i, j] * W[j] for j in range(6)) / m["delta"] for i in (0, 1))
        if simplify:
            row_e, row_n = (sp.factor(sp.trigsimp(sp.cancel(sp.together(x)))) for x in (row_e, row_n))
        out[name] = (row_e, row_n)
    return out


# --------------------------------------------------------------------------- numeric parameters
@dataclass(frozen=True)
class EarthParams:
    lat_rad: float
    R: float
    g: float
    omega: float = earth.OMEGA_IE

    @property
    def omega_s(self) -> float:
        return math.sqrt(self.g / self.R)

    @classmethod
    def at(cls, lat_rad: float) -> "EarthParams":
        """Spherical Earth of the Gaussian mean radius sqrt(R_M R_N) and WGS-84 normal gravity at sea level."""
        r_m, r_n = earth.radii(lat_rad)
        return cls(lat_rad, math.sqrt(r_m * r_n), earth.gravity(lat_rad, 0.0))


def natural_poles(p: EarthParams, coriolis: bool = True) -> np.ndarray:
    """The six roots of Delta(s): +-i Omega, +-i(sqrt(ws^2 + a^2) +- a), a = Omega sin L (a = 0 without Coriolis)."""
    a = p.omega * math.sin(p.lat_rad) if coriolis else 0.0
    root = math.sqrt(p.omega_s**2 + a * a)
    if not coriolis:
        raise ValueError("coriolis=False has the double Schuler pole (s^2 + ws^2)^2; residues need simple poles")
    w = np.array([p.omega, root + a, root - a])
    return np.concatenate([1j * w, -1j * w])


def term_values(imu) -> dict[str, float]:
    """Term coefficients (SI) of an ImuErrors: biases, scale factors, installation angles d_ij."""
    D = imu.gyro_installation
    return {
        "gyro_bias_x": float(imu.gyro_bias[0]), "gyro_bias_y": float(imu.gyro_bias[1]),
        "gyro_bias_z": float(imu.gyro_bias[2]),
        "accel_bias_x": float(imu.accel_bias[0]), "accel_bias_y": float(imu.accel_bias[1]),
        "gyro_sf_x": float(imu.gyro_scale_factor[0]), "gyro_sf_y": float(imu.gyro_scale_factor[1]),
        "gyro_sf_z": float(imu.gyro_scale_factor[2]),
        "gyro_inst_xy": float(D[0, 2]), "gyro_inst_xz": float(-D[0, 1]), "gyro_inst_yx": float(-D[1, 2]),
        "gyro_inst_yz": float(D[1, 0]), "gyro_inst_zx": float(D[2, 1]), "gyro_inst_zy": float(-D[2, 0]),
        "gyro_sf_asym_z": float(imu.gyro_scale_factor_asym[2]),
        "lever_arm_x": float(imu.lever_arm[0]), "lever_arm_y": float(imu.lever_arm[1]),
    }


# --------------------------------------------------------------------------- modal decomposition
@dataclass
class Modes:
    """dV_h(t) = Re[ F0 + sum_{k=1,2} 2 F_k e^{i k w_r t} + sum_p N_p e^{p t} ] per rate (velocity rows E, N).

    F: (3, n_rates, 2) for k = 0, 1, 2 (k = 0 real); N: (6, n_rates, 2) for the poles ``poles``.
    """

    rates: np.ndarray  # rad/s
    F: np.ndarray
    N: np.ndarray
    poles: np.ndarray

    def __add__(self, other: "Modes") -> "Modes":
        return Modes(self.rates, self.F + other.F, self.N + other.N, self.poles)

    def scaled(self, k: float) -> "Modes":
        return Modes(self.rates, self.F * k, self.N * k, self.poles)

    def velocity(self, t_s: np.ndarray) -> np.ndarray:
        """Exact dV_E, dV_N at times t: (n_rates, n_t, 2)."""
        t = np.asarray(t_s, dtype=float)
        out = np.broadcast_to(self.F[0].real[:, None, :], (len(self.rates), len(t), 2)).copy()
        for k in (1, 2):
            ph = np.exp(1j * k * self.rates[:, None] * t[None, :])
            out += 2.0 * (self.F[k][:, None, :] * ph[:, :, None]).real
        ep = np.exp(self.poles[:, None] * t[None, :])  # (6, n_t)
        out += np.einsum("prc,pt->rtc", self.N, ep).real
        return out

    def rotation_amplitude(self, ks=(1, 2)) -> np.ndarray:
        """Cycle peak of |sum_k 2 Re(F_k e^{i k theta})| over theta, per rate."""
        th = np.linspace(0.0, 2 * math.pi, _THETA_SAMPLES, endpoint=False)
        v = np.zeros((len(self.rates), len(th), 2))
        for k in ks:
            v += 2.0 * (self.F[k][:, None, :] * np.exp(1j * k * th)[None, :, None]).real
        return np.sqrt((v**2).sum(-1)).max(axis=1)

    def omega_r_amplitude(self) -> np.ndarray:
        """Semi-major axis of the w_r component 2 Re(F_1 e^{i theta}) (closed form)."""
        a = 2.0 * self.F[1]  # (n, 2) complex: v = Re(a e^{i theta})
        # |Re(a e^{i th})|^2 = (|a|^2 + Re(a.a e^{2 i th}))/2 -> max = (|a|^2 + |a.a|)/2
        aa = np.abs((a * a).sum(-1))
        return np.sqrt(0.5 * ((np.abs(a) ** 2).sum(-1) + aa))

    def peak(self, window_s: float = DEFAULT_WINDOW_S, step_s: float = GRID_STEP_S) -> np.ndarray:
        """Peak |dV_h| over [0, window] (module docstring), per rate."""
        return peaks([self], window_s, step_s)[0]


def peaks(modes: list["Modes"], window_s: float = DEFAULT_WINDOW_S, step_s: float = GRID_STEP_S) -> list[np.ndarray]:
    """Peak |dV_h| over [0, window] for several responses on the same rates (shared time bases)."""
    m0 = modes[0]
    n = max(int(math.ceil(window_s / step_s)), 1)
    t = np.linspace(0.0, window_s, n + 1)
    wt = np.imag(m0.poles)  # all poles are on the imaginary axis: Re(N e^{i w t}) = Re N cos - Im N sin
    basis = np.hstack([np.cos(np.outer(t, wt)), -np.sin(np.outer(t, wt))])  # (n_t, 12)
    nr = len(m0.rates)
    resolved = 2.0 * m0.rates * step_s <= 2 * math.pi / 24.0
    idx = np.nonzero(resolved)[0]
    phases = []
    if idx.size:
        for k in (1, 2):
            ph = k * np.outer(t, m0.rates[idx])
            phases.append((np.cos(ph), np.sin(ph)))
    results = []
    for m in modes:
        slow = []
        for c in (0, 1):  # east, north: (n_t, nr)
            coef = np.concatenate([m.N[:, :, c].real, m.N[:, :, c].imag])  # (12, nr)
            slow.append(basis @ coef + m.F[0, :, c].real[None, :])
        out = np.empty(nr)
        if not np.all(resolved):
            rot = m.rotation_amplitude()
            mag = np.sqrt((slow[0] ** 2 + slow[1] ** 2).max(axis=0))
            out[~resolved] = mag[~resolved] + rot[~resolved]
        if idx.size:
            full = [slow[0][:, idx], slow[1][:, idx]]
            for k, (cph, sph) in zip((1, 2), phases):
                for c in (0, 1):
                    Fk = m.F[k, idx, c]
                    full[c] = full[c] + 2.0 * (Fk.real[None, :] * cph - Fk.imag[None, :] * sph)
            out[idx] = np.sqrt((full[0] ** 2 + full[1] ** 2).max(axis=0))
        results.append(out)
    return results


def term_modes(rates_rad_s, lat_rad: float, coriolis: bool = True) -> dict[str, Modes]:
    """Per unit term coefficient, the modal decomposition of the velocity error (vectorised over rates)."""
    if abs(lat_rad) < MIN_ABS_LAT_RAD:
        raise ValueError(f"lat: within {math.degrees(MIN_ABS_LAT_RAD):g}° of the equator the two Schuler poles merge "
                         "(no Foucault split) and the residue evaluation loses its accuracy")
    adj_f, delta_f, ddelta_f, coeff_f = _lambdified(coriolis)
    p = EarthParams.at(lat_rad)
    wr = np.atleast_1d(np.asarray(rates_rad_s, dtype=float))
    nr = len(wr)
    poles = natural_poles(p, coriolis)
    args = (p.R, p.omega, p.omega_s, p.lat_rad)

    def Mrows(svals):
        """(len(svals), 2, 6) complex: adj(s)/Delta(s)."""
        sv = np.asarray(svals, dtype=complex)
        adj = np.array([np.broadcast_to(np.asarray(a, dtype=complex), sv.shape) for a in adj_f(sv, *args)])
        return (adj.reshape(2, 6, *sv.shape) / delta_f(sv, *args)).transpose(2, 0, 1)

    # forced: M(i k w_r), k = 0, 1, 2
    Mk = [Mrows(1j * k * wr) for k in (0, 1, 2)]  # each (nr, 2, 6)
    # natural residues Res_p M = adj(p) / Delta'(p): (6 poles, 2, 6)
    adj_p = np.array([np.broadcast_to(np.asarray(a, dtype=complex), poles.shape) for a in adj_f(poles, *args)])
    res_p = (adj_p.reshape(2, 6, 6) / ddelta_f(poles, *args)).transpose(2, 0, 1)
    out = {}
    for name, f in coeff_f.items():
        tab = f(wr, p.omega, p.lat_rad)  # [component][k]
        c = np.zeros((6, len(KS), nr), dtype=complex)
        for i, row in enumerate(tab):
            for j, val in enumerate(row):
                c[i, j] = np.broadcast_to(np.asarray(val, dtype=complex), (nr,))
        # forced part; at w_r = 0 all frequencies coincide and M(0) gets every c_k
        F = np.zeros((3, nr, 2), dtype=complex)
        F[0] = np.einsum("rij,jr->ri", Mk[0], c[:, 2])
        for k in (1, 2):
            F[k] = np.einsum("rij,jr->ri", Mk[k], c[:, 2 + k])
        zero = wr == 0.0
        if np.any(zero):
            F[0, zero] = np.einsum("rij,jr->ri", Mk[0][zero], c[:, :, zero].sum(axis=1))
            F[1:, zero] = 0.0
        # (F_-k = conj(F_k) because u is real; 2 Re(F_k ...) in Modes.velocity)
        # natural part: Res_p M . W(p), W(p) = sum_k c_k / (p - i k w_r)
        kk = np.array(KS, dtype=float)
        denom = poles[:, None, None] - 1j * kk[None, :, None] * wr[None, None, :]  # (6, 5, nr)
        Wp = np.einsum("jkr,pkr->pjr", c, 1.0 / denom)  # (6 poles, 6 comps, nr)
        N = np.einsum("pij,pjr->pri", res_p, Wp)
        out[name] = Modes(wr, F, N, poles)
    # K_a,z: the sensed z rate W sL + w_r > 0 at every design rate, so sign() = +1 and it is K_z's input
    out["gyro_sf_asym_z"] = out["gyro_sf_z"]
    # lever arm, per metre: rotating accelerometer input -(w^2 + 2 w W sL) Rz(theta) e_i and the spin-up
    # impulse w z x e_i at theta = 0 as an initial velocity (module docstring)
    cen = wr * wr + 2.0 * wr * p.omega * math.sin(p.lat_rad)
    kk = np.array(KS, dtype=float)
    denom = poles[:, None, None] - 1j * kk[None, :, None] * wr[None, None, :]
    for name, (ce, cn, x0) in {
        # grad^n = -cen [cos th, sin th] for e_x; -cen [-sin th, cos th] for e_y  (cos = (z+1/z)/2, sin = (z-1/z)/2i)
        "lever_arm_x": ((-0.5, -0.5), (0.5j, -0.5j), (0.0, 1.0)),
        "lever_arm_y": ((-0.5j, 0.5j), (-0.5, -0.5), (-1.0, 0.0)),
    }.items():
        c = np.zeros((6, len(KS), nr), dtype=complex)
        c[0, 3], c[0, 1] = ce[0] * cen, ce[1] * cen  # k = +1 at index 3, k = -1 at index 1
        c[1, 3], c[1, 1] = cn[0] * cen, cn[1] * cen
        F = np.zeros((3, nr, 2), dtype=complex)
        F[1] = np.einsum("rij,jr->ri", Mk[1], c[:, 3])
        Wp = np.einsum("jkr,pkr->pjr", c, 1.0 / denom)
        Wp[:, 0] += x0[0] * wr  # the impulse's Laplace transform is the constant jump
        Wp[:, 1] += x0[1] * wr
        N = np.einsum("pij,pjr->pri", res_p, Wp)
        out[name] = Modes(wr, F, N, poles)
    return out


def reversing_asym_drift(k_asym: float, rate_rad_s, accel_rad_s2: float, dwell_s: float,
                         moves_rad=(math.pi, math.pi / 2) * 4) -> np.ndarray:
    """Equivalent constant z drift (rad/s) of an asymmetric scale factor in a reversing scheme.

    dtheta~ - dtheta = K dtheta + K_a |dtheta| (sim_backends.imu_errors): over a cycle the K part
    integrates to K * 0 (the cycle returns to its start angle), the K_a part to K_a sum|delta_i|,
    so the heading error ramps at K_a sum|delta_i| / T_cycle, T_cycle = sum(dwell + move time).
    Rises ~K_a w_r while moves dominate, levels off at K_a sum|delta| / (n dwell) once dwells do.
    """
    w = np.atleast_1d(np.asarray(rate_rad_s, dtype=float))
    total = sum(abs(m) for m in moves_rad)
    t_cycle = np.zeros_like(w)
    for m in moves_rad:
        d = abs(m)
        if math.isinf(accel_rad_s2):
            t_move = d / w
        else:
            t_move = np.where(d >= w * w / accel_rad_s2, d / w + w / accel_rad_s2, 2.0 * np.sqrt(d / accel_rad_s2))
        t_cycle = t_cycle + dwell_s + t_move
    return k_asym * total / t_cycle


# --------------------------------------------------------------------------- amplitudes and the optimum
@dataclass
class Curve:
    rates_dps: np.ndarray
    total: np.ndarray  # peak of the total, m/s
    by_source: dict[str, np.ndarray]  # group -> peak, m/s
    omega_r_total: np.ndarray
    by_term: dict[str, np.ndarray] | None = None
    rss: np.ndarray | None = None  # sqrt(sum over terms of peak_i^2), m/s: sign-independent objective


def combine(modes: dict[str, Modes], values: dict[str, float], names) -> Modes | None:
    acc = None
    for n in names:
        v = values.get(n, 0.0)
        if v == 0.0:
            continue
        m = modes[n].scaled(v)
        acc = m if acc is None else acc + m
    return acc


def amplitude_curve(imu, rates_dps, lat_rad: float, window_s: float = DEFAULT_WINDOW_S,
                    terms: bool = False, coriolis: bool = True, exclude: tuple[str, ...] = (),
                    rss: bool = False) -> Curve:
    """Peak velocity-error amplitude per source group and total over the rate grid (vectorised).

    ``rss`` (implied by ``terms``): also the root-sum-square over the error terms of each term's own
    peak, sqrt(sum_i peak_i^2). peak_i = |v_i| x the unit term's peak, so it does not depend on any sign.
    """
    rates_dps = np.atleast_1d(np.asarray(rates_dps, dtype=float))
    modes = term_modes(np.radians(rates_dps), lat_rad, coriolis)
    values = {k: v for k, v in term_values(imu).items() if k not in exclude}
    zeros = np.zeros(len(rates_dps))
    groups = {g: t for g, t in GROUPS.items()
              if g not in OPTIONAL_GROUPS or any(values.get(n, 0.0) for n in t)}
    names = list(groups.items()) + [("total", TERMS)]
    if terms or rss:
        names += [(n, (n,)) for n in TERMS if terms or values.get(n, 0.0)]
    combos = {k: combine(modes, values, v) for k, v in names}
    live = [k for k, m in combos.items() if m is not None]
    pk = dict(zip(live, peaks([combos[k] for k in live], window_s))) if live else {}
    get = lambda k: pk.get(k, zeros.copy())  # noqa: E731
    by_source = {g: get(g) for g in groups}
    total = get("total")
    omega_r = zeros.copy() if combos["total"] is None else combos["total"].omega_r_amplitude()
    by_term = {n: get(n) for n in TERMS} if terms else None
    rss_v = np.sqrt(sum(get(n) ** 2 for n in TERMS)) if (terms or rss) else None
    return Curve(rates_dps, total, by_source, omega_r, by_term, rss_v)


# The modulating regime. A bias fixed in the rotating s frame is, in n, a vector turning at w_r. The
# Schuler loop (dV'' + w_s^2 dV = g eps for a gyro, = grad' for an accelerometer, from rest) answers it,
# rho = w_r / w_s, with a forced part and an excited Schuler mode that can add in phase:
#     gyro:   gR eps/(w_r^2 - w_s^2) each  -> peak <= 2 R eps / (rho^2 - 1), unmodulated 2 R eps
#     accel:  grad w_r/(w_r^2 - w_s^2) + grad w_s/(w_r^2 - w_s^2)  -> peak <= grad / (w_r - w_s), unmodulated grad / w_s
# so relative to the same bias not rotating: 1/(rho^2 - 1) and 1/(rho - 1). Below w_s one turn is longer
# than a Schuler period (84 min) and the loop follows the turning bias: nothing is averaged; near rho = 1 it
# resonates; rotation stops amplifying the gyro response at rho = sqrt 2 and the accelerometer's at rho = 2
# (gyro then 1/3). Margin: rho >= 2, two turns per Schuler period. The full model (Foucault split
# w_s +- W sinL, the 24 h mode, E-N coupling) gives 0.30 (gyro y) and 1.17 (accel x) of the 0.005 °/s peak at
# 2 w_s and 1.0 at 2.2 w_s (tests/nav/test_rate_design.py): the bound is where modulation starts, not a
# guaranteed gain.
MODULATION_MARGIN = 2.0
OBJECTIVES = ("signed", "rss")
OBJECTIVE_DEFINITIONS = {
    "signed": "peak |dV_h| of all error terms superposed with their spec signs (the paper's eq. 38)",
    "rss": "root-sum-square over the error terms of each term's own peak |dV_h|, sqrt(sum_i a_i^2): "
           "independent of the signs",
}


def schuler_rate_dps(lat_rad: float) -> float:
    """The Schuler frequency w_s = sqrt(g/R) (model's g, R at the latitude) as a table rate, °/s."""
    return math.degrees(EarthParams.at(lat_rad).omega_s)


def modulating_bound_dps(lat_rad: float, margin: float = MODULATION_MARGIN) -> float:
    """Lowest rate counted as modulation: margin x the Schuler frequency (see MODULATION_MARGIN)."""
    return margin * schuler_rate_dps(lat_rad)


@dataclass
class Optimum:
    rate_dps: float
    amplitude_mps: float
    bracket_dps: tuple[float, float]
    evaluations: int
    objective: str = "signed"
    search_lo_dps: float | None = None  # lower end actually searched (the modulating bound, or the grid's)
    at_search_bound: bool = False


def _objective(curve: Curve, objective: str) -> np.ndarray:
    if objective == "signed":
        return curve.total
    if objective == "rss":
        if curve.rss is None:
            raise ValueError("objective: the curve has no rss (amplitude_curve(rss=True))")
        return curve.rss
    raise ValueError(f"objective: expected one of {', '.join(OBJECTIVES)}, got {objective!r}")


def _minimise(f, r: np.ndarray, a: np.ndarray, lo_cap: float, hi_cap: float) -> tuple[float, float, tuple, int]:
    """Grid argmin over r (all within [lo_cap, hi_cap]), then bounded Brent in log-rate between its neighbours
    (the caps where the argmin is at an end of r)."""
    from scipy.optimize import minimize_scalar

    i = int(np.argmin(a))
    lo = r[i - 1] if i > 0 else lo_cap
    hi = r[i + 1] if i + 1 < len(r) else hi_cap
    if not lo < hi:
        return float(r[i]), float(a[i]), (float(lo), float(hi)), 0
    count = [0]

    def g(x):
        count[0] += 1
        return f(math.exp(x))

    res = minimize_scalar(g, bounds=(math.log(lo), math.log(hi)), method="bounded", options={"xatol": 1e-6})
    best = (math.exp(res.x), float(res.fun)) if res.fun <= a[i] else (float(r[i]), float(a[i]))
    if lo == lo_cap and lo_cap < r[i]:  # the bound itself, exactly (Brent never evaluates the end points)
        v = f(lo_cap)
        count[0] += 1
        if v < best[1]:
            best = (float(lo_cap), float(v))
    return best[0], best[1], (float(lo), float(hi)), count[0]


def optimal_rate(imu, lat_rad: float, window_s: float = DEFAULT_WINDOW_S, lo_dps: float = RATE_MIN_DPS,
                 hi_dps: float = RATE_MAX_DPS, n_grid: int = 500, curve: Curve | None = None,
                 coriolis: bool = True, exclude: tuple[str, ...] = (), objective: str = "signed",
                 regime: str = "modulating") -> Optimum:
    """Coarse log grid, then bounded Brent (scipy minimize_scalar) in log-rate between the grid neighbours.

    ``regime="modulating"`` (default) searches only rates >= modulating_bound_dps(lat) (2 w_s, 0.142 °/s at
    45.7°); ``"full"`` the whole [lo, hi] (the old behaviour; see sub_schuler_minimum). ``objective`` is
    "signed" (the paper's total) or "rss" (OBJECTIVE_DEFINITIONS).
    """
    if regime not in ("modulating", "full"):
        raise ValueError(f"regime: expected modulating or full, got {regime!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective: expected one of {', '.join(OBJECTIVES)}, got {objective!r}")
    want_rss = objective == "rss"
    if curve is None:
        curve = amplitude_curve(imu, np.geomspace(lo_dps, hi_dps, n_grid), lat_rad, window_s, coriolis=coriolis,
                                exclude=exclude, rss=want_rss)
    elif want_rss and curve.rss is None:
        curve = amplitude_curve(imu, curve.rates_dps, lat_rad, window_s, coriolis=coriolis, exclude=exclude, rss=True)
    r, a = curve.rates_dps, _objective(curve, objective)
    lo_cap, hi_cap = float(r.min()), float(r.max())
    if regime == "modulating":
        lo_cap = max(lo_cap, modulating_bound_dps(lat_rad))
        keep = r >= lo_cap
        if not np.any(keep):
            raise ValueError(f"rates: none reaches the modulating regime (>= {lo_cap:.4g} °/s = "
                             f"{MODULATION_MARGIN:g} x the Schuler frequency at this latitude); the highest is {hi_cap:g}")
        r, a = r[keep], a[keep]

    def f(rate):
        c = amplitude_curve(imu, [rate], lat_rad, window_s, coriolis=coriolis, exclude=exclude, rss=want_rss)
        return float(_objective(c, objective)[0])

    rate, amp, bracket, n = _minimise(f, r, a, lo_cap, hi_cap)
    at_bound = rate <= lo_cap * (1 + 1e-6) or rate >= hi_cap * (1 - 1e-6)
    return Optimum(rate, amp, bracket, n, objective, lo_cap, bool(at_bound))


@dataclass
class SubSchulerMinimum:
    """A minimum of an objective below the modulating bound that is lower than the modulating optimum."""

    objective: str
    rate_dps: float
    amplitude_mps: float
    below_schuler_frequency: bool  # below w_s itself, not only below the 2 w_s margin
    turn_period_h: float
    modulating_optimum_mps: float
    signed_mps: float  # both objectives at this rate
    rss_mps: float
    # Monte Carlo over the term signs (sign_monte_carlo): the signed objective here and at the modulating optimum
    sign_samples: int
    signed_mean_random_signs_mps: float
    signed_mean_random_signs_at_optimum_mps: float
    spec_signs_quantile: float  # fraction of random sign patterns whose signed peak here is <= the spec's
    lower_than_optimum_fraction: float  # fraction of sign patterns for which this rate beats the modulating optimum
    reason: str


SIGN_SAMPLES = 256


def sign_monte_carlo(imu, rates_dps, lat_rad: float, window_s: float = DEFAULT_WINDOW_S, n: int = SIGN_SAMPLES,
                     seed: int = 0, coriolis: bool = True, exclude: tuple[str, ...] = ()) -> np.ndarray:
    """Signed objective (peak of the total) with the sign of every non-zero error term drawn at random
    (+-1, equally likely, independent; seeded): (n, len(rates)). The spec's magnitudes, its signs forgotten."""
    rates_dps = np.atleast_1d(np.asarray(rates_dps, dtype=float))
    modes = term_modes(np.radians(rates_dps), lat_rad, coriolis)
    values = {k: v for k, v in term_values(imu).items() if k not in exclude and v}
    if not values:
        return np.zeros((n, len(rates_dps)))
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(n, len(values)))
    combos = [combine(modes, {k: v * sg for (k, v), sg in zip(values.items(), row)}, TERMS) for row in signs]
    return np.array(peaks(combos, window_s))


def sub_schuler_minimum(imu, lat_rad: float, curve: Curve, optimum: Optimum, window_s: float = DEFAULT_WINDOW_S,
                        coriolis: bool = True, exclude: tuple[str, ...] = ()) -> SubSchulerMinimum | None:
    """The lowest point of ``optimum.objective`` over the curve's rates below the modulating bound, refined,
    if it is lower than the modulating optimum; else None."""
    objective = optimum.objective
    bound = modulating_bound_dps(lat_rad)
    if curve.rss is None:
        curve = amplitude_curve(imu, curve.rates_dps, lat_rad, window_s, coriolis=coriolis, exclude=exclude, rss=True)
    below = curve.rates_dps < bound
    if not np.any(below):
        return None
    r = curve.rates_dps[below]
    a = _objective(curve, objective)[below]
    if a.min() >= optimum.amplitude_mps:
        return None

    def f(rate):
        c = amplitude_curve(imu, [rate], lat_rad, window_s, coriolis=coriolis, exclude=exclude, rss=True)
        return float(_objective(c, objective)[0])

    rate, amp, _, _ = _minimise(f, r, a, float(r.min()), min(bound, float(curve.rates_dps.max())))
    if amp >= optimum.amplitude_mps:
        return None
    there = amplitude_curve(imu, [rate], lat_rad, window_s, coriolis=coriolis, exclude=exclude, rss=True)
    mc = sign_monte_carlo(imu, [rate, optimum.rate_dps], lat_rad, window_s, coriolis=coriolis, exclude=exclude)
    quant = float(np.mean(mc[:, 0] <= float(there.total[0]) * (1 + 1e-12)))
    beats = float(np.mean(mc[:, 0] < mc[:, 1]))
    ws = schuler_rate_dps(lat_rad)
    turn_h = 360.0 / rate / 3600.0
    schuler_min = 360.0 / ws / 60.0
    signed, rss = float(there.total[0]), float(there.rss[0])
    rho = rate / ws
    if rho < 1.0:
        why = (f"below the modulating regime ({rate:.3g} °/s < {bound:.3g} °/s = {MODULATION_MARGIN:g} w_s): one turn "
               f"takes {turn_h:.3g} h, longer than the {schuler_min:.3g} min Schuler period, so the rotation does not "
               "average the errors within a Schuler period (the loop follows the slowly turning errors)")
    else:
        why = (f"below the modulating regime ({rate:.3g} °/s < {bound:.3g} °/s = {MODULATION_MARGIN:g} w_s): at "
               f"w_r/w_s = {rho:.3g} the Schuler loop answers a rotating bias with 1/(rho^2 - 1) = "
               f"{1.0 / abs(rho * rho - 1.0):.3g} times its unmodulated response (attenuation needs rho > 1.62)")
    if objective == "signed":
        why += (f"; the dip is a coincidence of the spec's signs: error terms cancel as given (signed {signed:.3g} m/s "
                f"vs RSS {rss:.3g} m/s there); with random term signs ({len(mc)} patterns) the signed peak there "
                f"averages {mc[:, 0].mean():.3g} m/s against {mc[:, 1].mean():.3g} m/s at the modulating optimum, "
                f"the spec's signs are the lowest {100 * quant:.0f} %, and only {100 * beats:.0f} % of patterns put "
                "this rate below the optimum")
    return SubSchulerMinimum(objective, rate, amp, bool(rate < ws), turn_h, optimum.amplitude_mps, signed, rss,
                             len(mc), float(mc[:, 0].mean()), float(mc[:, 1].mean()), quant, beats, why)


@dataclass
class RateDesign:
    """Both objectives' optima in the modulating regime and any lower minimum below it."""

    schuler_rate_dps: float
    modulating_bound_dps: float
    optima: dict[str, Optimum]  # objective -> optimum in the modulating regime
    sub_schuler: dict[str, SubSchulerMinimum | None]
    curve: Curve


def design_rates(imu, lat_rad: float, rates_dps=None, window_s: float = DEFAULT_WINDOW_S, curve: Curve | None = None,
                 coriolis: bool = True, exclude: tuple[str, ...] = ()) -> RateDesign:
    """The signed (paper) and RSS optima over the modulating regime of the rate grid, each with its flagged
    sub-Schuler minimum (or None)."""
    if curve is None or curve.rss is None:
        grid = curve.rates_dps if curve is not None else (
            np.geomspace(RATE_MIN_DPS, RATE_MAX_DPS, 500) if rates_dps is None else np.asarray(rates_dps, float))
        curve = amplitude_curve(imu, grid, lat_rad, window_s, coriolis=coriolis, exclude=exclude, rss=True)
    optima, sub = {}, {}
    for obj in OBJECTIVES:
        optima[obj] = optimal_rate(imu, lat_rad, window_s, curve=curve, coriolis=coriolis, exclude=exclude,
                                   objective=obj)
        sub[obj] = sub_schuler_minimum(imu, lat_rad, curve, optima[obj], window_s, coriolis, exclude)
    return RateDesign(schuler_rate_dps(lat_rad), modulating_bound_dps(lat_rad), optima, sub, curve)


# --------------------------------------------------------------------------- independent time-domain solution
def system_matrix(p: EarthParams, coriolis: bool = True) -> np.ndarray:
    """A of the 6-state model built numerically from the vector error equations (independent of sympy)."""
    L = p.lat_rad
    w_ie = np.array([0.0, p.omega * math.cos(L), p.omega * math.sin(L)])
    f_n = np.array([0.0, 0.0, p.g])
    A = np.zeros((6, 6))
    # columns: unit perturbations of each state; rows: derivatives
    for j in range(6):
        x = np.zeros(6)
        x[j] = 1.0
        dv = np.array([x[0], x[1], 0.0])
        phi = x[3:6]
        dvdot = np.cross(f_n, phi) - (2.0 * np.cross(w_ie, dv) if coriolis else 0.0)
        d_w_in = np.array([-x[1] / p.R, x[0] / p.R - p.omega * math.sin(L) * x[2],
                           x[0] * math.tan(L) / p.R + p.omega * math.cos(L) * x[2]])
        phidot = -np.cross(w_ie, phi) + d_w_in
        A[:, j] = [dvdot[0], dvdot[1], x[1] / p.R, *phidot]
    return A


def sensor_inputs(t: np.ndarray, rate_rad_s: float, values: dict[str, float], p: EarthParams) -> np.ndarray:
    """u(t) = [grad_E, grad_N, 0, -eps_E, -eps_N, -eps_U] straight from the s-frame error model: (n_t, 6)."""
    t = np.atleast_1d(t)
    th = rate_rad_s * t
    L = p.lat_rad
    w_s = np.stack([p.omega * math.cos(L) * np.sin(th), p.omega * math.cos(L) * np.cos(th),
                    np.full_like(th, p.omega * math.sin(L) + rate_rad_s)], axis=-1)
    v = values
    b = np.array([v.get("gyro_bias_x", 0.0), v.get("gyro_bias_y", 0.0), v.get("gyro_bias_z", 0.0)])
    K = np.array([v.get("gyro_sf_x", 0.0), v.get("gyro_sf_y", 0.0), v.get("gyro_sf_z", 0.0)])
    g_ = lambda k: v.get(f"gyro_inst_{k}", 0.0)  # noqa: E731
    D = np.array([[0.0, -g_("xz"), g_("xy")], [g_("yz"), 0.0, -g_("yx")], [-g_("zy"), g_("zx"), 0.0]])
    e_s = b + K * w_s + w_s @ D.T
    c, s = np.cos(th), np.sin(th)
    eE = c * e_s[:, 0] - s * e_s[:, 1]
    eN = s * e_s[:, 0] + c * e_s[:, 1]
    e_s[:, 2] += v.get("gyro_sf_asym_z", 0.0) * np.abs(w_s[:, 2])  # K_a |w|: the rectified part
    # lever arm: centripetal plus table-rate x Earth-rate, in s, as an accelerometer error
    cen = rate_rad_s * rate_rad_s + 2.0 * rate_rad_s * p.omega * math.sin(L)
    ax = v.get("accel_bias_x", 0.0) - cen * v.get("lever_arm_x", 0.0)
    ay = v.get("accel_bias_y", 0.0) - cen * v.get("lever_arm_y", 0.0)
    return np.stack([c * ax - s * ay, s * ax + c * ay, np.zeros_like(th), -eE, -eN, -e_s[:, 2]], axis=-1)


def simulate_linear(rate_rad_s: float, values: dict[str, float], lat_rad: float, t_eval: np.ndarray,
                    coriolis: bool = True, rtol: float = 1e-12) -> np.ndarray:
    """Time-domain solution of X' = A X + u(t), X(0) = 0 (scipy DOP853): returns X at t_eval, (n_t, 6)."""
    from scipy.integrate import solve_ivp

    p = EarthParams.at(lat_rad)
    A = system_matrix(p, coriolis)
    scale = np.array([1.0, 1.0, p.R, p.R / p.omega_s, p.R / p.omega_s, p.R / p.omega_s]) * 1e3
    # integrate the scaled state y = X * scale so every component is O(velocity)
    As = (A * scale[:, None]) / scale[None, :]

    def rhs(t, y):
        return As @ y + scale * sensor_inputs(np.array([t]), rate_rad_s, values, p)[0]

    max_step = np.inf if rate_rad_s == 0 else 2 * math.pi / rate_rad_s / 20.0
    # the spin-up at t = 0 gives the lever arm its tangential velocity w z x r at once
    x0 = np.zeros(6)
    x0[0] = -rate_rad_s * values.get("lever_arm_y", 0.0)
    x0[1] = rate_rad_s * values.get("lever_arm_x", 0.0)
    sol = solve_ivp(rhs, (0.0, float(t_eval[-1])), x0 * scale, method="DOP853", t_eval=t_eval,
                    rtol=rtol, atol=1e-16, max_step=max_step)
    if not sol.success:
        raise RuntimeError(sol.message)
    return sol.y.T / scale


__all__ = [
    "AMPLITUDE_DEFINITION", "GROUPS", "TERMS", "PAPER_RATES_DPS", "RATE_MIN_DPS", "RATE_MAX_DPS",
    "EarthParams", "Modes", "peaks", "Curve", "Optimum", "amplitude_curve", "optimal_rate", "term_modes",
    "term_values", "simulate_linear", "sensor_inputs", "system_matrix", "symbolic_model",
    "velocity_transfer_functions", "natural_poles", "reversing_asym_drift", "OPTIONAL_GROUPS",
    "MODULATION_MARGIN", "OBJECTIVES", "OBJECTIVE_DEFINITIONS", "schuler_rate_dps", "modulating_bound_dps",
    "SubSchulerMinimum", "sub_schuler_minimum", "sign_monte_carlo", "SIGN_SAMPLES", "RateDesign", "design_rates",
]
