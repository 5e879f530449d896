"""Do nav/allan.py's stated 95 % intervals hold the truth 95 % of the time? And how fast is the kernel?

    python benchmarks/allan_coverage.py                  # 200 seeds, then the 72 h x 200 Hz x 6 axes timing
    python benchmarks/allan_coverage.py --seeds 500 --json
    python benchmarks/allan_coverage.py --speed-hours 0  # coverage only
    python benchmarks/allan_coverage.py --seeds 0        # speed only

Coverage: per seed, a static record through sim_backends.imu_errors.ImuErrorModel (the model the bench
simulates) with harbin-fog's ARW and VRW plus a Gauss-Markov bias on every gyro and accelerometer
(0.02 deg/h and 20 ug, T = 50 s), 10 Hz for 4 h (288 T, so the GM bump and the white tail beyond it are
both in the record); allan_deviation of the 6 axes, fit_noise_terms with T given, and on gyro x with T
fitted. Each term counts 3 axes per seed. A second scenario is the harbin-fog preset itself (ARW/VRW
only) at 200 Hz for 200 s. The issue's goal: coverage in [0.90, 0.99] for ARW, VRW and the GM bias,
with T given and with T fitted (whose interval leaves T's uncertainty out: sigma is read at the fitted
GM peak, where the curve does not move with T to first order).

False identifications: on the harbin-fog records (no GM, RRW or quantization in the preset) each axis is
also fitted with T fitted, as bench characterize does without a prior; a GM, RRW or quantization term
identified there is a false positive. Goal: at most nav.allan.FALSE_POSITIVE (5 %) per term.

Speed: allan_deviation of a (n, 6) record, n = hours x 3600 x 200, default taus (10 per decade);
process CPU time and wall time, as the machine is shared.
Exit status 1 when a coverage is outside [0.90, 0.99] or a false-identification rate above 5 %.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from nav.allan import allan_deviation, fit_noise_terms, gauss_markov_avar
from nav.imu_spec import DEG_PER_H, UG, load_imu_spec
from sim_backends.imu_errors import ImuErrorModel

GOAL = (0.90, 0.99)
FALSE_ID_MAX = 0.05  # nav.allan.FALSE_POSITIVE: a term absent from the record identified at most this often


def _record(spec, dt, n, seed):
    dth, dv = np.zeros((n, 3)), np.zeros((n, 3))
    ImuErrorModel(spec, dt, seed).apply(dth, dv)
    return np.hstack([dth, dv])


def _inside(est, truth):
    return bool(est.low <= truth <= est.high)


def coverage(seeds: int, progress: bool = True) -> dict:
    T = 50.0
    gm_spec = load_imu_spec("harbin-fog").replace(
        gyro_bias_instability=0.02 * DEG_PER_H, gyro_bias_instability_tau_s=T,
        accel_bias_instability=20 * UG, accel_bias_instability_tau_s=T)
    preset = load_imu_spec("harbin-fog")
    hits = {k: [] for k in ("gm: ARW", "gm: VRW", "gm: gyro GM sigma (T given)", "gm: accel GM sigma (T given)",
                            "gm: gyro GM sigma (T fitted)", "harbin-fog: ARW", "harbin-fog: VRW",
                            "gm: the curve sigma(tau), every tau")}
    # the identification rule's false positives: harbin-fog has no GM, RRW or quantization, so any of
    # them identified (T fitted, as bench characterize does without a prior) is a false identification
    false_id = {"harbin-fog: GM identified (T fitted)": [], "harbin-fog: RRW identified (T fitted)": [],
                "harbin-fog: quantization identified (T fitted)": []}
    fitted_T = []
    identified = {"gm: gyro GM sigma (T given)": 0, "gm: accel GM sigma (T given)": 0}
    for seed in range(seeds):
        a = allan_deviation(_record(gm_spec, 0.1, 144_000, seed), 0.1)
        for k in range(6):  # the curve's own intervals against sigma^2 = N^2/tau + GM(tau) (IEEE 952 C)
            rw, gm = (gm_spec.gyro_arw, gm_spec.gyro_bias_instability) if k < 3 else \
                (gm_spec.accel_vrw, gm_spec.accel_bias_instability)
            true = np.sqrt(rw**2 / a.tau_s + gauss_markov_avar(a.tau_s, gm, T))
            hits["gm: the curve sigma(tau), every tau"].extend((a.low[:, k] <= true) & (true <= a.high[:, k]))
        for k in range(6):
            t = fit_noise_terms(a, axis=k, correlation_time_s=T)
            if k < 3:
                hits["gm: ARW"].append(_inside(t.random_walk, gm_spec.gyro_arw))
                hits["gm: gyro GM sigma (T given)"].append(_inside(t.bias_instability, gm_spec.gyro_bias_instability))
                identified["gm: gyro GM sigma (T given)"] += t.bias_instability.identified
            else:
                hits["gm: VRW"].append(_inside(t.random_walk, gm_spec.accel_vrw))
                hits["gm: accel GM sigma (T given)"].append(_inside(t.bias_instability, gm_spec.accel_bias_instability))
                identified["gm: accel GM sigma (T given)"] += t.bias_instability.identified
        u = fit_noise_terms(a, axis=0)
        hits["gm: gyro GM sigma (T fitted)"].append(_inside(u.bias_instability, gm_spec.gyro_bias_instability))
        fitted_T.append(u.correlation_time_s if u.correlation_time_s is not None else math.nan)
        b = allan_deviation(_record(preset, 0.005, 40_000, seed), 0.005)
        for k in range(6):
            t = fit_noise_terms(b, axis=k, correlation_time_s=preset.gyro_bias_instability_tau_s)
            key, truth = ("harbin-fog: ARW", preset.gyro_arw) if k < 3 else ("harbin-fog: VRW", preset.accel_vrw)
            hits[key].append(_inside(t.random_walk, truth))
            f = fit_noise_terms(b, axis=k)
            for name, est in (("GM", f.bias_instability), ("RRW", f.rate_random_walk), ("quantization", f.quantization)):
                false_id[f"harbin-fog: {name} identified (T fitted)"].append(bool(est.identified))
        if progress and (seed + 1) % 20 == 0:
            print(f"  {seed + 1}/{seeds} seeds", file=sys.stderr, flush=True)
    rows = {}
    for key, h in hits.items():
        p = float(np.mean(h))
        rows[key] = {"trials": len(h), "coverage": p, "sd": math.sqrt(max(p * (1 - p), 1e-12) / len(h)),
                     "judged": True, "in_goal": GOAL[0] <= p <= GOAL[1]}
        if key in identified:
            rows[key]["identified_fraction"] = identified[key] / len(h)
    for key, h in false_id.items():
        p = float(np.mean(h))
        rows[key] = {"trials": len(h), "coverage": p, "sd": math.sqrt(max(p * (1 - p), 1e-12) / len(h)),
                     "judged": True, "in_goal": p <= FALSE_ID_MAX, "false_positive_rate": True}
    ft = np.array(fitted_T, dtype=float)
    return {"seeds": seeds, "terms": rows,
            "fitted_T_s": {"truth": T, "median": float(np.nanmedian(ft)),
                           "p05": float(np.nanpercentile(ft, 5)), "p95": float(np.nanpercentile(ft, 95))}}


def speed(hours: float) -> dict:
    dt = 0.005
    n = int(hours * 3600 / dt)
    allan_deviation(np.zeros((1000, 6)) + np.arange(1000)[:, None] * 1e-9, dt)  # compile / load the cache
    y = np.random.default_rng(0).standard_normal((n, 6)) * 1e-8
    c0, w0 = time.process_time(), time.perf_counter()
    a = allan_deviation(y, dt)
    return {"hours": hours, "rate_hz": 1 / dt, "samples": n, "axes": 6, "taus": len(a.tau_s),
            "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - w0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200, help="records per scenario (the issue asks >= 200); 0 skips")
    ap.add_argument("--speed-hours", type=float, default=72.0, help="record length of the speed run; 0 skips it")
    ap.add_argument("--json", action="store_true", help="print one JSON summary")
    args = ap.parse_args(argv)
    if args.seeds < 0:
        ap.error("--seeds: must be >= 0")
    if not (math.isfinite(args.speed_hours) and 0 <= args.speed_hours <= 500):
        ap.error("--speed-hours: must be within 0..500")
    out = {"coverage": coverage(args.seeds, progress=not args.json)} if args.seeds else {}
    if args.speed_hours > 0:
        out["speed"] = speed(args.speed_hours)
    if args.json:
        print(json.dumps(out, indent=1))
    elif args.seeds:
        print(f"coverage of the 95 % intervals, {args.seeds} seeds (goal {GOAL[0]:.2f}-{GOAL[1]:.2f})")
        print(f"{'term':46s} {'trials':>6s} {'coverage':>9s} {'±1 sd':>7s}  goal")
        for key, r in out["coverage"]["terms"].items():
            verdict = "ok" if r["in_goal"] else "MISSED"
            goal = f"<= {FALSE_ID_MAX:.2f} (rate, not a coverage)" if r.get("false_positive_rate") else ""
            print(f"{key:46s} {r['trials']:6d} {r['coverage']:9.3f} {r['sd']:7.3f}  {verdict} {goal}")
        ft = out["coverage"]["fitted_T_s"]
        print(f"fitted T: median {ft['median']:.1f} s, 5-95 % {ft['p05']:.1f}-{ft['p95']:.1f} s (truth {ft['truth']:g} s)")
    if "speed" in out and not args.json:
        s = out["speed"]
        print(f"speed: {s['hours']:g} h at {s['rate_hz']:g} Hz, {s['axes']} axes ({s['samples']:,} samples each), "
              f"{s['taus']} taus: {s['cpu_s']:.1f} s CPU, {s['wall_s']:.1f} s wall")
    terms = out["coverage"]["terms"].items() if "coverage" in out else ()
    missed = [k for k, r in terms if r["judged"] and not r["in_goal"]]
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
