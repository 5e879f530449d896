"""`bench design`: choose the rotation rate of the single-axis RSINS for an IMU spec.

* ``--method analytic`` (default): the paper's Section 3 method, nav.rate_design — the
  velocity-error amplitude of the linear 6-state model versus the rate, minimised by
  a coarse log grid and bounded Brent over 0.005-100 °/s.
* ``--method simulation``: the fast-path nonlinear simulation (sim_backends.simulation)
  over the rate grid for the given scheme, dwell and acceleration, in a process pool;
  the rate with the smallest maximum horizontal position error wins (refined by a
  parabola in log-rate through the best grid point and its neighbours).

Bad input raises ValueError naming the field (bench.cli prints it as one line).
"""
from __future__ import annotations

import json
import math
import time

import numpy as np

from bench.units import UnitError, parse_duration_s

PAPER_RATES_DPS = (7.2, 21.6, 45.0, 64.8)
ANALYTIC_DEFAULT_RATES = "0.005:100:500"
SIMULATION_DEFAULT_RATES = "7.2,21.6,45,64.8"
SCHEMES = ("eight-sequence", "back-and-forth", "continuous")
MAX_SIM_RATES = 64
DEFAULT_WORKERS = 2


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


def _number(name: str, value, positive: bool = False) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    if positive and not v > 0:
        raise ValueError(f"{name}: must be > 0, got {v:g}")
    return v


def _duration_s(value) -> float:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if not (value > 0 and math.isfinite(value)):
            raise ValueError(f"duration: must be > 0, got {value!r}")
        return float(value)
    try:
        return parse_duration_s(value)
    except UnitError as exc:
        raise ValueError(f"duration: {exc}") from None


# --------------------------------------------------------------------------- analytic
def design_analytic(imu, lat_deg: float, rates_dps: np.ndarray, window_s: float) -> dict:
    from nav import rate_design as rd

    lat = math.radians(lat_deg)
    t0 = time.perf_counter()
    rd._lambdified(True)  # the symbolic derivation, once per process
    t_derive = time.perf_counter() - t0
    t1 = time.perf_counter()
    curve = rd.amplitude_curve(imu, rates_dps, lat, window_s)
    t_curve = time.perf_counter() - t1
    lo, hi = float(rates_dps.min()), float(rates_dps.max())
    opt = rd.optimal_rate(imu, lat, window_s, lo, hi, curve=curve)
    report_rates = [opt.rate_dps, *PAPER_RATES_DPS]
    detail = rd.amplitude_curve(imu, report_rates, lat, window_s, terms=True)
    points = []
    for i, r in enumerate(report_rates):
        points.append({
            "rate_dps": float(r),
            "amplitude_mps": float(detail.total[i]),
            "omega_r_component_mps": float(detail.omega_r_total[i]),
            "by_source": {k: float(v[i]) for k, v in detail.by_source.items()},
            "by_term": {k: float(v[i]) for k, v in detail.by_term.items() if np.any(v)},
        })
    at_bound = opt.rate_dps <= lo * (1 + 1e-6) or opt.rate_dps >= hi * (1 - 1e-6)
    return {
        "method": "analytic",
        "imu": imu.name,
        "lat_deg": lat_deg,
        "window_s": window_s,
        "model": "paper eq. 11 6-state linear model with Coriolis, constant rotation at w_r about up "
                 "(continuous; reversing schemes cancel the K_z w_r term, see docs/rate_design.md)",
        "amplitude_definition": rd.AMPLITUDE_DEFINITION,
        "optimal_rate_dps": opt.rate_dps,
        "optimal_amplitude_mps": opt.amplitude_mps,
        "optimum_at_grid_bound": bool(at_bound),
        "optimum": points[0],
        "paper_rates": points[1:],
        "curve": [
            {"rate_dps": float(r), "amplitude_mps": float(curve.total[i]),
             "omega_r_component_mps": float(curve.omega_r_total[i]),
             "by_source": {k: float(v[i]) for k, v in curve.by_source.items()}}
            for i, r in enumerate(curve.rates_dps)
        ],
        "timing_s": {"derivation": round(t_derive, 3), "curve": round(t_curve, 3), "rates": len(rates_dps),
                     "minimiser_evaluations": opt.evaluations},
    }


# --------------------------------------------------------------------------- simulation
def _simulate_one(job: tuple) -> dict:
    from sim_backends.motion import RotationScheme
    from sim_backends.simulation import SimulationConfig, simulate

    imu, scheme, rate_dps, accel_dps2, dwell_s, duration_s, lat_deg, imu_rate_hz = job
    accel = math.inf if accel_dps2 is None else math.radians(accel_dps2)
    cfg = SimulationConfig(imu=imu, scheme=RotationScheme(scheme, math.radians(rate_dps), accel, dwell_s),
                           duration_s=duration_s, imu_rate_hz=imu_rate_hz, lat_rad=math.radians(lat_deg),
                           output_rate_hz=min(1.0, imu_rate_hz))
    res = simulate(cfg)
    s = res.summary()
    vh = np.hypot(res.velocity_error_enu_mps[:, 0], res.velocity_error_enu_mps[:, 1])
    return {"rate_dps": rate_dps, "max_position_error_nmi": s["max_position_error_nmi"],
            "final_position_error_nmi": s["final_position_error_nmi"],
            "amplitude_mps": float(vh.max()), "wall_s": s["wall_s"]}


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
    from concurrent.futures import ProcessPoolExecutor

    from sim_backends.motion import RotationScheme
    from sim_backends.simulation import check_rates

    for r in rates_dps:  # validate every configuration before starting any run
        check_rates(RotationScheme(scheme, math.radians(r), math.inf if accel_dps2 is None else math.radians(accel_dps2),
                                   dwell_s), imu, imu_rate_hz)
    jobs = [(imu, scheme, float(r), accel_dps2, dwell_s, duration_s, lat_deg, imu_rate_hz) for r in rates_dps]
    t0 = time.perf_counter()
    results = []
    with ProcessPoolExecutor(max_workers=max(1, min(workers, len(jobs)))) as pool:
        for k, out in enumerate(pool.map(_simulate_one, jobs)):
            results.append(out)
            if progress is not None:
                progress((k + 1) / len(jobs))
    wall = time.perf_counter() - t0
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
        "timing_s": {"wall": round(wall, 3), "runs": len(jobs), "workers": workers},
    }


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


def run_design(imu: str, lat: float = 45.7, rates: str | None = None, method: str = "analytic",
               scheme: str = "eight-sequence", dwell: float = 45.0, accel: float | None = None,
               duration="72h", imu_rate: float = 200.0, workers: int = DEFAULT_WORKERS, progress=None) -> dict:
    """Validate the inputs (ValueError naming the field) and run the chosen method."""
    from sim_backends.imu_errors import load_imu_spec

    if method not in ("analytic", "simulation"):
        raise ValueError(f"method: expected analytic or simulation, got {method!r}")
    if scheme not in SCHEMES:
        raise ValueError(f"scheme: expected one of {', '.join(SCHEMES)}, got {scheme!r}")
    lat = _number("lat", lat)
    if not -89.0 <= lat <= 89.0:
        raise ValueError(f"lat: must be within ±89° (the model has tan L), got {lat:g}")
    dwell = _number("dwell", dwell, positive=True)
    if accel is not None:
        accel = _number("accel", accel, positive=True)
    duration_s = _duration_s(duration)
    imu_rate = _number("imu-rate", imu_rate, positive=True)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected a positive integer, got {workers!r}")
    spec = load_imu_spec(imu)
    hi = min(100.0, math.degrees(spec.gyro_range))
    if method == "analytic":
        grid = parse_rates(rates or ANALYTIC_DEFAULT_RATES, 0.005, hi)
        if grid.size < 3:
            raise ValueError("rates: the analytic method needs at least 3 rates for its coarse grid")
        return design_analytic(spec, lat, np.sort(grid), duration_s)
    grid = parse_rates(rates or SIMULATION_DEFAULT_RATES, 0.005, hi, max_n=MAX_SIM_RATES)
    return design_simulation(spec, lat, np.sort(grid), scheme, dwell, accel, duration_s, imu_rate, workers, progress)


def format_text(doc: dict) -> str:
    lines = []
    if doc["method"] == "analytic":
        h = doc["window_s"] / 3600.0
        lines.append(f"{doc['imu']} at {doc['lat_deg']:g}° — analytic (linear 6-state model, constant rotation, "
                     f"peak |dV_h| over {h:g} h)")
        flag = "  (at the edge of the rate grid)" if doc["optimum_at_grid_bound"] else ""
        lines.append(f"  optimal rate      {doc['optimal_rate_dps']:.4g} °/s{flag}")
        lines.append(f"  amplitude there   {doc['optimal_amplitude_mps']:.4g} m/s")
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
    progress = None
    if args.method == "simulation":
        import sys
        if sys.stderr.isatty():
            def progress(f):
                sys.stderr.write(f"\rdesign: {int(f * 100):3d}%" + ("\n" if f >= 1 else ""))
                sys.stderr.flush()
    doc = run_design(args.imu, args.lat, args.rates, args.method, args.scheme, args.dwell, args.accel,
                     args.duration, args.imu_rate, args.workers, progress)
    note = _plot(doc, args.plot) if args.plot else None
    if note:
        doc["plot"] = note
    if args.json:
        print(json.dumps(doc))
    else:
        print(format_text(doc))
        if note:
            print(note)
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("design", help="optimal rotation rate for an IMU spec (analytic or simulation)")
    p.add_argument("--imu", required=True, help="preset (paper-group1..3, harbin-fog) or TOML path")
    p.add_argument("--lat", default="45.7", help="latitude, ° (default 45.7, Harbin)")
    p.add_argument("--rates", help="LO:HI:N log-spaced, or a list; default 0.005:100:500 (analytic), "
                                   "7.2,21.6,45,64.8 (simulation)")
    p.add_argument("--method", default="analytic", help="analytic (default) or simulation")
    p.add_argument("--scheme", default="eight-sequence", help="simulation scheme: eight-sequence, back-and-forth, continuous")
    p.add_argument("--dwell", default="45", help="dwell per position, s (default 45)")
    p.add_argument("--accel", default=None, help="table angular acceleration, °/s² (default instantaneous)")
    p.add_argument("--duration", default="72h", help="analytic window / simulated time, e.g. 72h (default)")
    p.add_argument("--imu-rate", default="200", help="simulation IMU sample rate, Hz (default 200)")
    p.add_argument("--workers", type=int, default=DEFAULT_WORKERS, help="simulation processes (default 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="amplitude (or error) versus rate, if matplotlib is installed")
    p.set_defaults(func=cmd_design)
