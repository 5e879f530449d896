"""`bench simulate` from the outside: the CLI contract of issue 2."""
import json
import subprocess
import sys

import numpy as np
import pytest


def bench(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_json_summary_and_time_series(tmp_path):
    out = tmp_path / "series.npz"
    proc = bench("simulate", "--imu", "paper-group1", "--rate", "21.6", "--duration", "20m", "--json", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    for key in ("max_position_error_nmi", "final_position_error_nmi", "max_position_error_m", "samples", "wall_s",
                "samples_per_s"):
        assert key in summary
    assert summary["samples"] == 20 * 60 * 200
    series = np.load(out)
    err = np.hypot(series["position_error_north_m"], series["position_error_east_m"])
    assert err.max() == pytest.approx(summary["max_position_error_m"])
    assert series["t_s"][-1] == pytest.approx(1200.0)


def test_csv_output(tmp_path):
    out = tmp_path / "series.csv"
    proc = bench("simulate", "--imu", "ideal", "--scheme", "none", "--duration", "90s", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    header = out.read_text().splitlines()[0].split(",")
    assert header[:3] == ["t_s", "position_error_north_m", "position_error_east_m"]
    assert len(out.read_text().splitlines()) == 91


@pytest.mark.parametrize("args, field", [
    (["--imu", "paper-group7", "--rate", "5"], "imu"),
    (["--imu", "ideal", "--rate", "-5"], "rate"),
    (["--imu", "harbin-fog", "--rate", "150"], "rate"),
    (["--imu", "ideal", "--rate", "0.001"], "rate"),
    (["--imu", "ideal", "--rate", "5", "--duration", "3 weeks"], "duration"),
    (["--imu", "ideal", "--rate", "5", "--imu-rate", "5000"], "imu-rate"),
    (["--imu", "ideal", "--rate", "5", "--dwell", "0"], "dwell"),
    (["--imu", "ideal", "--rate", "5", "--accel", "-1"], "accel"),
])
def test_bad_input_is_one_line_naming_the_field(bench_cli, args, field):
    if "--duration" not in args:
        args = args + ["--duration", "60s"]
    # the first case as a real process (exit status, stderr); the others through the same main in this
    # process (tests/conftest.py), without a ~2 s start-up each
    proc = bench("simulate", *args) if field == "imu" else bench_cli("simulate", *args)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert f"{field}:" in lines[0]
    assert "Traceback" not in proc.stderr
