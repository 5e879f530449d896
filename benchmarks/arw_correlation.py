"""Issue 17: are the 12 gyro records (3 axes x 4 static positions) of one virtual characterization run
correlated, and if so, what couples them?

Reads the static legs kept by ``benchmarks/characterize_coverage.py --keep DIR`` (DIR/sSEED/legN.mcap,
leg N = step N-1, leg seed = seed*1000 + step), and for each record computes the m = 1 Allan variance
(N^2 estimate: mean of squared first differences / 2 dt) of (mode ``logs``)

  bench:  the logged gyro increments in the analysis window (what ``bench characterize`` reads);
  gen:    the noise the generator (sim_backends/imu_errors.py) draws for the same leg seed at the same
          sample counters (the window's first counter: the one leaving the smallest residual);
  resid:  bench - gen, i.e. everything on the bench's path that is not the generator's noise (Earth rate,
          table motion, frame encoding).

Then the correlation over seeds between the 12 records, by pair class, and the pooled scatter against its
chi-square prediction (edf 0.667 n per record, NIST SP 1065 white-rate, m = 1).

Mode ``generator`` (no bench): the same m = 1 reads on the generator's gyro normals alone (leg keys of seeds
FIRST..STOP, the static windows' counters, optionally shifted: same keys, other draws), in blocks of
--block seeds, with each block's coverage of the chi-square 95 % interval on the pooled value.

  PYTHONPATH=. python benchmarks/arw_correlation.py logs /tmp/char2/keep 200 350 [--out FILE.npz]
  PYTHONPATH=. python benchmarks/arw_correlation.py generator 0 6000 [--block 150] [--shift 0]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from nav.imu_spec import load_imu_spec  # noqa: E402
from sim_backends.imu_errors import ImuErrorModel  # noqa: E402


def m1_ratio(x: np.ndarray, dt: float, n2: float) -> np.ndarray:
    """m = 1 Allan variance x tau (an N^2 estimate) of each column of increments x, over N^2."""
    return np.mean(np.diff(x, axis=0) ** 2, axis=0) / 2.0 / dt / n2


def records(keep: Path, seed: int, spec, plan_args: list[str]):
    """(bench, gen, resid) m = 1 ratios, each (4 positions, 3 axes), and the window's sample counters."""
    from bench.run.record import RecordError, read_summary
    from bench.studies import characterize as C
    from bench.log import TOPIC_IMU_BLOCK, RunLogReader

    d = keep / f"s{seed}"
    ap = argparse.ArgumentParser()
    C.add_parser(ap.add_subparsers())
    args = ap.parse_args(["characterize", "--imu", "harbin-fog", "--virtual", "--resume", str(d),
                          *plan_args, "--seed", str(seed)])
    _, plan = C.load_inputs(args)
    try:
        summ = read_summary(d, "kept run")
    except RecordError:  # a seed that was not kept (or not finished): skipped
        return None
    if summ.get("status") not in ("complete", "analysed"):
        return None
    done = {e["step"]: e for e in summ["legs"]}
    out = np.zeros((3, 4, 3))
    starts = []
    n2 = spec.gyro_arw ** 2
    for s in [s for s in plan.steps() if s.kind == "static"]:
        log = Path(done[s.index + 1]["log"])
        sd = C.read_step(log, s, plan)
        # the whole leg's logged increments: the window is a contiguous stretch of them
        full = np.concatenate([np.column_stack([np.asarray(b.columns[f"dtheta_{a}_rad"], float) for a in "xyz"])
                               for bs in RunLogReader(log).read_chunks([TOPIC_IMU_BLOCK]) for b in bs])
        dt, n = sd.dt_s, len(sd.dtheta)
        hit = np.flatnonzero((full[:, 0] == sd.dtheta[0, 0]) & (full[:, 1] == sd.dtheta[0, 1]))
        w0 = int(hit[0])
        if not np.array_equal(full[w0:w0 + n], sd.dtheta):
            raise SystemExit(f"{log}: the analysed window is not a stretch of the leg's IMU samples")
        m = ImuErrorModel(spec, dt, plan.seed * 1000 + s.index)
        total = len(full) + 400
        g = np.zeros((total, 3))
        m.apply(g, np.zeros((total, 3)))
        # the generator's counter of the window's first sample (the log starts a few samples after the
        # generator): the one that leaves the smallest residual (a misplaced one leaves the noise, x sqrt 2)
        best = None
        for off in range(0, 400):
            idx = w0 + off
            r = sd.dtheta[:2000] - g[idx:idx + 2000]
            score = float(np.std(np.diff(r, axis=0)))
            if best is None or score < best[0]:
                best = (score, idx)
        idx = best[1]
        r = sd.dtheta - g[idx:idx + n]
        starts.append((idx, n))
        out[0, s.index] = m1_ratio(sd.dtheta, dt, n2)
        out[1, s.index] = m1_ratio(g[idx:idx + n], dt, n2)
        out[2, s.index] = m1_ratio(r, dt, n2)
    return out, starts, n


def summarize(name: str, a: np.ndarray, n: int) -> None:
    """a: (seeds, 12) ratios."""
    S = a.shape[0]
    pooled = a.mean(axis=1)
    pred = math.sqrt(2.0 / (0.667 * n * 12))
    c = np.corrcoef(a.T)
    cats = {"same pos, diff axis": [], "same axis, diff pos": [], "diff both": []}
    for i in range(12):
        for j in range(i + 1, 12):
            key = "same pos, diff axis" if i // 3 == j // 3 else ("same axis, diff pos" if i % 3 == j % 3 else "diff both")
            cats[key].append(c[i, j])
    off = c[np.triu_indices(12, 1)]
    print(f"{name}: seeds {S}; record sd {a.std():.5f} (pred {math.sqrt(2 / (0.667 * n)):.5f}); pooled sd "
          f"{pooled.std(ddof=1):.5f} (pred {pred:.5f}, x{pooled.std(ddof=1) / pred:.3f}); mean corr {off.mean():+.4f} "
          f"(+-{1 / math.sqrt(S - 1) / math.sqrt(66):.4f} if independent); "
          + "; ".join(f"{k} {np.mean(v):+.3f}" for k, v in cats.items()))


# the static windows' usual first generator counters and length in the kept runs (60 s static steps,
# 200 Hz; found by the logs mode: most seeds have exactly these, the rest differ by a few tens of samples)
WINDOWS = ((401, 13313), (2423, 13291), (4224, 13290), (2423, 13291))  # (first counter, samples) per position
WINDOW_N = 13291  # for the chi-square predictions


def generator_ratios(seeds, shift: int = 0) -> np.ndarray:
    """(seeds, 12) m = 1 ratios of the gyro white-noise normals (streams 0-2) at windows of the static
    steps' length and place (the exact windows vary by a few samples with the table's settling)."""
    from sim_backends.imu_errors import noise_keys, standard_normals

    out = np.zeros((len(seeds), 12))
    for r, seed in enumerate(seeds):
        for i, (k0, n) in enumerate(WINDOWS):
            key, spare = noise_keys(seed * 1000 + i)
            z = standard_normals(key, spare, k0 + shift, n, np.array([0, 1, 2]))
            out[r, 3 * i:3 * i + 3] = m1_ratio(z, 1.0, 1.0)
    return out


def estimator_coverage(seeds) -> np.ndarray:
    """Per seed: does nav.allan's pooled ARW interval, built as bench.studies.characterize._allan_terms
    builds it (12 records' Allan variance averaged, edf summed, the noise terms fitted), hold the truth,
    on the generator's gyro noise at the static windows?"""
    from nav import allan
    from sim_backends.imu_errors import noise_keys, standard_normals

    spec = load_imu_spec("harbin-fog")
    dt, N = 0.005, spec.gyro_arw  # the kept runs' 200 Hz
    n = min(w[1] for w in WINDOWS)  # one tau grid for every record, as the analysis takes

    hits = np.zeros(len(seeds), bool)
    for r, seed in enumerate(seeds):
        curves = []
        for i, (k0, m) in enumerate(WINDOWS):
            key, spare = noise_keys(seed * 1000 + i)
            x = standard_normals(key, spare, k0, m, np.array([0, 1, 2]))[:n] * (N * math.sqrt(dt))
            curves.append(allan.allan_deviation(x, dt))
        avar = np.mean([c.adev ** 2 for c in curves], axis=0).mean(axis=1)
        edf = np.sum([c.edf for c in curves], axis=0).sum(axis=1)
        low, high = allan.chi2_interval(avar, edf)
        res = None if curves[0].resolution is None else np.max([c.resolution for c in curves], axis=0).max(axis=1)
        pooled = allan.AllanDeviation(curves[0].tau_s, np.sqrt(avar), edf, np.sqrt(low), np.sqrt(high), n, dt,
                                      None, res)
        e = allan.fit_noise_terms(pooled, 0, None).random_walk
        hits[r] = e.low <= N <= e.high
    return hits


def coverage(a: np.ndarray, n: int) -> np.ndarray:
    """Per seed: does the chi-square 95 % interval on the pooled m = 1 value (edf 0.667 n per record,
    summed over the 12) hold the truth (ratio 1)?"""
    from scipy import stats

    nu = 0.667 * n * a.shape[1]
    lo, hi = stats.chi2.ppf([0.025, 0.975], nu) / nu
    p = a.mean(axis=1)
    return (p >= lo) & (p <= hi)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="mode", required=True)
    lg = sub.add_parser("logs", help="bench records against the generator's noise, from kept logs")
    lg.add_argument("keep", type=Path)
    lg.add_argument("first", type=int)
    lg.add_argument("stop", type=int)
    lg.add_argument("--out", type=Path)
    gn = sub.add_parser("generator", help="the generator alone, in blocks of seeds")
    gn.add_argument("first", type=int)
    gn.add_argument("stop", type=int)
    gn.add_argument("--block", type=int, default=150)
    gn.add_argument("--shift", type=int, default=0, help="move the windows by this many samples (same keys)")
    gn.add_argument("--estimator", action="store_true",
                    help="also nav.allan's pooled ARW interval (as bench characterize builds it; ~0.14 s a seed)")
    args = p.parse_args(argv)
    c0, w0 = time.process_time(), time.perf_counter()
    if args.mode == "generator":
        seeds = list(range(args.first, args.stop))
        a = generator_ratios(seeds, args.shift)
        print(f"generator: seeds {args.first}-{args.stop - 1}, windows shifted {args.shift}; "
              f"{time.process_time() - c0:.1f} s CPU, {time.perf_counter() - w0:.1f} s wall")
        summarize("all", a, WINDOW_N)
        print(f"all: coverage {coverage(a, WINDOW_N).mean():.4f}")
        if args.estimator:
            if args.shift:
                raise SystemExit("--estimator: only at the static windows (--shift 0)")
            hits = estimator_coverage(seeds)
            print(f"nav.allan pooled ARW interval holds the truth {int(hits.sum())}/{len(hits)} = {hits.mean():.4f}"
                  + "".join(f"; seeds {seeds[i]}-{seeds[i] + args.block - 1}: {int(hits[i:i + args.block].sum())}"
                            for i in range(0, len(seeds) - args.block + 1, args.block)))
        blocks = []
        for i in range(0, len(seeds) - args.block + 1, args.block):
            b = a[i:i + args.block]
            c = np.corrcoef(b.T)[np.triu_indices(12, 1)].mean()
            s = b.mean(axis=1).std(ddof=1) / math.sqrt(2.0 / (0.667 * WINDOW_N * 12))
            blocks.append((seeds[i], c, s, coverage(b, WINDOW_N).mean()))
        B = np.array(blocks)
        for row in B:
            print(f"  seeds {int(row[0])}-{int(row[0]) + args.block - 1}: mean corr {row[1]:+.4f}, pooled scatter "
                  f"x{row[2]:.3f}, coverage {row[3]:.3f}")
        if len(B) > 1:
            print(f"blocks of {args.block} ({len(B)}): mean corr {B[:, 1].mean():+.4f} sd {B[:, 1].std(ddof=1):.4f}; "
                  f"pooled scatter x{B[:, 2].mean():.3f} sd {B[:, 2].std(ddof=1):.3f}; coverage {B[:, 3].mean():.3f} "
                  f"(min {B[:, 3].min():.3f}, max {B[:, 3].max():.3f}; block sd {B[:, 3].std(ddof=1):.4f}, "
                  f"binomial {math.sqrt(0.95 * 0.05 / args.block):.4f})")
        return 0
    if not args.keep.is_dir():
        raise SystemExit(f"keep: {args.keep} is not a directory")
    spec = load_imu_spec("harbin-fog")
    plan_args = ["--static-duration", "60s", "--rate-duration", "20s", "--rates", "1,10,100"]
    rows, seeds, n, odd = [], [], None, 0
    for seed in range(args.first, args.stop):
        try:
            got = records(args.keep, seed, spec, plan_args)
        except FileNotFoundError:
            continue
        if got is None:
            continue
        r, starts, n = got
        rows.append(r)
        seeds.append(seed)
        odd += starts != list(WINDOWS)
    if not rows:
        raise SystemExit(f"{args.keep}: no complete kept run for seeds {args.first}-{args.stop - 1}")
    R = np.array(rows)  # seeds x (bench, gen, resid) x 4 x 3
    print(f"windows (generator counter, samples) other than the usual {WINDOWS}: {odd} seeds "
          "(the first static step's settling varies by a few tens of samples)")
    print(f"{len(seeds)} seeds, {n} samples a record; {time.process_time() - c0:.1f} s CPU, "
          f"{time.perf_counter() - w0:.1f} s wall")
    for k, name in enumerate(("bench", "gen", "resid")):
        summarize(name, R[:, k].reshape(len(seeds), 12), n)
    print(f"bench coverage {coverage(R[:, 0].reshape(len(seeds), 12), n).mean():.4f}")
    print("resid m=1 ratio: mean %.3g max %.3g" % (R[:, 2].mean(), R[:, 2].max()))
    if args.out:
        np.savez(args.out, R=R, seeds=np.array(seeds), n=n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
