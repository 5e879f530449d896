"""`bench run`: a campaign, leg by leg, on the virtual bench or the hardware, into a run directory."""
from __future__ import annotations

import argparse
import time

from bench import checks
from bench.checks import argument


def _leg_list(text: str) -> tuple[int, ...]:
    try:
        legs = tuple(int(x) - 1 for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"legs: expected e.g. 1,3 — got {text!r}") from None
    if not legs or min(legs) < 0:
        raise argparse.ArgumentTypeError(f"legs: leg numbers start at 1 — got {text!r}")
    return legs


def cmd_run(args) -> int:
    from pathlib import Path

    from bench.run.campaign import load_campaign
    from bench.run.record import read_summary
    from bench.strict_json import dumps
    from bench.run.runner import RunOptions, format_table, run_campaign

    if args.resume and args.output:
        raise ValueError("output: give -o for a new run or --resume for an existing one, not both")
    if args.force and not args.resume:
        raise ValueError("force: only with --resume")
    if args.resume:
        read_summary(Path(args.resume))  # a run to resume: before loading anything else
    campaign = load_campaign(args.campaign)
    if args.hardware:
        from bench.rig.device_config import load_devices
        if args.faults:
            raise ValueError("faults: fault injection is for the virtual bench only")
        devices = load_devices(campaign.devices, source=campaign.path)
        for name in ("turntable", "imu", "gps"):
            if getattr(devices, name) is None:
                raise ValueError(f"devices.{name}: missing; --hardware needs all three devices in the campaign file")
    if args.legs and max(args.legs) >= len(campaign.legs):
        raise ValueError(f"legs: the campaign has {len(campaign.legs)} legs")
    if args.duration_override is not None:
        campaign.check_duration(args.duration_override, "duration-override")
    # a new run gets a directory of its own: runs/NAME-<UTC time> unless -o names one
    run_dir = Path(args.resume or args.output or f"runs/{campaign.name}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}")
    if args.faults:
        from bench.rig.faults import parse_faults
        parse_faults(args.faults)  # validate before anything runs
    opts = RunOptions(virtual=not args.hardware, legs=args.legs, duration_override_s=args.duration_override,
                      seed=args.seed, run_dir=run_dir, resume=bool(args.resume), force=args.force,
                      faults=args.faults)
    summary = run_campaign(campaign, opts)
    if args.json:
        print(dumps(summary))
    else:
        print(format_table(summary["legs"]))
        print(f"summary: {run_dir / 'summary.json'}")
    statuses = {leg["status"] for leg in summary["legs"]}
    return 0 if statuses <= {"ok"} else (130 if "aborted" in statuses else 1)


def add_parser(subparsers) -> None:
    run = subparsers.add_parser("run", help="run a campaign on the virtual bench (default) or on hardware")
    run.add_argument("campaign", help="campaign TOML, e.g. bench/campaigns/paper-experiment.toml")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument("--virtual", action="store_true", help="lockstep simulated time (default)")
    mode.add_argument("--hardware", action="store_true", help="the configured real devices, real time")
    run.add_argument("--legs", type=_leg_list, help="legs to run, e.g. 1,3")
    run.add_argument("--duration-override", type=argument(checks.duration_s, "duration-override"), help="every leg's duration, e.g. 2h")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("-o", "--output", help="run directory, new or empty (default runs/CAMPAIGN-UTCTIME)")
    run.add_argument("--resume", metavar="RUN_DIR", help="continue a run: legs already ok are not repeated")
    run.add_argument("--force", action="store_true",
                     help="with --resume: go on although the campaign file, seed, duration or faults differ")
    run.add_argument("--faults", help="virtual bench fault injection, as for `bench devices emulate --faults`")
    run.add_argument("--json", action="store_true")
    run.set_defaults(func=cmd_run)
