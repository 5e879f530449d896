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
import time

from bench.units import UnitError, parse_duration_s


class CliError(ValueError):
    """Bad user input: printed as one line, exit status 2. A ValueError, so ``main`` catches it also
    when this module runs as ``__main__`` and another module raised ``bench.cli.CliError``."""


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
def check_writable(path: str, field: str) -> None:
    """Fail now, not after a long job, if ``path`` cannot be written: an existing file must be
    writable, else its directory must exist and take a new file. That is probed by creating and at
    once removing a hidden file beside it (os.access says yes to root where the kernel still
    refuses, e.g. /sys); the target itself is not created.
    Raises ValueError, not CliError: other verbs' modules call it, and under `python -m bench.cli`
    their `bench.cli.CliError` is not the class main() catches (that one is `__main__.CliError`)."""
    import os
    import tempfile
    from pathlib import Path

    target = Path(path)
    parent = target.parent
    if target.is_dir():
        raise ValueError(f"{field}: {path} is a directory")
    if not parent.exists():
        raise ValueError(f"{field}: directory {parent} does not exist")
    if not parent.is_dir():
        raise ValueError(f"{field}: {parent} is not a directory")
    if target.exists():  # overwritten in place: the file, not the directory, must be writable
        if not os.access(target, os.W_OK):
            raise ValueError(f"{field}: {path} is not writable")
        return
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=f".{target.name}.", suffix=".write-check")
    except OSError as exc:
        raise ValueError(f"{field}: cannot write in {parent}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)


class _Unparsed:
    """A value argparse could not parse, kept for the verb to report as `field: reason` (argparse
    itself would print `argument --flag: ...`)."""

    def __init__(self, message: str):
        self.message = message


def _lenient(parse):
    def wrapped(text: str):
        try:
            return parse(text)
        except argparse.ArgumentTypeError as exc:
            return _Unparsed(str(exc))
    return wrapped


def _whole(name: str):
    def parse(text: str) -> int:
        try:
            return int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected a whole number, got {text!r}") from None
    return parse


def _json_safe(value):
    """NaN/inf (a diverged solution) -> None: --json must stay strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


# flag -> dest of every numeric option of `bench simulate` (all must parse and be finite)
_SIMULATE_NUMBERS = {"rate": "rate", "accel": "accel", "dwell": "dwell", "lat": "lat", "lon": "lon",
                     "heading": "heading", "imu-rate": "imu_rate", "output-rate": "output_rate",
                     "duration": "duration", "align-time": "align_time", "seed": "seed"}
DEFAULT_DWELL_S = 45.0


def cmd_simulate(args) -> int:
    from sim_backends.imu_errors import load_imu_spec
    from sim_backends.motion import RotationScheme
    from sim_backends.simulation import SimulationConfig, simulate

    for flag, dest in _SIMULATE_NUMBERS.items():
        value = getattr(args, dest)
        if isinstance(value, _Unparsed):
            raise CliError(value.message)
        if isinstance(value, float) and not math.isfinite(value):
            raise CliError(f"{flag}: must be a finite number, got {value:g}")
    imu = load_imu_spec(args.imu)
    # Options that mean nothing for the chosen scheme are errors, not silently ignored.
    if args.scheme == "none":
        for flag in ("rate", "accel", "dwell"):
            if getattr(args, flag) is not None:
                raise CliError(f"{flag}: means nothing with --scheme none (the table stays at 0°)")
    elif args.rate is None:
        raise CliError("rate: required for a rotating scheme (use --scheme none for no rotation)")
    elif args.rate <= 0:
        raise CliError(f"rate: must be > 0 °/s, got {args.rate:g}")
    if args.accel is not None and args.accel <= 0:
        raise CliError(f"accel: must be > 0 °/s², got {args.accel:g} (omit it for instantaneous rate steps)")
    dwell_s = DEFAULT_DWELL_S if args.dwell is None else args.dwell
    if dwell_s <= 0:
        raise CliError(f"dwell: must be > 0 s, got {dwell_s:g}")
    rate_dps = args.rate if args.rate is not None else 0.0
    accel = math.inf if args.accel is None else math.radians(args.accel)
    scheme = RotationScheme(args.scheme, math.radians(rate_dps), accel, dwell_s)
    if args.dwell is not None and not scheme.moves_rad:
        raise CliError(f"dwell: means nothing with --scheme {args.scheme} (it never stops at a position)")
    if not -90.0 < args.lat < 90.0:  # the navigation divides by cos(lat)
        raise CliError(f"lat: must be strictly between -90 and 90°, got {args.lat:g}")
    # Range, rate-divides and minimum-duration rules live in SimulationConfig (one implementation).
    cfg = SimulationConfig(imu=imu, scheme=scheme, duration_s=args.duration, imu_rate_hz=args.imu_rate,
                           lat_rad=math.radians(args.lat), lon_rad=math.radians(args.lon),
                           heading_rad=math.radians(args.heading), seed=args.seed,
                           output_rate_hz=args.output_rate, align_s=args.align_time if args.align else 0.0)
    if args.output:
        if not re.search(r"\.(npz|csv)$", args.output):
            raise CliError(f"output: {args.output!r} must end in .npz or .csv")
        check_writable(args.output, "output")
    result = simulate(cfg, progress=_progress_printer("simulate"))
    # The inputs as typed (not round-tripped through radians: 6 stays 6, not 6.000000000000001);
    # None where the scheme has no such quantity.
    inputs = {
        "rate_dps": args.rate, "accel_dps2": args.accel,
        "dwell_s": dwell_s if scheme.moves_rad else None,
        "lat_deg": args.lat, "lon_deg": args.lon, "heading_deg": args.heading, "duration_s": args.duration,
        "imu_rate_hz": args.imu_rate, "output_rate_hz": args.output_rate,
    }
    computed = result.summary()
    summary = {"imu": computed["imu"], "scheme": computed["scheme"], **inputs,
               **{k: v for k, v in computed.items() if k not in inputs}}
    if args.output:
        try:
            result.save(args.output)
        except OSError as exc:  # e.g. the disk filled up during the run
            raise CliError(f"output: cannot write {args.output}: {exc.strerror or exc}") from None
        summary["output"] = args.output
    if args.json:
        print(json.dumps(_json_safe(summary), allow_nan=False))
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

    from bench.run.campaign import load_campaign
    from bench.run.record import dumps, read_summary
    from bench.run.runner import RunOptions, format_table, run_campaign

    if args.resume and args.output:
        raise CliError("output: give -o for a new run or --resume for an existing one, not both")
    if args.force and not args.resume:
        raise CliError("force: only with --resume")
    if args.resume:
        read_summary(Path(args.resume))  # a run to resume: before loading anything else
    campaign = load_campaign(args.campaign)
    if args.hardware:
        from bench.rig.device_config import load_devices
        if args.faults:
            raise CliError("faults: fault injection is for the virtual bench only")
        devices = load_devices(campaign.devices, source=campaign.path)
        for name in ("turntable", "imu", "gps"):
            if getattr(devices, name) is None:
                raise CliError(f"devices.{name}: missing; --hardware needs all three devices in the campaign file")
    if args.legs and max(args.legs) >= len(campaign.legs):
        raise CliError(f"legs: the campaign has {len(campaign.legs)} legs")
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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="bench", description="RSINS test bench")
    sub = parser.add_subparsers(dest="verb", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="fast-path simulation: truth + IMU errors + strapdown")
    # Numbers parse leniently: cmd_simulate reports a bad one as `field: reason` with the other checks.
    sim.add_argument("--imu", required=True, help="preset (paper-group1..3, harbin-fog, ideal) or TOML path")
    sim.add_argument("--rate", type=_lenient(_float("rate")),
                     help="rotation rate, °/s: within the table's 0.005-200 °/s and the IMU's gyro range; "
                          "required for a rotating scheme, an error with --scheme none")
    sim.add_argument("--duration", type=_lenient(_duration), required=True,
                     help="e.g. 90s, 20m, 72h; at least one output interval (1/--output-rate); need not be a "
                          "multiple of it: the last row, and the final errors, are at the last IMU sample")
    sim.add_argument("--accel", type=_lenient(_float("accel")),
                     help="angular acceleration, °/s² (default: instantaneous rate steps)")
    sim.add_argument("--dwell", type=_lenient(_float("dwell")),
                     help=f"dwell per position, s (default {DEFAULT_DWELL_S:g}); eight-sequence and back-and-forth "
                          "only")
    sim.add_argument("--lat", type=_lenient(_float("lat")), default=45.7,
                     help="latitude, °, strictly between -90 and 90 (default 45.7, Harbin)")
    sim.add_argument("--lon", type=_lenient(_float("lon")), default=126.6, help="longitude, ° (default 126.6)")
    sim.add_argument("--heading", type=_lenient(_float("heading")), default=0.0, help="ship heading, ° (default 0)")
    sim.add_argument("--imu-rate", type=_lenient(_float("imu-rate")), default=200.0,
                     help="IMU sample rate, Hz, within the IMU's sample-rate range (default 200)")
    sim.add_argument("--output-rate", type=_lenient(_float("output-rate")), default=1.0,
                     help="output rate, Hz (default 1); must divide --imu-rate exactly (IMU rate / N)")
    sim.add_argument("--seed", type=_lenient(_whole("seed")), default=0)
    sim.add_argument("--scheme", default="eight-sequence",
                     choices=["eight-sequence", "back-and-forth", "continuous", "none"])
    sim.add_argument("--align", action="store_true",
                     help="coarse + fine (zero-velocity Kalman) alignment while rotating, then free inertial")
    sim.add_argument("--align-time", type=_lenient(_duration), default=600.0, help="alignment time (default 10m)")
    sim.add_argument("--json", action="store_true", help="print one JSON object (strict: NaN/inf as null)")
    sim.add_argument("-o", "--output", help="decimated time series, .npz or .csv (its directory must be writable)")
    sim.set_defaults(func=cmd_simulate)

    run = sub.add_parser("run", help="run a campaign on the virtual bench (default) or on hardware")
    run.add_argument("campaign", help="campaign TOML, e.g. bench/campaigns/paper-experiment.toml")
    mode = run.add_mutually_exclusive_group()
    mode.add_argument("--virtual", action="store_true", help="lockstep simulated time (default)")
    mode.add_argument("--hardware", action="store_true", help="the configured real devices, real time")
    run.add_argument("--legs", type=_leg_list, help="legs to run, e.g. 1,3")
    run.add_argument("--duration-override", type=_duration, help="every leg's duration, e.g. 2h")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("-o", "--output", help="run directory, new or empty (default runs/CAMPAIGN-UTCTIME)")
    run.add_argument("--resume", metavar="RUN_DIR", help="continue a run: legs already ok are not repeated")
    run.add_argument("--force", action="store_true",
                     help="with --resume: go on although the campaign file, seed, duration or faults differ")
    run.add_argument("--faults", help="virtual bench fault injection, as for `bench devices emulate --faults`")
    run.add_argument("--json", action="store_true")
    run.set_defaults(func=cmd_run)

    from bench import devices
    from bench.review import report, view
    from bench.studies import chaos, design, study
    chaos.add_parser(sub)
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
