"""`bench design`: choose the rotation rate of the single-axis RSINS for an IMU spec.

* ``--method analytic`` (default): the paper's Section 3 method, nav.rate_design — the
  velocity-error amplitude of the linear 6-state model versus the rate, minimised by
  a coarse log grid and bounded Brent over 0.005-100 °/s.
* ``--method simulation``: the fast-path nonlinear simulation (sim_backends.fast_path)
  over the rate grid for the given scheme, dwell and acceleration, in a process pool;
  the rate with the smallest maximum horizontal position error wins (refined by a
  parabola in log-rate through the best grid point and its neighbours).
* ``--method simulation --optimize rate,accel,dwell`` (any subset): joint minimisation of
  the maximum horizontal position error over bounded ranges, in log coordinates — a
  coarse grid (local process pool or a Dask cluster), then a bounded Nelder-Mead
  (scipy) from the best grid point with an evaluation budget. Deterministic: the runs
  are seeded and the search has no random element.

Bad input raises ValueError naming the field (bench.cli prints it as one line).
"""
from __future__ import annotations

import math
import time

import numpy as np

from bench import checks
from bench.strict_json import dumps
from bench.studies import jobs
from bench.studies.jobs import DEFAULT_WORKERS
from nav.paper import HARBIN_LAT_DEG, PAPER_RATES_DPS


ANALYTIC_DEFAULT_RATES = "0.005:100:500"
SIMULATION_DEFAULT_RATES = "7.2,21.6,45,64.8"
SCHEMES = ("eight-sequence", "back-and-forth", "continuous")
MAX_SIM_RATES = 64
OPTIMIZE_KNOBS = ("rate", "accel", "dwell")
# bounds: the table's usable rate range here, the 920E-class table's acceleration limit
# (sim_backends.turntable_emulator max_accel_dps2), dwell from 1 s to an hour
KNOB_LIMITS = {"rate": (0.005, 100.0), "accel": (0.01, 200.0), "dwell": (0.1, 3600.0)}
DEFAULT_RANGES = {"rate": (1.0, 100.0), "accel": (1.0, 200.0), "dwell": (5.0, 300.0)}
KNOB_UNITS = {"rate": "rate_dps", "accel": "accel_dps2", "dwell": "dwell_s"}
DEFAULT_GRID = 3
DEFAULT_BUDGET = 12
MAX_OPT_RUNS = 400


def parse_rates(text: str, lo_limit: float, hi_limit: float, max_n: int = 100_000) -> np.ndarray:
    """'LO:HI:N' (N log-spaced rates) or a comma list '7.2,21.6' -> °/s array; ValueError names 'rates'."""
    text = str(text).strip()
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 3:
                raise ValueError
            lo, hi, n_text = float(parts[0]), float(parts[1]), parts[2]
            n = int(n_text)
            if str(n) != n_text.strip():
                raise ValueError
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError
            if n < 2:
                raise ValueError(f"rates: N must be at least 2, got {n}")
            if n > max_n:
                raise ValueError(f"rates: at most {max_n} rates, got {n}")
            if not hi > lo:
                raise ValueError(f"rates: HI must be greater than LO, got {text!r}")
            rates = np.geomspace(lo, hi, n)
        else:
            rates = np.array([float(x) for x in text.split(",") if x.strip()])
            if rates.size == 0 or not np.all(np.isfinite(rates)):
                raise ValueError
            if rates.size > max_n:
                raise ValueError(f"rates: at most {max_n} rates, got {rates.size}")
    except ValueError as exc:
        if str(exc).startswith("rates:"):
            raise
        raise ValueError(f"rates: expected LO:HI:N (e.g. 0.005:100:500) or a list (e.g. 7.2,21.6), got {text!r}") from None
    if rates.min() < lo_limit * (1 - 1e-12) or rates.max() > hi_limit * (1 + 1e-12):
        raise ValueError(f"rates: must lie within {lo_limit:g}-{hi_limit:g} °/s, got {rates.min():g}-{rates.max():g}")
    return rates


# --------------------------------------------------------------------------- analytic
def installation_effects(imu, rates_dps, scheme: str, dwell_s: float, accel_dps2: float | None) -> list[dict] | None:
    """What the linear curve cannot show of the installation terms, per rate, in closed form.

    * lever arm: the IMU point's peak speed during a move, w_peak |r_h| (w_peak = the rate, or
      sqrt(|delta| a) when the move is too short to reach it) — the transient the nav reports as
      velocity while the table turns, zero in the dwells; position stays within 2|r_h|.
    * asymmetric z scale factor in a reversing scheme: the heading drift K_a sum|delta| / T_cycle
      (nav.rate_design.reversing_asym_drift); for continuous rotation it is in the curve as K_z.
    * table status: the ship heading derived from the table angle is off by the encoder error
      and by -w dt for a status lag dt while the table turns (the sensor-frame solution is not).
    None when the spec has none of these.
    """
    from nav import rate_design as rd
    from sim_backends.motion import RotationScheme

    k_a = float(imu.gyro_scale_factor_asym[2])
    r_h = float(np.hypot(imu.lever_arm[0], imu.lever_arm[1]))
    if not (k_a or r_h or imu.has_table_errors):
        return None
    accel = math.inf if accel_dps2 is None else math.radians(accel_dps2)
    moves = RotationScheme(scheme if scheme != "continuous" else "eight-sequence").moves_rad
    out = []
    for r in rates_dps:
        w = math.radians(r)
        if scheme == "continuous" or math.isinf(accel):
            w_peak = w
        else:  # the largest move reaches the rate, or peaks at sqrt(|delta| a) (triangular profile)
            w_peak = max(min(w, math.sqrt(abs(m) * accel)) for m in moves)
        row = {"rate_dps": float(r), "lever_arm_peak_velocity_mps": w_peak * r_h}
        if scheme == "continuous":
            row["asym_sf_heading_drift_dph"] = math.degrees(k_a * w) * 3600.0  # = K_a w_r, in the curve
        else:
            row["asym_sf_heading_drift_dph"] = math.degrees(
                float(rd.reversing_asym_drift(k_a, w, accel, dwell_s, moves)[0])) * 3600.0
        row["ship_heading_bias_moving_arcsec"] = math.degrees(
            abs(imu.table_angle_offset) + abs(imu.table_angle_cyclic) + abs(w * imu.table_time_offset)) * 3600.0
        out.append(row)
    return out


def _sub_schuler_doc(m) -> dict | None:
    if m is None:
        return None
    return {"rate_dps": m.rate_dps, "amplitude_mps": m.amplitude_mps, "objective": m.objective,
            "below_schuler_frequency": m.below_schuler_frequency, "turn_period_h": m.turn_period_h,
            "modulating_optimum_mps": m.modulating_optimum_mps, "signed_mps": m.signed_mps, "rss_mps": m.rss_mps,
            "sign_monte_carlo": {"samples": m.sign_samples,
                                 "signed_mean_mps": m.signed_mean_random_signs_mps,
                                 "signed_mean_at_modulating_optimum_mps": m.signed_mean_random_signs_at_optimum_mps,
                                 "spec_signs_quantile": m.spec_signs_quantile,
                                 "lower_than_optimum_fraction": m.lower_than_optimum_fraction},
            "reason": m.reason}


def design_analytic(imu, lat_deg: float, rates_dps: np.ndarray, window_s: float, scheme: str = "eight-sequence",
                    dwell_s: float = 45.0, accel_dps2: float | None = None) -> dict:
    from nav import rate_design as rd

    lat = math.radians(lat_deg)
    t0 = time.perf_counter()
    rd._lambdified(True)  # the symbolic derivation, once per process
    t_derive = time.perf_counter() - t0
    t1 = time.perf_counter()
    curve = rd.amplitude_curve(imu, rates_dps, lat, window_s, rss=True)
    t_curve = time.perf_counter() - t1
    lo, hi = float(rates_dps.min()), float(rates_dps.max())
    t2 = time.perf_counter()
    design = rd.design_rates(imu, lat, window_s=window_s, curve=curve)
    t_search = time.perf_counter() - t2
    opt, opt_rss = design.optima["signed"], design.optima["rss"]
    report_rates = [opt.rate_dps, *PAPER_RATES_DPS, opt_rss.rate_dps]
    detail = rd.amplitude_curve(imu, report_rates, lat, window_s, terms=True)
    points = []
    for i, r in enumerate(report_rates):
        points.append({
            "rate_dps": float(r),
            "amplitude_mps": float(detail.total[i]),
            "rss_mps": float(detail.rss[i]),
            "omega_r_component_mps": float(detail.omega_r_total[i]),
            "by_source": {k: float(v[i]) for k, v in detail.by_source.items()},
            "by_term": {k: float(v[i]) for k, v in detail.by_term.items() if np.any(v)},
        })
    at_bound = opt.rate_dps <= lo * (1 + 1e-6) or opt.rate_dps >= hi * (1 - 1e-6)
    objectives = {}
    for name, o, pt in (("signed", opt, points[0]), ("rss", opt_rss, points[-1])):
        objectives[name] = {
            "definition": rd.OBJECTIVE_DEFINITIONS[name],
            "optimal_rate_dps": o.rate_dps,
            "optimal_value_mps": o.amplitude_mps,
            "signed_mps": pt["amplitude_mps"], "rss_mps": pt["rss_mps"],
            "at_modulating_bound": bool(o.at_search_bound and o.rate_dps <= o.search_lo_dps * (1 + 1e-6)),
            "at_grid_bound": bool(o.rate_dps <= lo * (1 + 1e-6) or o.rate_dps >= hi * (1 - 1e-6)),
            "minimiser_evaluations": o.evaluations,
            "sub_schuler_minimum": _sub_schuler_doc(design.sub_schuler[name]),
        }
    return {
        "method": "analytic",
        "imu": imu.name,
        "lat_deg": lat_deg,
        "window_s": window_s,
        "model": "paper eq. 11 6-state linear model with Coriolis, constant rotation at w_r about up "
                 "(continuous; reversing schemes cancel the K_z w_r term, see docs/rate_design.md)",
        "amplitude_definition": rd.AMPLITUDE_DEFINITION,
        "schuler_rate_dps": design.schuler_rate_dps,
        "modulating_margin": rd.MODULATION_MARGIN,
        "modulating_bound_dps": design.modulating_bound_dps,
        "regime": f"optima searched over rates >= {rd.MODULATION_MARGIN:g} x the Schuler frequency "
                  f"({design.modulating_bound_dps:.4g} °/s) within the grid; a lower minimum below is flagged",
        "optimal_rate_dps": opt.rate_dps,
        "optimal_amplitude_mps": opt.amplitude_mps,
        "optimum_at_grid_bound": bool(at_bound),
        "optimum_at_modulating_bound": objectives["signed"]["at_modulating_bound"],
        "optimal_rate_rss_dps": opt_rss.rate_dps,
        "optimal_rss_mps": opt_rss.amplitude_mps,
        "sub_schuler_minimum": objectives["signed"]["sub_schuler_minimum"],
        "objectives": objectives,
        "optimum": points[0],
        "optimum_rss": points[-1],
        "paper_rates": points[1:-1],
        "curve": [
            {"rate_dps": float(r), "amplitude_mps": float(curve.total[i]), "rss_mps": float(curve.rss[i]),
             "omega_r_component_mps": float(curve.omega_r_total[i]),
             "by_source": {k: float(v[i]) for k, v in curve.by_source.items()}}
            for i, r in enumerate(curve.rates_dps)
        ],
        "timing_s": {"derivation": round(t_derive, 3), "curve": round(t_curve, 3), "search": round(t_search, 3),
                     "rates": len(rates_dps),
                     "minimiser_evaluations": opt.evaluations},
        "installation_effects": installation_effects(imu, report_rates[:-1], scheme, dwell_s, accel_dps2),
    }


# --------------------------------------------------------------------------- simulation
def _parabola_min(x: np.ndarray, y: np.ndarray, i: int) -> float:
    """Vertex of the parabola through (x[i-1..i+1], y) in log-rate; the grid point if not interior/convex."""
    if i == 0 or i == len(x) - 1:
        return float(x[i])
    u = np.log(x[i - 1 : i + 2])
    a, b, _ = np.polyfit(u, y[i - 1 : i + 2], 2)
    if a <= 0:
        return float(x[i])
    return float(np.exp(np.clip(-b / (2 * a), u[0], u[2])))


def design_simulation(imu, lat_deg: float, rates_dps: np.ndarray, scheme: str, dwell_s: float,
                      accel_dps2: float | None, duration_s: float, imu_rate_hz: float = 200.0,
                      workers: int = DEFAULT_WORKERS, progress=None) -> dict:
    from sim_backends.motion import RotationScheme
    from sim_backends.fast_path import check_rates

    for r in rates_dps:  # validate every configuration before starting any run
        check_rates(RotationScheme(scheme, math.radians(r), math.inf if accel_dps2 is None else math.radians(accel_dps2),
                                   dwell_s), imu, imu_rate_hz)
    batch = [jobs.make_job(imu, scheme, r, accel_dps2, duration_s, imu_rate_hz, dwell_s=dwell_s, lat_deg=lat_deg)
             for r in rates_dps]
    t0 = time.perf_counter()
    runs, _ = jobs.execute(batch, workers, progress=progress)
    wall = time.perf_counter() - t0
    results = [{"rate_dps": float(r), "max_position_error_nmi": run["max_position_error_nmi"],
                "final_position_error_nmi": run["final_position_error_nmi"],
                "amplitude_mps": run["max_velocity_error_mps"], "wall_s": run["wall_s"]}
               for r, run in zip(rates_dps, runs)]
    err = np.array([r["max_position_error_nmi"] for r in results])
    i = int(np.argmin(err))
    return {
        "method": "simulation",
        "imu": imu.name,
        "lat_deg": lat_deg,
        "scheme": scheme,
        "dwell_s": dwell_s,
        "accel_dps2": accel_dps2,
        "duration_s": duration_s,
        "imu_rate_hz": imu_rate_hz,
        "amplitude_definition": "simulation: the objective is the maximum horizontal position error over the run "
                                "(nmi); amplitude_mps is the maximum horizontal velocity error |dV_h| of the run",
        "optimal_rate_dps": float(rates_dps[i]),
        "optimal_rate_refined_dps": _parabola_min(rates_dps, err, i),
        "optimal_max_position_error_nmi": float(err[i]),
        "curve": [{**r, "by_source": None} for r in results],
        "timing_s": {"wall": round(wall, 3), "runs": len(batch), "workers": workers},
    }


# --------------------------------------------------------------------------- joint optimisation
def parse_optimize(text) -> tuple[str, ...]:
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    if not names:
        raise ValueError(f"optimize: expected a list of {', '.join(OPTIMIZE_KNOBS)}, got {text!r}")
    for n in names:
        if n not in OPTIMIZE_KNOBS:
            raise ValueError(f"optimize: unknown {n!r}; choose from {', '.join(OPTIMIZE_KNOBS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"optimize: {text!r} names a parameter twice")
    return tuple(k for k in OPTIMIZE_KNOBS if k in names)


def parse_range(name: str, text, default: tuple[float, float], limits: tuple[float, float]) -> tuple[float, float]:
    """'LO:HI' within the limits, 0 < LO < HI; ValueError names the field."""
    field = f"{name}-range"
    if text is None:
        lo, hi = default
    else:
        parts = str(text).split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            lo, hi = float(parts[0]), float(parts[1])
        except ValueError:
            raise ValueError(f"{field}: expected LO:HI, got {text!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"{field}: must be finite, got {text!r}")
        if not 0 < lo < hi:
            raise ValueError(f"{field}: need 0 < LO < HI, got {text!r}")
    if lo < limits[0] * (1 - 1e-12) or hi > limits[1] * (1 + 1e-12):
        raise ValueError(f"{field}: must lie within {limits[0]:g}-{limits[1]:g}, got {lo:g}-{hi:g}")
    return float(lo), float(hi)


class _Evaluator:
    """Runs of the fast path for (rate, accel, dwell) points; memoised, in order, one job per point.

    The grid goes out as one batch (process pool or Dask: bench.studies.jobs.execute); the sequential
    refinement runs in this process for the local case (no pool start-up per step) or one job
    at a time on the cluster. A job is pure, so both give the same numbers bit for bit.
    """

    def __init__(self, base_job: dict, workers: int, scheduler: str | None, progress=None):
        self.base_job, self.workers, self.scheduler, self.progress = base_job, workers, scheduler, progress
        self.points: list[dict] = []
        self._cache: dict[tuple, dict] = {}
        self.wall_s = 0.0

    def job(self, rate, accel, dwell) -> dict:
        return {**self.base_job, "rate_dps": float(rate), "accel_dps2": None if accel is None else float(accel),
                "dwell_s": float(dwell)}

    def run(self, params: list[tuple], phase: str) -> list[dict]:
        todo = [p for p in dict.fromkeys(params) if p not in self._cache]
        t0 = time.perf_counter()
        if todo:
            batch = [self.job(*p) for p in todo]
            if self.scheduler or len(batch) > 1:
                results, _ = jobs.execute(batch, self.workers, self.scheduler)
            else:
                results = [jobs.run_job(batch[0])]
            for p, r in zip(todo, results):
                entry = {"phase": phase, "rate_dps": p[0], "accel_dps2": p[1], "dwell_s": p[2],
                         "max_position_error_nmi": r["max_position_error_nmi"],
                         "final_position_error_nmi": r["final_position_error_nmi"],
                         "max_velocity_error_mps": r["max_velocity_error_mps"], "wall_s": round(r["wall_s"], 3)}
                self._cache[p] = entry
                self.points.append(entry)
        self.wall_s += time.perf_counter() - t0
        return [self._cache[p] for p in params]


def design_joint(imu, lat_deg: float, scheme: str, optimize: tuple[str, ...], ranges: dict, fixed: dict,
                 duration_s: float, imu_rate_hz: float, grid: int, budget: int, seed: int,
                 workers: int = DEFAULT_WORKERS, scheduler: str | None = None, progress=None) -> dict:
    """Coarse log grid over the optimised knobs, then bounded Nelder-Mead in log coordinates."""
    import itertools

    from scipy.optimize import minimize

    from sim_backends.motion import RotationScheme
    from sim_backends.fast_path import check_rates

    dims = list(optimize)
    lo = np.log([ranges[k][0] for k in dims])
    hi = np.log([ranges[k][1] for k in dims])

    def params(u) -> tuple:
        x = dict(fixed)
        for k, v in zip(dims, np.exp(np.clip(u, lo, hi))):
            x[k] = float(f"{v:.6g}")  # 6 significant digits: the memo key and the reported value agree
        return (x["rate"], x["accel"], x["dwell"])

    for corner in itertools.product(*[(a, b) for a, b in zip(lo, hi)]):  # every bound is a legal table setting
        r, a, d = params(np.array(corner))
        check_rates(RotationScheme(scheme, math.radians(r), math.inf if a is None else math.radians(a), d), imu,
                    imu_rate_hz)
    base = {"imu": imu, "scheme": scheme, "duration_s": duration_s, "imu_rate_hz": imu_rate_hz, "lat_deg": lat_deg,
            "seed": seed}
    ev = _Evaluator(base, workers, scheduler, progress)
    axes = [np.linspace(a, b, grid) for a, b in zip(lo, hi)]
    grid_u = [np.array(u) for u in itertools.product(*axes)]
    grid_res = ev.run([params(u) for u in grid_u], "grid")
    errs = np.array([g["max_position_error_nmi"] for g in grid_res])
    best = int(np.argmin(errs))
    u0 = grid_u[best]
    step = (hi - lo) / max(grid - 1, 1) / 2.0  # half a grid cell: the simplex starts inside the best cell
    simplex = [u0] + [np.clip(u0 + np.where(np.arange(len(dims)) == i, np.where(u0 + step < hi, step, -step), 0.0),
                              lo, hi) for i in range(len(dims))]
    n_refine = [0]

    def f(u):
        n_refine[0] += 1
        return ev.run([params(u)], "refine")[0]["max_position_error_nmi"]

    res = None
    if budget > 0:
        res = minimize(f, u0, method="Nelder-Mead", bounds=list(zip(lo, hi)),
                       options={"maxfev": budget, "initial_simplex": np.array(simplex), "xatol": 0.01,
                                "fatol": 1e-4 * max(float(errs.min()), 1e-9)})
    opt = min(ev.points, key=lambda p: p["max_position_error_nmi"])
    return {
        "method": "simulation",
        "optimize": dims,
        "imu": imu.name,
        "lat_deg": lat_deg,
        "scheme": scheme,
        "duration_s": duration_s,
        "imu_rate_hz": imu_rate_hz,
        "seed": seed,
        "amplitude_definition": "simulation: the objective is the maximum horizontal position error over the run (nmi)",
        "objective": "max_position_error_nmi",
        "bounds": {KNOB_UNITS[k]: list(ranges[k]) for k in dims},
        "fixed": {KNOB_UNITS[k]: v for k, v in fixed.items() if k not in dims},
        "search": {"grid_per_axis": grid, "grid_runs": len(grid_u), "refine_budget": budget,
                   "refine_runs": n_refine[0], "minimizer": "scipy Nelder-Mead (bounded), log coordinates",
                   "converged": None if res is None else bool(res.success)},
        "optimal_rate_dps": opt["rate_dps"],
        "optimal_accel_dps2": opt["accel_dps2"],
        "optimal_dwell_s": opt["dwell_s"],
        "optimal_max_position_error_nmi": opt["max_position_error_nmi"],
        "optimum": opt,
        "curve": [{**g, "amplitude_mps": g["max_velocity_error_mps"], "by_source": None} for g in grid_res],
        "evaluated": ev.points,
        "timing_s": {"wall": round(ev.wall_s, 3), "runs": len(ev.points), "workers": workers,
                     "engine": f"dask.distributed at {scheduler}" if scheduler else "local process pool + in-process"},
    }


def _joint_text(doc: dict) -> str:
    fixed = ", ".join(f"{k} {v}" for k, v in doc["fixed"].items()) or "none"
    lines = [f"{doc['imu']} at {doc['lat_deg']:g}° — simulation, {doc['scheme']}, {doc['duration_s'] / 3600:g} h, "
             f"optimising {', '.join(doc['optimize'])} (fixed: {fixed})"]
    o = doc["optimum"]
    acc = "instantaneous" if o["accel_dps2"] is None else f"{o['accel_dps2']:.4g} °/s²"
    lines.append(f"  optimum           rate {o['rate_dps']:.4g} °/s, accel {acc}, dwell {o['dwell_s']:.4g} s")
    lines.append(f"  max position error there {o['max_position_error_nmi']:.4g} nmi")
    lines.append(f"  {'phase':>6} {'rate °/s':>9} {'accel °/s²':>11} {'dwell s':>8} {'max err nmi':>12}")
    for p in doc["evaluated"]:
        a = "inf" if p["accel_dps2"] is None else f"{p['accel_dps2']:.4g}"
        lines.append(f"  {p['phase']:>6} {p['rate_dps']:9.4g} {a:>11} {p['dwell_s']:8.4g} {p['max_position_error_nmi']:12.4g}")
    s = doc["search"]
    lines.append(f"  {s['grid_runs']} grid + {s['refine_runs']} refinement runs in {doc['timing_s']['wall']:.1f} s")
    return "\n".join(lines)


# --------------------------------------------------------------------------- command
def _plot(doc: dict, path: str) -> str:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return f"plot: matplotlib is not installed; skipped {path}"
    rates = [p["rate_dps"] for p in doc["curve"]]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    if doc["method"] == "analytic":
        ax.loglog(rates, [p["amplitude_mps"] for p in doc["curve"]], "k-", lw=2, label="total")
        for name in doc["curve"][0]["by_source"]:
            ax.loglog(rates, [max(p["by_source"][name], 1e-12) for p in doc["curve"]], label=name)
        ax.loglog(rates, [p["rss_mps"] for p in doc["curve"]], "k:", lw=2, label="RSS over terms")
        if min(rates) < doc["modulating_bound_dps"]:
            ax.axvspan(min(rates), doc["modulating_bound_dps"], color="0.9", label="below 2 w_s (not modulating)")
        ax.set_ylabel("velocity-error amplitude, m/s")
    else:
        ax.semilogx(rates, [p["max_position_error_nmi"] for p in doc["curve"]], "ko-")
        ax.set_ylabel("max position error, nmi")
    ax.axvline(doc["optimal_rate_dps"], color="r", ls="--", label=f"optimum {doc['optimal_rate_dps']:.3g} °/s")
    ax.set_xlabel("rotation rate, °/s")
    ax.set_title(f"{doc['imu']} — {doc['method']}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return f"plot: {path}"


def run_design(imu: str, lat: float = HARBIN_LAT_DEG, rates: str | None = None, method: str = "analytic",
               scheme: str = "eight-sequence", dwell: float = 45.0, accel: float | None = None,
               duration="72h", imu_rate: float = 200.0, workers: int = DEFAULT_WORKERS, progress=None,
               optimize=None, rate_range=None, accel_range=None, dwell_range=None, grid=DEFAULT_GRID,
               budget=DEFAULT_BUDGET, seed=0, scheduler=None) -> dict:
    """Validate the inputs (ValueError naming the field) and run the chosen method."""
    from nav.imu_spec import load_imu_spec

    if method not in ("analytic", "simulation"):
        raise ValueError(f"method: expected analytic or simulation, got {method!r}")
    if scheme not in SCHEMES:
        raise ValueError(f"scheme: expected one of {', '.join(SCHEMES)}, got {scheme!r}")
    lat = checks.number(lat, "lat", text=True)
    if not -89.0 <= lat <= 89.0:
        raise ValueError(f"lat: must be within ±89° (the model has tan L), got {lat:g}")
    dwell = checks.number(dwell, "dwell", text=True, positive=True)
    if accel is not None:
        accel = checks.number(accel, "accel", text=True, positive=True)
    duration_s = checks.duration_s(duration, "duration")
    imu_rate = checks.number(imu_rate, "imu-rate", text=True, positive=True)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected a positive integer, got {workers!r}")
    knobs = None
    if optimize is not None:
        knobs = parse_optimize(optimize)
        if method != "simulation":
            raise ValueError("optimize: needs --method simulation (the objective is the simulated position error)")
        if scheme == "continuous" and "dwell" in knobs:
            raise ValueError("optimize: the continuous scheme has no dwell to optimise")
        if accel is not None and "accel" in knobs:
            raise ValueError("accel: the acceleration is optimised; give its bounds with --accel-range LO:HI")
        if rates is not None and "rate" in knobs:
            raise ValueError("rates: the rate is optimised; give its bounds with --rate-range LO:HI")
        grid, budget, seed = (checks.integer(v, n, text=True, minimum=0) for n, v in (("grid", grid), ("budget", budget), ("seed", seed)))
        if grid < 2:
            raise ValueError(f"grid: at least 2 points per optimised parameter, got {grid}")
        if grid ** len(knobs) + budget > MAX_OPT_RUNS:
            raise ValueError(f"grid: {grid}^{len(knobs)} grid runs + budget {budget} exceed {MAX_OPT_RUNS} runs")
        from bench.studies.jobs import check_scheduler
        scheduler = check_scheduler(scheduler)
    elif any(v is not None for v in (rate_range, accel_range, dwell_range)):
        raise ValueError("optimize: --rate-range/--accel-range/--dwell-range need --optimize")
    spec = load_imu_spec(imu)
    hi = min(100.0, math.degrees(spec.gyro_range))
    if knobs is not None:
        rate_limits = (KNOB_LIMITS["rate"][0], hi)
        ranges = {}
        for k, text in (("rate", rate_range), ("accel", accel_range), ("dwell", dwell_range)):
            limits = rate_limits if k == "rate" else KNOB_LIMITS[k]
            if k in knobs:
                default = DEFAULT_RANGES[k] if k != "rate" else (DEFAULT_RANGES["rate"][0], min(DEFAULT_RANGES["rate"][1], hi))
                ranges[k] = parse_range(k, text, default, limits)
            elif text is not None:
                raise ValueError(f"{k}-range: {k} is not optimised (add it to --optimize)")
        fixed_rate = parse_rates(rates or "21.6", 0.005, hi)
        if "rate" not in knobs and fixed_rate.size != 1:
            raise ValueError("rates: give one rate when the rate is not optimised")
        fixed = {"rate": float(fixed_rate[0]), "accel": accel, "dwell": dwell}
        return design_joint(spec, lat, scheme, knobs, ranges, fixed, duration_s, imu_rate, grid, budget, seed,
                            workers, scheduler, progress)
    if method == "analytic":
        grid = parse_rates(rates or ANALYTIC_DEFAULT_RATES, 0.005, hi)
        if grid.size < 3:
            raise ValueError("rates: the analytic method needs at least 3 rates for its coarse grid")
        return design_analytic(spec, lat, np.sort(grid), duration_s, scheme, dwell, accel)
    grid = parse_rates(rates or SIMULATION_DEFAULT_RATES, 0.005, hi, max_n=MAX_SIM_RATES)
    return design_simulation(spec, lat, np.sort(grid), scheme, dwell, accel, duration_s, imu_rate, workers, progress)


def format_text(doc: dict) -> str:
    lines = []
    if "optimize" in doc:
        return _joint_text(doc)
    if doc["method"] == "analytic":
        h = doc["window_s"] / 3600.0
        lines.append(f"{doc['imu']} at {doc['lat_deg']:g}° — analytic (linear 6-state model, constant rotation, "
                     f"peak |dV_h| over {h:g} h)")
        lines.append(f"  Schuler frequency {doc['schuler_rate_dps']:.4g} °/s; modulating regime >= "
                     f"{doc['modulating_bound_dps']:.4g} °/s ({doc['modulating_margin']:g} w_s)")
        lines.append(f"  {'objective':<9} {'optimal °/s':>11} {'value m/s':>10} {'signed m/s':>11} {'rss m/s':>8}")
        for name, o in doc["objectives"].items():
            flag = ""
            if o["at_modulating_bound"]:
                flag = "  (at the modulating bound)"
            elif o["at_grid_bound"]:
                flag = "  (at the edge of the rate grid)"
            lines.append(f"  {name:<9} {o['optimal_rate_dps']:11.4g} {o['optimal_value_mps']:10.4g} "
                         f"{o['signed_mps']:11.4g} {o['rss_mps']:8.4g}{flag}")
        lines.append(f"  optimal rate      {doc['optimal_rate_dps']:.4g} °/s (signed, the paper's objective)")
        lines.append(f"  amplitude there   {doc['optimal_amplitude_mps']:.4g} m/s")
        for name, o in doc["objectives"].items():
            m = o["sub_schuler_minimum"]
            if m:
                lines.append(f"  FLAG sub-Schuler minimum ({name}): {m['rate_dps']:.4g} °/s, {m['amplitude_mps']:.4g} m/s "
                             f"< {m['modulating_optimum_mps']:.4g} m/s — not modulation: {m['reason']}")
        sources = list(doc["optimum"]["by_source"])
        head = f"  {'rate °/s':>9} {'total m/s':>10} {'w_r comp':>9} " + " ".join(f"{s:>17}" for s in sources)
        lines.append(head)
        for p in [doc["optimum"], *doc["paper_rates"]]:
            lines.append(f"  {p['rate_dps']:9.4g} {p['amplitude_mps']:10.4g} {p['omega_r_component_mps']:9.3g} "
                         + " ".join(f"{p['by_source'][s]:17.4g}" for s in sources))
        terms = doc["optimum"]["by_term"]
        if terms:
            lines.append("  by term at the optimum (m/s): "
                         + ", ".join(f"{k} {v:.3g}" for k, v in sorted(terms.items(), key=lambda kv: -kv[1])))
        t = doc["timing_s"]
        lines.append(f"  {t['rates']} rates in {t['curve']:.2f} s (derivation {t['derivation']:.2f} s)")
        if doc.get("installation_effects"):
            lines.append("  installation, beyond the curve (rate °/s: lever-arm peak velocity m/s, "
                         "asym-SF heading drift °/h, ship-heading bias while turning ″):")
            for e in doc["installation_effects"]:
                lines.append(f"  {e['rate_dps']:9.4g} {e['lever_arm_peak_velocity_mps']:10.4g} "
                             f"{e['asym_sf_heading_drift_dph']:10.4g} {e['ship_heading_bias_moving_arcsec']:10.4g}")
    else:
        lines.append(f"{doc['imu']} at {doc['lat_deg']:g}° — simulation, {doc['scheme']}, dwell {doc['dwell_s']:g} s, "
                     f"accel {'instantaneous' if doc['accel_dps2'] is None else str(doc['accel_dps2']) + ' °/s²'}, "
                     f"{doc['duration_s'] / 3600:g} h")
        lines.append(f"  optimal rate      {doc['optimal_rate_dps']:.4g} °/s (parabola: {doc['optimal_rate_refined_dps']:.4g} °/s)")
        lines.append(f"  max position error there {doc['optimal_max_position_error_nmi']:.4g} nmi")
        lines.append(f"  {'rate °/s':>9} {'max err nmi':>12} {'final nmi':>10} {'max |dV_h| m/s':>15}")
        for p in doc["curve"]:
            lines.append(f"  {p['rate_dps']:9.4g} {p['max_position_error_nmi']:12.4g} {p['final_position_error_nmi']:10.4g} "
                         f"{p['amplitude_mps']:15.4g}")
        lines.append(f"  {doc['timing_s']['runs']} runs in {doc['timing_s']['wall']:.1f} s on {doc['timing_s']['workers']} workers")
    return "\n".join(lines)


def cmd_design(args) -> int:
    if args.plot and not str(args.plot).lower().endswith(".png"):
        raise ValueError(f"plot: {args.plot!r} must end in .png")
    progress = jobs.terminal_progress("design") if args.method == "simulation" else None
    doc = run_design(args.imu, args.lat, args.rates, args.method, args.scheme, args.dwell, args.accel,
                     args.duration, args.imu_rate, args.workers, progress, optimize=args.optimize,
                     rate_range=args.rate_range, accel_range=args.accel_range, dwell_range=args.dwell_range,
                     grid=args.grid, budget=args.budget, seed=args.seed, scheduler=args.scheduler)
    note = _plot(doc, args.plot) if args.plot else None
    if note:
        doc["plot"] = note
    if args.json:
        print(dumps(doc))
    else:
        print(format_text(doc))
        if note:
            print(note)
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("design", help="optimal rotation rate for an IMU spec (analytic or simulation)")
    p.add_argument("--imu", required=True, help="preset (paper-group1..3, harbin-fog) or TOML path")
    p.add_argument("--lat", default=str(HARBIN_LAT_DEG), help=f"latitude, ° (default {HARBIN_LAT_DEG:g}, Harbin)")
    p.add_argument("--rates", help="LO:HI:N log-spaced, or a list; default 0.005:100:500 (analytic), "
                                   "7.2,21.6,45,64.8 (simulation)")
    p.add_argument("--method", default="analytic", help="analytic (default) or simulation")
    p.add_argument("--scheme", default="eight-sequence", help="simulation scheme: eight-sequence, back-and-forth, continuous")
    p.add_argument("--dwell", default="45", help="dwell per position, s (default 45)")
    p.add_argument("--accel", default=None, help="table angular acceleration, °/s² (default instantaneous)")
    p.add_argument("--duration", default="72h", help="analytic window / simulated time, e.g. 72h (default)")
    p.add_argument("--imu-rate", default="200", help="simulation IMU sample rate, Hz (default 200)")
    p.add_argument("--workers", type=int, default=DEFAULT_WORKERS, help="simulation processes (default 2)")
    p.add_argument("--optimize", metavar="rate,accel,dwell",
                   help="simulation: minimise the max position error jointly over these (coarse grid + Nelder-Mead)")
    p.add_argument("--rate-range", metavar="LO:HI", help="rate bounds, °/s (default 1:100; usable 0.005-100)")
    p.add_argument("--accel-range", metavar="LO:HI", help="acceleration bounds, °/s² (default 1:200, the table's limit)")
    p.add_argument("--dwell-range", metavar="LO:HI", help="dwell bounds, s (default 5:300)")
    p.add_argument("--grid", default=str(DEFAULT_GRID), help="coarse grid points per optimised parameter (default 3)")
    p.add_argument("--budget", default=str(DEFAULT_BUDGET), help="refinement runs after the grid (default 12)")
    p.add_argument("--seed", default="0", help="simulation seed (sensor noise, default 0)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run the simulations on this Dask scheduler")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="amplitude (or error) versus rate, if matplotlib is installed")
    p.set_defaults(func=cmd_design)
