"""`bench characterize`: measure an IMU's error terms on the bench's own table and write its spec.

The campaign (docs/characterization.md): the table holds the IMU at each of four positions
(0/90/180/270°) for a long static step, then turns at +w and −w for each rate w of a ladder.
Each step is a leg of the bench (``bench.run.runner.run_leg`` with a ``motion`` in place of
the rotation scheme): the same drivers, the same MCAP log per step, the same stop and record.
The analysis reads the IMU blocks and table statuses back from the logs (``bench/log``), so a
hardware campaign is analysed the same way, and ``nav.characterization`` turns them into
``DIR/imu_spec.toml`` (nav.imu_spec's schema), ``imu_spec.uncertainty.json``, ``report.md``
with plots and ``summary.json``. Nothing finished is redone: ``--resume DIR`` runs only the
steps not yet done.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench import checks
from bench.checks import argument
from nav import characterization as ch
from nav import earth
from nav.imu_spec import ARCSEC, DEG_PER_H, UG, ImuErrors, SpecError, imu_errors_from_dict, load_imu_spec, read_toml

# Lab defaults (hardware): 2 h of static per position resolves bias instability at τ ~ 10³ s
# (the Allan minimum of a navigation FOG lies at 10²–10³ s; a few τ_min per position);
# a minute per rate after the spin-up averages the ARW far below the ppm level (the encoder's
# 0.0001° over the window is the rate reference: 1 ppm at 1 °/s needs ~100 s, so where the
# low rates matter at that level they want longer steps).
DEFAULT_STATIC = "2h"
DEFAULT_RATE = "60s"
DEFAULT_RATES_DPS = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
DEFAULT_POSITIONS_DEG = (0.0, 90.0, 180.0, 270.0)
DEFAULT_ACCEL_DPS2 = 10.0
DEFAULT_SETTLE_S = 2.0  # after arrival / reaching the rate, before the step's samples count
DEFAULT_BATCHES = 10
ALIGNMENT_S = 10.0  # the nav loop's alignment (its minimum): the characterization does not navigate
CHAR_KEYS = ("static_duration", "rate_duration", "rates_dps", "positions_deg", "accel_dps2", "settle_s",
             "seed", "batches", "gravity_mps2", "prior")
SUMMARY_KIND = "characterize"


class CharacterizeError(ValueError):
    """A bad characterization input; one line naming the field."""


@dataclass(frozen=True)
class Plan:
    static_s: float
    rate_s: float
    rates_dps: tuple[float, ...]
    positions_deg: tuple[float, ...] = DEFAULT_POSITIONS_DEG
    accel_dps2: float = DEFAULT_ACCEL_DPS2
    settle_s: float = DEFAULT_SETTLE_S
    seed: int = 0
    batches: int = DEFAULT_BATCHES
    gravity_mps2: float | None = None  # None: WGS-84 normal gravity at the site
    prior: str | None = None

    def steps(self) -> list["Step"]:
        out = [Step(i, "static", p, 0.0, self.static_s) for i, p in enumerate(self.positions_deg)]
        for w in self.rates_dps:
            for sign in (1.0, -1.0):
                out.append(Step(len(out), "rate", 0.0, sign * w, self.rate_s))
        return out


@dataclass(frozen=True)
class Step:
    index: int
    kind: str  # "static" or "rate"
    angle_deg: float
    rate_dps: float
    duration_s: float

    @property
    def name(self) -> str:
        return f"static-{self.angle_deg:03.0f}" if self.kind == "static" else f"rate{self.rate_dps:+g}"


# --------------------------------------------------------------------------- inputs
def plan_from(table: dict, args, imu: ImuErrors, where: str = "characterize") -> Plan:
    """The [characterize] table, then the command line's options over it; every value checked."""
    checks.table(table, where)
    checks.reject_unknown(table, CHAR_KEYS, where)
    get = lambda key, default: table.get(key, default)  # noqa: E731
    static_s = checks.duration_s(args.static_duration or get("static_duration", DEFAULT_STATIC),
                                 "static-duration" if args.static_duration else f"{where}.static_duration")
    rate_s = checks.duration_s(args.rate_duration or get("rate_duration", DEFAULT_RATE),
                               "rate-duration" if args.rate_duration else f"{where}.rate_duration")
    batches = checks.integer(get("batches", DEFAULT_BATCHES), f"{where}.batches", minimum=4)
    if args.rates is not None:
        rates = _rate_list(args.rates, "rates")
    else:
        raw = get("rates_dps", list(DEFAULT_RATES_DPS))
        if not isinstance(raw, list) or not raw:
            raise CharacterizeError(f"{where}.rates_dps: expected a list of rates in °/s")
        rates = tuple(checks.number(v, f"{where}.rates_dps[{i}]", positive=True) for i, v in enumerate(raw))
    _check_rates(rates, imu, "rates" if args.rates is not None else f"{where}.rates_dps")
    if len(rates) < 2:
        raise CharacterizeError(f"{'rates' if args.rates is not None else where + '.rates_dps'}: at least 2 rates "
                                "(the fit has 3 parameters and the residuals need degrees of freedom)")
    positions = get("positions_deg", list(DEFAULT_POSITIONS_DEG))
    if positions != list(DEFAULT_POSITIONS_DEG):
        raise CharacterizeError(f"{where}.positions_deg: only [0, 90, 180, 270] (the four-position solution "
                                "assumes them)")
    accel = checks.number(get("accel_dps2", DEFAULT_ACCEL_DPS2), f"{where}.accel_dps2", minimum=0.1, maximum=100.0)
    settle = checks.number(get("settle_s", DEFAULT_SETTLE_S), f"{where}.settle_s", minimum=0.0, maximum=600.0)
    for name, span in (("static", static_s), ("rate", rate_s)):
        if span <= 2 * settle + 2 * batches / 100.0:
            raise CharacterizeError(f"{name}-duration: {span:g} s leaves nothing after settling {settle:g} s "
                                    "at each end")
    seed = args.seed if args.seed is not None else checks.integer(get("seed", 0), f"{where}.seed", minimum=0)
    gravity = get("gravity_mps2", None)
    if gravity is not None:
        gravity = checks.number(gravity, f"{where}.gravity_mps2", minimum=9.7, maximum=9.9)
    prior = args.prior or get("prior", None)
    if prior is not None:
        prior = checks.string(prior, "prior" if args.prior else f"{where}.prior")
    return Plan(static_s, rate_s, rates, DEFAULT_POSITIONS_DEG, accel, settle, seed, batches, gravity, prior)


def _rate_list(text: str, where: str) -> tuple[float, ...]:
    parts = [p for p in str(text).replace(" ", "").split(",") if p]
    if not parts:
        raise CharacterizeError(f"{where}: expected rates in °/s, e.g. 1,10,100")
    return tuple(checks.number(p, where, text=True, positive=True) for p in parts)


def _check_rates(rates, imu: ImuErrors, where: str) -> None:
    from sim_backends.fast_path import TABLE_RATE_MAX_DPS, TABLE_RATE_MIN_DPS

    imu_range = math.degrees(imu.gyro_range)
    for w in rates:
        if not TABLE_RATE_MIN_DPS <= w <= TABLE_RATE_MAX_DPS:
            raise CharacterizeError(f"{where}: {w:g} °/s outside the table's {TABLE_RATE_MIN_DPS:g}–"
                                    f"{TABLE_RATE_MAX_DPS:g} °/s")
        if w > imu_range:
            raise CharacterizeError(f"{where}: {w:g} °/s beyond the IMU's ±{imu_range:g} °/s range")
    if len(set(rates)) != len(rates):
        raise CharacterizeError(f"{where}: a rate is listed twice")


def load_inputs(args):
    """(campaign, plan, [characterize] text for the identity) from --imu or a campaign file."""
    from bench.run.campaign import CampaignError, campaign_from_dict

    if args.campaign is not None and args.imu is not None:
        raise CharacterizeError("imu: give a campaign file or --imu, not both")
    if args.campaign is None and args.imu is None:
        raise CharacterizeError("campaign: give CAMPAIGN.toml or --imu PRESET_OR_TOML")
    if args.campaign is not None:
        try:
            text, doc = read_toml(args.campaign, "campaign")
        except SpecError as exc:
            raise CharacterizeError(str(exc)) from None
        base = Path(args.campaign).parent
        path = str(args.campaign)
    else:
        if args.hardware:
            raise CharacterizeError("hardware: --hardware needs a campaign file with [devices]")
        text, doc, base, path = "", {"name": "characterize", "imu": {"spec": str(args.imu)}}, Path("."), ""
    table = doc.pop("characterize", {})
    doc.setdefault("name", Path(path).stem if path else "characterize")
    # one placeholder leg: the campaign loader checks it; the steps replace it
    doc["legs"] = [{"rate_dps": 1.0, "accel_dps2": 1.0, "duration": "1h"}]
    doc.setdefault("alignment", {})
    if isinstance(doc["alignment"], dict):
        doc["alignment"]["duration"] = f"{ALIGNMENT_S:g}s"
    try:
        campaign = campaign_from_dict(doc, path, text, base)
    except CampaignError as exc:
        raise CharacterizeError(str(exc)) from None
    imu = campaign.legs[0].imu
    plan = plan_from(table, args, imu)
    if plan.prior is not None:
        try:
            load_imu_spec(plan.prior)
        except SpecError as exc:
            raise CharacterizeError(f"prior: {exc}") from None
    return campaign, plan


# --------------------------------------------------------------------------- the steps on the bench
HOMING_DPS = 10.0  # the moves between steps: not the step's rate (0 for a hold; 0.5 °/s would take minutes)


def _hold(angle_rad: float):
    def motion(executor, total_s: float) -> None:
        executor.rate = math.radians(HOMING_DPS)
        executor.table.enable()
        if executor.home(angle_rad):
            _dwell(executor, executor.clock.now() + total_s)  # no moves, a dwell as long as the step
    return motion


def _dwell(executor, end_s: float) -> None:
    """Rest (at the position or at the rate) until ``end_s``, a watchdog trip meanwhile reset, as
    SchemeExecutor.run's dwell does. Not run() itself: with no moves (scheme "none") its loop takes
    ``moves[i % 0]`` when its dwell ends within 1e-9 s short of the end, which a 2 h step's float
    clock does (ZeroDivisionError in step 2 of the lab-default campaign; reported for
    bench/run/scheme_executor.py)."""
    executor._dwell_until(end_s)


def _spin(rate_rad_s: float, accel_rad_s2: float):
    def motion(executor, total_s: float) -> None:
        executor.rate = math.radians(HOMING_DPS)
        executor.table.enable()
        if executor.home(0.0):
            executor.table.rate_mode(rate_rad_s, accel_rad_s2)
            _dwell(executor, executor.clock.now() + total_s + abs(rate_rad_s) / accel_rad_s2)
    return motion


def run_step(campaign, plan: Plan, step: Step, log_path: Path, stop, hardware: bool, progress) -> dict:
    from bench.run.runner import run_leg

    leg = dataclasses.replace(campaign.legs[0], index=step.index, rate_dps=abs(step.rate_dps),
                              accel_dps2=plan.accel_dps2, dwell_s=1e9, duration_s=step.duration_s,
                              scheme="none", imu_spec=campaign.legs[0].imu_spec)
    motion = (_hold(math.radians(step.angle_deg)) if step.kind == "static"
              else _spin(math.radians(step.rate_dps), math.radians(plan.accel_dps2)))
    return run_leg(campaign, leg, step.duration_s, plan.seed * 1000 + step.index, log_path, stop, 0.1, None,
                   hardware=hardware, progress_stream=progress, motion=motion)


# a resume may change these: only the analysis uses them
ANALYSIS_ONLY = ("settle_s", "batches", "gravity_mps2", "prior")


def identity(campaign, plan: Plan, hardware: bool) -> dict:
    """What makes the steps these steps; the analysis-only settings are left out, so
    ``--resume DIR --prior SPEC`` (or another gravity) analyses the same logs again."""
    digest = hashlib.sha256(campaign.text.encode())
    digest.update(repr(campaign.legs[0].imu).encode())
    return {"campaign_sha256": digest.hexdigest(), "mode": "hardware" if hardware else "virtual",
            "plan": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(plan).items()
                     if k not in ANALYSIS_ONLY}}


def run_characterization(campaign, plan: Plan, out_dir: Path, hardware: bool = False, resume: bool = False,
                         progress=sys.stderr) -> dict:
    from bench.run.record import RecordError, claim_new_run_dir, new_log_path, read_summary
    from bench.run.record import write_summary
    from bench.run.runner import StopRequest

    out_dir = Path(out_dir)
    ident = identity(campaign, plan, hardware)
    entries: dict[int, dict] = {}
    if resume:
        old = read_summary(out_dir)
        if old.get("kind") != SUMMARY_KIND:
            raise RecordError(f"resume: {out_dir} is not a characterization")
        recorded = old.get("identity", {})
        differences = [f"{key}: the run used {json.dumps(recorded.get(key))}, now {json.dumps(ident[key])}"
                       for key in ident if recorded.get(key) != ident[key]]
        if differences:
            raise RecordError(f"resume: {out_dir} is another characterization ({'; '.join(differences)})")
        entries = {e["step"]: e for e in old["legs"] if isinstance(e, dict) and "step" in e}
    else:
        claim_new_run_dir(out_dir)
    summary = {"kind": SUMMARY_KIND, "campaign": campaign.name, "imu_spec": campaign.legs[0].imu.name,
               "mode": ident["mode"], "identity": ident, "status": "running", "legs": []}

    def publish(status=None):
        if status:
            summary["status"] = status
        summary["legs"] = [entries[k] for k in sorted(entries)]
        write_summary(out_dir, summary)

    publish()
    stop = StopRequest()
    stop.install()
    final = "complete"
    try:
        for step in plan.steps():
            done = entries.get(step.index + 1)
            if done is not None and done.get("status") in ("ok", "degraded") and Path(done["log"]).exists():
                continue  # finished: never redone
            if stop():
                final = "aborted"
                break
            log_path = new_log_path(out_dir, step.index + 1)
            entries[step.index + 1] = {"step": step.index + 1, "name": step.name, "status": "running",
                                       "log": str(log_path)}
            publish()
            record = run_step(campaign, plan, step, log_path, stop, hardware, progress)
            # the nav loop's verdict on a step that never navigates a ship is not the step's: a
            # step is done when the table did what it was told and the log is complete
            status = record["status"] if record["status"] in ("failed", "aborted") else "ok"
            entries[step.index + 1] = {"step": step.index + 1, "name": step.name, "kind": step.kind,
                                       "angle_deg": step.angle_deg, "rate_dps": step.rate_dps,
                                       "duration_s": step.duration_s, "seed": record["seed"], "status": status,
                                       "cause": record["cause"] if status != "ok" else "",
                                       "log": record["log"], "wall_s": record["wall_s"],
                                       "real_time_factor": record["real_time_factor"]}
            publish()
            if status != "ok":
                final = status
                break
    finally:
        stop.restore()
        publish(final)
    return summary


# --------------------------------------------------------------------------- reading a step back
@dataclass
class StepData:
    step: Step
    dt_s: float
    dtheta: np.ndarray  # (n, 3) rad, the analysed window
    dv: np.ndarray  # (n, 3) m/s
    theta_rad: np.ndarray  # (n,) the table angle at the samples (unwrapped)
    table_rate_radps: float  # the encoder's mean rate over the window
    table_rate_u_radps: float  # its standard uncertainty (resolution)


def read_step(log_path: Path, step: Step, plan: Plan) -> StepData:
    """The step's window from its log: the longest stretch of table statuses at the step's
    position (at rest) or rate, less ``settle_s`` at each end."""
    from bench.log import TOPIC_IMU_BLOCK, TOPIC_TABLE_STATUS, RunLogReader

    cols = {k: [] for k in ("device_time_s", "dtheta_x_rad", "dtheta_y_rad", "dtheta_z_rad",
                            "dv_x_mps", "dv_y_mps", "dv_z_mps")}
    table = {k: [] for k in ("time_s", "angle_rad", "rate_rad_s")}
    reader = RunLogReader(log_path)
    for batches in reader.read_chunks([TOPIC_IMU_BLOCK, TOPIC_TABLE_STATUS]):
        for b in batches:
            target = cols if b.topic == TOPIC_IMU_BLOCK else table
            for k in target:
                target[k].append(np.asarray(b.columns[k], dtype=float))
    cat = {k: np.concatenate(v) if v else np.zeros(0) for k, v in {**cols, **table}.items()}
    where = f"{step.name} ({log_path})"
    if len(cat["time_s"]) < 10 or len(cat["device_time_s"]) < 10:
        raise CharacterizeError(f"{where}: the log holds too few IMU samples or table statuses to analyse")
    t, angle, rate = cat["time_s"], np.unwrap(cat["angle_rad"]), cat["rate_rad_s"]
    if step.kind == "static":
        target = math.radians(step.angle_deg)
        near = np.abs((angle - target + math.pi) % (2 * math.pi) - math.pi) < math.radians(0.01)
        good = near & (np.abs(rate) < math.radians(1e-3))
    else:
        # the held rate is the demand within the table's rate error (Table 10: 5e-5 relative)
        w = math.radians(step.rate_dps)
        good = np.abs(rate - w) < 2e-4 * abs(w) + math.radians(2e-3)
    t0, t1 = _longest_run(t, good)
    t0, t1 = t0 + plan.settle_s, t1 - plan.settle_s
    ti = cat["device_time_s"]
    sel = (ti >= t0) & (ti <= t1)
    if sel.sum() < 4 * plan.batches:
        raise CharacterizeError(f"{where}: only {int(sel.sum())} samples at the step's "
                                f"{'position' if step.kind == 'static' else 'rate'} (the log is cut short?)")
    dt = float(np.median(np.diff(ti)))
    dtheta = np.column_stack([cat[f"dtheta_{a}_rad"][sel] for a in "xyz"])
    dv = np.column_stack([cat[f"dv_{a}_mps"][sel] for a in "xyz"])
    theta = np.interp(ti[sel], t, angle)
    # the reference rate: the encoder's angle over the window (least squares over every status);
    # its Type B uncertainty as if from the two end angles, each within half a count (uniform)
    in_window = (t >= t0) & (t <= t1)
    tw, aw = t[in_window], angle[in_window]
    if len(tw) < 2:
        raise CharacterizeError(f"{where}: no table status inside the step's window")
    enc_rate = float(np.polyfit(tw - tw[0], aw, 1)[0])
    span = float(tw[-1] - tw[0])
    q = math.radians(encoder_resolution_deg())
    if abs(enc_rate) * float(np.median(np.diff(tw))) >= q:
        # a count or more between statuses: each status's rounding is an independent uniform error
        # (q/√12), and the least-squares slope's is that over √Σ(t − t̄)² (the end-angle bound below,
        # 16x larger on 16 s at 100 Hz, overstated the rate steps' u and biased the ladder's weights)
        u_enc = q / math.sqrt(12.0) / math.sqrt(float(np.sum((tw - tw.mean()) ** 2)))
    else:  # slower: the roundings are correlated along the ramp; bound by the two end angles
        u_enc = q / math.sqrt(6.0) / span
    return StepData(step, dt, dtheta, dv, theta, enc_rate, u_enc)


def encoder_resolution_deg() -> float:
    """The table angle's resolution, from the DBC (TT_Status.Angle_deg's scale)."""
    from drivers.turntable_920e.codec import load_dbc

    return float(load_dbc().get_message_by_name("TT_Status").get_signal_by_name("Angle_deg").scale)


def _longest_run(t: np.ndarray, good: np.ndarray) -> tuple[float, float]:
    if not good.any():
        return (math.nan, math.nan)
    edges = np.diff(np.concatenate([[0], good.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    k = int(np.argmax(t[ends] - t[starts]))
    return float(t[starts[k]]), float(t[ends[k]])


# --------------------------------------------------------------------------- the analysis
def _measured_dict(m: ch.Measured, factor: float, unit: str) -> dict:
    return m.scaled(factor).as_dict(unit)


def _allan_terms(data: list[StepData], correlation_time_s: float | None = None) -> dict:
    """Per sensor kind: each position's Allan deviation (3 axes), each axis's fitted noise terms, and
    the pooled curve — the Allan variance averaged over the 4 positions × 3 axes (independent
    records of one noise process: the spec has one ARW, VRW, bias instability), its equivalent
    degrees of freedom summed — with the terms fitted on it (nav.allan), which the spec takes."""
    from nav import allan

    out = {}
    n = min(len(d.dtheta) for d in data)  # one τ grid for every record
    for kind in ("gyro", "accel"):
        curves = [allan.allan_deviation((d.dtheta if kind == "gyro" else d.dv)[:n], d.dt_s) for d in data]
        # per position only the random walk is reported (the spec's terms come from the pooled curve):
        # the correlation time is not searched there (its 41-point grid per record was most of the
        # analysis: 3.1 s of CPU a seed against 0.4 s without)
        fits = [[allan.fit_noise_terms(c, axis, correlation_time_s or float(c.tau_s[-1])) for axis in range(3)]
                for c in curves]
        avar = np.mean([c.adev**2 for c in curves], axis=0).mean(axis=1)
        edf = np.sum([c.edf for c in curves], axis=0).sum(axis=1)
        low, high = allan.chi2_interval(avar, edf)
        resolution = (None if curves[0].resolution is None else
                      np.max([c.resolution for c in curves], axis=0).max(axis=1))  # the coarsest record's
        pooled = allan.AllanDeviation(curves[0].tau_s, np.sqrt(avar), edf, np.sqrt(low), np.sqrt(high), n,
                                      data[0].dt_s, None, resolution)
        out[kind] = {"per_position": curves, "fits": fits, "pooled": pooled,
                     "pooled_fit": allan.fit_noise_terms(pooled, 0, correlation_time_s)}
    return out


def analyse(out_dir: Path, campaign, plan: Plan) -> dict:
    """Everything from the logs: the estimates (SI), the spec fields, the report's tables."""
    from bench.run.record import read_summary

    summary = read_summary(out_dir, "analysis")
    done = {e["step"]: e for e in summary["legs"] if e.get("status") == "ok"}
    steps = plan.steps()
    missing = [s.name for s in steps if s.index + 1 not in done]
    if missing:
        raise CharacterizeError(f"analysis: steps not done: {', '.join(missing)} (run again with --resume {out_dir})")
    data = [read_step(Path(done[s.index + 1]["log"]), s, plan) for s in steps]
    static = [d for d in data if d.step.kind == "static"]
    ratesd = [d for d in data if d.step.kind == "rate"]
    lat = math.radians(campaign.lat_deg)
    omega_up = earth.OMEGA_IE * math.sin(lat)
    g_local = plan.gravity_mps2 if plan.gravity_mps2 is not None else earth.gravity(lat, campaign.height_m)

    def means(d: StepData, which: str, axis: int) -> ch.Measured:
        inc = d.dtheta[:, axis] if which == "g" else d.dv[:, axis]
        return ch.step_mean(inc, d.dt_s, plan.batches)

    theta = [float(np.angle(np.mean(np.exp(1j * d.theta_rad)))) for d in static]
    # the four positions of a sensor are replicates of one noise process: their uncertainty pooled
    gx, gy, gz = (ch.pooled([means(d, "g", a) for d in static]) for a in range(3))
    ax, ay, az = (ch.pooled([means(d, "a", a) for d in static]) for a in range(3))
    u_theta = math.radians(encoder_resolution_deg()) / math.sqrt(12.0)  # half a count, uniform
    gyro_pos = ch.multi_position(theta, gx, gy, u_theta)
    accel_pos = ch.multi_position(theta, ax, ay, u_theta)
    gz_static, az_static = ch.mean_of(gz), ch.mean_of(az)

    # the rate ladder: the encoder's rate is the reference (the table holds the demand only within
    # its rate error); its uncertainty joins the point's (an error in x enters y − x one to one)
    z_meas = []
    for d, m in zip(ratesd, ch.pooled([means(d, "g", 2) for d in ratesd])):  # equal steps: pooled
        u = math.hypot(m.u, d.table_rate_u_radps)
        z_meas.append(ch.Measured(m.value, u, ch.welch_satterthwaite([(m.u, m.dof), (d.table_rate_u_radps, math.inf)])))
    z_meas.append(gz_static)
    x_true = [d.table_rate_radps + omega_up for d in ratesd] + [omega_up]
    fit = ch.rate_fit(x_true, z_meas, full_scale_radps=campaign.legs[0].imu.gyro_range)
    # cross-axis: the horizontal gyros' means with the rotating horizontal Earth rate taken out
    P, Q = gyro_pos.p.value, gyro_pos.q.value
    xs, ys = [], []
    mxs, mys = ch.pooled([means(d, "g", 0) for d in ratesd]), ch.pooled([means(d, "g", 1) for d in ratesd])
    for d, mx, my in zip(ratesd, mxs, mys):
        s, c = float(np.mean(np.sin(d.theta_rad))), float(np.mean(np.cos(d.theta_rad)))
        xs.append(ch.Measured(mx.value - P * s - Q * c, math.hypot(mx.u, gyro_pos.p.u * abs(s), gyro_pos.q.u * abs(c)),
                              mx.dof))
        ys.append(ch.Measured(my.value - P * c + Q * s, math.hypot(my.u, gyro_pos.p.u * abs(c), gyro_pos.q.u * abs(s)),
                              my.dof))
    z_rates = [d.table_rate_radps + omega_up for d in ratesd]
    d_xy, _, res_x = ch.cross_axis_fit(z_rates, xs)
    minus_d_yx, _, res_y = ch.cross_axis_fit(z_rates, ys)
    d_yx = minus_d_yx.scaled(-1.0)
    # the horizontal biases: the four-position constants less the z rate seen through δxy / δyx
    bias_x = ch.Measured(gyro_pos.bias_x.value - d_xy.value * omega_up, gyro_pos.bias_x.u, gyro_pos.bias_x.dof)
    bias_y = ch.Measured(gyro_pos.bias_y.value + d_yx.value * omega_up, gyro_pos.bias_y.u, gyro_pos.bias_y.dof)
    accel_bias_z = ch.Measured(az_static.value - g_local, az_static.u, az_static.dof)

    # the table's rate error: the encoder's rate against the demand
    enc_ppm = [(d.table_rate_radps / math.radians(d.step.rate_dps) - 1.0) * 1e6 for d in ratesd]
    prior = load_imu_spec(plan.prior) if plan.prior else None
    allan_terms = _allan_terms(static, prior.gyro_bias_instability_tau_s if prior else None)
    return {"data": data, "gyro_pos": gyro_pos, "accel_pos": accel_pos, "gz_static": gz_static,
            "az_static": az_static, "fit": fit, "x_true": x_true, "z_meas": z_meas,
            "bias": (bias_x, bias_y, fit.bias), "accel_bias": (accel_pos.bias_x, accel_pos.bias_y, accel_bias_z),
            "d_xy": d_xy, "d_yx": d_yx, "res_x": res_x, "res_y": res_y, "encoder_ppm": enc_ppm,
            "lat_rad": lat, "omega_up": omega_up, "g_local": g_local, "allan": allan_terms,
            "earth_north": earth.OMEGA_IE * math.cos(lat)}


# --------------------------------------------------------------------------- outputs
def _noise_estimate(allan_terms: dict, kind: str, term: str):
    """(nav.allan Estimate or None, the upper bound when not identified) of the pooled curve's term."""
    e = getattr(allan_terms[kind]["pooled_fit"], term)
    if e is None or not e.identified:
        return None, (None if e is None else e.high)
    # nav.allan's chi-square interval, carried as value ± 1.96 u (it is near symmetric at the edf of 12 records)
    return e, None


def build_spec(result: dict, campaign, plan: Plan) -> tuple[str, dict]:
    """(imu_spec.toml text, the uncertainty sidecar dict)."""
    prior = load_imu_spec(plan.prior) if plan.prior else None
    imu = campaign.legs[0].imu
    rad_dph, ppm = 1.0 / DEG_PER_H, 1e6
    bx, by, bz = result["bias"]
    fit = result["fit"]
    abx, aby, abz = result["accel_bias"]
    side: dict = {}
    comments: dict = {}

    def put(field: str, m: ch.Measured, factor: float, unit: str, how: str):
        side[field] = _measured_dict(m, factor, unit) | {"measured": True, "how": how}

    put("gyro.bias_dph[x]", bx, rad_dph, "°/h", "four positions")
    put("gyro.bias_dph[y]", by, rad_dph, "°/h", "four positions")
    put("gyro.bias_dph[z]", bz, rad_dph, "°/h", "rate-ladder intercept with the supplied latitude")
    put("gyro.scale_factor_ppm[z]", fit.scale_factor, ppm, "ppm", "rate ladder")
    put("gyro.scale_factor_asym_ppm[z]", fit.asymmetry, ppm, "ppm", "rate ladder")
    put("gyro.installation_arcsec.xy", result["d_xy"], 1.0 / ARCSEC, "arcsec", "x gyro against the z rate")
    put("gyro.installation_arcsec.yx", result["d_yx"], 1.0 / ARCSEC, "arcsec", "y gyro against the z rate")
    put("accel.bias_ug[x]", abx, 1.0 / UG, "µg", "four positions")
    put("accel.bias_ug[y]", aby, 1.0 / UG, "µg", "four positions")
    put("accel.bias_ug[z]", abz, 1.0 / UG, "µg", "static mean less the supplied gravity")

    def iv(field):
        s = side[field]
        return f"[{s['low']:.6g}, {s['high']:.6g}] {s['unit']}"

    p_sf = (prior.gyro_scale_factor * ppm) if prior else np.zeros(3)
    p_asym = (prior.gyro_scale_factor_asym * ppm) if prior else np.zeros(3)
    p_inst = (prior.gyro_installation / ARCSEC) if prior else np.zeros((3, 3))
    src = f"from the prior {plan.prior}" if prior else "0 written"
    gyro = {"bias_dph": [bx.value * rad_dph, by.value * rad_dph, bz.value * rad_dph]}
    comments["gyro.bias_dph"] = f"measured; 95 %: x {iv('gyro.bias_dph[x]')}, y {iv('gyro.bias_dph[y]')}, " \
                                f"z {iv('gyro.bias_dph[z]')} (z with latitude {campaign.lat_deg:g}°)"
    gyro["scale_factor_ppm"] = [float(p_sf[0]), float(p_sf[1]), fit.scale_factor.value * ppm]
    comments["gyro.scale_factor_ppm"] = f"z measured, 95 % {iv('gyro.scale_factor_ppm[z]')}; x, y NOT measured " \
                                        f"(not excited by a vertical axis), {src}"
    gyro["scale_factor_asym_ppm"] = [float(p_asym[0]), float(p_asym[1]), fit.asymmetry.value * ppm]
    comments["gyro.scale_factor_asym_ppm"] = f"z measured, 95 % {iv('gyro.scale_factor_asym_ppm[z]')}; x, y NOT " \
                                             f"measured, {src}"
    # D = [[0, -xz, xy], [yz, 0, -yx], [-zy, zx, 0]] (nav.imu_spec)
    gyro["installation_arcsec"] = {"xy": result["d_xy"].value / ARCSEC, "yx": result["d_yx"].value / ARCSEC,
                                   "xz": float(-p_inst[0, 1]) + 0.0, "yz": float(p_inst[1, 0]) + 0.0,
                                   "zx": float(p_inst[2, 1]) + 0.0, "zy": float(-p_inst[2, 0]) + 0.0}
    comments["gyro.installation_arcsec"] = f"xy {iv('gyro.installation_arcsec.xy')}, yx " \
                                           f"{iv('gyro.installation_arcsec.yx')} measured; xz, yz, zx, zy NOT " \
                                           f"measured (no horizontal rate), {src}"
    accel = {"bias_ug": [abx.value / UG, aby.value / UG, abz.value / UG]}
    comments["accel.bias_ug"] = f"measured; 95 %: x {iv('accel.bias_ug[x]')}, y {iv('accel.bias_ug[y]')}, z " \
                                f"{iv('accel.bias_ug[z]')} (z against g = {result['g_local']:.7f} m/s², supplied; " \
                                "x, y include misalignment·g)"
    for kind, term, field, factor, unit, section in (
            ("gyro", "random_walk", "arw_dpsh", math.degrees(1.0) * 60.0, "°/√h", gyro),
            ("gyro", "bias_instability", "bias_instability_dph", 1.0 / DEG_PER_H, "°/h", gyro),
            ("accel", "random_walk", "vrw_ugpsqrthz", 1.0 / UG, "µg/√Hz", accel),
            ("accel", "bias_instability", "bias_instability_ug", 1.0 / UG, "µg", accel)):
        e, bound = _noise_estimate(result["allan"], kind, term)
        if e is None:
            why = "not identified in the Allan deviation" + (f" (upper bound {bound * factor:.3g} {unit})"
                                                              if bound is not None else "")
            comments[f"{kind}.{field}"] = f"{why}; 0 written"
            section[field] = 0.0
            side[f"{kind}.{field}"] = {"measured": False, "identified": False, "how": why,
                                       "upper_bound": None if bound is None else bound * factor, "unit": unit}
        else:  # nav.allan's chi-square interval (asymmetric); u from its width, for the tables
            section[field] = e.value * factor
            side[f"{kind}.{field}"] = {"value": e.value * factor, "u": (e.high - e.low) / 3.919928 * factor,
                                       "dof": None, "low": e.low * factor, "high": e.high * factor, "unit": unit,
                                       "tau_s": e.tau_s, "measured": True, "identified": True,
                                       "how": "Allan deviation pooled over 4 positions × 3 axes"}
            comments[f"{kind}.{field}"] = f"measured; 95 % [{e.low * factor:.4g}, {e.high * factor:.4g}] {unit}"
    # the Gauss-Markov correlation time of each bias instability: fitted with it (nav.allan), or the
    # prior's (then given to the fit), else the schema's default (moot while the instability is 0)
    for kind, section, default in (("gyro", gyro, imu.gyro_bias_instability_tau_s),
                                   ("accel", accel, imu.accel_bias_instability_tau_s)):
        fit_k = result["allan"][kind]["pooled_fit"]
        key = f"{kind}.bias_instability_tau_s"
        if prior is not None:
            T = getattr(prior, f"{kind}_bias_instability_tau_s")
            how = f"NOT measured: from the prior {plan.prior}, given to the Allan fit"
        elif fit_k.bias_instability.identified and fit_k.correlation_time_s is not None:
            T = fit_k.correlation_time_s
            how = "fitted with the bias instability (Allan deviation, pooled); no interval (docs/allan.md)"
        else:
            T = default
            how = "NOT measured: no bias instability identified; the [imu] spec's value, moot while it is 0"
        section["bias_instability_tau_s"] = float(T)
        comments[key] = how
        side[key] = {"value": float(T), "unit": "s", "how": how, "report_only": True,
                     "measured": bool(prior is None and fit_k.bias_instability.identified)}
    # the nonlinearity: the schema (and the simulator's error model, the rate design) has no such term,
    # so it is a comment and a sidecar entry, never a field a later run would read
    fin = lambda v: v if math.isfinite(v) else None  # noqa: E731 (no rate step above 0.06 °/s: none)
    side["gyro.nonlinearity_ppm_fs[z]"] = {
        "value": fin(fit.nonlinearity_ppm_fs), "u": fin(fit.nonlinearity_u_ppm_fs), "dof": fit.dof,
        "upper_bound_95": fin(fit.nonlinearity_bound_ppm_fs), "unit": "ppm of full scale", "report_only": True,
        "measured": True, "how": "largest rate-ladder residual of the K, K_a, b fit (no schema field)",
        "residuals_ppm_of_rate": [v for v in fit.nonlinearity_ppm_of_rate if math.isfinite(v)]}
    notes = {"gyro": [f"z nonlinearity (no schema field: the error model has no such term): largest ladder "
                      f"residual {fit.nonlinearity_ppm_fs:.3g} ± {fit.nonlinearity_u_ppm_fs:.2g} ppm of full scale "
                      f"(u, {fit.dof} dof), 95 % upper bound {fit.nonlinearity_bound_ppm_fs:.3g} ppm FS"]}
    gyro["range_dps"] = math.degrees((prior or imu).gyro_range)
    accel["range_g"] = (prior or imu).accel_range / 9.80665
    comments["gyro.range_dps"] = comments["accel.range_g"] = "NOT measured: the datasheet's (prior or [imu] spec)"
    name = f"{campaign.legs[0].imu.name}-characterized"
    on_hardware = "hardware" in str(result.get("mode"))
    # a seed means something only on the virtual bench (the simulated noise)
    desc = (f"Characterized on the {'hardware' if on_hardware else 'virtual bench'} (bench characterize"
            f"{'' if on_hardware else f', seed {plan.seed}'}); uncertainties in imu_spec.uncertainty.json.")
    text = ch.spec_toml(name, desc, gyro, accel, comments, notes)
    imu_errors_from_dict(tomllib.loads(text))  # the schema must load what we write
    return text, side


def _plots(result: dict, out_dir: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fit = result["fit"]
    x = np.degrees(result["x_true"][:-1])
    fig, ax = plt.subplots(figsize=(7, 4))
    res = fit.nonlinearity_ppm_of_rate[:-1]
    ax.semilogx(np.abs(x[x > 0]), res[x > 0], "o-", label="+w")
    ax.semilogx(np.abs(x[x < 0]), res[x < 0], "s--", label="−w")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("|table rate| (°/s)")
    ax.set_ylabel("z-gyro residual (ppm of rate)")
    ax.set_title(f"rate ladder residuals (K, K_a, b fit; {fit.dof} dof)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out_dir / "rate_residuals.png", dpi=110)
    plt.close(fig)
    files.append("rate_residuals.png")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, kind, scale, unit in ((axes[0], "gyro", 1.0 / DEG_PER_H, "°/h"), (axes[1], "accel", 1.0 / UG, "µg")):
        a = result["allan"][kind]
        for k, curve in enumerate(a["per_position"]):
            for axis, name in enumerate("xyz"):
                keep = curve.adev[:, axis] > 0  # a noiseless (simulated) sensor has nothing to draw
                ax.loglog(curve.tau_s[keep], curve.adev[keep, axis] * scale, lw=0.6, alpha=0.6,
                          label=f"{name}" if k == 0 else None)
        pooled, f = a["pooled"], a["pooled_fit"]
        keep = pooled.adev > 0
        ax.loglog(pooled.tau_s[keep], pooled.adev[keep] * scale, "k", lw=1.5, label="pooled")
        tau = pooled.tau_s
        if f.random_walk.identified:  # the fitted −½ slope: σ = N / √τ
            ax.loglog(tau, f.random_walk.value / np.sqrt(tau) * scale, "r:", lw=1.2, label="fitted N/√τ")
        if f.bias_instability.identified:
            ax.axhline(0.62 * f.bias_instability.value * scale, color="m", ls="--", lw=0.8,
                       label="Gauss-Markov peak 0.62 σ")
        if f.rate_random_walk.identified:
            ax.loglog(tau, f.rate_random_walk.value * np.sqrt(tau / 3) * scale, "g-.", lw=0.8, label="K√(τ/3)")
        ax.set_xlabel("τ (s)")
        ax.set_ylabel(f"{kind} Allan deviation ({unit})")
        ax.legend(fontsize=7)
        ax.grid(True, which="both", lw=0.3)
    fig.suptitle("static Allan deviation: each position and axis, the pooled curve and its fitted terms")
    fig.tight_layout()
    fig.savefig(out_dir / "allan.png", dpi=110)
    plt.close(fig)
    files.append("allan.png")
    return files


def _row(name: str, s: dict) -> str:
    if "upper_bound_95" in s and s["value"] is not None:
        return (f"| {name} | {s['value']:.3g} ± {s['u']:.2g} {s['unit']} (u) | ≤ {s['upper_bound_95']:.3g} | "
                f"{s['how']} |")
    if "value" in s and "low" not in s:  # a value without an interval (a correlation time)
        return f"| {name} | {s['value']:.6g} {s['unit']} | — | {s['how']} |"
    if not s.get("measured"):
        return f"| {name} | — | — | {s.get('how', 'not measured')} |"
    return f"| {name} | {s['value']:.6g} {s['unit']} | [{s['low']:.6g}, {s['high']:.6g}] | {s['how']} |"


OBSERVABILITY = """\
## What a single vertical axis can and cannot separate

- **Measured without any supplied value:** the horizontal gyro biases (x, y) and accelerometer
  biases (x, y) — the four positions cancel the horizontal Earth rate and the tilt projection of
  gravity, whatever the heading; the horizontal Earth rate Ω cos L and the heading (a check);
  the z gyro scale factor and its asymmetry (± rates); the z-rate cross-coupling of the x and y
  gyros (installation δxy, δyx); ARW/VRW and bias instability (Allan).
- **Measured against a supplied value:** the z gyro bias against Ω sin L (the latitude of
  [site]); it is also entangled with the tilt of the table axis (cos tilt, second order) and
  with the z scale factor (K·Ω sin L, negligible). The z accelerometer bias against local
  gravity g (WGS-84 normal gravity at the site unless `gravity_mps2` gives a surveyed value); it
  is entangled with the z accelerometer scale factor (K·g: 1 ppm is 1 µg), which one vertical
  axis cannot separate — a second (horizontal) axis or a tumble would.
- **Not observable here (from `--prior`, else 0, marked in the TOML):** the x, y gyro scale
  factors and asymmetries (no horizontal rate), the installation terms δxz, δyz, δzx, δzy (the
  horizontal axes are never turned about), the accelerometer scale factors and misalignments
  (x, y biases include δ·g: the bias the navigation sees), the ranges (datasheet).
- **Bias repeatability:** the biases are those of this campaign (constant + the slow
  instability's value during it); run-to-run repeatability is not in these intervals.
"""


def _allan_table(result: dict) -> list[str]:
    """Each position's and axis's random walk (nav.allan's reading) beside the pooled one."""
    lines = ["## Allan deviation per position", "",
             "| sensor | " + " | ".join(f"{p:g}°" for p in DEFAULT_POSITIONS_DEG) + " | pooled |",
             "|---|" + "---|" * (len(DEFAULT_POSITIONS_DEG) + 1)]
    for kind, factor, unit in (("gyro", math.degrees(1.0) * 60.0, "°/√h"), ("accel", 1.0 / UG, "µg/√Hz")):
        a = result["allan"][kind]
        pooled = a["pooled_fit"].random_walk
        for axis, name in enumerate("xyz"):
            cells = []
            for fits in a["fits"]:
                e = fits[axis].random_walk
                cells.append(f"{e.value * factor:.4g} [{e.low * factor:.4g}, {e.high * factor:.4g}]" if e.identified
                             else f"≤ {e.high * factor:.3g}")
            lines.append(f"| {kind} {name} random walk ({unit}) | " + " | ".join(cells) +
                         (f" | {pooled.value * factor:.4g} |" if name == "x" and pooled.identified else " | |"))
    return lines + [""]


def write_outputs(result: dict, campaign, plan: Plan, out_dir: Path) -> dict:
    from bench.run.record import read_summary, write_summary
    from bench.strict_json import dumps

    text, side = build_spec(result, campaign, plan)
    (out_dir / "imu_spec.toml").write_text(text)
    (out_dir / "imu_spec.uncertainty.json").write_text(dumps(side, indent=2) + "\n")
    plots = _plots(result, out_dir)
    fit, gp, apos = result["fit"], result["gyro_pos"], result["accel_pos"]
    checks_ = {
        "earth_rate_north_dph": gp.horizontal.scaled(1.0 / DEG_PER_H).as_dict("°/h")
        | {"expected": result["earth_north"] / DEG_PER_H},
        "heading_deg": gp.heading_deg,
        "table_tilt_arcsec": apos.horizontal.scaled(1.0 / result["g_local"] / ARCSEC).as_dict("arcsec"),
        "encoder_rate_minus_demand_ppm": result["encoder_ppm"],
        "nonlinearity_ppm_of_rate": [v for v in fit.nonlinearity_ppm_of_rate if math.isfinite(v)],
        "nonlinearity_ppm_of_full_scale": fit.nonlinearity_ppm_fs,
        "rate_fit_dof": fit.dof,
    }
    lines = [f"# IMU characterization: {campaign.legs[0].imu.name}", "",
             f"Campaign `{campaign.name}`, "
             f"{'hardware' if 'hardware' in str(result.get('mode')) else f'virtual bench, seed {plan.seed}'}, site {campaign.lat_deg:g}° N (supplied latitude), g = {result['g_local']:.7f} m/s²"
             " (supplied).", "",
             "## Procedure", "",
             f"1. Static: {plan.static_s:g} s at each table position "
             f"{', '.join(f'{p:g}°' for p in plan.positions_deg)}"
             f" (the first and last {plan.settle_s:g} s after arrival dropped).",
             f"2. Rate ladder: {', '.join(f'±{w:g}' for w in plan.rates_dps)} °/s, {plan.rate_s:g} s each after "
             f"the spin-up at {plan.accel_dps2:g} °/s²; the encoder's rate over each window is the reference.",
             "3. Step means with batch-means uncertainty (+ the float32 frame's resolution); four-position "
             "least squares; weighted least squares y − x = K x + K_a |x| + b over the ladder and the static "
             "mean, standard errors from the residuals; Allan deviation per position (nav.allan). "
             "Intervals are 95 % (Student's t). Details: docs/characterization.md.", "",
             "## Results", "", "| term | value | 95 % interval | how |", "|---|---|---|---|"]
    lines += [_row(k, v) for k, v in side.items()]
    lines += ["", "## Checks", "",
              f"- horizontal Earth rate {gp.horizontal.value / DEG_PER_H:.4f} °/h "
              f"[{gp.horizontal.low / DEG_PER_H:.4f}, {gp.horizontal.high / DEG_PER_H:.4f}], "
              f"expected Ω cos L = {result['earth_north'] / DEG_PER_H:.4f} °/h",
              f"- heading at table 0°: {gp.heading_deg:.3f}° (from the gyros' horizontal Earth rate)",
              f"- table-axis tilt: {checks_['table_tilt_arcsec']['value']:.3g} arcsec (a magnitude: biased up by the "
              "noise when it is that small)",
              f"- encoder mean rate − demand: {', '.join(f'{v:+.2g}' for v in result['encoder_ppm'])} ppm",
              f"- nonlinearity (residuals): max {np.nanmax(np.abs(fit.nonlinearity_ppm_of_rate)):.3g} ppm of rate, "
              f"{fit.nonlinearity_ppm_fs:.3g} ppm of full scale ({fit.dof} dof)", ""]
    lines += _allan_table(result) + [OBSERVABILITY, "## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    (out_dir / "report.md").write_text("\n".join(lines))
    summary = read_summary(out_dir, "analysis")
    summary["results"] = {"spec": "imu_spec.toml", "uncertainty": "imu_spec.uncertainty.json",
                          "report": "report.md", "terms": side, "checks": checks_, "plots": plots}
    summary["status"] = "analysed"
    write_summary(out_dir, summary)
    return summary


# --------------------------------------------------------------------------- the verb
def cmd_characterize(args) -> int:
    from bench.strict_json import dumps

    if args.resume and args.output:
        raise CharacterizeError("output: give -o for a new characterization or --resume for an existing one")
    out = args.resume or args.output
    if not out:
        raise CharacterizeError("output: -o DIR is required")
    campaign, plan = load_inputs(args)
    hardware = bool(args.hardware)
    if hardware:
        from bench.rig.device_config import load_devices
        devices = load_devices(campaign.devices, source=campaign.path)
        for name in ("turntable", "imu", "gps"):
            if getattr(devices, name) is None:
                raise CharacterizeError(f"devices.{name}: missing; --hardware needs all three devices")
    summary = run_characterization(campaign, plan, Path(out), hardware=hardware, resume=bool(args.resume),
                                   progress=None if args.quiet else sys.stderr)
    if summary["status"] != "complete":
        print(f"bench characterize: {summary['status']}; continue with --resume {out}", file=sys.stderr)
        return 130 if summary["status"] == "aborted" else 1
    result = analyse(Path(out), campaign, plan)
    result["mode"] = summary["mode"]
    summary = write_outputs(result, campaign, plan, Path(out))
    if args.json:
        print(dumps(summary["results"]))
    else:
        print(f"spec: {Path(out) / 'imu_spec.toml'}\nreport: {Path(out) / 'report.md'}")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("characterize", help="measure an IMU's errors on the table and write its spec")
    p.add_argument("campaign", nargs="?", help="campaign TOML with [devices] and an optional [characterize]")
    p.add_argument("--imu", help="virtual bench: the IMU to characterize (preset or spec TOML)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--virtual", action="store_true", help="lockstep simulated time (default)")
    mode.add_argument("--hardware", action="store_true", help="the campaign's real devices, real time")
    p.add_argument("--static-duration", help=f"per position (default {DEFAULT_STATIC})")
    p.add_argument("--rate-duration", help=f"per rate and sign (default {DEFAULT_RATE})")
    p.add_argument("--rates", help="rate ladder in °/s, e.g. 0.5,1,2,5,10,20,50,100")
    p.add_argument("--prior", help="spec TOML or preset for the terms a vertical axis cannot measure")
    p.add_argument("--seed", type=argument(checks.integer, "seed", text=True, minimum=0))
    p.add_argument("-o", "--output", help="new or empty directory")
    p.add_argument("--resume", metavar="DIR", help="continue: steps already done are not repeated")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_characterize)
