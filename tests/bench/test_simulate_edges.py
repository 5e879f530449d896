"""`bench simulate` at the edges of its input: every bad value is one line naming the field (exit 2,
before any simulation), the summary echoes what the user typed, the finals are the last sample's,
and --json is strict JSON.

The verb runs in this process (the ``bench_cli`` fixture: the same ``main`` with the same argument
list, without a subprocess's ~2 s start-up each); `tests/bench/test_cli_simulate.py` runs it as a
real process."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def bench(bench_cli, monkeypatch):
    """`bench ARGS` run from the repository, as the subprocess this file used to start did."""
    monkeypatch.chdir(REPO)
    return bench_cli


def assert_field_error(proc, field):
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"bench simulate: error: {field}: "), lines[0]
    assert "Traceback" not in proc.stderr
    return lines[0]


def strict_json(text):
    """json.loads that refuses NaN / Infinity (Python's json accepts them by default)."""
    def refuse(constant):
        raise ValueError(f"non-standard JSON constant {constant}")
    return json.loads(text, parse_constant=refuse)


# --------------------------------------------------------------------------- 3: output checked first
# 30 simulated days: the simulation must not even start (the test replaces it with a failure).
LONG = ["simulate", "--imu", "ideal", "--rate", "10", "--duration", "30d"]


@pytest.mark.parametrize("make_path", [
    lambda tmp: tmp / "no-such-dir" / "series.npz",
    lambda tmp: tmp / "a-file.txt" / "series.npz",  # the "directory" is a file
    lambda tmp: tmp / "is-a-dir.npz",  # the output itself is a directory
    lambda tmp: Path("/sys/series.npz"),  # not writable even for root
], ids=["missing-dir", "parent-is-file", "path-is-dir", "unwritable-dir"])
def test_unwritable_output_fails_before_simulating(bench, monkeypatch, tmp_path, make_path):
    import sim_backends.fast_path

    def never(*args, **kwargs):
        raise AssertionError("the simulation started before the output was checked")

    monkeypatch.setattr(sim_backends.fast_path, "simulate", never)  # what the verb calls once its checks pass
    (tmp_path / "a-file.txt").write_text("x")
    (tmp_path / "is-a-dir.npz").mkdir()
    before = sorted(p.name for p in tmp_path.iterdir())
    proc = bench(*LONG, "-o", str(make_path(tmp_path)))
    assert_field_error(proc, "output")
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no stray file left behind


def test_writable_output_check_leaves_only_the_output(bench, tmp_path):
    out = tmp_path / "series.csv"
    proc = bench("simulate", "--imu", "ideal", "--scheme", "none", "--duration", "10s", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["series.csv"]


# --------------------------------------------------------------------------- 4: finite, in range
@pytest.mark.parametrize("flag, value, field", [
    ("--rate", "inf", "rate"), ("--accel", "inf", "accel"), ("--dwell", "inf", "dwell"),
    ("--lat", "inf", "lat"), ("--lon", "inf", "lon"), ("--lon", "-inf", "lon"), ("--heading", "inf", "heading"),
    ("--imu-rate", "inf", "imu-rate"), ("--output-rate", "inf", "output-rate"), ("--dwell", "nan", "dwell"),
    ("--rate", "fast", "rate"), ("--seed", "x", "seed"),
    ("--lat", "90", "lat"), ("--lat", "-90", "lat"), ("--lat", "91", "lat"),
    ("--imu-rate", "50", "imu-rate"), ("--imu-rate", "2000", "imu-rate"),
    ("--output-rate", "0", "output-rate"), ("--output-rate", "-1", "output-rate"),
    ("--output-rate", "400", "output-rate"),
    ("--duration", "forever", "duration"),
])
def test_every_numeric_flag_is_finite_and_in_range(bench, flag, value, field):
    args = {"--imu": "ideal", "--rate": "10", "--duration": "60s"}
    args[flag] = value
    proc = bench("simulate", *[f"{k}={v}" for k, v in args.items()])  # "=": "-inf" is not an option
    assert_field_error(proc, field)


# --------------------------------------------------------------------------- 5: minimum duration
@pytest.mark.parametrize("args", [["--duration", "0.5s"], ["--duration", "10s", "--output-rate", "0.05"],
                                  ["--duration", "1ms", "--output-rate", "200"]])
def test_duration_shorter_than_one_output_interval_is_an_error(bench, args):
    line = assert_field_error(bench("simulate", "--imu", "ideal", "--rate", "10", *args), "duration")
    assert "output interval" in line


def test_duration_of_exactly_one_output_interval_runs_and_help_states_the_rule(bench):
    proc = bench("simulate", "--imu", "ideal", "--rate", "10", "--duration", "2s", "--output-rate", "0.5", "--json")
    assert proc.returncode == 0, proc.stderr
    assert strict_json(proc.stdout)["duration_s"] == 2.0
    help_text = " ".join(bench("simulate", "--help").stdout.split())
    assert "at least one output interval" in help_text


# --------------------------------------------------------------------------- 6: rate ranges always
@pytest.mark.parametrize("args", [
    ["--scheme", "none", "--rate", "500"],  # was accepted unchecked
    ["--scheme", "none", "--rate", "5"],  # means nothing without rotation
    ["--scheme", "continuous", "--rate", "500"],  # beyond the table
    ["--scheme", "continuous", "--rate", "0.001"],  # below the table
    ["--scheme", "back-and-forth", "--rate", "150"],  # beyond the IMU's ±100 °/s
])
def test_rate_is_checked_whenever_given(bench, args):
    assert_field_error(bench("simulate", "--imu", "harbin-fog", "--duration", "60s", *args), "rate")


def test_rate_at_the_range_limits_is_accepted(bench, tmp_path):
    wide = tmp_path / "wide.toml"
    wide.write_text("[gyro]\nrange_dps = 300.0\n")
    for imu, rate in (("harbin-fog", "100"), ("ideal", "0.005"), (str(wide), "200")):
        proc = bench("simulate", "--imu", imu, "--rate", rate, "--duration", "10s", "--json")
        assert proc.returncode == 0, (imu, rate, proc.stderr)
        assert strict_json(proc.stdout)["rate_dps"] == float(rate)
    assert_field_error(bench("simulate", "--imu", str(wide), "--rate", "200.001", "--duration", "10s"), "rate")


def test_accel_means_nothing_without_rotation(bench):
    assert_field_error(bench("simulate", "--imu", "ideal", "--scheme", "none", "--accel", "1", "--duration", "10s"),
                       "accel")


# --------------------------------------------------------------------------- 7: dwell only with dwells
@pytest.mark.parametrize("scheme", ["continuous", "none"])
def test_dwell_with_a_scheme_without_dwells_is_an_error(bench, scheme):
    rate = ["--rate", "10"] if scheme != "none" else []
    assert_field_error(bench("simulate", "--imu", "ideal", "--scheme", scheme, *rate, "--dwell", "30",
                             "--duration", "10s"), "dwell")


@pytest.mark.parametrize("scheme, rate_dps, dwell_s", [("continuous", 10.0, None), ("none", None, None),
                                                       ("eight-sequence", 10.0, 45.0)])
def test_summary_reports_no_dwell_or_rate_where_they_mean_nothing(bench, scheme, rate_dps, dwell_s):
    rate = ["--rate", "10"] if rate_dps else []
    proc = bench("simulate", "--imu", "ideal", "--scheme", scheme, *rate, "--duration", "10s", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = strict_json(proc.stdout)
    assert summary["dwell_s"] == dwell_s and summary["rate_dps"] == rate_dps


# --------------------------------------------------------------------------- 8: inputs echoed
def test_summary_echoes_the_typed_values_without_float_noise(bench):
    proc = bench("simulate", "--imu", "ideal", "--rate", "6", "--accel", "0.7", "--dwell", "30", "--lat", "45.7",
                 "--lon", "126.6", "--heading", "33.3", "--duration", "10s", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = strict_json(proc.stdout)
    assert '"rate_dps": 6.0,' in proc.stdout
    assert (summary["rate_dps"], summary["accel_dps2"], summary["dwell_s"]) == (6.0, 0.7, 30.0)
    assert (summary["lat_deg"], summary["lon_deg"], summary["heading_deg"]) == (45.7, 126.6, 33.3)
    assert (summary["duration_s"], summary["imu_rate_hz"], summary["output_rate_hz"]) == (10.0, 200.0, 1.0)


# --------------------------------------------------------------------------- 9: output rate divides
def test_output_rate_that_does_not_divide_the_imu_rate_is_an_error(bench):
    line = assert_field_error(bench("simulate", "--imu", "ideal", "--rate", "10", "--duration", "60s",
                                    "--output-rate", "3"), "output-rate")
    assert "must divide the IMU rate 200 Hz" in line and "e.g. 1, 2, 4, 5" in line
    proc = bench("simulate", "--imu", "ideal", "--rate", "10", "--duration", "60s", "--output-rate", "0.5", "--json")
    assert proc.returncode == 0, proc.stderr  # 200 / 0.5 = 400 samples per row: divides


# --------------------------------------------------------------------------- 10: finals at the last sample
def test_final_errors_are_at_the_last_imu_sample(bench, tmp_path):
    """90.5 s is not a whole number of 1 s output intervals: the finals must still be at t = 90.5 s,
    the same as a run whose every sample is a row."""
    common = ["simulate", "--imu", "paper-group1", "--rate", "21.6", "--duration", "90.5s", "--json"]
    every = bench(*common, "--output-rate", "200", "-o", str(tmp_path / "every.npz"))
    sparse = bench(*common, "--output-rate", "1", "-o", str(tmp_path / "sparse.npz"))
    assert every.returncode == 0 and sparse.returncode == 0, (every.stderr, sparse.stderr)
    a, b = strict_json(every.stdout), strict_json(sparse.stdout)
    for key in ("final_position_error_m", "final_position_error_nmi", "final_heading_error_deg",
                "final_ship_heading_error_deg"):
        assert b[key] == a[key], key
    assert a["final_position_error_m"] > 0
    series_every, series_sparse = np.load(tmp_path / "every.npz"), np.load(tmp_path / "sparse.npz")
    assert series_every["t_s"][-1] == pytest.approx(90.5) and series_sparse["t_s"][-1] == pytest.approx(90.5)
    assert len(series_sparse["t_s"]) == 91  # 1, 2, ... 90 s and the last sample at 90.5 s
    np.testing.assert_array_equal(series_sparse["t_s"][:-1], series_every["t_s"][199:-1:200])
    np.testing.assert_array_equal(series_sparse["position_error_north_m"][:-1],
                                  series_every["position_error_north_m"][199:-1:200])


# --------------------------------------------------------------------------- 11: strict JSON
@pytest.mark.parametrize("align", [[], ["--align", "--align-time", "90s"]], ids=["no-alignment", "alignment"])
def test_json_is_strict_even_when_the_solution_diverges(bench, tmp_path, align):
    spec = tmp_path / "diverging.toml"
    spec.write_text("[accel]\nbias_ug = [1e12, 1e12, 0]\n")  # absurd on purpose: the solution overflows
    proc = bench("simulate", "--imu", str(spec), "--rate", "10", "--duration", "600s", "--json", *align)
    assert proc.returncode == 0, proc.stderr
    summary = strict_json(proc.stdout)
    if not align:
        assert summary["alignment"] is None
        assert summary["max_position_error_m"] is None  # was NaN

    def walk(value):
        if isinstance(value, dict):
            for v in value.values():
                walk(v)
        elif isinstance(value, list):
            for v in value:
                walk(v)
        elif isinstance(value, float):
            assert math.isfinite(value)
    walk(summary)


def test_json_of_a_normal_run_is_strict(bench):
    proc = bench("simulate", "--imu", "harbin-fog", "--rate", "7", "--duration", "120s", "--align",
                 "--align-time", "90s", "--json")
    assert proc.returncode == 0, proc.stderr
    summary = strict_json(proc.stdout)
    assert summary["alignment"]["duration_s"] == 90.0


def test_final_row_on_a_moving_ship_is_the_last_sample_too():
    """The ship truth is decimated by its own kernel: its last row must land on the same last sample."""
    from nav.imu_spec import load_imu_spec
    from sim_backends.motion import RotationScheme
    from sim_backends.fast_path import SimulationConfig, simulate
    from sim_backends.trajectory import Leg, ShipTrajectory

    ship = ShipTrajectory(legs=(Leg(30, 5, 1800),), lat_rad=math.radians(45.7), lon_rad=math.radians(126.6))
    common = dict(imu=load_imu_spec("harbin-fog"), scheme=RotationScheme("eight-sequence", math.radians(20)),
                  duration_s=120.5, ship=ship)
    sparse = simulate(SimulationConfig(**common, output_rate_hz=1.0, block_samples=5000))  # a short last block
    every = simulate(SimulationConfig(**common, output_rate_hz=200.0))
    assert sparse.t_s[-1] == pytest.approx(120.5) and len(sparse.t_s) == 121
    assert sparse.position_error_m[-1] == every.position_error_m[-1] > 0
    assert sparse.truth_lat_rad[-1] == every.truth_lat_rad[-1]
    np.testing.assert_array_equal(sparse.position_error_m[:-1], every.position_error_m[199:-1:200])
