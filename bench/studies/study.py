"""`bench study`: the paper's tables regenerated, and a Monte Carlo of the rate choice.

* ``bench study paper``: Table 4 (analytic optimal rates, nav.rate_design), Tables 5-7
  (72 h maximum position error of Groups 1-3 at 7.2/21.6/45/64.8 °/s, fast-path
  simulation) and Table 11 (harbin-fog at 2/7/20 °/s with 0.1/0.7/5.6 °/s²), each with
  the paper's value beside ours and the difference; also every simulated case with the
  vertical gyro bias set to zero, so the reader sees which source makes the gap.
  Written to DIR as study.md + study.json (+ PNG plots: the paper's Figs. 3-7 equivalents,
  amplitude vs rate per source and total, if matplotlib is importable).
* ``bench study montecarlo``: sensor errors drawn from a spec as 1σ per axis, N runs per
  rate, the envelope (median, 95 %) of the maximum position error per rate. Run i uses
  ``SeedSequence([seed, i])`` for its draws and its noise at every rate (common random
  numbers), so a seed gives the same result anywhere.

Runs go to a local process pool (concurrent.futures) by default, or to a Dask cluster
(dask.distributed) with ``--scheduler tcp://HOST:PORT``; both call the same pure job
function on the same inputs, so their results agree bit for bit.

Bad input raises ValueError with one line naming the field.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from bench import checks
from bench.strict_json import dumps
from bench.studies.design import parse_rates
from bench.studies.jobs import DEFAULT_WORKERS, check_scheduler, execute, job_scheme, make_job, terminal_progress
from nav.paper import HARBIN_LAT_DEG, HARBIN_LON_DEG, PAPER_RATES_DPS

PAPER_TABLE4 = {"paper-group1": 21.6, "paper-group2": 64.8, "paper-group3": 7.2}
PAPER_SIM_TABLES = {  # table number, IMU, nmi/72 h at PAPER_RATES_DPS
    5: ("paper-group1", (1.2, 0.6, 1.5, 1.3)),
    6: ("paper-group2", (5.0, 0.9, 1.0, 0.6)),
    7: ("paper-group3", (2.5, 3.0, 5.0, 4.2)),
}
PAPER_TABLE11 = ((2.0, 0.1, 14.7), (7.0, 0.7, 6.4), (20.0, 5.6, 19.6))  # rate °/s, accel °/s², nmi/72 h
PAPER_EXPERIMENT_OPTIMUM_DPS = 7.0  # paper §5.1
PAPER_DWELL_S = 45.0
PRIMARY_SCHEME = "back-and-forth"  # the paper's Fig. 8: back and forth through four orthogonal positions
OTHER_SCHEME = "eight-sequence"
DEFAULT_IMU_RATE_HZ = 100.0
LAT_DEG = HARBIN_LAT_DEG
MAX_MC_RUNS = 100_000
SCHEMES = ("back-and-forth", "eight-sequence", "continuous")




def _no_z_bias(imu):
    b = np.array(imu.gyro_bias, dtype=float)
    b[2] = 0.0
    return imu.replace(gyro_bias=b, name=imu.name + " (gyro z bias 0)")


def _job(imu, scheme, rate, accel, duration_s, imu_rate_hz, seed=0, dwell=PAPER_DWELL_S, lat=LAT_DEG) -> dict:
    return make_job(imu, scheme, rate, accel, duration_s, imu_rate_hz, seed, dwell, lat)


def _imu_rate(value) -> float:
    from sim_backends.fast_path import IMU_RATE_MAX_HZ, IMU_RATE_MIN_HZ

    return checks.number(value, "imu-rate", text=True, minimum=IMU_RATE_MIN_HZ, maximum=IMU_RATE_MAX_HZ, unit=" Hz")


# --------------------------------------------------------------------------- study: paper
def _analytic(window_s: float) -> tuple[list[dict], dict]:
    """Table 4 + the curves for the Figs. 3-7 equivalents (groups 1-3 and harbin-fog)."""
    from nav import rate_design as rd
    from nav.imu_spec import load_imu_spec

    lat = math.radians(LAT_DEG)
    grid = np.geomspace(rd.RATE_MIN_DPS, rd.RATE_MAX_DPS, 500)
    rows, curves = [], {}
    for name in (*PAPER_TABLE4, "harbin-fog"):
        imu = load_imu_spec(name)
        curve = rd.amplitude_curve(imu, grid, lat, window_s)
        opt = rd.optimal_rate(imu, lat, window_s, curve=curve)
        curve_nz = rd.amplitude_curve(imu, grid, lat, window_s, exclude=("gyro_bias_z",))
        opt_nz = rd.optimal_rate(imu, lat, window_s, curve=curve_nz, exclude=("gyro_bias_z",))
        paper = PAPER_TABLE4.get(name, PAPER_EXPERIMENT_OPTIMUM_DPS)
        at_paper = rd.amplitude_curve(imu, [paper], lat, window_s)
        rows.append({
            "imu": name,
            "source": "paper Table 4" if name in PAPER_TABLE4 else "paper §5.1 (experiment IMU)",
            "paper_optimal_rate_dps": paper,
            "ours_optimal_rate_dps": opt.rate_dps,
            "difference_dps": opt.rate_dps - paper,
            "ratio_ours_to_paper": opt.rate_dps / paper,
            "ours_amplitude_mps": opt.amplitude_mps,
            "ours_amplitude_at_paper_rate_mps": float(at_paper.total[0]),
            "ours_by_source_at_paper_rate_mps": {k: float(v[0]) for k, v in at_paper.by_source.items()},
            "optimum_at_grid_bound": bool(opt.rate_dps <= rd.RATE_MIN_DPS * 1.000001
                                          or opt.rate_dps >= rd.RATE_MAX_DPS * 0.999999),
            "no_z_bias_optimal_rate_dps": opt_nz.rate_dps,
            "no_z_bias_amplitude_mps": opt_nz.amplitude_mps,
        })
        curves[name] = {"rates_dps": grid.tolist(), "total": curve.total.tolist(),
                        "total_no_z_bias": curve_nz.total.tolist(),
                        "by_source": {k: v.tolist() for k, v in curve.by_source.items()},
                        "optimal_rate_dps": opt.rate_dps, "paper_rate_dps": paper}
    return rows, curves


def _plots(curves: dict, out_dir: Path) -> list[str]:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return ["plots: matplotlib is not importable; no PNG written"]
    figs = [("fig3_gyro_bias.png", "gyro_bias", "gyro constant bias (Fig. 3)"),
            ("fig4_accel_bias.png", "accel_bias", "accelerometer constant bias (Fig. 4)"),
            ("fig5_gyro_scale_factor.png", "gyro_scale_factor", "gyro scale factor (Fig. 5)"),
            ("fig6_gyro_installation.png", "gyro_installation", "gyro installation error (Fig. 6)"),
            ("fig7_total.png", None, "total, eq. 38 (Fig. 7)")]
    written = []
    for fname, src, title in figs:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for name, c in curves.items():
            y = np.maximum(np.array(c["total"] if src is None else c["by_source"][src]), 1e-12)
            (line,) = ax.loglog(c["rates_dps"], y, label=name)
            if src is None:
                ax.loglog(c["rates_dps"], np.maximum(c["total_no_z_bias"], 1e-12), ls="--", color=line.get_color(),
                          lw=0.9, label=f"{name}, gyro z bias 0")
                ax.axvline(c["optimal_rate_dps"], color=line.get_color(), ls=":", lw=0.9)
        ax.set_xlabel("rotation rate ω_r, °/s")
        ax.set_ylabel("velocity-error amplitude (peak |δV_h|, 72 h), m/s")
        ax.set_title(f"amplitude vs rate — {title}; continuous rotation, {LAT_DEG:g}° N")
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=110)
        plt.close(fig)
        written.append(fname)
    for name, c in curves.items():
        fig, ax = plt.subplots(figsize=(7, 4.5))
        ax.loglog(c["rates_dps"], c["total"], "k-", lw=2, label="total")
        ax.loglog(c["rates_dps"], c["total_no_z_bias"], "k--", lw=1, label="total, gyro z bias 0")
        for src, y in c["by_source"].items():
            ax.loglog(c["rates_dps"], np.maximum(y, 1e-12), label=src)
        ax.axvline(c["optimal_rate_dps"], color="r", ls=":", label=f"ours {c['optimal_rate_dps']:.3g} °/s")
        ax.axvline(c["paper_rate_dps"], color="b", ls=":", label=f"paper {c['paper_rate_dps']:g} °/s")
        ax.set_xlabel("rotation rate ω_r, °/s")
        ax.set_ylabel("velocity-error amplitude, m/s")
        ax.set_title(f"{name}: amplitude per source and total")
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fname = f"curve_{name}.png"
        fig.savefig(out_dir / fname, dpi=110)
        plt.close(fig)
        written.append(fname)
    return written


def run_paper(out_dir="study-paper", imu_rate=DEFAULT_IMU_RATE_HZ, duration="72h", workers=DEFAULT_WORKERS,
              scheduler=None, rates=None, plots=True, progress=None) -> dict:
    from nav.imu_spec import load_imu_spec

    imu_rate = _imu_rate(imu_rate)
    duration_s = checks.duration_s(duration, "duration")
    workers = checks.integer(workers, "workers", text=True, minimum=1)
    scheduler = check_scheduler(scheduler)
    sim_rates = tuple(float(r) for r in parse_rates(rates, 0.005, 100.0, max_n=16)) if rates else PAPER_RATES_DPS
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output: {out_dir} exists and is not a directory")
    t_start = time.perf_counter()

    t0 = time.perf_counter()
    table4, curves = _analytic(72 * 3600.0)
    t_analytic = time.perf_counter() - t0

    # --- the simulation jobs: (key, job)
    keyed: list[tuple[tuple, dict]] = []
    for table, (name, _) in PAPER_SIM_TABLES.items():
        imu = load_imu_spec(name)
        for variant, spec in (("full", imu), ("no_z_bias", _no_z_bias(imu))):
            for scheme in (PRIMARY_SCHEME, OTHER_SCHEME):
                for r in sim_rates:
                    keyed.append(((table, variant, scheme, r), _job(spec, scheme, r, None, duration_s, imu_rate)))
    fog = load_imu_spec("harbin-fog")
    for variant, spec in (("full", fog), ("no_z_bias", _no_z_bias(fog))):
        for scheme in (PRIMARY_SCHEME, OTHER_SCHEME):
            for r, a, _ in PAPER_TABLE11:
                keyed.append(((11, variant, scheme, r), _job(spec, scheme, r, a, duration_s, imu_rate)))
    check_rate = 200.0 if imu_rate != 200.0 else 100.0
    check_case = ("paper-group1", PRIMARY_SCHEME, 21.6 if 21.6 in sim_rates else sim_rates[0])
    keyed.append((("imu_rate_check",), _job(load_imu_spec(check_case[0]), check_case[1], check_case[2], None,
                                             duration_s, check_rate)))
    from sim_backends.fast_path import check_rates
    for _, j in keyed:  # validate every configuration before starting any run
        check_rates(job_scheme(j), j["imu"], j["imu_rate_hz"])
    results, timing = execute([j for _, j in keyed], workers, scheduler, progress)
    res = {k: r for (k, _), r in zip(keyed, results)}

    def nmi(key):
        return res[key]["max_position_error_nmi"]

    tables = []
    for table, (name, paper_vals) in PAPER_SIM_TABLES.items():
        rows = []
        paper_by_rate = dict(zip(PAPER_RATES_DPS, paper_vals))
        for r in sim_rates:
            p = paper_by_rate.get(r)
            ours = nmi((table, "full", PRIMARY_SCHEME, r))
            rows.append({
                "rate_dps": r, "paper_nmi": p, "ours_nmi": ours,
                "difference_nmi": None if p is None else ours - p,
                "ours_final_nmi": res[(table, "full", PRIMARY_SCHEME, r)]["final_position_error_nmi"],
                "ours_eight_sequence_nmi": nmi((table, "full", OTHER_SCHEME, r)),
                "no_z_bias_nmi": nmi((table, "no_z_bias", PRIMARY_SCHEME, r)),
                "no_z_bias_difference_nmi": None if p is None else nmi((table, "no_z_bias", PRIMARY_SCHEME, r)) - p,
                "no_z_bias_eight_sequence_nmi": nmi((table, "no_z_bias", OTHER_SCHEME, r)),
            })
        best = min(rows, key=lambda x: x["ours_nmi"])["rate_dps"]
        best_nz = min(rows, key=lambda x: x["no_z_bias_nmi"])["rate_dps"]
        tables.append({"table": table, "imu": name, "rows": rows, "paper_best_rate_dps": PAPER_TABLE4[name],
                       "ours_best_rate_dps": best, "no_z_bias_best_rate_dps": best_nz})
    t11 = []
    for r, a, p in PAPER_TABLE11:
        ours = nmi((11, "full", PRIMARY_SCHEME, r))
        t11.append({"rate_dps": r, "accel_dps2": a, "paper_nmi": p, "ours_nmi": ours, "difference_nmi": ours - p,
                    "ours_final_nmi": res[(11, "full", PRIMARY_SCHEME, r)]["final_position_error_nmi"],
                    "ours_eight_sequence_nmi": nmi((11, "full", OTHER_SCHEME, r)),
                    "no_z_bias_nmi": nmi((11, "no_z_bias", PRIMARY_SCHEME, r)),
                    "no_z_bias_difference_nmi": nmi((11, "no_z_bias", PRIMARY_SCHEME, r)) - p,
                    "no_z_bias_eight_sequence_nmi": nmi((11, "no_z_bias", OTHER_SCHEME, r))})
    base_key = (5, "full", check_case[1], check_case[2])
    a_nmi, b_nmi = nmi(base_key), nmi(("imu_rate_check",))
    rate_check = {"imu": check_case[0], "scheme": check_case[1], "rate_dps": check_case[2],
                  f"nmi_at_{imu_rate:g}_hz": a_nmi, f"nmi_at_{check_rate:g}_hz": b_nmi,
                  "imu_rates_hz": [imu_rate, check_rate], "difference_nmi": b_nmi - a_nmi,
                  "relative_difference": (b_nmi - a_nmi) / a_nmi if a_nmi else None}

    doc = {
        "study": "paper",
        "config": {
            "lat_deg": LAT_DEG, "duration_s": duration_s, "imu_rate_hz": imu_rate, "dwell_s": PAPER_DWELL_S,
            "primary_scheme": PRIMARY_SCHEME, "also_shown": OTHER_SCHEME,
            "tables_5_7_accel": "instantaneous rate steps",
            "table_11_accel_dps2": [a for _, a, _ in PAPER_TABLE11],
            "seed": 0, "initial_state": "true (perfect alignment), free inertial, vertical channel held",
            "base": f"stationary at {HARBIN_LAT_DEG:g}° N, {HARBIN_LON_DEG:g}° E, heading 0",
            "units": "paper scale factor 1e-6 (°/h)^-1 read as 1 ppm; installation 1e-9 °/h read as 1e-9 rad; "
                     "accel bias m/s² -> µg with g0 = 9.80665 (nav/imu_presets, docs/physics.md)",
            "analytic_model": "nav.rate_design: 6-state linear model with Coriolis, continuous rotation, "
                              "peak |dV_h| over 72 h, 500-point log grid 0.005-100 °/s + bounded Brent",
            "error_metric": "maximum horizontal position error over the run, nmi (1852 m)",
        },
        "table4": table4,
        "tables_5_7": tables,
        "table11": t11,
        "imu_rate_check": rate_check,
        "timing_s": {"analytic": round(t_analytic, 2), "simulation": timing,
                     "total": round(time.perf_counter() - t_start, 2)},
    }
    out.mkdir(parents=True, exist_ok=True)
    doc["plots"] = _plots(curves, out) if plots else ["plots: disabled"]
    doc["timing_s"]["total"] = round(time.perf_counter() - t_start, 2)
    (out / "study.json").write_text(dumps({**doc, "curves": curves}, indent=1))
    (out / "study.md").write_text(paper_markdown(doc))
    doc["files"] = [str(out / "study.md"), str(out / "study.json")] + [str(out / p) for p in doc["plots"]
                                                                        if p.endswith(".png")]
    return doc


def _f(x, fmt="{:.2f}") -> str:
    return "—" if x is None else fmt.format(x)


def _sd(x) -> str:
    return "—" if x is None else f"{x:+.2f}"


def paper_markdown(doc: dict) -> str:
    c = doc["config"]
    hz, h = c["imu_rate_hz"], c["duration_s"] / 3600.0
    L = ["# The paper's tables, regenerated (`bench study paper`)", "",
         f"Stationary base at {c['lat_deg']}° N, heading 0, true initial state, free inertial (vertical held), "
         f"{h:g} h, IMU {hz:g} Hz, dwell {c['dwell_s']:g} s, seed 0. Error = maximum horizontal position error "
         f"over the run (nmi). Scheme: **{c['primary_scheme']}** (the paper's Fig. 8, \"back and forth through "
         f"four orthogonal positions\": +90° ×3, −90° ×3); {c['also_shown']} shown beside it. "
         f"Units as read: {c['units']}.", "",
         "## Table 4 — optimal rotating rate (analytic, nav.rate_design)", "",
         "| IMU | paper °/s | ours °/s | difference °/s | ours/paper | amplitude at ours, m/s | at paper's rate, m/s "
         "| ours, gyro z bias 0 °/s |",
         "|---|---|---|---|---|---|---|---|"]
    for r in doc["table4"]:
        flag = " (grid bound)" if r["optimum_at_grid_bound"] else ""
        L.append(f"| {r['imu']} | {r['paper_optimal_rate_dps']:g} ({r['source']}) | {r['ours_optimal_rate_dps']:.4g}{flag} "
                 f"| {r['difference_dps']:+.4g} | {r['ratio_ours_to_paper']:.3g} | {r['ours_amplitude_mps']:.3g} "
                 f"| {r['ours_amplitude_at_paper_rate_mps']:.3g} | {r['no_z_bias_optimal_rate_dps']:.4g} |")
    L += ["", f"Model: {c['analytic_model']}. The continuous-rotation model keeps K_z·ω_r (a vertical drift growing "
          "with the rate), which sets the optimum; see docs/rate_design.md.", ""]
    for t in doc["tables_5_7"]:
        L += [f"## Table {t['table']} — position error, {t['imu']} (nmi/{h:g} h; instantaneous rate steps)", "",
              f"| rate °/s | paper | ours ({c['primary_scheme']}) | difference | ours ({c['also_shown']}) "
              f"| ours, gyro z bias 0 | difference | {c['also_shown']}, z bias 0 |",
              "|---|---|---|---|---|---|---|---|"]
        for r in t["rows"]:
            L.append(f"| {r['rate_dps']:g} | {_f(r['paper_nmi'], '{:g}')} | {r['ours_nmi']:.2f} | {_sd(r['difference_nmi'])} "
                     f"| {r['ours_eight_sequence_nmi']:.2f} | {r['no_z_bias_nmi']:.3f} | {_sd(r['no_z_bias_difference_nmi'])} "
                     f"| {r['no_z_bias_eight_sequence_nmi']:.3f} |")
        L += ["", f"Best rate: paper {t['paper_best_rate_dps']:g} °/s; ours {t['ours_best_rate_dps']:g} °/s; "
                  f"ours with gyro z bias 0 {t['no_z_bias_best_rate_dps']:g} °/s.", ""]
    L += [f"## Table 11 — experiment IMU (harbin-fog preset, simulated; nmi/{h:g} h)", "",
          f"| rate °/s | accel °/s² | paper (river trial) | ours ({c['primary_scheme']}) | difference "
          f"| ours ({c['also_shown']}) | ours, gyro z bias 0 | difference | {c['also_shown']}, z bias 0 |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in doc["table11"]:
        L.append(f"| {r['rate_dps']:g} | {r['accel_dps2']:g} | {r['paper_nmi']:g} | {r['ours_nmi']:.2f} "
                 f"| {_sd(r['difference_nmi'])} | {r['ours_eight_sequence_nmi']:.2f} | {r['no_z_bias_nmi']:.3f} "
                 f"| {_sd(r['no_z_bias_difference_nmi'])} | {r['no_z_bias_eight_sequence_nmi']:.3f} |")
    rc = doc["imu_rate_check"]
    a, b = rc["imu_rates_hz"]
    L += ["", "## IMU rate check", "",
          f"{rc['imu']}, {rc['scheme']}, {rc['rate_dps']:g} °/s: {rc[f'nmi_at_{a:g}_hz']:.6f} nmi at {a:g} Hz, "
          f"{rc[f'nmi_at_{b:g}_hz']:.6f} nmi at {b:g} Hz (difference {rc['difference_nmi']:+.2e} nmi).", "",
          "## Plots", ""]
    L += [f"* {p}" for p in doc["plots"]]
    tm = doc["timing_s"]
    L += ["", "## Timing", "",
          f"Analytic {tm['analytic']:.1f} s; {tm['simulation']['runs']} simulation runs in {tm['simulation']['wall_s']:.1f} s "
          f"on {tm['simulation']['workers']} workers ({tm['simulation']['engine']}); total {tm['total']:.1f} s.", "",
          "Reasons for the differences: docs/study.md.", ""]
    return "\n".join(L)


# --------------------------------------------------------------------------- study: montecarlo
_DRAWN = ("gyro_bias", "gyro_scale_factor", "gyro_scale_factor_asym", "gyro_installation",
          "accel_bias", "accel_scale_factor", "accel_misalignment")


def draw_errors(spec, seed: int, i: int):
    """Run i's sensor: every deterministic error of the spec drawn as N(0, σ = |spec value|) per axis/element.

    Returns (ImuErrors, simulation noise seed). The stochastic terms (ARW, VRW, bias
    instability, quantization) keep their spec values; their noise stream is seeded from
    the same SeedSequence([seed, i]).
    """
    ss = np.random.SeedSequence([int(seed), int(i)])
    draw_ss, noise_ss = ss.spawn(2)
    rng = np.random.Generator(np.random.PCG64(draw_ss))
    changes = {}
    for name in _DRAWN:
        sigma = np.abs(np.asarray(getattr(spec, name), dtype=float))
        changes[name] = sigma * rng.standard_normal(sigma.shape)  # always drawn: the stream never shifts
    changes["name"] = f"{spec.name}#mc{i}"
    return spec.replace(**changes), int(noise_ss.generate_state(1, dtype=np.uint32)[0])


def run_montecarlo(imu: str, runs, rates="21.6", duration="72h", seed=0, workers=DEFAULT_WORKERS, scheduler=None,
                   scheme=PRIMARY_SCHEME, dwell=PAPER_DWELL_S, accel=None, imu_rate=DEFAULT_IMU_RATE_HZ,
                   lat=LAT_DEG, progress=None) -> dict:
    from nav.imu_spec import load_imu_spec
    from sim_backends.fast_path import check_rates

    runs = checks.integer(runs, "runs", text=True, minimum=1)
    if runs > MAX_MC_RUNS:
        raise ValueError(f"runs: at most {MAX_MC_RUNS}, got {runs}")
    seed = checks.integer(seed, "seed", text=True, minimum=0)
    workers = checks.integer(workers, "workers", text=True, minimum=1)
    scheduler = check_scheduler(scheduler)
    if scheme not in SCHEMES:
        raise ValueError(f"scheme: expected one of {', '.join(SCHEMES)}, got {scheme!r}")
    dwell = checks.number(dwell, "dwell", text=True, positive=True)
    accel = None if accel is None else checks.number(accel, "accel", text=True, positive=True)
    lat = checks.number(lat, "lat", text=True)
    if not -89.0 <= lat <= 89.0:
        raise ValueError(f"lat: must be within ±89°, got {lat:g}")
    imu_rate = _imu_rate(imu_rate)
    duration_s = checks.duration_s(duration, "duration")
    spec = load_imu_spec(imu)
    rate_list = [float(r) for r in parse_rates(rates, 0.005, min(200.0, math.degrees(spec.gyro_range)), max_n=64)]
    draws = [draw_errors(spec, seed, i) for i in range(runs)]
    jobs = [_job(d, scheme, r, accel, duration_s, imu_rate, s, dwell, lat) for r in rate_list for d, s in draws]
    for j in jobs[::runs]:
        check_rates(job_scheme(j), j["imu"], j["imu_rate_hz"])
    results, timing = execute(jobs, workers, scheduler, progress)
    envelope, per_run = [], []
    for k, r in enumerate(rate_list):
        chunk = results[k * runs : (k + 1) * runs]
        e = np.array([c["max_position_error_nmi"] for c in chunk])
        envelope.append({"rate_dps": r, "median_nmi": float(np.median(e)), "p95_nmi": float(np.percentile(e, 95)),
                         "mean_nmi": float(e.mean()), "min_nmi": float(e.min()), "max_nmi": float(e.max())})
        per_run.append({"rate_dps": r, "max_position_error_nmi": e.tolist(),
                        "final_position_error_nmi": [c["final_position_error_nmi"] for c in chunk]})
    core_min = timing["run_seconds_sum"] / 60.0
    return {
        "study": "montecarlo",
        "imu": spec.name, "runs": runs, "seed": seed, "rates_dps": rate_list, "scheme": scheme, "dwell_s": dwell,
        "accel_dps2": accel, "duration_s": duration_s, "imu_rate_hz": imu_rate, "lat_deg": lat,
        "draws": "every gyro/accel bias, scale factor (symmetric and asymmetric), installation and misalignment "
                 "entry drawn as N(0, |spec value|) per axis (the spec read as 1σ); run i uses "
                 "SeedSequence([seed, i]) for its draws and its noise stream, the same at every rate",
        "envelope": envelope,
        "per_run": per_run,
        "timing_s": {**timing, "runs_per_core_minute": round(len(jobs) / core_min, 3) if core_min > 0 else None},
    }


def montecarlo_text(doc: dict) -> str:
    h = doc["duration_s"] / 3600.0
    L = [f"Monte Carlo: {doc['imu']}, {doc['runs']} runs per rate, seed {doc['seed']}, {doc['scheme']}, "
         f"{h:g} h, {doc['imu_rate_hz']:g} Hz — max position error, nmi",
         f"  {'rate °/s':>9} {'median':>9} {'95 %':>9} {'min':>9} {'max':>9}"]
    for e in doc["envelope"]:
        L.append(f"  {e['rate_dps']:9.4g} {e['median_nmi']:9.3f} {e['p95_nmi']:9.3f} {e['min_nmi']:9.3f} {e['max_nmi']:9.3f}")
    t = doc["timing_s"]
    L.append(f"  {t['runs']} runs in {t['wall_s']:.1f} s on {t['workers']} workers ({t['engine']}); "
             f"{t['runs_per_core_minute']} runs per core-minute")
    return "\n".join(L)


# --------------------------------------------------------------------------- commands
def cmd_paper(args) -> int:
    doc = run_paper(args.output, args.imu_rate, args.duration, args.workers, args.scheduler, args.rates,
                    progress=terminal_progress("study paper"))
    if args.json:
        print(dumps(doc))
    else:
        print((Path(args.output) / "study.md").read_text())
        print("wrote " + ", ".join(doc["files"]))
    return 0


def cmd_montecarlo(args) -> int:
    doc = run_montecarlo(args.imu, args.runs, args.rates, args.duration, args.seed, args.workers, args.scheduler,
                         args.scheme, args.dwell, args.accel, args.imu_rate, args.lat, progress=terminal_progress("study montecarlo"))
    if args.output:
        out = Path(args.output)
        if out.exists() and not out.is_dir():
            raise ValueError(f"output: {args.output} exists and is not a directory")
        out.mkdir(parents=True, exist_ok=True)
        (out / "montecarlo.json").write_text(dumps(doc, indent=1))
        (out / "montecarlo.md").write_text("```\n" + montecarlo_text(doc) + "\n```\n")
    print(dumps(doc) if args.json else montecarlo_text(doc))
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("study", help="the paper's tables regenerated; Monte Carlo of the rate choice")
    sub = p.add_subparsers(dest="study", required=True)
    common = dict(workers=("--workers", dict(default=str(DEFAULT_WORKERS), help="local processes (default 2)")),
                  scheduler=("--scheduler", dict(default=None, metavar="tcp://HOST:PORT",
                                                 help="run on this Dask scheduler instead of the local pool")))

    pp = sub.add_parser("paper", help="Tables 4, 5-7 and 11 of the paper, ours beside the paper's")
    pp.add_argument("--json", action="store_true", help="print one JSON object")
    pp.add_argument("-o", "--output", default="study-paper", metavar="DIR", help="output directory (default study-paper)")
    pp.add_argument("--imu-rate", default=str(DEFAULT_IMU_RATE_HZ), help="IMU sample rate, Hz (default 100)")
    pp.add_argument("--duration", default="72h", help="simulated time per run (default 72h)")
    pp.add_argument("--rates", default=None, help="Tables 5-7 rates, a list (default 7.2,21.6,45,64.8)")
    for flag, kw in common.values():
        pp.add_argument(flag, **kw)
    pp.set_defaults(func=cmd_paper)

    mc = sub.add_parser("montecarlo", help="sensor errors drawn from a spec as 1σ, N runs per rate")
    mc.add_argument("--imu", required=True, help="preset or TOML path (values read as 1σ)")
    mc.add_argument("--runs", required=True, help="runs per rate")
    mc.add_argument("--rates", default="21.6", help="list of rates, °/s, or LO:HI:N (default 21.6)")
    mc.add_argument("--duration", default="72h", help="simulated time per run (default 72h)")
    mc.add_argument("--seed", default="0", help="master seed (default 0)")
    mc.add_argument("--scheme", default=PRIMARY_SCHEME, help="back-and-forth (default), eight-sequence, continuous")
    mc.add_argument("--dwell", default=str(PAPER_DWELL_S), help="dwell per position, s (default 45)")
    mc.add_argument("--accel", default=None, help="table acceleration, °/s² (default instantaneous)")
    mc.add_argument("--imu-rate", default=str(DEFAULT_IMU_RATE_HZ), help="IMU sample rate, Hz (default 100)")
    mc.add_argument("--lat", default=str(LAT_DEG), help=f"latitude, ° (default {LAT_DEG:g})")
    mc.add_argument("--json", action="store_true", help="print one JSON object")
    mc.add_argument("-o", "--output", default=None, metavar="DIR", help="also write montecarlo.json/.md here")
    for flag, kw in common.values():
        mc.add_argument(flag, **kw)
    mc.set_defaults(func=cmd_montecarlo)
