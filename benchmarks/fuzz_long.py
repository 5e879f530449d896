"""The benchmark-length fuzz run (issue 8): every fuzz target with 1e5 cases, one pytest process each.

    python benchmarks/fuzz_long.py [--examples 100000] [--only NAME,NAME] [--out-dir DIR] [-o benchmarks/FUZZ.md]
    python benchmarks/fuzz_long.py --parse DIR -o benchmarks/FUZZ.md   # the table from a finished run's outputs

Each target of ``tests/reliability/test_fuzz.py`` that hypothesis drives runs in a
fresh process with ``RSINS_FUZZ_EXAMPLES`` and a fixed ``RSINS_FUZZ_SEED``, and
with hypothesis' statistics on; its output is kept as ``DIR/<target>.txt`` and
the table gives, per target, the cases hypothesis ran (passing / failing /
invalid, as hypothesis counts them), its wall time and the outcome. A target
runs until hypothesis has run the cases or stops on its own (a failure, or a
search space it has exhausted: the table says which). Several hours on 2 cores.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FUZZ_FILE = "tests/reliability/test_fuzz.py"
DEFAULT_SEED = "20261212"

_CASES = re.compile(r"(\d+) passing, (\d+) failing, and (\d+) invalid")
_STOPPED = re.compile(r"- Stopped because (.+)")
_RESULT = re.compile(r"(\d+ (?:passed|failed)[^\n]*) in ([\d.]+)s")


def fuzz_targets() -> list[str]:
    """The hypothesis-driven tests of the fuzz file (those decorated with ``@given``)."""
    text = (REPO / FUZZ_FILE).read_text()
    return re.findall(r"@given\([^\n]*(?:\n(?!def )[^\n]*)*\ndef (test_\w+)", text)


def parse_output(text: str) -> dict:
    """Cases and outcome from one target's pytest output (hypothesis statistics on)."""
    cases = _CASES.search(text)
    stopped = _STOPPED.search(text)
    result = _RESULT.search(text)
    return {
        "passing": int(cases.group(1)) if cases else None,
        "failing": int(cases.group(2)) if cases else None,
        "invalid": int(cases.group(3)) if cases else None,
        "stopped": stopped.group(1).strip() if stopped else "",
        "result": result.group(1) if result else "no result (killed or still running)",
        "seconds": float(result.group(2)) if result else None,
    }


def run_target(name: str, examples: int, seed: str, out_dir: Path, timeout_s: float) -> str:
    env = dict(os.environ, RSINS_FUZZ_EXAMPLES=str(examples), RSINS_FUZZ_SEED=seed)
    cmd = [sys.executable, "-m", "pytest", f"{FUZZ_FILE}::{name}", "-q", "-p", "no:cacheprovider",
           "--hypothesis-show-statistics"]
    try:
        done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout_s)
        text = done.stdout + done.stderr
    except subprocess.TimeoutExpired as exc:
        text = (exc.stdout or b"").decode(errors="replace") + f"\ntimed out after {timeout_s:.0f} s\n"
    (out_dir / f"{name}.txt").write_text(text)
    return text


def write_table(rows: list[tuple[str, dict]], path: Path, examples: int, seed: str, note: str = "") -> None:
    lines = ["# Fuzz targets at benchmark length", "",
             f"Written by `benchmarks/fuzz_long.py` on {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC; "
             f"{examples:,} cases asked per target, seed {seed}; one pytest process per target. Cases as "
             "hypothesis counts them: *invalid* are draws a strategy rejected (an `assume` or filter), not "
             "inputs the code refused." + (f" {note}" if note else ""), "",
             "| target | passing | failing | invalid | wall s | outcome | why hypothesis stopped |",
             "|---|---|---|---|---|---|---|"]
    for name, r in rows:
        def num(key):
            return "—" if r[key] is None else f"{r[key]:,}"
        seconds = "—" if r["seconds"] is None else f"{r['seconds']:,.0f}"
        lines.append(f"| `{name}` | {num('passing')} | {num('failing')} | {num('invalid')} | {seconds} | "
                     f"{r['result']} | {r['stopped'] or '—'} |")
    path.write_text("\n".join(lines) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=100_000)
    ap.add_argument("--seed", default=os.environ.get("RSINS_FUZZ_SEED", DEFAULT_SEED))
    ap.add_argument("--only", help="comma-separated target names (default: every fuzz target)")
    ap.add_argument("--out-dir", type=Path, default=Path("/tmp/rsins-fuzz-long"), help="one output file per target")
    ap.add_argument("--parse", type=Path, help="do not run: build the table from the outputs in this directory")
    ap.add_argument("--timeout-s", type=float, default=4 * 3600.0, help="per target")
    ap.add_argument("-o", "--output", type=Path, default=REPO / "benchmarks" / "FUZZ.md")
    ap.add_argument("--note", default="", help="a sentence for the table's header (how the run was made)")
    opts = ap.parse_args()
    names = opts.only.split(",") if opts.only else fuzz_targets()
    rows = []
    if opts.parse:
        for name in names:
            path = opts.parse / f"{name}.txt"
            if path.exists():
                rows.append((name, parse_output(path.read_text())))
    else:
        opts.out_dir.mkdir(parents=True, exist_ok=True)
        for name in names:
            t0 = time.perf_counter()
            r = parse_output(run_target(name, opts.examples, opts.seed, opts.out_dir, opts.timeout_s))
            rows.append((name, r))
            print(f"{name}: {r['passing']} passing, {r['failing']} failing, {r['result']} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    write_table(rows, opts.output, opts.examples, opts.seed, opts.note)
    print(f"wrote {opts.output}")
    return 0 if all(r["failing"] == 0 for _, r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
