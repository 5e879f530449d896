"""Fault-schedule campaign for issue 13: >= 1000 random schedules on the virtual bench (and some with
kill -9 and resume), each checked against the record's invariants; the figures go to
benchmarks/CHAOS.md with the date.

    python benchmarks/chaos.py --schedules 1000 --kill-schedules 50
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from bench.run.campaign import load_campaign  # noqa: E402
from bench.studies.chaos import ChaosOptions, run_chaos  # noqa: E402

CAMPAIGN = HERE.parent / "tests" / "reliability" / "chaos-campaign.toml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--schedules", type=int, default=1000)
    ap.add_argument("--kill-schedules", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1_000_000)
    ap.add_argument("--leg-duration-s", type=float, default=60.0, help="navigation per leg (after the alignment)")
    ap.add_argument("--campaign", default=str(CAMPAIGN))
    ap.add_argument("--out", default=str(HERE / "CHAOS.md"))
    args = ap.parse_args()
    campaign = load_campaign(args.campaign)
    rows = []
    for label, n, kills, seed in (("lockstep schedules", args.schedules, False, args.seed),
                                  ("kill -9 + resume", args.kill_schedules, True, args.seed + 10_000_000)):
        if n <= 0:
            continue
        result = run_chaos(campaign, ChaosOptions(args.campaign, args.leg_duration_s, kills=kills), n, seed,
                           shrink_budget=8,
                           progress=lambda d, t, v: print(f"\r{label}: {d}/{t}, {v} violations", end="",
                                                          file=sys.stderr, flush=True),
                           on_violation=lambda v: print(f"\n{json.dumps(v)}", file=sys.stderr, flush=True))
        print(file=sys.stderr)
        rows.append((label, result))
        print(json.dumps(result))
    today = datetime.date.today().isoformat()
    lines = [f"# Fault-schedule testing (`bench chaos`), {today}", "",
             f"Campaign `{Path(args.campaign).name}` (first leg, {args.leg_duration_s:g} s of navigation after "
             "its 1 min alignment), "
             "invariants of docs/reliability.md checked after every run; every 10th schedule also run twice "
             "for bit-identity. Written by `benchmarks/chaos.py`.", "",
             "| what | schedules | violations | CPU s | schedules per CPU-minute | first seed |",
             "|---|---|---|---|---|---|"]
    for label, r in rows:
        lines.append(f"| {label} | {r['schedules']} | {len(r['violations'])} | {r['cpu_s']:.0f} | "
                     f"{r['schedules_per_cpu_minute']} | {r['seed']} |")
    for label, r in rows:
        for v in r["violations"]:
            lines.append(f"\n- {label}, seed {v['seed']}: {v['invariant']}: {v['detail']} (minimal: "
                         f"`{v['minimal']}`; replay: `{v['replay']}`)")
    Path(args.out).write_text("\n".join(lines) + "\n")
    return 1 if any(r["violations"] for _, r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
