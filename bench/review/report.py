"""`bench report RUN_DIR|LOG.mcap … [--json] [-o DIR]`: the paper's Table-11 summary per leg.

Per leg: table rate and acceleration, duration, max and final horizontal
position error in nmi (and, for a leg shorter than 72 h, both scaled linearly to
nmi per 72 h, labelled so), and what the error is made of: a least-squares fit of

    error(t) = offset + ramp·t + A_s·sin(2π t/P_s + φ_s) + A_e·sin(2π t/P_e + φ_e)

with both periods fitted, not assumed (starting from the Schuler period 84.4 min
and the Earth period 24 h). A leg shorter than one 24 h period cannot separate
the Earth term from the ramp: it is then left out and the report says so (and
likewise the Schuler term below 1.5 Schuler periods).

Writes report.json, report.md and PNG plots (position error per leg with the
fit, all legs overlaid, velocity error) into ``-o DIR``. Each log is streamed
once (nav solutions, GPS fixes for the velocity error, table status only when the
log's metadata lacks the leg's rate), never loaded whole; a truncated log is
reported up to its last readable chunk and marked so.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from bench.log import (
    TOPIC_GPS_FIX,
    TOPIC_NAV_SOLUTION,
    TOPIC_TABLE_STATUS,
    RunLogReader,
)
from bench.review.gps_reference import GPS_FIELDS, gps_velocity_fixes, held_gps_velocity
from bench.strict_json import dumps
from nav.earth import NMI_M, SCHULER_PERIOD_S

HOUR_S = 3600.0
REFERENCE_DURATION_S = 72 * HOUR_S  # the paper's legs
EARTH_PERIOD_S = 24 * HOUR_S
SCHULER_BOUNDS_S = (60 * 60.0, 110 * 60.0)
EARTH_BOUNDS_S = (16 * HOUR_S, 32 * HOUR_S)
MIN_SCHULER_PERIODS = 1.5
MIN_EARTH_PERIODS = 1.0
FIT_BIN_S = 60.0  # the fit runs on 1-minute means: 4320 points for 72 h


# =========================================================================== reading
@dataclass
class LegData:
    path: Path
    label: str
    time_s: np.ndarray  # since the leg's first nav solution
    position_error_m: np.ndarray  # horizontal, INS minus GPS
    velocity_error_east_mps: np.ndarray
    velocity_error_north_mps: np.ndarray
    ship_heading_error_rad: np.ndarray  # INS minus a dual-antenna GNSS heading, one per GNSS epoch (may be empty)
    rate_dps: float | None
    accel_dps2: float | None
    rate_source: str
    recovery: str
    complete: bool
    readable_fraction: float


def _float_or_none(text) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def read_leg_errors(path: Path, label: str, run_summary: dict | None = None) -> LegData:
    """One streaming pass: nav solutions (+ GPS velocity; + table status if needed)."""
    reader = RunLogReader(path)  # NotMcapError, one line, for a foreign file
    run = reader.metadata().get("rsins.run", {})
    rate_dps, accel_dps2 = _float_or_none(run.get("rate_dps")), _float_or_none(run.get("accel_dps2"))
    rate_source = "log metadata"
    if rate_dps is None and run_summary:
        rate_dps = _float_or_none(run_summary.get("rate_dps"))
        accel_dps2 = _float_or_none(run_summary.get("accel_dps2"))
        rate_source = "summary.json"
    need_table = rate_dps is None
    topics = [TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX] + ([TOPIC_TABLE_STATUS] if need_table else [])
    times, errors, vel_e, vel_n, heading_errors = [], [], [], [], []
    held_en_mps = np.zeros(2)  # 0 before the first fix
    table_rate_parts, table_time_parts = [], []
    fields = {TOPIC_NAV_SOLUTION: ["time_s", "position_error_horizontal_m", "vel_east_mps", "vel_north_mps",
                                   "ship_heading_error_rad"],
              TOPIC_TABLE_STATUS: ["time_s", "rate_rad_s"], TOPIC_GPS_FIX: GPS_FIELDS}
    for batches in reader.read_chunks(topics, fields):
        fix_order, fix_velocity, _ = gps_velocity_fixes(b for b in batches if b.topic == TOPIC_GPS_FIX)
        for batch in batches:
            if batch.topic == TOPIC_NAV_SOLUTION:
                gps_east, gps_north = held_gps_velocity(batch, fix_order, fix_velocity, held_en_mps)
                times.append(batch["time_s"])
                errors.append(batch["position_error_horizontal_m"])
                vel_e.append(batch["vel_east_mps"] - gps_east)
                vel_n.append(batch["vel_north_mps"] - gps_north)
                heading = batch["ship_heading_error_rad"]
                if len(heading) == len(batch["time_s"]):  # an older log has no such column
                    heading_errors.append(heading[np.isfinite(heading)])
            elif batch.topic == TOPIC_TABLE_STATUS:
                # 10 Hz is plenty for rate and acceleration: every 10th row of each message.
                row_in_message = np.arange(int(batch.rows.sum())) - np.repeat(batch.row_start, batch.rows)
                every_tenth = row_in_message % 10 == 0
                table_time_parts.append(batch["time_s"][every_tenth])
                table_rate_parts.append(batch["rate_rad_s"][every_tenth])
        if len(fix_order):
            held_en_mps = fix_velocity[-1]
    report = reader.report
    if need_table:
        rate_dps, accel_dps2, rate_source = _rate_from_table(table_time_parts, table_rate_parts)
    t = np.concatenate(times) if times else np.empty(0)
    state = ("complete" if report.complete else
             f"truncated ({report.stop_reason}): recovered {report.readable_bytes:,} of {report.file_bytes:,} bytes")
    return LegData(path=path, label=label, time_s=t - (t[0] if len(t) else 0.0),
                   position_error_m=np.concatenate(errors) if errors else np.empty(0),
                   velocity_error_east_mps=np.concatenate(vel_e) if vel_e else np.empty(0),
                   velocity_error_north_mps=np.concatenate(vel_n) if vel_n else np.empty(0),
                   ship_heading_error_rad=np.concatenate(heading_errors) if heading_errors else np.empty(0),
                   rate_dps=rate_dps, accel_dps2=accel_dps2, rate_source=rate_source, recovery=state,
                   complete=report.complete, readable_fraction=report.readable_bytes / max(1, report.file_bytes))


def _rate_from_table(time_parts, rate_parts) -> tuple[float | None, float | None, str]:
    if not time_parts:
        return None, None, "unknown (no table status in the log)"
    t, rate = np.concatenate(time_parts), np.degrees(np.concatenate(rate_parts))
    rate_dps = float(np.median(np.abs(rate)))
    accel = np.abs(np.diff(rate) / np.maximum(np.diff(t), 1e-9)) if len(t) > 1 else np.zeros(1)
    return rate_dps, float(np.max(accel)) if len(accel) else None, "table status (median rate, peak acceleration)"


# =========================================================================== fit
@dataclass
class Oscillation:
    period_s: float
    amplitude_nmi: float
    phase_rad: float

    @property
    def period_min(self) -> float:
        return self.period_s / 60

    @property
    def period_h(self) -> float:
        return self.period_s / HOUR_S


@dataclass
class ErrorFit:
    offset_nmi: float
    ramp_nmi_per_h: float
    schuler: Oscillation | None
    earth: Oscillation | None
    rms_residual_nmi: float
    notes: list[str] = field(default_factory=list)

    def model_nmi(self, time_s: np.ndarray) -> np.ndarray:
        out = self.offset_nmi + self.ramp_nmi_per_h * time_s / HOUR_S
        for term in (self.schuler, self.earth):
            if term is not None:
                out = out + term.amplitude_nmi * np.sin(2 * np.pi * time_s / term.period_s + term.phase_rad)
        return out


def _design(time_s: np.ndarray, periods_s) -> np.ndarray:
    columns = [np.ones_like(time_s), time_s / HOUR_S]
    for period_s in periods_s:
        phase = 2 * np.pi * time_s / period_s
        columns += [np.sin(phase), np.cos(phase)]
    return np.column_stack(columns)


def _linear(time_s, error_nmi, periods_s):
    design = _design(time_s, periods_s)
    coefficients, *_ = np.linalg.lstsq(design, error_nmi, rcond=None)
    return coefficients, error_nmi - design @ coefficients


def bin_means(time_s: np.ndarray, values: np.ndarray, bin_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Means per ``bin_s`` bin, NaNs (no GPS) ignored; empty bins dropped."""
    keep = np.isfinite(time_s) & np.isfinite(values)
    time_s, values = time_s[keep], values[keep]
    if len(time_s) == 0:
        return time_s, values
    index = np.floor((time_s - time_s[0]) / bin_s).astype(np.int64)
    counts = np.bincount(index)
    used = counts > 0
    return (np.bincount(index, time_s)[used] / counts[used], np.bincount(index, values)[used] / counts[used])


def fit_error(time_s: np.ndarray, error_nmi: np.ndarray) -> ErrorFit | None:
    """Ramp + Schuler + Earth sinusoids by variable projection: the periods are the only
    nonlinear unknowns (grid, then least_squares); offset, ramp and the sin/cos pairs
    are solved linearly for each trial."""
    from scipy.optimize import least_squares

    duration_s = float(time_s[-1] - time_s[0]) if len(time_s) else 0.0
    notes = []
    if len(time_s) < 8:
        return None
    fit_schuler = duration_s >= MIN_SCHULER_PERIODS * SCHULER_PERIOD_S
    fit_earth = duration_s >= MIN_EARTH_PERIODS * EARTH_PERIOD_S
    if not fit_earth:
        notes.append(f"leg of {duration_s / HOUR_S:.1f} h is shorter than one 24 h period: the Earth (24 h) term "
                     "cannot be separated from the ramp and is not fitted (it is absorbed in the ramp)")
    if not fit_schuler:
        notes.append(f"leg of {duration_s / 60:.0f} min is shorter than {MIN_SCHULER_PERIODS:g} Schuler periods: "
                     "the Schuler term is not fitted")
    bounds = ([SCHULER_BOUNDS_S] if fit_schuler else []) + ([EARTH_BOUNDS_S] if fit_earth else [])
    periods = np.array(([SCHULER_PERIOD_S] if fit_schuler else []) + ([EARTH_PERIOD_S] if fit_earth else []))
    if len(periods):
        if fit_schuler:  # coarse grid first: the Schuler residual surface has side minima
            grid = np.arange(SCHULER_BOUNDS_S[0], SCHULER_BOUNDS_S[1], 15.0)
            costs = [np.sum(_linear(time_s, error_nmi, np.r_[p, periods[1:]])[1] ** 2) for p in grid]
            periods[0] = grid[int(np.argmin(costs))]
        result = least_squares(lambda p: _linear(time_s, error_nmi, p)[1], periods,
                               bounds=([b[0] for b in bounds], [b[1] for b in bounds]), x_scale=periods,
                               xtol=1e-12, ftol=1e-12)
        periods = result.x
    coefficients, residual = _linear(time_s, error_nmi, periods)
    terms = []
    for k, period_s in enumerate(periods):
        a, b = coefficients[2 + 2 * k], coefficients[3 + 2 * k]  # a sin + b cos = A sin(x + φ)
        terms.append(Oscillation(float(period_s), float(math.hypot(a, b)), float(math.atan2(b, a))))
    schuler = terms.pop(0) if fit_schuler else None
    earth = terms.pop(0) if fit_earth else None
    for term, name, bound in ((schuler, "Schuler", SCHULER_BOUNDS_S), (earth, "Earth", EARTH_BOUNDS_S)):
        if term is not None and min(abs(term.period_s - bound[0]), abs(term.period_s - bound[1])) < 1e-3 * bound[1]:
            notes.append(f"the fitted {name} period sits on its search bound: the term is not well resolved")
    return ErrorFit(float(coefficients[0]), float(coefficients[1]), schuler, earth,
                    float(np.sqrt(np.mean(residual ** 2))), notes)


# =========================================================================== summary
@dataclass
class LegSummary:
    label: str
    log: str
    rate_dps: float | None
    accel_dps2: float | None
    rate_source: str
    duration_h: float
    max_error_nmi: float
    final_error_nmi: float
    scaled_to_72h: dict | None  # only for legs shorter than 72 h
    fit: dict | None
    recovery: str
    complete: bool
    ship_heading_error: dict | None = None  # rms / max abs (°) against a dual-antenna GNSS heading


def summarize(leg: LegData) -> tuple[LegSummary, ErrorFit | None]:
    t, e_nmi = leg.time_s, leg.position_error_m / NMI_M
    finite = np.isfinite(e_nmi)
    duration_s = float(t[-1]) if len(t) else 0.0
    max_nmi = float(np.max(e_nmi[finite])) if finite.any() else float("nan")
    final_nmi = float(e_nmi[finite][-1]) if finite.any() else float("nan")
    scaled = None
    if 0 < duration_s < 0.99 * REFERENCE_DURATION_S:  # a 72 h leg ends a sample short of 72 h
        factor = REFERENCE_DURATION_S / duration_s
        scaled = {"label": f"scaled linearly to 72 h from {duration_s / HOUR_S:.2f} h",
                  "max_error_nmi_per_72h": max_nmi * factor, "final_error_nmi_per_72h": final_nmi * factor}
    bin_s = min(FIT_BIN_S, max(duration_s / 2000, 0.1))
    fit = fit_error(*bin_means(t, e_nmi, bin_s))
    fit_dict = None
    if fit is not None:
        fit_dict = {"offset_nmi": fit.offset_nmi, "ramp_nmi_per_h": fit.ramp_nmi_per_h,
                    "rms_residual_nmi": fit.rms_residual_nmi, "notes": fit.notes,
                    "schuler": None if fit.schuler is None else {
                        "period_min": fit.schuler.period_min, "amplitude_nmi": fit.schuler.amplitude_nmi,
                        "phase_rad": fit.schuler.phase_rad},
                    "earth": None if fit.earth is None else {
                        "period_h": fit.earth.period_h, "amplitude_nmi": fit.earth.amplitude_nmi,
                        "phase_rad": fit.earth.phase_rad}}
    heading = np.degrees(leg.ship_heading_error_rad)
    heading_dict = None if not len(heading) else {
        "rms_deg": float(np.sqrt(np.mean(heading ** 2))), "max_abs_deg": float(np.max(np.abs(heading))),
        "epochs": int(len(heading))}
    return LegSummary(leg.label, str(leg.path), leg.rate_dps, leg.accel_dps2, leg.rate_source, duration_s / HOUR_S,
                      max_nmi, final_nmi, scaled, fit_dict, leg.recovery, leg.complete, heading_dict), fit


# =========================================================================== outputs
def _fmt(value, spec=".3f", none="—") -> str:
    return none if value is None or (isinstance(value, float) and not math.isfinite(value)) else format(value, spec)


def table_text(summaries: list[LegSummary]) -> list[str]:
    """Table 11 layout, Markdown (also readable as plain text)."""
    rows = ["| leg | rate (°/s) | accel. (°/s²) | duration (h) | max error (nmi) | final error (nmi) | "
            "max / final scaled to 72 h (nmi/72 h) | ramp (nmi/h) | Schuler period (min) / ampl. (nmi) | "
            "Earth period (h) / ampl. (nmi) | ship heading vs GNSS, rms / max (°) |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        scaled = (f"{_fmt(s.scaled_to_72h['max_error_nmi_per_72h'])} / "
                  f"{_fmt(s.scaled_to_72h['final_error_nmi_per_72h'])} (scaled)" if s.scaled_to_72h else "(72 h leg)")
        fit = s.fit or {}
        schuler = fit.get("schuler")
        earth = fit.get("earth")
        heading = s.ship_heading_error
        rows.append(
            f"| {s.label}{'' if s.complete else ' (truncated)'} | {_fmt(s.rate_dps, 'g')} | {_fmt(s.accel_dps2, 'g')} "
            f"| {s.duration_h:.2f} | {_fmt(s.max_error_nmi)} | {_fmt(s.final_error_nmi)} | {scaled} "
            f"| {_fmt(fit.get('ramp_nmi_per_h'))} "
            f"| {_fmt(schuler['period_min'], '.1f') + ' / ' + _fmt(schuler['amplitude_nmi']) if schuler else 'not fitted'} "
            f"| {_fmt(earth['period_h'], '.2f') + ' / ' + _fmt(earth['amplitude_nmi']) if earth else 'not resolved'} "
            f"| {_fmt(heading['rms_deg']) + ' / ' + _fmt(heading['max_abs_deg']) if heading else 'no GNSS heading'} |")
    return rows


def write_plots(legs: list[LegData], fits: list[ErrorFit | None], out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    written = []
    plot_step = [max(1, len(leg.time_s) // 20000) for leg in legs]  # ≤ 20k points a line: small PNGs, fast
    for leg, fit, step in zip(legs, fits, plot_step):
        fig, ax = plt.subplots(figsize=(10, 4.5))
        t_h = leg.time_s[::step] / HOUR_S
        ax.plot(t_h, leg.position_error_m[::step] / NMI_M, lw=0.7, label="horizontal position error")
        if fit is not None:
            ax.plot(t_h, fit.model_nmi(leg.time_s[::step]), lw=1.2, ls="--", label="fit: ramp + Schuler + Earth")
        ax.set(xlabel="time since leg start (h)", ylabel="error (nmi)", title=f"{leg.label}: position error")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left")
        name = f"position_error_{leg.label}.png"
        fig.savefig(out_dir / name, dpi=110, bbox_inches="tight")
        plt.close(fig)
        written.append(name)
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for leg, step in zip(legs, plot_step):
        ax.plot(leg.time_s[::step] / HOUR_S, leg.position_error_m[::step] / NMI_M, lw=0.7, label=leg.label)
    ax.set(xlabel="time since leg start (h)", ylabel="horizontal position error (nmi)", title="all legs")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    fig.savefig(out_dir / "position_error_all_legs.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    written.append("position_error_all_legs.png")
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for leg, step in zip(legs, plot_step):
        axes[0].plot(leg.time_s[::step] / HOUR_S, leg.velocity_error_east_mps[::step], lw=0.6, label=leg.label)
        axes[1].plot(leg.time_s[::step] / HOUR_S, leg.velocity_error_north_mps[::step], lw=0.6, label=leg.label)
    axes[0].set(ylabel="east (m/s)", title="velocity error (INS − GPS)")
    axes[1].set(ylabel="north (m/s)", xlabel="time since leg start (h)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left")
    fig.savefig(out_dir / "velocity_error.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    written.append("velocity_error.png")
    return written


def markdown(summaries: list[LegSummary], plots: list[str]) -> str:
    lines = ["# RSINS bench report", "", "Horizontal position error per leg (Table 11 layout). "
             "Scaled values are linear extrapolations to 72 h and are labelled so.", ""]
    lines += table_text(summaries)
    lines += ["", "## Fit: offset + ramp + Schuler + Earth sinusoids (periods fitted)", ""]
    for s in summaries:
        fit = s.fit
        lines.append(f"- **{s.label}** ({s.log}; {s.recovery}; rate from {s.rate_source}): " + (
            "no nav solutions with position error" if fit is None else
            f"ramp {fit['ramp_nmi_per_h']:.4f} nmi/h, offset {fit['offset_nmi']:.3f} nmi, "
            + (f"Schuler {fit['schuler']['period_min']:.2f} min / {fit['schuler']['amplitude_nmi']:.3f} nmi, "
               if fit["schuler"] else "Schuler not fitted, ")
            + (f"Earth {fit['earth']['period_h']:.2f} h / {fit['earth']['amplitude_nmi']:.3f} nmi"
               if fit["earth"] else "Earth term not resolved")
            + f"; rms residual {fit['rms_residual_nmi']:.4f} nmi"))
        for note in (fit or {}).get("notes", []):
            lines.append(f"  - {note}")
    lines += ["", "## Plots", ""] + [f"![{name}]({name})" for name in plots]
    return "\n".join(lines) + "\n"


# =========================================================================== CLI
def resolve_inputs(items: list[str]) -> list[tuple[Path, dict | None]]:
    """(log path, that leg's summary.json entry) for LOG.mcap files and RUN_DIRs."""
    out = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            out += _run_dir_logs(path)
        elif path.is_file():
            out.append((path, None))
        else:
            raise ValueError(f"{path}: no such file or directory")
    return out


def _run_dir_logs(run_dir: Path) -> list[tuple[Path, dict | None]]:
    """The log of each leg's latest attempt, as summary.json lists them (earlier attempts of a
    retried or resumed leg stay in the directory, unreported); every log when there is no summary."""
    summary_path = run_dir / "summary.json"
    legs = []
    if summary_path.is_file():
        try:
            legs = [leg for leg in json.loads(summary_path.read_text()).get("legs", []) if leg.get("log")]
        except (ValueError, KeyError, TypeError, AttributeError):
            legs = []  # a damaged summary: the logs still describe themselves
    out = [(run_dir / Path(leg["log"]).name, leg) for leg in legs if (run_dir / Path(leg["log"]).name).is_file()]
    if not out:
        out = [(log, None) for log in sorted(run_dir.glob("*.mcap"))]
    if not out:
        raise ValueError(f"{run_dir}: no .mcap logs in this run directory")
    return out


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser(
        "report", help="Table-11-style error summary of run logs, with fit and plots",
        description="Per leg: rate, acceleration, duration, max/final horizontal position error (nmi), "
                    "and a fitted ramp + Schuler + Earth oscillation. Writes report.json, report.md and PNGs.")
    parser.add_argument("inputs", nargs="+", metavar="RUN_DIR|LOG.mcap")
    parser.add_argument("--json", action="store_true", help="print the JSON instead of the table")
    parser.add_argument("-o", "--output", metavar="DIR",
                        help="output directory (default: RUN_DIR/report, or report/ beside the first log)")
    parser.set_defaults(func=cmd_report)


def cmd_report(args) -> int:
    started = time.perf_counter()
    inputs = resolve_inputs(args.inputs)
    first = Path(args.inputs[0])
    out_dir = Path(args.output) if args.output else (first if first.is_dir() else first.parent) / "report"
    labels, seen = [], {}
    for path, _ in inputs:
        seen[path.stem] = seen.get(path.stem, 0) + 1
        labels.append(path.stem if seen[path.stem] == 1 else f"{path.stem}_{seen[path.stem]}")
    legs = [read_leg_errors(path, label, summary) for (path, summary), label in zip(inputs, labels)]
    results = [summarize(leg) for leg in legs]
    summaries, fits = [r[0] for r in results], [r[1] for r in results]
    out_dir.mkdir(parents=True, exist_ok=True)
    plots = write_plots(legs, fits, out_dir)
    document = {"legs": [asdict(s) for s in summaries], "plots": plots,
                "units": {"error": "nmi (1852 m)", "ramp": "nmi/h", "time": "h"}}
    (out_dir / "report.json").write_text(dumps(document, indent=2, default=str))  # NaN (no GPS) -> null
    (out_dir / "report.md").write_text(markdown(summaries, plots))
    if args.json:
        print(dumps(document, indent=2, default=str))
        return 0
    for leg in legs:
        if not leg.complete:
            print(f"{leg.path}: {leg.recovery} ({100 * leg.readable_fraction:.1f} % of the file)")
    print("\n".join(table_text(summaries)))
    for s in summaries:
        for note in (s.fit or {}).get("notes", []):
            print(f"{s.label}: {note}")
    print(f"wrote {out_dir / 'report.md'}, report.json and {len(plots)} plots in {time.perf_counter() - started:.1f} s")
    return 0


__all__ = ["LegData", "ErrorFit", "Oscillation", "LegSummary", "read_leg_errors", "fit_error", "bin_means", "summarize",
           "resolve_inputs", "add_parser", "cmd_report"]
