"""Coverage of `bench characterize`'s 95 % intervals over seeds (issue 17).

For each seed: a full characterization on the virtual bench (the same code path as the verb:
every step a leg with its MCAP log, the analysis from the logs), then, for every term it
reports as measured, whether the interval holds the preset's true value. Target: 90–99 %
per term. Steps are shorter than a lab's (defaults below); the intervals are meant to hold at
any length.

    PYTHONPATH=. .venv/bin/python benchmarks/characterize_coverage.py --seeds 40 [--imu harbin-fog]
        [--static 60s] [--rate 20s] [--rates 1,10,100] [--json OUT.json] [--keep DIR [--reanalyse]]

--keep DIR keeps each seed's run (DIR/sSEED, ~4 MB: the logs), and --reanalyse then analyses the
kept runs again with the current estimators without simulating anything (~1.5 s of CPU a seed):
the way to check an estimator change on the same noise. The JSON has every seed's sidecar
(per_seed), so other statistics (error / half-width) can be computed from it.

Cost: ~6.5 s of CPU per seed with the defaults (4 × 60 s static, 6 × 20 s rate steps), after a
first seed that compiles the numba kernels.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import math
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from nav.imu_spec import ARCSEC, DEG_PER_H, UG, load_imu_spec  # noqa: E402


def truth_of(spec: str) -> dict:
    """The preset's true values in the sidecar's field names and units (nav.imu_spec's D matrix:
    the x gyro sees +δxy ω_z, the y gyro −δyx ω_z)."""
    t = load_imu_spec(spec)
    return {
        "gyro.bias_dph[x]": t.gyro_bias[0] / DEG_PER_H, "gyro.bias_dph[y]": t.gyro_bias[1] / DEG_PER_H,
        "gyro.bias_dph[z]": t.gyro_bias[2] / DEG_PER_H,
        "gyro.scale_factor_ppm[z]": t.gyro_scale_factor[2] * 1e6,
        "gyro.scale_factor_asym_ppm[z]": t.gyro_scale_factor_asym[2] * 1e6,
        "gyro.installation_arcsec.xy": t.gyro_installation[0, 2] / ARCSEC,
        "gyro.installation_arcsec.yx": -t.gyro_installation[1, 2] / ARCSEC,
        "accel.bias_ug[x]": t.accel_bias[0] / UG, "accel.bias_ug[y]": t.accel_bias[1] / UG,
        "accel.bias_ug[z]": t.accel_bias[2] / UG,
        "gyro.arw_dpsh": t.gyro_arw * math.degrees(1.0) * 60.0,
        "accel.vrw_ugpsqrthz": t.accel_vrw / UG,
        "gyro.bias_instability_dph": t.gyro_bias_instability / DEG_PER_H,
        "accel.bias_instability_ug": t.accel_bias_instability / UG,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--first-seed", type=int, default=1)
    p.add_argument("--imu", default="harbin-fog")
    p.add_argument("--static", default="60s")
    p.add_argument("--rate", default="20s")
    p.add_argument("--rates", default="1,10,100")
    p.add_argument("--json", help="write the tallies here")
    p.add_argument("--verbose", action="store_true", help="print each miss")
    p.add_argument("--keep", help="keep each seed's characterization in KEEP/sSEED (logs ~4 MB a seed), to "
                   "analyse again with --reanalyse after an estimator changes")
    p.add_argument("--reanalyse", action="store_true",
                   help="no new steps: analyse the kept KEEP/sSEED again (bench characterize --resume)")
    args = p.parse_args(argv)
    if args.reanalyse and not args.keep:
        p.error("--reanalyse: needs --keep DIR")

    from bench.cli import main as bench
    from bench.strict_json import dumps, loads_strict

    truth = truth_of(args.imu)
    held: dict[str, int] = {}
    seen: dict[str, int] = {}
    unidentified: dict[str, int] = {}
    per_seed: dict[str, dict] = {}
    cpu0, wall0 = time.process_time(), time.perf_counter()
    with contextlib.ExitStack() as stack:
        tmp = Path(args.keep) if args.keep else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        tmp.mkdir(parents=True, exist_ok=True)
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            out = tmp / f"s{seed}"
            where = ["--resume", str(out)] if args.reanalyse else ["-o", str(out)]
            with contextlib.redirect_stdout(io.StringIO()):
                rc = bench(["characterize", "--imu", args.imu, "--virtual", *where, "--static-duration",
                            args.static, "--rate-duration", args.rate, "--rates", args.rates, "--seed", str(seed),
                            "--quiet"])
            if rc != 0:
                print(f"seed {seed}: bench characterize exited {rc}", file=sys.stderr)
                return 1
            terms = loads_strict((out / "imu_spec.uncertainty.json").read_text())
            per_seed[str(seed)] = terms
            for name, term in terms.items():
                if term.get("report_only"):  # a value without an interval, or a bound (nonlinearity)
                    continue
                if not term.get("measured"):
                    unidentified[name] = unidentified.get(name, 0) + 1
                    continue
                seen[name] = seen.get(name, 0) + 1
                ok = term["low"] <= truth[name] <= term["high"]
                held[name] = held.get(name, 0) + int(ok)
                if not ok and args.verbose:
                    print(f"seed {seed}: {name} {term['value']:.6g} [{term['low']:.6g}, {term['high']:.6g}] misses "
                          f"{truth[name]:.6g}", file=sys.stderr)
            print(f"seed {seed}: done ({time.process_time() - cpu0:.0f} s CPU)", file=sys.stderr)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    rows = {name: {"held": held[name], "runs": seen[name], "coverage": held[name] / seen[name],
                   "truth": truth[name]} for name in seen}
    print(f"{args.imu}, {args.seeds} seeds, static {args.static}, rate {args.rate}, rates {args.rates}: "
          f"{cpu:.0f} s CPU ({cpu / args.seeds:.1f} s/seed), {wall:.0f} s wall (+{children.ru_utime:.0f} s children)")
    print("| term | truth | intervals holding it | coverage |\n|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['truth']:.6g} | {r['held']}/{r['runs']} | {r['coverage'] * 100:.0f} % |")
    for name, n in unidentified.items():
        print(f"| {name} | {truth[name]:.6g} | not identified in {n}/{args.seeds} | — |")
    if args.json:
        Path(args.json).write_text(dumps({"imu": args.imu, "seeds": args.seeds, "cpu_s": cpu, "wall_s": wall,
                                          "terms": rows, "not_identified": unidentified, "truth": truth,
                                          "per_seed": per_seed}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
