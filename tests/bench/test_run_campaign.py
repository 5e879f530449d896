"""`bench run` on the virtual bench: summary contents, resume, and a controlled stop on SIGINT."""
import json
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from tiny_campaign import tiny_campaign

CAMPAIGN = tiny_campaign(alignment="2m", legs=((20.0, 5.6, "2m"), (7.0, 0.7, "2m")))


def bench(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def campaign(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(CAMPAIGN)
    return path


def test_a_leg_runs_and_summarises(campaign, tmp_path):
    run_dir = tmp_path / "run"
    proc = bench("run", str(campaign), "--virtual", "--legs", "1", "-o", str(run_dir), "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    assert "rate °/s | accel °/s² | duration | max pos. error (nmi) | final pos. error (nmi) | status" in proc.stdout
    # piped (issue 16): a plain status line every 10 %, no carriage-return redraws
    assert "\r" not in proc.stderr
    progress = [line for line in proc.stderr.splitlines() if line.startswith("leg 1 (20 °/s): ")]
    assert len(progress) == 11 and "100.0%" in progress[-1] and " ETA " in progress[0]
    summary = json.loads((run_dir / "summary.json").read_text())
    (leg,) = summary["legs"]
    # the entry is a LegRecord (every field, in its order), plus the run's list of earlier attempts
    from dataclasses import fields

    from bench.run.record import LegRecord
    assert [k for k in leg if k != "attempts"] == [f.name for f in fields(LegRecord)]
    assert leg["status"] == "ok" and leg["rate_dps"] == 20.0 and leg["accel_dps2"] == 5.6
    assert leg["duration_s"] == 120.0
    assert leg["navigated_s"] == pytest.approx(120.0, abs=0.5)
    # 2 minutes of free inertial with the experiment's FOG: metres, not kilometres
    assert 0 < leg["max_position_error_m"] < 100.0
    assert leg["max_position_error_nmi"] == pytest.approx(leg["max_position_error_m"] / 1852.0)
    assert abs(leg["alignment"]["heading_deg"] - 20.0) < 0.2
    assert abs(leg["alignment"]["heading_error_deg"]) < 0.2
    assert leg["counters"]["crc_errors"] == 0 and leg["counters"]["imu_gaps"] == 0
    assert leg["real_time_factor"] > 1.0 and leg["wall_s"] > 0
    # the leg's log: every stream, raw CAN included (raw serial is off in this campaign)
    from bench.log import RunLogReader
    log = RunLogReader(leg["log"])
    topics = log.topics()
    for topic in ("/imu/block", "/table/status", "/gps/fix", "/nav/solution", "/events", "/raw/can"):
        assert topic in topics
    assert not any(t.startswith("/raw/serial") for t in topics)
    # alignment + navigation + the controlled stop, no sample lost: consecutive device times to the end
    times = np.concatenate([b.device_time_s for b in log.imu_blocks()])
    assert times[0] == pytest.approx(0.005) and np.all(np.abs(np.diff(times) - 0.005) < 1e-6)
    assert times[-1] >= 240.0 + 0.3
    # the log ends with the table at rest in STOP (issue 13 #7: it used to end mid-move), then the verdict
    statuses = list(log.table_statuses())
    assert statuses[-1].mode.name == "STOP" and abs(statuses[-1].rate_rad_s) < 1e-6
    assert statuses[-1].time_s >= times[-1] - 0.05
    events = list(log.events())
    assert events[-1].message == "leg 1 ok"


def test_resume_does_not_repeat_finished_legs(bench_cli, campaign, tmp_path):
    # in this process (tests/conftest.py): the resume's logic is the subject, not the process
    run_dir = tmp_path / "run"
    assert bench_cli("run", str(campaign), "--legs", "1", "-o", str(run_dir)).returncode == 0
    first = json.loads((run_dir / "summary.json").read_text())["legs"][0]
    proc = bench_cli("run", str(campaign), "--resume", str(run_dir))
    assert proc.returncode == 0, proc.stderr
    legs = json.loads((run_dir / "summary.json").read_text())["legs"]
    assert [leg["leg"] for leg in legs] == [1, 2]
    assert legs[0] == first  # taken over, not run again
    assert legs[1]["status"] == "ok"


def test_sigint_stops_the_leg_in_a_controlled_way(campaign, tmp_path):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", str(campaign), "-o", str(run_dir)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        line = ""
        while "10.0%" not in line and time.monotonic() < deadline:  # progress lines (not a tty)
            line = proc.stderr.readline()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert [leg["status"] for leg in summary["legs"]] == ["aborted"]  # leg 2 never started
    assert summary["legs"][0]["cause"].startswith("SIGINT at ")


# deterministic errors large enough to matter in 2 minutes (installation errors turn the table's rate into
# tilt), and a little noise, which a calibration cannot remove
DETERMINISTIC = textwrap.dedent("""
    [gyro]
    bias_dph = [0.05, -0.04, 0.03]
    scale_factor_ppm = [100, -80, 120]
    installation_arcsec = { xy = 20, xz = -30, yx = 15, yz = 25, zx = -10, zy = 20 }
    [accel]
    bias_ug = [200, -150, 100]
    scale_factor_ppm = [50, 60, -40]
    misalignment_arcsec = { xy = 10, xz = 20, yx = -15, yz = 10, zx = 5, zy = -10 }
""")
NOISE = {"[gyro]": "arw_dpsh = 0.0005", "[accel]": "vrw_ugpsqrthz = 5.0"}


def test_a_calibration_of_the_imus_deterministic_errors_navigates_better(tmp_path):
    from bench.run.campaign import load_campaign
    from bench.run.runner import RunOptions, run_campaign

    spec = DETERMINISTIC
    for table, line in NOISE.items():
        spec = spec.replace(table, f"{table}\n{line}")
    (tmp_path / "fog.toml").write_text(spec)
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "fog.toml").write_text(DETERMINISTIC)  # what a perfect calibration measured
    legs = {}
    for name, line in (("raw", ""), ("calibrated", 'calibration = "cal/fog.toml"')):  # relative to the campaign
        path = tmp_path / f"{name}.toml"
        path.write_text(CAMPAIGN.replace('spec = "harbin-fog"', f'spec = "fog.toml"\n{line}'))
        summary = run_campaign(load_campaign(path), RunOptions(run_dir=tmp_path / f"run-{name}", legs=(0,), seed=3,
                                                               progress=False))
        legs[name] = summary["legs"][0]
    raw, calibrated = legs["raw"], legs["calibrated"]
    assert raw["status"] == calibrated["status"] == "ok"
    # against the truth (GPS noise would blur metres): uncompensated, the errors cost metres in 2 minutes
    assert raw["truth"]["max_position_error_m"] > 1.0
    assert calibrated["truth"]["max_position_error_m"] < 0.3 * raw["truth"]["max_position_error_m"]
    # the gyro biases no longer pull the gyrocompass
    assert abs(calibrated["alignment"]["heading_error_deg"]) < 0.3 * abs(raw["alignment"]["heading_error_deg"])
