"""A run's record: the run directory, its strict-JSON summary, what makes a leg ``ok``, and the
checks a resume makes before it touches anything.

The record's promises (docs/reliability.md): summary.json is RFC 8259 JSON (no NaN: ``null``),
replaced atomically so a kill at any instant leaves the previous or the next version, and it
always lists every leg that finished; a finished leg's log is never rewritten (each attempt gets a
file of its own); a resume refuses a run made with another campaign file, seed, duration override
or fault schedule unless forced.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

from bench.strict_json import dumps, loads_strict

SUMMARY = "summary.json"
SUMMARY_RESERVE_BYTES = 64 * 1024
LEG_STATUSES = ("ok", "degraded", "failed", "aborted", "interrupted", "running")
# what makes a run what it is: a resume with any of these changed would mix two runs in one record
IDENTITY_FIELDS = ("campaign_sha256", "mode", "seed", "duration_override_s", "faults")
_SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


class RecordError(ValueError):
    """A run directory or summary that cannot be used as asked; the message names the field."""


# --------------------------------------------------------------------------- one leg's record
@dataclass(frozen=True)
class LegRecord:
    """One attempt of one leg, as summary.json lists it (in this order). SI, and the unit in the
    name where it is not; None where a leg has no such value (never navigated, no truth)."""

    leg: int  # 1-based
    rate_dps: float
    accel_dps2: float
    dwell_s: float
    scheme: str
    imu_spec: str
    seed: int
    faults: str | None  # the fault spec as given (virtual bench)
    duration_s: float  # of navigation, after the alignment
    nav_start_s: float | None  # the alignment's end, on the IMU's time line
    navigated_s: float  # from the alignment's end to the leg's end; the stop's seconds do not count
    lost_s: float  # IMU data lost in outages longer than the nav loop bridges, within the navigation window
    max_position_error_nmi: float | None  # against GPS
    final_position_error_nmi: float
    max_position_error_m: float | None
    truth: dict | None  # the same against the true position (virtual bench)
    ship_heading_error: dict | None  # INS ship heading minus a dual-antenna GNSS heading (max_abs/final/rms, °)
    alignment: dict  # heading, its sigma and (virtual) its error, degrees
    solution_invalid: bool
    table_final_mode: str | None
    table_final_rate_dps: float | None
    nav_events: dict[str, int]
    scheme_events: dict[str, int]
    counters: dict[str, int]  # every fault, gap, retry and reconnect (docs/reliability.md)
    wall_s: float
    simulated_s: float  # clock time of the leg (wall time on hardware)
    real_time_factor: float | None
    latency_ms: dict | None  # hardware: frame arrival -> nav state updated
    status: str  # one of LEG_STATUSES
    cause: str
    log: str

    def __post_init__(self):
        if self.status not in LEG_STATUSES:
            raise ValueError(f"status: {self.status!r} is not one of {', '.join(LEG_STATUSES)}")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


# --------------------------------------------------------------------------- summary file
def write_summary(run_dir: Path, summary: dict) -> None:
    """Atomically (write + fsync + rename); if the disk is full, in place over the space reserved before.

    The file is padded with whitespace (still valid JSON) to a fixed size, so rewriting it in
    place needs no new disk blocks: a full disk can still be told why the run stopped.
    """
    text = dumps(summary, indent=2)
    text += " " * max(0, SUMMARY_RESERVE_BYTES - len(text) - 1) + "\n"
    path, tmp = run_dir / SUMMARY, run_dir / (SUMMARY + ".tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())  # the rename must never publish a file whose data is not on disk
        os.replace(tmp, path)  # a kill never leaves half a summary
    except OSError:
        tmp.unlink(missing_ok=True)
        with open(path, "r+") as f:
            f.write(text)
            f.truncate()


def read_summary(run_dir: Path, field: str = "resume") -> dict:
    path = Path(run_dir) / SUMMARY
    try:
        summary = loads_strict(path.read_text())
    except FileNotFoundError:
        raise RecordError(f"{field}: {run_dir} has no {SUMMARY}") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise RecordError(f"{field}: {path} is not a readable summary ({exc})") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("legs"), list):
        raise RecordError(f"{field}: {path} has no list of legs")
    return summary


# --------------------------------------------------------------------------- run directory
def check_run_name(name: str) -> str:
    """A campaign name becomes a directory under runs/: one plain path component."""
    if not _SAFE_NAME.fullmatch(name) or name in (".", ".."):
        raise RecordError(f"name: {name!r} must be letters, digits, '.', '_' or '-' (it names the run directory)")
    return name


def claim_new_run_dir(run_dir: Path) -> None:
    """Create ``run_dir`` for a new run; a directory that holds anything is refused untouched."""
    if run_dir.exists():
        if not run_dir.is_dir():
            raise RecordError(f"output: {run_dir} exists and is not a directory")
        if any(run_dir.iterdir()):
            raise RecordError(f"output: {run_dir} is not empty; a new run needs a new directory "
                              f"(or continue that run with --resume {run_dir})")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RecordError(f"output: cannot create {run_dir}: {exc.strerror or exc}") from None


def new_log_path(run_dir: Path, leg_number: int) -> Path:
    """The first attempt's log is legN.mcap; later attempts (retry, resume) get legN-attemptK.mcap,
    so a log that exists — finished, failed or cut by a kill — is never overwritten."""
    path = run_dir / f"leg{leg_number}.mcap"
    attempt = 1
    while path.exists():
        attempt += 1
        path = run_dir / f"leg{leg_number}-attempt{attempt}.mcap"
    return path


def identity_differences(recorded: dict, wanted: dict) -> list[str]:
    """``field: recorded -> wanted`` for each identity field that differs."""
    out = []
    for key in IDENTITY_FIELDS:
        a, b = recorded.get(key), wanted.get(key)
        if a != b:
            label = "campaign file" if key == "campaign_sha256" else key.replace("_", "-")
            shown = ("it, or an IMU spec or calibration it names, changed since the run" if key == "campaign_sha256"
                     else f"the run used {json.dumps(a)}, now {json.dumps(b)}")
            out.append(f"{label}: {shown}")
    return out


# --------------------------------------------------------------------------- a leg's status
def judge_leg(status: str, cause: str, duration_s: float, navigated_s: float, lost_s: float,
              solution_invalid: bool, tolerance_s: float, heading_sigma_deg: float | None = None,
              max_heading_sigma_deg: float = math.inf) -> tuple[str, str]:
    """Status and cause of a leg that ran to its end (``status`` ok) or stopped (failed/aborted).

    ``ok`` only when the leg navigated its whole duration with every IMU gap bridged within the
    nav loop's limits; a leg that ran to its end with less is ``degraded``, with the lost seconds."""
    if status != "ok":
        return status, cause
    reasons = []
    short_s = duration_s - navigated_s
    if short_s > tolerance_s:
        reasons.append(f"navigated {navigated_s:.1f} of {duration_s:g} s")
    if lost_s > 0:
        reasons.append(f"{lost_s:.2f} s of IMU data lost beyond the nav loop's bridging")
    if solution_invalid:
        reasons.append("solution invalid")
    if heading_sigma_deg is not None and not heading_sigma_deg <= max_heading_sigma_deg:
        reasons.append(f"alignment heading sigma {heading_sigma_deg:.3f}° above the campaign's "
                       f"{max_heading_sigma_deg:g}° limit")
    if reasons:
        return "degraded", "; ".join(reasons)
    return "ok", ""
