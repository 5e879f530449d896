"""`bench <verb>`: the command line of the RSINS bench.

Every verb validates its input before doing anything and exits non-zero with
one line naming the field on bad input — never a traceback.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys

from bench.units import UnitError, parse_duration_s


class CliError(Exception):
    """Bad user input: printed as one line, exit status 2."""


def _float(name: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected a number, got {text!r}") from None
        if math.isnan(value):
            raise argparse.ArgumentTypeError(f"{name}: expected a number, got NaN")
        return value
    return parse


def _duration(text: str) -> float:
    try:
        return parse_duration_s(text)
    except UnitError as exc:
        raise argparse.ArgumentTypeError(f"duration: {exc}") from None


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse's own status), no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


def _progress_printer(label: str):
    """A progress callback: a live line on a terminal, nothing when piped (the summary says it all)."""
    if not sys.stderr.isatty():
        return None
    last = [-1]

    def show(fraction: float) -> None:
        pct = int(fraction * 100)
        if pct != last[0]:
            last[0] = pct
            sys.stderr.write(f"\r{label}: {pct:3d}%")
            if fraction >= 1.0:
                sys.stderr.write("\n")
            sys.stderr.flush()
    return show


# --------------------------------------------------------------------------- simulate
def cmd_simulate(args) -> int:
    from sim_backends.imu_errors import load_imu_spec
    from sim_backends.motion import RotationScheme
    from sim_backends.simulation import SimulationConfig, simulate

    imu = load_imu_spec(args.imu)
    if args.rate is None and args.scheme != "none":
        raise CliError("rate: required for a rotating scheme (use --scheme none for no rotation)")
    rate_dps = args.rate if args.rate is not None else 0.0
    if args.scheme != "none" and rate_dps <= 0:
        raise CliError(f"rate: must be > 0 °/s, got {rate_dps:g}")
    accel = math.inf if args.accel is None else args.accel
    if accel <= 0:
        raise CliError(f"accel: must be > 0 °/s², got {accel:g}")
    if args.dwell <= 0:
        raise CliError(f"dwell: must be > 0 s, got {args.dwell:g}")
    if args.output and not re.search(r"\.(npz|csv)$", args.output):
        raise CliError(f"output: {args.output!r} must end in .npz or .csv")
    scheme = RotationScheme(args.scheme, math.radians(rate_dps), math.radians(accel), args.dwell)
    cfg = SimulationConfig(imu=imu, scheme=scheme, duration_s=args.duration, imu_rate_hz=args.imu_rate,
                           lat_rad=math.radians(args.lat), lon_rad=math.radians(args.lon),
                           heading_rad=math.radians(args.heading), seed=args.seed,
                           output_rate_hz=args.output_rate, align_s=args.align_time if args.align else 0.0)
    result = simulate(cfg, progress=_progress_printer("simulate"))
    summary = result.summary()
    if args.output:
        result.save(args.output)
        summary["output"] = args.output
    if args.json:
        print(json.dumps(summary))
    else:
        hours = cfg.duration_s / 3600.0
        print(f"{imu.name}, {scheme.name} at {rate_dps:g} °/s, {hours:g} h at {args.lat:g}° N, {args.imu_rate:g} Hz")
        print(f"  max position error   {summary['max_position_error_nmi']:.3f} nmi ({summary['max_position_error_m']:.1f} m)")
        print(f"  final position error {summary['final_position_error_nmi']:.3f} nmi")
        print(f"  final heading error  {summary['final_heading_error_deg']:.4f}°")
        if summary["alignment"]:
            a = summary["alignment"]
            print(f"  alignment: heading {a['heading_deg']:.4f}° ± {a['heading_sigma_deg']:.4f}° "
                  f"(error {a['heading_error_deg']:+.4f}°) after {a['duration_s']:g} s")
        print(f"  {summary['samples']:,} samples in {summary['wall_s']:.1f} s ({summary['samples_per_s']:,} samples/s)")
    return 0


# --------------------------------------------------------------------------- run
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

    from bench.campaign import load_campaign
    from bench.runner import RunOptions, format_table, run_campaign

    if args.resume:
        summary_file = Path(args.resume) / "summary.json"
        if not summary_file.exists():
            raise CliError(f"resume: {args.resume} has no summary.json")
    campaign = load_campaign(args.campaign)
    if args.hardware:
        from bench.device_config import load_devices
        if args.faults:
            raise CliError("faults: fault injection is for the virtual bench only")
        devices = load_devices(campaign.devices, source=campaign.path)
        for name in ("turntable", "imu", "gps"):
            if getattr(devices, name) is None:
                raise CliError(f"devices.{name}: missing; --hardware needs all three devices in the campaign file")
    if args.legs and max(args.legs) >= len(campaign.legs):
        raise CliError(f"legs: the campaign has {len(campaign.legs)} legs")
    run_dir = Path(args.resume or args.output or f"runs/{campaign.name}")
    if args.faults:
        from bench.devices import parse_faults
        parse_faults(args.faults)  # validate before anything runs
    opts = RunOptions(virtual=not args.hardware, legs=args.legs, duration_override_s=args.duration_override,
                      seed=args.seed, run_dir=run_dir, resume=bool(args.resume), faults=args.faults)
    summary = run_campaign(campaign, opts)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_table(summary["legs"]))
        print(f"summary: {run_dir / 'summary.json'}")
    statuses = {leg["status"] for leg in summary["legs"]}
    return 0 if statuses <= {"ok"} else (130 if "aborted" in statuses else 1)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="bench", description="RSINS test bench")
    sub = parser.add_subparsers(dest="verb", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="fast-path simulation: truth + IMU errors + strapdown")
    sim.add_argument("--imu", required=True, help="preset (paper-group1..3, harbin-fog, ideal) or TOML path")
    sim.add_argument("--rate", type=_float("rate"), help="rotation rate, °/s")
    sim.add_argument("--duration", type=_duration, required=True, help="e.g. 90s, 20m, 72h")
    sim.add_argument("--accel", type=_float("accel"), help="angular acceleration, °/s² (default: instantaneous)")
    sim.add_argument("--dwell", type=_float("dwell"), default=45.0, help="dwell per position, s (default 45)")
    sim.add_argument("--lat", type=_float("lat"), default=45.7, help="latitude, ° (default 45.7, Harbin)")
    sim.add_argument("--lon", type=_float("lon"), default=126.6, help="longitude, ° (default 126.6)")
    sim.add_argument("--heading", type=_float("heading"), default=0.0, help="ship heading, ° (default 0)")
    sim.add_argument("--imu-rate", type=_float("imu-rate"), default=200.0, help="IMU sample rate, Hz (default 200)")
    sim.add_argument("--output-rate", type=_float("output-rate"), default=1.0, help="output rate, Hz (default 1)")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--scheme", default="eight-sequence",
                     choices=["eight-sequence", "back-and-forth", "continuous", "none"])
    sim.add_argument("--align", action="store_true",
                     help="coarse + fine (zero-velocity Kalman) alignment while rotating, then free inertial")
    sim.add_argument("--align-time", type=_duration, default=600.0, help="alignment time (default 10m)")
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.add_argument("-o", "--output", help="decimated time series, .npz or .csv")
    sim.set_defaults(func=cmd_simulate)

    run = sub.add_parser("run", help="run a campaign on the virtual bench (default) or on hardware")
    run.add_argument("campaign", help="campaign TOML, e.g. bench/campaigns/paper-experiment.toml")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument("--virtual", action="store_true", help="lockstep simulated time (default)")
    mode.add_argument("--hardware", action="store_true", help="the configured real devices, real time")
    run.add_argument("--legs", type=_leg_list, help="legs to run, e.g. 1,3")
    run.add_argument("--duration-override", type=_duration, help="every leg's duration, e.g. 2h")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("-o", "--output", help="run directory (default runs/CAMPAIGN)")
    run.add_argument("--resume", metavar="RUN_DIR", help="continue a run: legs already ok are not repeated")
    run.add_argument("--faults", help="virtual bench fault injection, as for `bench devices emulate --faults`")
    run.add_argument("--json", action="store_true")
    run.set_defaults(func=cmd_run)

    from bench import design, devices, report, study, view
    devices.add_parser(sub)
    design.add_parser(sub)
    study.add_parser(sub)
    view.add_parser(sub)
    report.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (CliError, ValueError, OSError) as exc:
        print(f"bench {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"bench {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
