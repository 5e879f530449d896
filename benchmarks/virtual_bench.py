"""Real-time factor of the full virtual bench (issues 4 and 5).

Emulators (table on a python-can virtual bus, IMU and GPS on ptys), the real
drivers, the nav loop with its 10 min alignment, the scheme executor and the
leg's MCAP log wired as ``bench run`` wires it (``--no-log``: without it), all
in lockstep, at 200 Hz IMU / 100 Hz table status / 1 Hz GPS:

    python benchmarks/virtual_bench.py [--duration-s 3600] [--rate-dps 7] [--accel-dps2 0.7] [--imu-rate 200] [--no-log] [--step event|tick] [--json]
    python benchmarks/virtual_bench.py --paired BASE_TREE [--pairs 2] [--legs 1200,7200,3600] [--json]
    python benchmarks/virtual_bench.py --imu-read-path [--duration-s 3600] [--imu-batch-s 3]

``--paired``: the marginal cost of simulated time (issue 18), this tree against another checkout
(e.g. ``git worktree add --detach ../base main``) in the same run: each leg length runs as a
fresh process of each tree's own script (``--no-breakdown --json``), the two trees alternating,
and the figure is the CPU of the 2 h leg minus the 20 min leg's over the 100 min between (the
start-up, the alignment and the numba warm-up cancel). A 72 h leg is extrapolated from it.

Prints IMU samples/s through the drivers (goal >= 100,000, issue 4), the
real-time factor (goal >= 300x, issue 5; at 200 Hz). The table (100 Hz) and
GPS cost the same per simulated second whatever the IMU rate, so at 200 Hz
samples/s is mostly a table figure; ``--imu-rate 1000`` (the IMU's fastest)
measures what the IMU path through the drivers sustains and a breakdown of where the wall
time went: the world's step (table emulator, IMU truth + error model, IMU
framing and pty write, GPS emulator), each driver, the nav loop, and the rest
(clock, scheme executor, bench glue). The breakdown wraps the components'
methods with timers, which costs well under 1 % here.
"""
from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.log import RunLogWriter  # noqa: E402
from bench.run.runner import IMU_BATCH_S, log_bench  # noqa: E402  (the IMU batch `bench run` uses)
from bench.rig.virtual import VirtualBench  # noqa: E402
from bench.run.scheme_executor import SchemeExecutor, run_scheme  # noqa: E402
from drivers.interfaces import TableStatusColumns  # noqa: E402
from nav.loop import SOLUTION_COLUMNS, NavLoopConfig  # noqa: E402
from nav.solution import NavSolution, NavStatus  # noqa: E402
from nav.paper import HARBIN_LAT_DEG, HARBIN_LON_DEG  # noqa: E402
from nav.imu_spec import load_imu_spec
from sim_backends.motion import RotationScheme  # noqa: E402
from sim_backends.world import WorldConfig  # noqa: E402



class _Timers:
    """Exclusive time (wall, or CPU with ``clock=time.process_time``) per label (nested timed calls are subtracted from their parent)."""

    def __init__(self, clock=time.perf_counter) -> None:
        self.clock = clock
        self.total = defaultdict(float)
        self.calls = defaultdict(int)
        self.background = defaultdict(float)  # other threads' CPU time, timed apart
        self.children = defaultdict(int)  # timed calls made inside each label's calls (their wrappers' cost is in it)
        self._stack: list[list] = []

    def wrap(self, label: str, fn):
        perf = self.clock
        stack = self._stack
        total, calls, children = self.total, self.calls, self.children

        def timed(*args, **kwargs):
            frame = [0.0, 0]
            stack.append(frame)
            t0 = perf()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = perf() - t0
                stack.pop()
                total[label] += dt - frame[0]
                calls[label] += 1
                children[label] += frame[1]
                if stack:
                    stack[-1][0] += dt
                    stack[-1][1] += 1

        return timed


def _instrument_log(log: RunLogWriter, timers: _Timers) -> None:
    """The log's write calls (before ``log_bench`` subscribes them); the flusher thread's CPU apart."""
    for name, label in (("write_can_frame", "log: raw CAN"), ("write_imu_block", "log: IMU blocks"),
                        ("write_table_status", "log: table status"),
                        ("write_nav_solution_columns", "log: nav solutions"),
                        ("write_gps_fixes", "log: GPS fixes"), ("_write", "log: serialize + MCAP records"),
                        ("_write_serialized", "log: serialize + MCAP records")):
        setattr(log, name, timers.wrap(label, getattr(log, name)))
    flush = log.flush

    def timed_flush():  # runs on the flusher thread: its own CPU clock, off the main thread's stack
        t0 = time.thread_time()
        try:
            flush()
        finally:
            timers.background["log: flush thread (zstd, file write)"] += time.thread_time() - t0
    log.flush = timed_flush


def _instrument(bench: VirtualBench, timers: _Timers) -> None:
    w = bench.world
    w.turntable.step = timers.wrap("world: table emulator", w.turntable.step)
    w.imu.step = timers.wrap("world: IMU emulator (framing, pty write)", w.imu.step)
    w.imu.flush = timers.wrap("world: IMU emulator (framing, pty write)", w.imu.flush)  # the rest of a full pty's
    w.imu.source = timers.wrap("world: IMU truth + error model", w.imu.source)
    w.gps.step = timers.wrap("world: GPS emulator", w.gps.step)
    bench.table._pump = timers.wrap("driver: turntable (CAN recv + decode)", bench.table._pump)
    bench.imu.read_block = timers.wrap("driver: FOG IMU (pty read + decode)", bench.imu.read_block)
    bench.gps.read_fixes = timers.wrap("driver: GPS NMEA", bench.gps.read_fixes)
    bench.nav.on_imu = timers.wrap("nav: on_imu (align + strapdown)", bench.nav.on_imu)
    bench.nav.on_table = timers.wrap("nav: on_table", bench.nav.on_table)
    bench.nav.on_table_columns = timers.wrap("nav: on_table", bench.nav.on_table_columns)  # the lockstep bench's
    bench.nav.on_gps = timers.wrap("nav: on_gps", bench.nav.on_gps)


def _instrument_glue(bench: VirtualBench, timers: _Timers) -> None:
    """The bench's own plumbing between the components above, each piece its own line (issue 18's
    "other"): what remains unlabelled is the executor's callers, the breakdown's own cost and start-up."""
    clock = bench.clock
    clock.sleep = timers.wrap("glue: lockstep clock (step loop, step_at)", clock.sleep)
    clock._step_world = timers.wrap("glue: table step (fault actions)", clock._step_world)
    clock.on_tick[:] = [timers.wrap("glue: service (table poll, batch deferral)", cb) if cb == bench.service else cb
                        for cb in clock.on_tick]
    w = bench.world
    w.step_table = timers.wrap("world: table step plumbing (bus, heartbeat task)", w.step_table)
    for name in ("step_sensors", "step_imu"):
        setattr(w, name, timers.wrap("world: sensor step plumbing", getattr(w, name)))
    for name in ("sync_sensors", "_replay_deferred", "_drain_sensors", "_read_imu_all", "_drain_gps", "_deliver_held"):
        setattr(bench, name, timers.wrap("glue: sensor catch-up (replay, drains)", getattr(bench, name)))
    for name in ("_deliver_table", "_deliver_imu", "_deliver_gps"):
        setattr(bench, name, timers.wrap("glue: delivery fan-out + log guard", getattr(bench, name)))
    bench.quiet_sleep_end = timers.wrap("glue: executor's quiet_sleep_end", bench.quiet_sleep_end)
    bench.table.poll_columns = timers.wrap("driver: turntable poll_columns (concat)", bench.table.poll_columns)


def _instrument_executor(executor_cls, timers: _Timers) -> dict:
    """The scheme executor's own Python (its checks, the table's status and commands), at class level
    (``run_scheme`` makes the instance); returns what to restore."""
    saved = {(executor_cls, "execute"): executor_cls.execute,
             (TableStatusColumns, "concat"): TableStatusColumns.__dict__["concat"]}
    executor_cls.execute = timers.wrap("executor (checks, table commands)", executor_cls.execute)
    TableStatusColumns.concat = classmethod(timers.wrap("glue: TableStatusColumns.concat",
                                                        TableStatusColumns.concat.__func__))
    return saved


def _timer_cost_per_call_s(clock) -> float:
    """CPU one timed call's wrapper spends outside the span it records, which lands in its caller's
    line (or in "other"): a timed parent making 5 000 timed empty calls against one making bare calls."""
    def noop(a, b):  # two arguments, as most of the timed calls take (a time, a block)
        return None

    def loop(f, n=5_000):
        for _ in range(n):
            f(1.0, None)
    estimates = []
    for _ in range(5):
        cal = _Timers(clock)
        child = cal.wrap("child", noop)
        cal.wrap("timed", lambda: loop(child))()
        cal.wrap("bare", lambda: loop(noop))()
        estimates.append((cal.total["timed"] - cal.total["bare"]) / 5_000)
    return max(0.0, statistics.median(estimates))


def _thread_cpu_s(thread) -> float | None:
    """Another thread's CPU time so far (Linux, POSIX: its own CPU clock), None where unknown."""
    try:
        return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))
    except (AttributeError, OSError, TypeError):
        return None


def _heading_error_deg(measured_rad: float, true_rad: float) -> float:
    return (math.degrees(measured_rad - true_rad) + 180.0) % 360.0 - 180.0


def run(duration_s: float, rate_dps: float, accel_dps2: float, seed: int, tick_s: float | None,
        breakdown: bool, cpu_breakdown: bool = False, imu_rate_hz: float = 200.0, log: bool = True,
        step: str | None = None, imu_batch_s: float | None = IMU_BATCH_S) -> dict:
    lat, lon = math.radians(HARBIN_LAT_DEG), math.radians(HARBIN_LON_DEG)
    world_cfg = WorldConfig(load_imu_spec("harbin-fog"), lat_rad=lat, lon_rad=lon, imu_rate_hz=imu_rate_hz,
                            table_status_rate_hz=100.0, gps_rate_hz=1.0, seed=seed)
    nav_cfg = NavLoopConfig(lat, lon, imu_rate_hz=imu_rate_hz, align_s=600.0)
    kwargs = {} if tick_s is None else {"tick_s": tick_s}
    if step is not None:
        kwargs["step"] = step
    kwargs["imu_batch_s"] = imu_batch_s
    # warm-up: load/compile the numba kernels outside the timing
    warm = VirtualBench(world_cfg, nav_cfg, **kwargs)
    run_scheme(warm, RotationScheme("eight-sequence", math.radians(rate_dps), math.radians(accel_dps2)), 30.0)
    warm.close()

    # as `bench run` builds it: no NavSolution objects kept (they cost ~1 % of the bench); the solutions'
    # columns are kept instead and made into NavSolutions for the fingerprint after the clock stops
    bench = VirtualBench(world_cfg, nav_cfg, keep_solutions=False, **kwargs)
    solution_columns: list[dict] = []
    bench.nav.subscribe_columns(solution_columns.append)
    # the main thread's own CPU clock: the log's flusher thread is timed apart
    timers = _Timers(time.thread_time if cpu_breakdown else time.perf_counter)
    if breakdown:
        _instrument(bench, timers)
        _instrument_glue(bench, timers)
        saved_executor = _instrument_executor(SchemeExecutor, timers)
    log_dir = tempfile.TemporaryDirectory(prefix="rsins-virtual-bench-")
    writer = None
    if log:
        writer = RunLogWriter(Path(log_dir.name) / "leg.mcap", metadata={"benchmark": "virtual_bench"})
        if breakdown:
            _instrument_log(writer, timers)
        log_bench(bench, writer)
    scheme = RotationScheme("eight-sequence", math.radians(rate_dps), math.radians(accel_dps2))
    t0, cpu0 = time.perf_counter(), time.process_time()
    flusher_cpu0 = _thread_cpu_s(writer._flusher) if (breakdown and writer is not None) else None
    bench.executor = run_scheme(bench, scheme, duration_s)
    if writer is not None:
        flusher_cpu = None if flusher_cpu0 is None else _thread_cpu_s(writer._flusher)
        close = timers.wrap("log: close (last chunk, summary, fsync)", writer.close) if breakdown else writer.close
        close()  # the summary, the last chunk and the fsync are part of the leg's cost
        if flusher_cpu is not None and cpu_breakdown:  # its wakeups and waits, outside its flushes
            timers.background["log: flush thread outside flush (wakeups)"] = max(
                0.0, flusher_cpu - flusher_cpu0 - timers.background["log: flush thread (zstd, file write)"])
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    if breakdown:
        for (cls, name), fn in saved_executor.items():
            setattr(cls, name, fn)
    log_bytes = (Path(log_dir.name) / "leg.mcap").stat().st_size if writer is not None else 0
    log_dir.cleanup()
    samples = bench.nav.stats.samples
    solutions = _solutions_of(solution_columns)
    c = bench.counters()
    result = {
        "imu_rate_hz": imu_rate_hz,
        "log": log,
        "log_mb_per_h": round(log_bytes / 1e6 / (bench.clock.now() / 3600.0), 1) if log else None,
        "simulated_s": round(bench.clock.now(), 3),
        "wall_s": round(wall, 3),
        "imu_samples": samples,
        "samples_per_s": round(samples / wall),
        "real_time_factor": round(bench.clock.now() / wall, 1),
        "cpu_s": round(cpu, 3),  # this process's CPU time: robust against other load on the machine
        "real_time_factor_cpu": round(bench.clock.now() / cpu, 1),
        "samples_per_cpu_s": round(samples / cpu),  # what one core sustains, whatever else runs on the machine
        "clock_steps": bench.clock.steps,
        "table_statuses": c.table.get("status_frames", 0),
        "table_status_hz": round(c.table.get("status_frames", 0) / max(bench.clock.now(), 1e-9), 2),
        "gps_fixes": c.gps.get("fixes", None),
        "solutions": len(solutions),
        "moves_done": bench.executor.moves_done,
        "scheme_events": len(bench.executor.events),
        "imu_counters": {k: v for k, v in c.imu.items() if isinstance(v, int)},
        "heading_error_deg": (round(_heading_error_deg(bench.nav.alignment.heading_rad, world_cfg.heading_rad), 5)
                              if bench.nav.alignment is not None and hasattr(bench.nav.alignment, "heading_rad") else None),
        "final_position_error_m": None,
    }
    if solutions:
        last = solutions[-1]
        en, ee = last.position_error_north_m, last.position_error_east_m
        if math.isfinite(en) and math.isfinite(ee):
            result["final_position_error_m"] = round(math.hypot(en, ee), 3)
    # end-to-end fingerprint: identical for the same seed whatever the implementation (determinism check)
    digest = hashlib.sha256()
    for s in solutions:
        digest.update(repr(dataclasses.astuple(s)).encode())
    result["solutions_sha256"] = digest.hexdigest()[:16]
    if breakdown:
        # each timed call's wrapper costs its caller's line a little: taken out of each line into one of its own
        per_call = _timer_cost_per_call_s(timers.clock)
        totals = {k: max(0.0, v - per_call * timers.children[k]) for k, v in timers.total.items()}
        if cpu_breakdown:
            totals.update(timers.background)
        timer_cost = per_call * sum(timers.calls.values())
        accounted = sum(totals.values()) + timer_cost
        total = cpu if cpu_breakdown else wall
        rows = sorted(totals.items(), key=lambda kv: -kv[1])
        rows.append((f"breakdown timers' own cost ({per_call * 1e6:.2f} us a call)", timer_cost))
        rows.append(("other (unlabelled: run_scheme's end, start-up)", max(total - accounted, 0.0)))
        result["breakdown_clock"] = "cpu" if cpu_breakdown else "wall"
        result["breakdown"] = {k: {"wall_s": round(v, 3), "share": round(v / total, 4), "calls": timers.calls.get(k, 0),
                                   "us_per_sim_s": round(v / max(bench.clock.now(), 1e-9) * 1e6, 1)}
                               for k, v in rows}
    bench.close()
    return result


def imu_read_path(duration_s: float, seed: int, imu_rate_hz: float = 200.0, batch_s: float = IMU_BATCH_S) -> dict:
    """The IMU's path alone as the lockstep bench drives it (``--imu-read-path``): the emulator stepped
    ``batch_s`` at a time (truth, error model, framing, the pty write) and the driver's drain of the
    line (``VirtualBench._read_imu_all``: pty reads, decode, the join), each on this thread's CPU clock."""
    lat, lon = math.radians(HARBIN_LAT_DEG), math.radians(HARBIN_LON_DEG)
    world_cfg = WorldConfig(load_imu_spec("harbin-fog"), lat_rad=lat, lon_rad=lon, imu_rate_hz=imu_rate_hz,
                            table_status_rate_hz=100.0, gps_rate_hz=1.0, seed=seed)
    bench = VirtualBench(world_cfg, NavLoopConfig(lat, lon, imu_rate_hz=imu_rate_hz, align_s=600.0),
                         imu_batch_s=batch_s)
    try:
        t, step_cpu, read_cpu, samples = 0.0, 0.0, 0.0, 0
        n = max(1, int(round(duration_s / batch_s)))
        for k in range(n + 10):  # the first 10 batches warm the kernels and the pty up, untimed
            t += batch_s
            c0 = time.thread_time()
            bench.world.step_imu(t)
            c1 = time.thread_time()
            got = len(bench._read_imu_all())
            c2 = time.thread_time()
            if k >= 10:
                step_cpu, read_cpu, samples = step_cpu + c1 - c0, read_cpu + c2 - c1, samples + got
        simulated = n * batch_s
        return {"simulated_s": simulated, "batch_s": batch_s, "samples": samples,
                "emulator_us_per_sim_s": round(step_cpu / simulated * 1e6, 1),
                "driver_read_us_per_sim_s": round(read_cpu / simulated * 1e6, 1)}
    finally:
        bench.close()


def _solutions_of(column_batches: list[dict]) -> list[NavSolution]:
    """The NavSolutions the nav loop would have made of its column batches (the fields in the same types)."""
    out = []
    for cols in column_batches:
        for t, la, lo, h, ve, vn, vu, ro, pi, he, en, ee, st, an, hd in zip(*(cols[k] for k in SOLUTION_COLUMNS)):
            out.append(NavSolution(t, la, lo, h, (ve, vn, vu), ro, pi, he, en, ee, NavStatus(st), an,
                                   None if hd != hd else hd))
    return out


def _one_process(tree: Path, duration_s: float, extra: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(tree / "benchmarks" / "virtual_bench.py"), "--duration-s", f"{duration_s:g}",
           "--no-breakdown", "--json", *extra]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, timeout=4 * 3600)
    return json.loads(out.stdout)


def paired(base: Path, pairs: int, legs_s: list[float], extra: list[str]) -> dict:
    """Each leg length in a fresh process of each tree, alternating which goes first."""
    here = Path(__file__).resolve().parents[1]
    trees = {"base": base.resolve(), "this": here}
    runs: dict[str, dict[float, list[dict]]] = {name: {d: [] for d in legs_s} for name in trees}
    for name, tree in trees.items():  # a fresh checkout compiles its numba kernels into its cache first
        _one_process(tree, 60.0, extra)
    for i in range(pairs):
        for d in legs_s:
            order = ("base", "this") if i % 2 == 0 else ("this", "base")
            for name in order:
                r = _one_process(trees[name], d, extra)
                runs[name][d].append(r)
                print(f"  pair {i + 1} {name:4s} {d:7.0f} s: CPU {r['cpu_s']:8.2f} s, wall {r['wall_s']:8.2f} s, "
                      f"sha {r['solutions_sha256']}", file=sys.stderr, flush=True)
    out: dict = {"trees": {k: str(v) for k, v in trees.items()}, "pairs": pairs, "legs_s": legs_s, "runs": runs}
    short, long_ = min(legs_s), max(legs_s)
    for name in trees:
        fig = {}
        for clock in ("cpu_s", "wall_s"):
            a = [r[clock] for r in runs[name][short]]
            b = [r[clock] for r in runs[name][long_]]
            per_s = (statistics.median(b) - statistics.median(a)) / (long_ - short)
            fig[clock] = {"marginal_ms_per_sim_s": round(per_s * 1e3, 4),
                          "marginal_real_time_factor": round(1.0 / per_s, 1) if per_s > 0 else None,
                          "leg_72h_extrapolated_s": round(statistics.median(a) + per_s * (72 * 3600 - short), 1)}
        for d in legs_s:
            fig[f"{d:g}s"] = {"cpu_s": statistics.median(r["cpu_s"] for r in runs[name][d]),
                              "wall_s": statistics.median(r["wall_s"] for r in runs[name][d]),
                              "real_time_factor_cpu": statistics.median(r["real_time_factor_cpu"] for r in runs[name][d])}
        out[name] = fig
    for d in legs_s:  # same navigation from both trees (where the wire traffic is the same)
        out.setdefault("same_solutions", {})[f"{d:g}s"] = (
            {r["solutions_sha256"] for r in runs["base"][d]} == {r["solutions_sha256"] for r in runs["this"][d]})
    ratio = out["this"]["cpu_s"]["marginal_ms_per_sim_s"] / out["base"]["cpu_s"]["marginal_ms_per_sim_s"]
    out["marginal_cpu_this_over_base"] = round(ratio, 3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=3600.0, help="simulated time (default 1 h)")
    ap.add_argument("--rate-dps", type=float, default=7.0)
    ap.add_argument("--accel-dps2", type=float, default=0.7)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--imu-rate", type=float, default=200.0,
                    help="IMU rate, Hz (200 for the RTF goal; 1000, the IMU's fastest, for the samples/s figure)")
    ap.add_argument("--tick-s", type=float, default=None, help="lockstep tick (default: VirtualBench's)")
    ap.add_argument("--no-breakdown", action="store_true", help="skip the per-component timers")
    ap.add_argument("--cpu-breakdown", action="store_true",
                    help="time the breakdown in this process's CPU time instead of wall time (robust on a loaded machine)")
    ap.add_argument("--no-log", action="store_true", help="without the leg's MCAP log (emulators, drivers, nav only)")
    ap.add_argument("--step", choices=("event", "tick"), default=None,
                    help="the lockstep clock's stepping (default: VirtualBench's, event; tick: the reference)")
    ap.add_argument("--imu-batch-s", type=float, default=IMU_BATCH_S,
                    help=f"VirtualBench's imu_batch_s (default {IMU_BATCH_S:g}, as bench run; 0: off, the IMU "
                         "stepped and read every sensor batch)")
    ap.add_argument("--paired", metavar="BASE_TREE", type=Path, default=None,
                    help="marginal cost against another checkout, each leg a fresh process of each tree")
    ap.add_argument("--pairs", type=int, default=1, help="with --paired: runs of each leg length per tree")
    ap.add_argument("--legs", default="1200,7200,3600",
                    help="with --paired: leg lengths, s (the shortest and longest give the marginal cost)")
    ap.add_argument("--imu-read-path", action="store_true",
                    help="only the IMU's emulator step and driver drain, batch by batch (--imu-batch-s), CPU per simulated s")
    ap.add_argument("--json", action="store_true")
    opts = ap.parse_args()
    if opts.imu_read_path:
        r = imu_read_path(opts.duration_s, opts.seed, opts.imu_rate, opts.imu_batch_s or 1.0)
        print(json.dumps(r, indent=2) if opts.json else
              f"IMU path, {r['simulated_s']:g} s in {r['batch_s']:g} s batches ({r['samples']:,} samples): emulator "
              f"{r['emulator_us_per_sim_s']} us, driver drain {r['driver_read_us_per_sim_s']} us of CPU per simulated s")
        return 0
    if opts.paired is not None:
        legs = [float(x) for x in opts.legs.split(",")]
        if len(legs) < 2 or opts.pairs < 1:
            ap.error("--legs: at least two lengths; --pairs: at least 1")
        result = paired(opts.paired, opts.pairs, legs, ["--no-log"] if opts.no_log else [])
        if opts.json:
            print(json.dumps(result, indent=2))
            return 0
        for name in ("base", "this"):
            f = result[name]
            print(f"{name}: {result['trees'][name]}")
            for clock in ("cpu_s", "wall_s"):
                m = f[clock]
                print(f"  {clock[:-2]:4s} marginal {m['marginal_ms_per_sim_s']:.3f} ms per simulated s "
                      f"({m['marginal_real_time_factor']}x), 72 h leg extrapolated {m['leg_72h_extrapolated_s']:.0f} s")
            for d in legs:
                g = f[f"{d:g}s"]
                print(f"  {d:7.0f} s leg: CPU {g['cpu_s']:.2f} s, wall {g['wall_s']:.2f} s, {g['real_time_factor_cpu']}x on CPU")
        print(f"marginal CPU this/base {result['marginal_cpu_this_over_base']}; same solutions: {result['same_solutions']}")
        return 0
    r = run(opts.duration_s, opts.rate_dps, opts.accel_dps2, opts.seed, opts.tick_s, not opts.no_breakdown,
            opts.cpu_breakdown, opts.imu_rate, not opts.no_log, opts.step, opts.imu_batch_s or None)
    if opts.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"simulated {r['simulated_s']:.0f} s in {r['wall_s']:.2f} s wall: real-time factor {r['real_time_factor']:.0f}x "
          f"(goal >= 300x), {r['samples_per_s']:,} IMU samples/s through the drivers (goal >= 100,000)")
    print(f"  CPU {r['cpu_s']:.2f} s: real-time factor on CPU time {r['real_time_factor_cpu']:.0f}x, "
          f"{r['samples_per_cpu_s']:,} IMU samples per CPU second; "
          f"{r['clock_steps']:,} lockstep clock steps")
    print(f"  {r['imu_samples']:,} IMU samples, {r['table_statuses']:,} table statuses ({r['table_status_hz']} Hz), "
          f"{r['solutions']:,} nav solutions, {r['moves_done']} moves, {r['scheme_events']} scheme events")
    print(f"  IMU counters: {r['imu_counters']}")
    print("  log: " + (f"{r['log_mb_per_h']} MB per simulated hour (raw CAN on, raw serial off)" if r["log"] else "off"))
    print(f"  heading error after alignment {r['heading_error_deg']} deg, final position error "
          f"{r['final_position_error_m']} m, solutions sha256 {r['solutions_sha256']}")
    if "breakdown" in r:
        print(f"  where the {r['breakdown_clock']} time went:")
        for k, v in r["breakdown"].items():
            print(f"    {k:42s} {v['wall_s']:8.3f} s  {100 * v['share']:5.1f} %  {v['us_per_sim_s']:9.1f} us/sim-s"
                  f"  {v['calls']:>9,} calls")
    return 0


if __name__ == "__main__":
    sys.exit(main())
