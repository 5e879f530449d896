"""`bench chaos`: random fault schedules on the lockstep bench, each checked against the record's invariants.

Simulation testing in the FoundationDB manner: a schedule is drawn from its seed (every fault kind
the emulators have, at any time — the first seconds of alignment and the final stop included —
overlapping), the campaign's first leg runs short on the virtual bench with it, and the run's record
is checked (``check_run``; the invariants are listed in docs/reliability.md). With ``--kills`` a
schedule also runs as a ``bench run`` process killed with SIGKILL at a random instant and then
resumed. A violation prints its seed and the one command that replays it; a failing schedule is
shrunk to the fewest faults that still fail.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench import checks
from bench.checks import argument
from bench.run.record import LEG_STATUSES, SUMMARY
from bench.strict_json import dumps, loads_strict

# Outages shorter than these are single lost frames or fixes (counted, not events): see bench.run.health.
IMU_WINDOW_MIN_S = 0.1
GPS_WINDOW_MIN_S = 3.0
BUS_OFF_MIN_S = 0.2
IMU_RETURN_ALLOWANCE_S = 1.0  # the IMU driver's reconnect backoff (<= 0.5 s) and a frame
TABLE_RETURN_ALLOWANCE_S = 0.5
GPS_RETURN_ALLOWANCE_S = 3.0  # the next epochs
AT_REST_DPS = 1e-3
WALL_FIELDS = ("wall_s", "real_time_factor", "latency_ms")  # what may differ between two identical runs


# --------------------------------------------------------------------------- schedules
def draw_schedule(seed: int, total_s: float) -> dict:
    """A random fault schedule ``{"imu": {...}, "gps": {...}, "turntable": {...}}`` for a leg of
    ``total_s`` (alignment + navigation). Times cluster where faults hurt most: the first seconds,
    the end of the alignment and the final stop; windows overlap freely."""
    rng = np.random.default_rng([20261217, seed])

    def when() -> float:
        pick = rng.random()
        if pick < 0.3:
            t = rng.uniform(0.0, 5.0)  # homing and the start of the alignment
        elif pick < 0.5:
            t = rng.uniform(total_s - 5.0, total_s + 1.0)  # the final stop
        else:
            t = rng.uniform(0.0, total_s)
        return round(float(max(0.0, t)), 3)

    def length(lo: float, hi: float) -> float:
        return round(float(math.exp(rng.uniform(math.log(lo), math.log(hi)))), 3)

    def windows(lo: float, hi: float) -> list:
        return [[when(), length(lo, hi)] for _ in range(int(rng.integers(1, 3)))]

    kinds = {
        "imu.ber": lambda: float(f"{10 ** rng.uniform(-7, -4):.2g}"),
        "imu.drop_byte_probability": lambda: float(f"{10 ** rng.uniform(-6, -4):.2g}"),
        "imu.stalls": lambda: windows(0.05, 5.0),
        "imu.garbage_bursts": lambda: [[when(), int(rng.integers(1, 5000))]],
        "imu.port_outages": lambda: windows(0.1, 4.0),
        "gps.outages": lambda: windows(1.0, 40.0),
        "gps.bad_checksum_probability": lambda: float(f"{rng.uniform(0.0, 0.3):.2g}"),
        "gps.garbage_probability": lambda: float(f"{rng.uniform(0.0, 0.3):.2g}"),
        "turntable.tx_drop_probability": lambda: float(f"{rng.uniform(0.0, 0.01):.2g}"),
        "turntable.rx_drop_probability": lambda: float(f"{rng.uniform(0.0, 0.01):.2g}"),
        "turntable.bus_off": lambda: windows(0.05, 3.0),
        "turntable.interlock_open": lambda: [[when(), length(0.1, 5.0)]],
        "turntable.overspeed": lambda: [when()],
        "turntable.encoder_glitch": lambda: [when()],
        "turntable.amplifier_fault": lambda: [when()],
        "turntable.drop_tx": lambda: [[when(), str(rng.choice(["TT_Status", "TT_State"])), int(rng.integers(1, 30))]],
        "turntable.drop_rx": lambda: [[when(), str(rng.choice(["TT_Command", "TT_Heartbeat"])), int(rng.integers(1, 8))]],
        "turntable.delay_tx": lambda: [[when(), "TT_State", length(0.01, 1.0), int(rng.integers(1, 5))]],
    }
    # the table's fatal faults end a leg by design: rarer, so most schedules test recovery
    weights = np.array([3.0 if not k.split(".")[1] in ("interlock_open", "overspeed", "encoder_glitch",
                                                       "amplifier_fault") else 1.0 for k in kinds])
    names = list(kinds)
    chosen = rng.choice(len(names), size=int(rng.integers(1, 5)), replace=False, p=weights / weights.sum())
    schedule: dict = {}
    for i in sorted(chosen):
        device, key = names[i].split(".")
        schedule.setdefault(device, {})[key] = kinds[names[i]]()
    if "stalls" in schedule.get("imu", {}):
        schedule["imu"]["stall_sequence_advances"] = bool(rng.random() < 0.7)
    if "outages" in schedule.get("gps", {}):
        schedule["gps"]["outage_silent"] = bool(rng.random() < 0.5)
    return schedule


def schedule_spec(schedule: dict) -> str:
    """The inline ``--faults`` text of a schedule (what `bench run --faults` takes)."""
    return ",".join(f"{device}.{key}={json.dumps(value, separators=(',', ':'))}"
                    for device, section in schedule.items() for key, value in section.items())


def _windows_of(schedule: dict, device: str, *keys: str) -> list[tuple[float, float]]:
    return [(float(a), float(a) + float(d)) for key in keys for a, d in schedule.get(device, {}).get(key, [])]


# --------------------------------------------------------------------------- invariants
@dataclass
class Violation:
    invariant: str
    detail: str


def check_run(run_dir: Path, schedule: dict | None = None, finished: bool = True) -> list[Violation]:
    """The record's invariants on one run directory (docs/reliability.md). ``schedule``: the
    faults injected (for the checks that compare what happened with what was done)."""
    from bench.log import RunLogReader

    out: list[Violation] = []
    try:
        summary = loads_strict((run_dir / SUMMARY).read_text())
    except (OSError, ValueError) as exc:
        return [Violation("summary-strict-json", f"{run_dir / SUMMARY}: {exc}")]
    schedule = schedule or {}
    for leg in summary.get("legs", []):
        label = f"leg {leg.get('leg')}"
        status = leg.get("status")
        if status not in LEG_STATUSES:
            out.append(Violation("leg-status", f"{label}: unknown status {status!r}"))
            continue
        if status == "running":
            if finished:
                out.append(Violation("leg-finished", f"{label}: still 'running' after the run ended"))
            continue
        cause = leg.get("cause") or ""
        if (status == "ok") == bool(cause) or "\n" in cause:
            out.append(Violation("leg-cause", f"{label}: status {status} with cause {cause!r}"))
        if status == "ok":
            duration, navigated = leg["duration_s"], leg["navigated_s"]
            if navigated < duration - 0.011 or leg["lost_s"] > 0 or leg["solution_invalid"]:
                out.append(Violation("ok-means-whole", f"{label}: ok with navigated {navigated} of {duration} s, "
                                     f"lost {leg['lost_s']} s, invalid {leg['solution_invalid']}"))
            nav_start = leg["nav_start_s"]
            for a, b in _windows_of(schedule, "imu", "stalls", "port_outages"):
                if b - a > 1.0 and a < nav_start + duration and b > nav_start - 1.0:
                    out.append(Violation("ok-means-whole", f"{label}: ok through an injected IMU outage {a:g}-{b:g} s "
                                         "longer than the nav loop bridges"))
        log_path = run_dir / Path(leg["log"]).name
        try:
            reader = RunLogReader(log_path)
            out += _check_log(reader, leg, schedule, label)
        except (OSError, ValueError) as exc:
            out.append(Violation("log-readable", f"{label}: {log_path}: {exc}"))
    return out


def _check_log(reader, leg: dict, schedule: dict, label: str) -> list[Violation]:
    out = []
    report = reader.scan()
    if not report.complete:
        out.append(Violation("log-complete", f"{label}: log not closed ({report.describe()})"))
    events = list(reader.events())
    if not events or not events[-1].message.startswith(f"leg {leg['leg']} {leg['status']}"):
        last = events[-1].message if events else None
        out.append(Violation("log-ends-with-verdict", f"{label}: last event {last!r}, summary says {leg['status']}"))
    statuses = list(reader.table_statuses())
    if statuses:
        final = statuses[-1]
        if abs(math.degrees(final.rate_rad_s)) > AT_REST_DPS:
            out.append(Violation("log-ends-at-rest", f"{label}: last table status {final.mode.name} at "
                                 f"{math.degrees(final.rate_rad_s):.4f} °/s"))
        if final.mode.name != leg.get("table_final_mode"):
            out.append(Violation("log-matches-summary", f"{label}: log ends {final.mode.name}, summary says "
                                 f"{leg.get('table_final_mode')}"))
    end_s = statuses[-1].time_s if statuses else 0.0
    begin_s = statuses[0].time_s if statuses else 0.0  # a real device's clock may have run long before
    outages: dict[str, list] = {"imu": [], "table": [], "gps": []}
    for e in events:
        device, _, kind = e.name.partition(".")
        if kind == "outage" and device in outages:
            outages[device].append(e.data)
    counters = leg.get("counters", {})
    for device, key in (("imu", "imu_outages"), ("table", "table_status_outages"), ("gps", "gps_outages")):
        if counters.get(key) != len(outages[device]):
            out.append(Violation("counter-matches-events", f"{label}: {key} {counters.get(key)} but "
                                 f"{len(outages[device])} {device}.outage events"))
    injected = {"imu": _windows_of(schedule, "imu", "stalls", "port_outages"),
                "gps": _windows_of(schedule, "gps", "outages"),
                "table": _windows_of(schedule, "turntable", "bus_off")}
    minimum = {"imu": IMU_WINDOW_MIN_S, "gps": GPS_WINDOW_MIN_S, "table": BUS_OFF_MIN_S}
    allowance = {"imu": IMU_RETURN_ALLOWANCE_S, "gps": GPS_RETURN_ALLOWANCE_S, "table": TABLE_RETURN_ALLOWANCE_S}
    # every injected outage that the leg lived through is an event covering it
    for device, windows in injected.items():
        for a, b in windows:
            if b - a < minimum[device] or b > end_s - allowance[device] or a < begin_s:
                continue
            if not any(o["start_s"] <= a + allowance[device] and o["end_s"] >= b - allowance[device]
                       for o in outages[device]):
                out.append(Violation("fault-is-an-event", f"{label}: injected {device} outage {a:g}-{b:g} s "
                                     "has no outage event"))
    # and data comes back by itself: every outage ends within its cause's window plus the reconnect time
    for device, events_ in outages.items():
        for o in events_:
            causes = [(a, b) for a, b in injected[device] if a - allowance[device] <= o["end_s"]
                      and o["start_s"] <= b + allowance[device]]
            if device == "table":  # a stopped emulator clock is no cause; bus-off is, and so are dropped statuses
                drops = [(float(t), float(t) + int(n) * 0.01 + 0.02)
                         for t, name, n in schedule.get("turntable", {}).get("drop_tx", []) if name == "TT_Status"]
                causes += [(a, b) for a, b in drops if a - 0.1 <= o["end_s"] and o["start_s"] <= b + 0.1]
            if device == "gps" and any(schedule.get("gps", {}).get(k, 0) > 0
                                       for k in ("bad_checksum_probability", "garbage_probability")):
                continue  # corrupt sentences lose whole epochs at random, several in a row at times
            if not causes:
                out.append(Violation("no-unexplained-outage", f"{label}: {device} outage {o['start_s']:.3f}-"
                                     f"{o['end_s']:.3f} s with no injected cause"))
            elif o.get("open") and max(b for _, b in causes) < o["end_s"] - allowance[device]:
                out.append(Violation("data-comes-back", f"{label}: {device} data never came back after "
                                     f"{max(b for _, b in causes):g} s"))
            elif not o.get("open") and o["end_s"] > max(b for _, b in causes) + allowance[device]:
                out.append(Violation("data-comes-back", f"{label}: {device} outage ended {o['end_s']:.3f} s, "
                                     f"{o['end_s'] - max(b for _, b in causes):.3f} s after its cause"))
    return out


def record_digest(run_dir: Path) -> str:
    """What must be bit-identical between two runs with the same seed and schedule: every logged
    row (IMU samples, table statuses and states, GPS fixes, nav solutions, events, raw CAN) and the
    summary less its wall-clock fields. Rows, not messages: how rows are batched into messages and
    chunks follows the writer's wall-clock flushes."""
    from bench.log import RunLogReader

    h = hashlib.sha256()
    summary = loads_strict((run_dir / SUMMARY).read_text())
    for leg in summary["legs"]:
        kept = {k: v for k, v in leg.items() if k not in WALL_FIELDS + ("log", "attempts")}
        h.update(dumps(kept, sort_keys=True).encode())
        reader = RunLogReader(run_dir / Path(leg["log"]).name)
        for block in reader.imu_blocks():
            h.update(block.samples.tobytes())
        for rows in (reader.table_statuses(), reader.table_states(), reader.gps_fixes(), reader.nav_solutions(),
                     reader.can_frames()):
            for row in rows:
                h.update(repr(row).encode())
        for event in reader.events():
            h.update(repr((event.time_s, event.name, event.level, event.message)).encode())
    return h.hexdigest()


# --------------------------------------------------------------------------- running schedules
@dataclass
class ChaosOptions:
    campaign_path: str
    leg_duration_s: float = 120.0
    alignment_s: float | None = None  # None: the campaign's
    kills: bool = False
    keep_dir: Path | None = None


def _short_campaign(campaign, opts: ChaosOptions, legs: int = 1):
    leg = campaign.legs[0]
    alignment = campaign.alignment_s if opts.alignment_s is None else opts.alignment_s
    return dataclasses.replace(campaign, alignment_s=alignment,
                               legs=tuple(dataclasses.replace(leg, index=i, duration_s=opts.leg_duration_s)
                                          for i in range(legs)))


def run_schedule(campaign, seed: int, schedule: dict, opts: ChaosOptions, work: Path,
                 determinism: bool = False) -> list[Violation]:
    """One schedule in this process on the virtual bench; the record's invariants."""
    from bench.run.runner import RunOptions, run_campaign

    short = _short_campaign(campaign, opts)
    spec = schedule_spec(schedule) or None
    run_dir = work / f"s{seed}"
    run_campaign(short, RunOptions(run_dir=run_dir, faults=spec, seed=seed, progress=False))
    violations = check_run(run_dir, schedule)
    if determinism:
        again = work / f"s{seed}-again"
        run_campaign(short, RunOptions(run_dir=again, faults=spec, seed=seed, progress=False))
        if record_digest(run_dir) != record_digest(again):
            violations.append(Violation("deterministic", "two runs with the same seed and schedule differ"))
        shutil.rmtree(again, ignore_errors=True)
    return violations


def run_killed_schedule(seed: int, schedule: dict, opts: ChaosOptions, work: Path) -> list[Violation]:
    """``bench run`` of a two-leg campaign killed with SIGKILL at a random instant, then resumed:
    the summary stays strict JSON at the kill, no finished leg or log is touched by the resume."""
    rng = np.random.default_rng([20261218, seed])
    campaign_file = work / f"k{seed}.toml"
    campaign_file.write_text(_two_leg_campaign_text(opts))
    run_dir = work / f"k{seed}"
    spec = schedule_spec(schedule)
    args = [sys.executable, "-m", "bench.cli", "run", str(campaign_file), "--seed", str(seed), "--json"]
    args += ["--faults", spec] if spec else []
    proc = subprocess.Popen(args + ["-o", str(run_dir)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    kill_after = float(rng.uniform(0.5, 12.0))
    try:
        proc.wait(timeout=kill_after)
        killed = False
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        killed = True
    out: list[Violation] = []
    if not (run_dir / SUMMARY).exists():
        if killed and proc.returncode == -signal.SIGKILL:
            return out  # killed before the run claimed its directory: nothing to keep
        return [Violation("summary-exists", f"no summary after exit {proc.returncode}")]
    out += [dataclasses.replace(v, invariant=f"at-kill:{v.invariant}")
            for v in check_run(run_dir, schedule, finished=not killed) if v.invariant == "summary-strict-json"]
    before = loads_strict((run_dir / SUMMARY).read_text()) if not out else {"legs": []}
    finished = {leg["leg"]: leg for leg in before["legs"] if leg["status"] not in ("running",)}
    files = {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in run_dir.iterdir()
             if p.suffix == ".mcap"}
    resume = subprocess.run(args + ["--resume", str(run_dir)], capture_output=True, text=True, timeout=600)
    if "Traceback" in resume.stderr:
        out.append(Violation("no-traceback", resume.stderr.strip().splitlines()[-1]))
    after = loads_strict((run_dir / SUMMARY).read_text())
    legs_after = {leg["leg"]: leg for leg in after["legs"]}
    for number, leg in finished.items():
        if leg["status"] == "ok" and legs_after.get(number) != leg:
            out.append(Violation("resume-keeps-ok-legs", f"leg {number}: its entry changed on resume"))
    for name, stamp in files.items():
        path = run_dir / name
        if not path.exists() or (path.stat().st_size, path.stat().st_mtime_ns) != stamp:
            out.append(Violation("nothing-overwritten", f"{name} changed or vanished on resume"))
    if set(legs_after) != {1, 2}:
        out.append(Violation("resume-completes", f"legs after resume: {sorted(legs_after)}"))
    out += check_run(run_dir, schedule)
    return out


def _two_leg_campaign_text(opts: ChaosOptions) -> str:
    text = Path(opts.campaign_path).read_text()
    import tomllib

    doc = tomllib.loads(text)
    leg = dict(doc["legs"][0], duration=f"{opts.leg_duration_s:g}s")
    doc["legs"] = [leg, dict(leg)]
    if opts.alignment_s is not None:
        doc.setdefault("alignment", {})["duration"] = f"{opts.alignment_s:g}s"
    doc.pop("devices", None)
    imu = doc.get("imu", {})
    spec = imu.get("spec")
    if isinstance(spec, str) and spec.endswith(".toml") and not Path(spec).is_absolute():
        imu["spec"] = str((Path(opts.campaign_path).parent / spec).resolve())
    return _to_toml(doc)


def _to_toml(doc: dict) -> str:
    """The few shapes a campaign has: top-level scalars, tables of scalars and arrays, [[legs]]."""
    def value(v) -> str:
        return json.dumps(v) if not isinstance(v, bool) else ("true" if v else "false")
    lines = [f"{k} = {value(v)}" for k, v in doc.items() if not isinstance(v, (dict, list)) or
             (isinstance(v, list) and v and not isinstance(v[0], dict))]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {value(vv)}" for kk, vv in v.items() if not isinstance(vv, dict)]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for row in v:
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {value(vv)}" for kk, vv in row.items()]
    return "\n".join(lines) + "\n"


def shrink(campaign, seed: int, schedule: dict, invariant: str, opts: ChaosOptions, work: Path,
           budget: int = 24) -> dict:
    """Greedily drop whole faults, then window rows, while the same invariant still fails."""
    def items(s):
        for device, section in s.items():
            for key, v in section.items():
                yield device, key, None
                if isinstance(v, list) and len(v) > 1:
                    for i in range(len(v)):
                        yield device, key, i

    def without(s, device, key, row):
        t = json.loads(json.dumps(s))
        if row is None:
            del t[device][key]
            if not t[device]:
                del t[device]
        else:
            del t[device][key][row]
        return t

    best, tries, changed = schedule, 0, True
    while changed and tries < budget:
        changed = False
        for device, key, row in list(items(best)):
            if tries >= budget:
                break
            candidate = without(best, device, key, row)
            tries += 1
            sub = Path(tempfile.mkdtemp(prefix=f"shrink{tries}-", dir=work))
            if any(v.invariant == invariant for v in run_schedule(campaign, seed, candidate, opts, sub)):
                best, changed = candidate, True
                break
    return best


def replay_command(opts: ChaosOptions, seed: int) -> str:
    parts = ["bench", "chaos", opts.campaign_path, "--replay", str(seed), "--leg-duration", f"{opts.leg_duration_s:g}s"]
    if opts.alignment_s is not None:
        parts += ["--alignment", f"{opts.alignment_s:g}s"]
    if opts.kills:
        parts.append("--kills")
    return " ".join(shlex.quote(p) for p in parts)


def run_chaos(campaign, opts: ChaosOptions, schedules: int, seed: int, replay: int | None = None,
              shrink_budget: int = 24, progress=None, on_violation=None) -> dict:
    cpu0 = time.process_time()
    children0 = os.times()
    wall0 = time.perf_counter()
    seeds = [replay] if replay is not None else [seed + i for i in range(schedules)]
    total_s = (campaign.alignment_s if opts.alignment_s is None else opts.alignment_s) + opts.leg_duration_s
    violations = []
    kills = 0
    work = Path(tempfile.mkdtemp(prefix="rsins-chaos-"))
    try:
        for n, s in enumerate(seeds):
            schedule = draw_schedule(s, total_s)
            sub = work / f"run{s}"
            sub.mkdir()
            found = run_schedule(campaign, s, schedule, opts, sub, determinism=(n % 10 == 0))
            if opts.kills:
                kills += 1
                found += run_killed_schedule(s, schedule, opts, sub)
            for v in found:
                shrunk = schedule
                if shrink_budget and v.invariant != "deterministic" and not v.invariant.startswith("at-kill") \
                        and v.invariant not in ("resume-keeps-ok-legs", "nothing-overwritten", "resume-completes"):
                    shrunk = shrink(campaign, s, schedule, v.invariant, opts, sub, shrink_budget)
                violations.append({"seed": s, "schedule": schedule_spec(schedule), "minimal": schedule_spec(shrunk),
                                   "invariant": v.invariant, "detail": v.detail, "replay": replay_command(opts, s)})
                if on_violation:
                    on_violation(violations[-1])
            if opts.keep_dir is not None and (found or replay is not None):
                shutil.copytree(sub, opts.keep_dir / f"run{s}", dirs_exist_ok=True)
            shutil.rmtree(sub, ignore_errors=True)
            if progress:
                progress(n + 1, len(seeds), len(violations))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    children = os.times()
    cpu_s = (time.process_time() - cpu0) + (children.children_user - children0.children_user) + \
        (children.children_system - children0.children_system)
    return {"campaign": opts.campaign_path, "schedules": len(seeds), "seed": seed, "kills": kills,
            "leg_duration_s": opts.leg_duration_s, "violations": violations, "cpu_s": round(cpu_s, 2),
            "wall_s": round(time.perf_counter() - wall0, 2),
            "schedules_per_cpu_minute": round(len(seeds) / (cpu_s / 60.0), 2) if cpu_s > 0 else None}


# --------------------------------------------------------------------------- CLI
def add_parser(subparsers) -> None:

    p = subparsers.add_parser("chaos", help="random fault schedules on the virtual bench, checked against the "
                                            "record's invariants")
    p.add_argument("campaign", help="campaign TOML (its first leg, shortened, is run)")
    p.add_argument("--schedules", type=argument(checks.integer, "schedules", minimum=0), default=20, help="how many schedules (default 20)")
    p.add_argument("--seed", type=argument(checks.integer, "seed", minimum=0), default=0, help="first schedule's seed; schedule i has seed+i")
    p.add_argument("--replay", type=argument(checks.integer, "replay", minimum=0), help="run the one schedule of this seed and keep its run (-o)")
    p.add_argument("--kills", action="store_true", help="also kill -9 a `bench run` of each schedule and resume it")
    p.add_argument("--leg-duration", type=argument(checks.duration_s, "leg-duration"), default=120.0, help="navigation time per leg (default 2m)")
    p.add_argument("--alignment", type=argument(checks.duration_s, "alignment"), help="alignment time (default: the campaign's)")
    p.add_argument("--shrink-budget", type=argument(checks.integer, "shrink-budget", minimum=0), default=24, help="runs spent shrinking a failing schedule")
    p.add_argument("-o", "--output", help="keep the run directories of failing (or replayed) schedules here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_chaos)


def cmd_chaos(args) -> int:
    from bench.run.campaign import MIN_ALIGNMENT_S, load_campaign

    campaign = load_campaign(args.campaign)
    if args.alignment is not None and args.alignment < MIN_ALIGNMENT_S:
        raise ValueError(f"alignment: must be at least {MIN_ALIGNMENT_S:g} s")
    campaign.check_duration(args.leg_duration, "leg-duration")
    keep = Path(args.output) if args.output else None
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
    opts = ChaosOptions(args.campaign, args.leg_duration, args.alignment, args.kills, keep)

    def progress(done, total, violations):
        if not args.json and sys.stderr.isatty():
            print(f"\rchaos: {done}/{total} schedules, {violations} violations", end="", file=sys.stderr, flush=True)

    result = run_chaos(campaign, opts, args.schedules, args.seed, args.replay, args.shrink_budget, progress)
    if args.json:
        print(dumps(result))
    else:
        if sys.stderr.isatty():
            print(file=sys.stderr)
        print(f"{result['schedules']} schedules ({result['kills']} with kill -9 and resume), "
              f"{len(result['violations'])} violations, {result['cpu_s']:.1f} s CPU "
              f"({result['schedules_per_cpu_minute']} schedules per CPU-minute)")
        for v in result["violations"]:
            print(f"seed {v['seed']}: {v['invariant']}: {v['detail']}\n  schedule {v['schedule']}\n"
                  f"  minimal  {v['minimal']}\n  replay   {v['replay']}")
    return 1 if result["violations"] else 0
