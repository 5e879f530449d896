"""Run every benchmark and write benchmarks/RESULTS.md (issue 8, `make benchmark`).

Each benchmark script runs as its own subprocess with ``--json``; the cheap ones
run ``--runs`` times (default 3) and the table shows the median (and the
spread). Every figure sits beside its goal, with the ratio figure/goal.

    .venv/bin/python benchmarks/report.py                    # everything, 2-min soak
    .venv/bin/python benchmarks/report.py --soak-json soak.json   # reuse a 30-min soak's JSON
    .venv/bin/python benchmarks/report.py --quick            # 2 h fast path / 2 h view log (a smoke run)
    .venv/bin/python benchmarks/report.py --only imu_decode,nav_loop -o /tmp/R.md

A benchmark that fails to run is reported as such (its last error line) and
the others still run. Exit status 1 when any goal is missed or a benchmark failed.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


# --------------------------------------------------------------------------- running
def _parse_json(stdout: str):
    """The JSON document a script printed (the last one if it printed progress JSON lines first)."""
    text = stdout.strip()
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        pass
    decoder = json.JSONDecoder()
    found = None
    for i, ch in enumerate(text):
        if ch in "{[" and (i == 0 or text[i - 1] == "\n"):
            try:
                found, _ = decoder.raw_decode(text[i:])
            except json.JSONDecodeError:
                continue
    if found is None:
        raise ValueError("no JSON in the output")
    return found


def run_script(script: str, args: list[str], timeout_s: float) -> dict:
    cmd = [sys.executable, str(HERE / script), *args]
    t0 = time.perf_counter()
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout_s:.0f} s", "cmd": " ".join(cmd[1:])}
    wall = time.perf_counter() - t0
    try:
        data = _parse_json(done.stdout)
    except ValueError:
        last = (done.stderr.strip().splitlines() or done.stdout.strip().splitlines() or ["no output"])[-1]
        return {"error": f"exit {done.returncode}: {last[:300]}", "cmd": " ".join(cmd[1:])}
    return {"data": data, "returncode": done.returncode, "wall_s": round(wall, 1), "cmd": " ".join(cmd[1:])}


def runs_of(script: str, args: list[str], n: int, timeout_s: float, log) -> list[dict]:
    out = []
    for i in range(n):
        log(f"{script} {' '.join(args)} (run {i + 1}/{n})")
        r = run_script(script, args, timeout_s)
        if "error" in r:
            log(f"  failed: {r['error']}")
            return [r]
        out.append(r)
    return out


def med(values):
    values = [v for v in values if v is not None]
    if not values:
        return None
    return statistics.median(values)


def spread(values):
    values = [v for v in values if v is not None]
    return (min(values), max(values)) if len(values) > 1 else None


# --------------------------------------------------------------------------- rows
class Row:
    def __init__(self, section, label, values, unit, goal=None, higher_is_better=True, note="", fmt="{:,.0f}"):
        self.section, self.label, self.unit, self.goal, self.note, self.fmt = section, label, unit, goal, note, fmt
        self.values = values if isinstance(values, list) else [values]
        self.value = med(self.values)
        self.higher = higher_is_better

    @property
    def ok(self):
        if self.goal is None or self.value is None:
            return None
        return self.value >= self.goal if self.higher else self.value <= self.goal

    def cells(self):
        v = "n/a" if self.value is None else self.fmt.format(self.value)
        sp = spread(self.values)
        if sp:
            v += f" ({self.fmt.format(sp[0])}–{self.fmt.format(sp[1])}, n={len(self.values)})"
        if self.goal is None:
            goal, ratio, verdict = "—", "—", "info"
        else:
            goal = ("≥ " if self.higher else "≤ ") + self.fmt.format(self.goal)
            if self.value is None:
                ratio = "—"
            elif self.higher:
                ratio = f"{self.value / self.goal:.2f}×" if self.goal else "—"
            else:
                ratio = f"{self.value / self.goal:.2f}×" if self.goal else ("0" if self.value == 0 else "—")
            verdict = "✅ met" if self.ok else "❌ missed"
        return [self.label, v + (f" {self.unit}" if self.unit else ""), goal + (f" {self.unit}" if self.goal is not None and self.unit else ""), ratio, verdict, self.note]


def _data(results):
    return [r["data"] for r in results if "data" in r]


def bench_fast_path(opts, log):
    args = ["--json"] + (["--quick"] if opts.quick else [])
    res = runs_of("simulate_fast_path.py", args, 1, opts.timeout_s, log)
    rows, errors = [], [r["error"] for r in res if "error" in r]
    for d in _data(res):
        for case in d:
            rows.append(Row("Fast-path simulation (truth + IMU errors + strapdown)", case["case"] + (" [2 h, --quick]" if opts.quick else ""),
                            case["samples_per_s"], "samples/s", 3_000_000,
                            note=f"peak RSS {case['peak_rss_mb']:.0f} MB (goal ≤ 500 MB), process {case['process_wall_s']} s"))
    return rows, errors


def bench_imu_decode(opts, log):
    res = runs_of("imu_decode.py", ["--json", "--soak-minutes", "0"], opts.runs, opts.timeout_s, log)
    d = _data(res)
    sec = "IMU decoding"
    rows = [] if not d else [
        Row(sec, "FrameDecoder, whole buffer (1 M frames)", [x["buffer_decode"]["whole_buffer_frames_per_s"] for x in d],
            "frames/s", 500_000),
        Row(sec, "FrameDecoder, 64 kB chunks", [x["buffer_decode"]["chunked_64k_frames_per_s"] for x in d], "frames/s", 500_000),
        Row(sec, "pty → FogImu driver, sustained", [x["pty_driver"]["frames_per_s"] for x in d], "frames/s", 50_000,
            note="frames lost: " + ", ".join(str(x["pty_driver"].get("missing_frames", "?")) for x in d)),
    ]
    return rows, [r["error"] for r in res if "error" in r]


def bench_nav_loop(opts, log):
    res = runs_of("nav_loop.py", ["--json"], opts.runs, opts.timeout_s, log)
    d = _data(res)
    sec = "Navigation loop"
    rows = [] if not d else [
        Row(sec, f"from memory, {name} ({clock})", [x[key][field] for x in d], "samples/s", 1_000_000,
            note="insensitive to other load on the machine" if clock == "CPU time" else "")
        for key, name in (("navigate", "navigate (1 h at 200 Hz)"), ("align+navigate", "align + navigate"))
        for field, clock in (("samples_per_s", "wall clock"), ("samples_per_cpu_s", "CPU time"))
    ]
    return rows, [r["error"] for r in res if "error" in r]


def bench_virtual_bench(opts, log):
    res = runs_of("virtual_bench.py", ["--json", "--duration-s", "3600", "--no-breakdown"], opts.runs, opts.timeout_s, log)
    no_log = runs_of("virtual_bench.py", ["--json", "--duration-s", "3600", "--no-breakdown", "--no-log"], opts.runs,
                     opts.timeout_s, log)
    fast = runs_of("virtual_bench.py", ["--json", "--duration-s", "1200", "--no-breakdown", "--imu-rate", "1000",
                                        "--no-log"], opts.runs, opts.timeout_s, log)
    # issue 18's figure: the marginal cost of simulated time (start-up and alignment cancel), 2 h minus 20 min
    short = runs_of("virtual_bench.py", ["--json", "--duration-s", "1200", "--no-breakdown"], opts.runs,
                    opts.timeout_s, log)
    long = [] if opts.quick else runs_of("virtual_bench.py", ["--json", "--duration-s", "7200", "--no-breakdown"],
                                         opts.runs, opts.timeout_s, log)
    d, d_fast, d_no_log = _data(res), _data(fast), _data(no_log)
    sec = "Virtual bench (lockstep: emulators, ptys/virtual CAN, real drivers, nav, scheme executor)"
    marginal_ms = [(b["cpu_s"] - a["cpu_s"]) / (7200 - 1200) * 1e3 for a, b in zip(_data(short), _data(long))]
    rows = [] if not d_fast else [
        Row(sec, f"IMU samples through the drivers at 1000 Hz IMU (20 min simulated, {clock})",
            [x[field] for x in d_fast], "samples/s", 100_000,
            note="the table (100 Hz) and GPS cost the same per simulated second at any IMU rate")
        for field, clock in (("samples_per_s", "wall clock"), ("samples_per_cpu_s", "CPU time"))
    ]
    rows += [] if not d else [
        Row(sec, "IMU samples through the drivers at 200 Hz IMU (1 h simulated)", [x["samples_per_s"] for x in d],
            "samples/s", None, note="no goal at 200 Hz: samples/s = 200 × the real-time factor, so 100 k would "
            "need 500×; the 100 k goal is shown at 1000 Hz above"),
        Row(sec, "real-time factor with the leg's MCAP log (wall clock)", [x["real_time_factor"] for x in d], "×", 300,
            fmt="{:,.0f}"),
        Row(sec, "real-time factor with the leg's MCAP log (CPU time of the process)",
            [x["real_time_factor_cpu"] for x in d], "×", 300, fmt="{:,.0f}",
            note="all threads (the log's flusher too); less sensitive to other load on the machine"),
    ]
    rows += [] if not d_no_log else [
        Row(sec, "real-time factor without the log (CPU time)", [x["real_time_factor_cpu"] for x in d_no_log], "×",
            None, fmt="{:,.0f}", note="emulators, drivers and nav only: what the log costs is the difference"),
    ]
    rows += [] if not marginal_ms else [
        Row(sec, "marginal CPU per simulated second with the log (2 h leg − 20 min leg)", marginal_ms, "ms", 1.0,
            higher_is_better=False, fmt="{:,.3f}", note="1 000× real time on CPU is ≤ 1 ms (issue 18); the 72 h "
            "leg's CPU is about 20 min's + 71.7 h × this"),
    ]
    return rows, [r["error"] for r in res + no_log + fast + short + long if "error" in r]


def bench_log_size(opts, log):
    res = runs_of("log_size.py", ["--json", "--duration", "600"], 1, opts.timeout_s, log)
    d = _data(res)
    rows = []
    for x in (d[0] if d else []):
        rows.append(Row("Run-log size (200 Hz leg)", f"raw serial {'on' if x['raw_serial'] else 'off'}",
                        x["bytes_per_hour"] / 1e6, "MB/h", None, fmt="{:,.1f}",
                        note=f"{x['bytes_per_hour'] * 72 / 1e9:.2f} GB per 72 h; written {x['real_time_factor']}× real time"))
    return rows, [r["error"] for r in res if "error" in r]


def bench_view_report(opts, log):
    if not (HERE / "view_report.py").exists():
        return [], ["benchmarks/view_report.py does not exist"]
    hours = "2" if opts.quick else "72"
    res = runs_of("view_report.py", ["--json", "--hours", hours], 1, opts.timeout_s * 4, log)
    d = _data(res)
    rows = []
    sec = f"bench view / bench report on a {hours} h, 200 Hz leg log"
    for x in d:
        note = f"log {x['log_bytes'] / 1e9:.2f} GB"
        for name in ("view", "report"):
            r = x[name]
            mem = r.get("peak_memory_bytes")
            rows.append(Row(sec, f"bench {name}", r["wall_s"], "s", r["goal_s"], higher_is_better=False, fmt="{:.1f}",
                            note=note + (f"; peak memory {mem / 1e9:.2f} GB (goal ≤ 2 GB)" if mem else "")))
    return rows, [r["error"] for r in res if "error" in r]


def bench_soak(opts, log):
    sec = "Soak (real time: `bench devices emulate` subprocess, bench in-process via HardwareBench + NavLoop)"
    if opts.soak_json:
        d = [json.loads(Path(opts.soak_json).read_text())]
        errors = []
    else:
        res = runs_of("soak.py", ["--json", "--minutes", f"{opts.soak_minutes:g}"], 1,
                      opts.soak_minutes * 60 + 300, log)
        d, errors = _data(res), [r["error"] for r in res if "error" in r]
    rows = []
    for x in d:
        m = x["minutes"]
        rates = x["rates_hz"]
        rate_note = (f"{m:g} min; IMU {rates['imu_measured']} Hz, table {rates['table_status_measured']} Hz, "
                     f"GPS {rates['gps_fixes_measured']} Hz; {x.get('realtime', 'normal scheduling')}")
        rows += [
            Row(sec, "frames lost (IMU gaps/CRC, NMEA bad, CAN status gaps)", x["frames_lost"], "", 0,
                higher_is_better=False, note=rate_note),
            Row(sec, "RSS growth", x["rss_mb"]["growth"], "MB", 20.0, higher_is_better=False, fmt="{:.1f}",
                note=f"{x['rss_mb']['start']} → {x['rss_mb']['end']} MB"),
            Row(sec, "CPU of the bench process", x["cpu_percent"], "% of one core", 50.0, higher_is_better=False,
                fmt="{:.1f}"),
            Row(sec, "nav latency p99", x["latency_ms"]["p99"], "ms", 5.0, higher_is_better=False, fmt="{:.2f}",
                note=f"p50 {x['latency_ms']['p50']:.2f} ms, max {x['latency_ms']['max']:.1f} ms"),
        ]
    return rows, errors


def bench_live_view(opts, log):
    """`bench run --live` against the same leg without (issue 16: within 5 % of CPU)."""
    res = runs_of("live_view.py", ["--json", "--duration", "20m" if opts.quick else "1h", "--repetitions", "3"], 1,
                  opts.timeout_s * 2, log)
    rows = []
    for x in _data(res):
        rows.append(Row("Live view (`bench run --live`, issue 16)", f"CPU time live / plain ({x['duration']} leg)",
                        x["median_cpu_ratio"], "×", 1.05, higher_is_better=False, fmt="{:.3f}",
                        note=f"median of {x['repetitions']} pairs; wall ratio {x['median_wall_ratio']:.3f}; "
                             f"same max position error in every pair: {x['all_same_result']}"))
    return rows, [r["error"] for r in res if "error" in r]


def bench_replay(opts, log):
    """`bench replay` on a 2 h and a 24 h virtual leg at 200 Hz (2 h only with --quick), made first."""
    import tempfile

    hours = ["2h"] if opts.quick else ["2h", "24h"]
    rows, errors = [], []
    with tempfile.TemporaryDirectory(prefix="replay_bench_") as tmp:
        logs = []
        for h in hours:
            log(f"bench run paper-experiment --legs 2 --duration-override {h} (a log to replay)")
            run = Path(tmp) / h
            done = subprocess.run([sys.executable, "-m", "bench.cli", "run", str(REPO / "bench" / "campaigns" /
                                   "paper-experiment.toml"), "--legs", "2", "--duration-override", h, "--seed", "1",
                                   "-o", str(run)], capture_output=True, text=True, cwd=REPO,
                                  timeout=opts.timeout_s * 4)
            if not (run / "leg2.mcap").exists():
                return [], [f"bench run {h}: exit {done.returncode}: {done.stderr.strip()[-200:]}"]
            logs.append(str(run / "leg2.mcap"))
        res = runs_of("replay.py", [*logs, "--json", "--repeat", "1"], 1, opts.timeout_s * 4, log)
    sec = "bench replay from the log (issue 16)"
    for x in _data(res):
        for r in x["logs"]:
            what = f"{r['samples'] / 1e6:.2f} M samples"
            rows += [Row(sec, f"verb, in process ({what}; CPU time)", r["verb"]["samples_per_cpu_s"], "samples/s",
                         1_000_000, note=f"wall {r['verb']['samples_per_s']:,} samples/s"),
                     Row(sec, f"verb, fresh process, start-up included ({what}; CPU time)",
                         r["fresh"].get("samples_per_cpu_s"), "samples/s", 1_000_000,
                         note=f"peak RSS {r['fresh']['max_rss_mb']:,} MB"),
                     Row(sec, f"read + navigate, no log written ({what}; CPU time)", r["stream"]["samples_per_cpu_s"],
                         "samples/s", None)]
        m = x.get("marginal") or {}
        if m.get("verb_samples_per_cpu_s"):
            rows.append(Row(sec, "verb, marginal (longest − shortest leg; CPU time)", m["verb_samples_per_cpu_s"],
                            "samples/s", 1_000_000, note="start-up and other fixed costs cancelled"))
    return rows, errors + [r["error"] for r in res if "error" in r]


BENCHES = {
    "fast_path": bench_fast_path,
    "imu_decode": bench_imu_decode,
    "nav_loop": bench_nav_loop,
    "virtual_bench": bench_virtual_bench,
    "log_size": bench_log_size,
    "view_report": bench_view_report,
    "soak": bench_soak,
    "live_view": bench_live_view,
    "replay": bench_replay,
}


# --------------------------------------------------------------------------- machine
def machine() -> dict:
    info = {"python": platform.python_version(), "implementation": platform.python_implementation(),
            "platform": platform.platform(), "cores": os.cpu_count()}
    try:
        cpuinfo = Path("/proc/cpuinfo").read_text()
        models = [ln.split(":", 1)[1].strip() for ln in cpuinfo.splitlines() if ln.startswith("model name")]
        info["cpu"] = models[0] if models else platform.processor()
    except OSError:
        info["cpu"] = platform.processor() or "unknown"
    try:
        mem = {ln.split(":")[0]: ln.split(":")[1].strip() for ln in Path("/proc/meminfo").read_text().splitlines()}
        info["memory_gb"] = round(int(mem["MemTotal"].split()[0]) / 2**20, 1)
    except (OSError, KeyError, ValueError):
        info["memory_gb"] = None
    try:
        import numpy
        import numba
        info["numpy"], info["numba"] = numpy.__version__, numba.__version__
    except ImportError:
        pass
    return info


def load() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


# --------------------------------------------------------------------------- markdown
def write_markdown(path: Path, rows: list[Row], errors: dict, info: dict, started: str, load_start: str,
                   load_end: str, wall_s: float, opts) -> None:
    lines = ["# Benchmark results", "",
             f"Generated by `benchmarks/report.py` on {started} in {wall_s / 60:.1f} min"
             + (" (`--quick`)" if opts.quick else "") + ". Each figure is the median of the runs shown "
             "(n = number of runs, with their range); goals from the issues. Regenerate with `make benchmark`.", "",
             "## Machine", "",
             f"- CPU: {info.get('cpu')} — {info.get('cores')} logical cores",
             f"- Memory: {info.get('memory_gb')} GB",
             f"- Python {info.get('python')} ({info.get('implementation')}), numpy {info.get('numpy', '?')}, "
             f"numba {info.get('numba', '?')}",
             f"- OS: {info.get('platform')}",
             f"- Load average (1/5/15 min) at start: {load_start}; at end: {load_end}. "
             "The machine is shared: wall-clock figures (throughput, real-time latency) drop when other jobs run; "
             "CPU-time figures do not.", ""]
    sections: dict[str, list[Row]] = {}
    for r in rows:
        sections.setdefault(r.section, []).append(r)
    met = sum(1 for r in rows if r.ok is True)
    missed = [r for r in rows if r.ok is False]
    lines += ["## Summary", "", f"{met} goals met, {len(missed)} missed"
              + (f", {len(errors)} benchmark(s) could not run" if errors else "") + ".", ""]
    for r in missed:
        lines.append(f"- ❌ {r.section.split(' (')[0]}: {r.label} = {r.cells()[1]} (goal {r.cells()[2]})")
    for name, errs in errors.items():
        lines.append(f"- ⚠️ `{name}` did not run: {'; '.join(errs)}")
    lines.append("")
    for sec, sec_rows in sections.items():
        lines += [f"## {sec}", "", "| figure | measured | goal | ratio | verdict | notes |", "|---|---|---|---|---|---|"]
        for r in sec_rows:
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in r.cells()) + " |")
        lines.append("")
    lines += ["## How each figure is measured", "",
              "- `simulate_fast_path.py`: `bench simulate --json` in a fresh process per case (72 h legs).",
              "- `imu_decode.py --soak-minutes 0`: decode of a 1 M-frame buffer (whole, and in 64 kB chunks); a "
              "writer thread flooding a pty read by `FogImu`.",
              "- `nav_loop.py`: the nav loop over 1 h of 200 Hz blocks prepared in memory.",
              "- `virtual_bench.py --duration-s 3600 --no-breakdown`: the full lockstep virtual bench with the leg's "
              "MCAP log wired as `bench run` wires it (`--no-log`: without; the 1000 Hz samples/s run is without).",
              "- `soak.py`: `bench devices emulate` as a separate process (ptys, slcan), the bench in the soak "
              "process; RSS growth from the end of the 20 s warm-up; CPU = process CPU time / wall time.",
              "- `view_report.py`: a synthetic 72 h leg log, then `bench view --save` and `bench report` timed in "
              "fresh processes.", ""]
    kept = _hand_measured_blocks(path)
    if kept:
        lines += ["## Measured by hand (kept as written when this file is regenerated)", "", *kept]
    path.write_text("\n".join(lines))


HAND_BEGIN, HAND_END = "<!-- by hand -->", "<!-- /by hand -->"


def _hand_measured_blocks(path: Path) -> list[str]:
    """The lines between ``HAND_BEGIN`` and ``HAND_END`` in the file being replaced, markers included:
    figures such as paired runs against another tree, which this script cannot make."""
    if not path.exists():
        return []
    kept, inside = [], False
    for line in path.read_text().splitlines():
        if line.strip() == HAND_BEGIN:
            inside = True
        if inside:
            kept.append(line)
        if line.strip() == HAND_END:
            inside = False
            kept.append("")
    return kept


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=HERE / "RESULTS.md")
    ap.add_argument("--runs", type=int, default=3, help="runs of the cheap benchmarks (median reported)")
    ap.add_argument("--quick", action="store_true", help="2 h fast-path cases and a 2 h view/report log")
    ap.add_argument("--soak-minutes", type=float, default=2.0)
    ap.add_argument("--soak-json", help="use this soak.py JSON (e.g. from `make soak`) instead of running one")
    ap.add_argument("--only", help="comma-separated subset of: " + ",".join(BENCHES))
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="per benchmark run")
    ap.add_argument("--json", action="store_true", help="also print the rows as JSON")
    opts = ap.parse_args(argv)
    chosen = list(BENCHES) if not opts.only else [b.strip() for b in opts.only.split(",")]
    unknown = [b for b in chosen if b not in BENCHES]
    if unknown:
        ap.error(f"--only: unknown benchmark(s) {', '.join(unknown)}")

    def log(line: str) -> None:
        print(f"[report {time.strftime('%H:%M:%S')}] {line}", file=sys.stderr, flush=True)

    started = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load_start = load()
    t0 = time.monotonic()
    rows: list[Row] = []
    errors: dict[str, list[str]] = {}
    for name in chosen:
        try:
            r, errs = BENCHES[name](opts, log)
        except Exception as exc:  # noqa: BLE001 - one broken script must not lose the others' figures
            r, errs = [], [f"{type(exc).__name__}: {exc}"]
        rows += r
        if errs:
            errors[name] = errs
    write_markdown(opts.output, rows, errors, machine(), started, load_start, load(), time.monotonic() - t0, opts)
    log(f"wrote {opts.output}")
    if opts.json:
        print(json.dumps([{"section": r.section, "figure": r.label, "value": r.value, "values": r.values,
                           "unit": r.unit, "goal": r.goal, "ok": r.ok} for r in rows], indent=2))
    return 0 if not errors and all(r.ok is not False for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
