"""Issue 13: the run's record tells the truth under faults, kills and resumes (each test a reported case).

`bench run` is a real process where the process is the subject (kill -9, SIGINT); elsewhere it runs
through the same ``main`` in this process (the ``bench_cli`` fixture, tests/conftest.py), which spares
each call a subprocess's ~2 s start-up."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from bench.run.campaign import campaign_from_dict
from bench.log import RunLogReader
from bench.run.runner import RunOptions, run_campaign

ALIGN_S = 120.0
DOC = {"name": "record", "alignment": {"duration": "2m"},
       "legs": [{"rate_dps": 20.0, "accel_dps2": 5.6, "dwell_s": 10, "duration": "10m"}]}
CAMPAIGN = textwrap.dedent("""
    name = "record"
    [alignment]
    duration = "2m"
    [[legs]]
    rate_dps = 20.0
    accel_dps2 = 5.6
    dwell_s = 10
    duration = "1m"
    [[legs]]
    rate_dps = 7.0
    accel_dps2 = 0.7
    dwell_s = 10
    duration = "3m"
""")


def strict(text: str):
    """RFC 8259: no NaN or Infinity (the issue's acceptance check)."""
    return json.loads(text, parse_constant=lambda c: 1 / 0)


def bench(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], capture_output=True, text=True, timeout=timeout)


def run_one(tmp_path, faults, seed=1, duration="10m"):
    doc = {**DOC, "legs": [{**DOC["legs"][0], "duration": duration}]}
    summary = run_campaign(campaign_from_dict(doc), RunOptions(run_dir=tmp_path / "run", faults=faults, seed=seed,
                                                                progress=False))
    strict((tmp_path / "run" / "summary.json").read_text())
    return summary["legs"][0], RunLogReader(tmp_path / "run" / "leg1.mcap")


def outage_events(reader, device):
    return [e for e in reader.events() if e.name == f"{device}.outage"]


def test_an_imu_port_outage_comes_back_and_a_2_s_loss_is_not_ok(tmp_path):
    # issue 13 #1: the IMU never came back after the port outage and the leg said ok with 299 of 1200 s
    # a 5 min leg: the outage at 200 s leaves 100 s of navigation after it
    leg, reader = run_one(tmp_path, "imu.port_outages=[[200,2]]", duration="5m")
    assert leg["navigated_s"] == pytest.approx(300.0, abs=0.01)  # data came back: navigated to the end
    # 2 s is beyond the nav loop's 1 s bridging: said, with the lost seconds
    assert leg["status"] == "degraded" and "IMU data lost" in leg["cause"]
    assert 2.0 <= leg["lost_s"] <= 2.0 + 1.0  # the outage, plus at most the driver's reconnect backoff
    assert leg["counters"]["imu_outages"] == 1 and leg["counters"]["imu_reconnects"] == 1
    (event,) = outage_events(reader, "imu")
    assert event.data["start_s"] == pytest.approx(200.0, abs=0.01) and not event.data["open"]
    assert 202.0 <= event.data["end_s"] <= 203.0
    assert any(e.name == "imu.reconnect" for e in reader.events())


def test_a_short_port_outage_is_bridged_and_the_leg_is_ok(tmp_path):
    leg, reader = run_one(tmp_path, "imu.port_outages=[[200,0.3]]", duration="5m")
    assert leg["status"] == "ok", leg["cause"]
    assert leg["navigated_s"] == pytest.approx(300.0, abs=0.01) and leg["lost_s"] == 0
    assert len(outage_events(reader, "imu")) == 1  # bridged, and still on the record


def test_the_readme_fault_example_is_ok_on_a_10_min_leg(tmp_path):
    # issue 13 #2: failed with WATCHDOG, campaign aborted
    leg, reader = run_one(tmp_path, "imu.ber=1e-6,gps.outages=[[60,30]],turntable.bus_off=[[20,0.5]]")
    assert leg["status"] == "ok", leg["cause"]
    assert leg["navigated_s"] == pytest.approx(600.0, abs=0.01)
    assert leg["scheme_events"]["recoveries"] == 1
    (gps,) = outage_events(reader, "gps")
    assert gps.data["start_s"] <= 61.0 and gps.data["end_s"] >= 90.0
    (table,) = outage_events(reader, "table")
    assert table.data["start_s"] == pytest.approx(20.0, abs=0.02) and table.data["end_s"] == pytest.approx(20.5, abs=0.02)


@pytest.mark.parametrize("start_s", [0.05, 1.0, 5.0])
def test_a_bus_off_in_the_first_seconds_is_recovered(tmp_path, start_s):
    # issue 13 #2: any bus-off in the first ~45 s (homing, first dwell) ended the leg
    doc = {**DOC, "legs": [{**DOC["legs"][0], "duration": "1m"}]}
    summary = run_campaign(campaign_from_dict(doc), RunOptions(run_dir=tmp_path / "run", progress=False,
                                                               faults=f"turntable.bus_off=[[{start_s},0.6]]"))
    leg = summary["legs"][0]
    assert leg["status"] == "ok", leg["cause"]
    # the watchdog tripped and was reset (by the enable still under way, or by the scheme's recovery)
    assert leg["counters"]["table_faults"] == 1 and leg["counters"]["table_events"]["fault_cleared"] == 1
    assert leg["counters"]["table_status_outages"] == 1


def test_a_bus_off_at_the_final_stop_still_ends_at_rest(tmp_path):
    doc = {**DOC, "legs": [{**DOC["legs"][0], "duration": "1m"}]}
    end_s = ALIGN_S + 60.0
    summary = run_campaign(campaign_from_dict(doc), RunOptions(run_dir=tmp_path / "run", progress=False,
                                                               faults=f"turntable.bus_off=[[{end_s - 0.05},1.5]]"))
    leg = summary["legs"][0]
    assert leg["table_final_mode"] in ("STOP", "ESTOP", "OFF") and abs(leg["table_final_rate_dps"]) < 1e-3
    last = list(RunLogReader(tmp_path / "run" / "leg1.mcap").table_statuses())[-1]
    assert abs(last.rate_rad_s) < 1e-5


@pytest.fixture
def campaign_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(CAMPAIGN)
    return path


def snapshot(directory: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def test_a_new_run_never_writes_into_a_non_empty_directory(bench_cli, campaign_file, tmp_path):
    # issue 13 #4: leg1.mcap was replaced and old leg2/leg3 logs kept
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "leg2.mcap").write_bytes(b"an older run's log")
    before = snapshot(run_dir)
    proc = bench_cli("run", str(campaign_file), "-o", str(run_dir))
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "output:" in proc.stderr and "not empty" in proc.stderr
    assert snapshot(run_dir) == before
    for output in (str(campaign_file), "/proc/no-run-here"):  # a file; a place no directory can be made
        proc = bench_cli("run", str(campaign_file), "-o", output)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "output:" in proc.stderr, proc.stderr


def test_a_resume_refuses_another_seed_unless_forced(bench_cli, campaign_file, tmp_path):
    # issue 13 #5: the header showed the new seed while the kept legs used the old one
    run_dir = tmp_path / "run"
    assert bench_cli("run", str(campaign_file), "--legs", "1", "-o", str(run_dir)).returncode == 0
    before = snapshot(run_dir)
    for extra, field in ((["--seed", "7"], "seed"), (["--duration-override", "2m"], "duration-override"),
                         (["--faults", "imu.ber=1e-6"], "faults")):
        proc = bench_cli("run", str(campaign_file), "--resume", str(run_dir), *extra)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and field in proc.stderr and "--force" in proc.stderr
        assert snapshot(run_dir) == before
    changed = CAMPAIGN.replace('dwell_s = 10\nduration = "3m"', 'dwell_s = 12\nduration = "3m"')
    assert changed != CAMPAIGN
    campaign_file.write_text(changed)
    proc = bench_cli("run", str(campaign_file), "--resume", str(run_dir))
    assert proc.returncode == 2 and "campaign file" in proc.stderr
    proc = bench_cli("run", str(campaign_file), "--resume", str(run_dir), "--seed", "7", "--force")
    assert proc.returncode == 0, proc.stderr
    summary = strict((run_dir / "summary.json").read_text())
    leg1, leg2 = summary["legs"]
    assert leg1["seed"] == 0 and leg2["seed"] == 7001  # each leg says which seed it ran with
    assert any("seed" in d for d in summary["history"][-1]["forced_differences"])


def test_kill_9_during_a_resume_keeps_the_finished_legs_and_their_logs(bench_cli, campaign_file, tmp_path):
    # issue 13 #3: the resume rewrote summary.json with "legs": [] and the next resume re-ran leg 1
    # leg 2 long enough (~2 s at the bench's ~800x) that the kill lands inside it, not after it
    long_leg2 = CAMPAIGN.replace('duration = "3m"', 'duration = "30m"')
    assert long_leg2 != CAMPAIGN
    campaign_file.write_text(long_leg2)
    run_dir = tmp_path / "run"
    assert bench_cli("run", str(campaign_file), "--legs", "1", "-o", str(run_dir)).returncode == 0
    leg1_log = (run_dir / "leg1.mcap").read_bytes()
    leg1_entry = strict((run_dir / "summary.json").read_text())["legs"][0]
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", str(campaign_file), "--resume", str(run_dir)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # until leg 2 is under way (its entry says "running")
            legs = strict((run_dir / "summary.json").read_text())["legs"]
            if len(legs) == 2 and (run_dir / "leg2.mcap").exists():
                break
            time.sleep(0.01)
        time.sleep(0.3)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    summary = strict((run_dir / "summary.json").read_text())
    assert summary["legs"][0] == leg1_entry and summary["legs"][1]["status"] == "running"
    cut_log = (run_dir / "leg2.mcap").read_bytes()
    proc = bench_cli("run", str(campaign_file), "--resume", str(run_dir))
    assert proc.returncode == 0, proc.stderr
    summary = strict((run_dir / "summary.json").read_text())
    leg1, leg2 = summary["legs"]
    assert leg1 == leg1_entry and (run_dir / "leg1.mcap").read_bytes() == leg1_log  # never redone
    assert leg2["status"] == "ok" and Path(leg2["log"]).name == "leg2-attempt2.mcap"
    assert leg2["attempts"] == [{"status": "interrupted", "cause": "the process ended during the leg",
                                 "log": str(run_dir / "leg2.mcap")}]
    assert (run_dir / "leg2.mcap").read_bytes() == cut_log  # the killed attempt's log is kept as it was
    assert summary["status"] == "complete"


def test_a_leg_that_never_navigates_is_strict_json_and_its_cause_is_printed(bench_cli, campaign_file, tmp_path):
    # issue 13 #6 and #12: bare NaN in summary.json and --json; "failed  nan" with the cause hidden
    run_dir = tmp_path / "run"
    proc = bench_cli("run", str(campaign_file), "--legs", "1", "-o", str(run_dir), "--faults",
                 "turntable.interlock_open=[[0.5,1000]]")
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    leg = strict((run_dir / "summary.json").read_text())["legs"][0]
    assert leg["status"] == "failed" and "INTERLOCK" in leg["cause"]
    assert leg["final_position_error_nmi"] is None and leg["max_position_error_nmi"] is None
    assert "nan" not in proc.stdout.lower()
    assert f"leg 1 failed: {leg['cause']}" in proc.stdout
    run_dir2 = tmp_path / "run2"
    proc = bench_cli("run", str(campaign_file), "--legs", "1", "-o", str(run_dir2), "--json", "--faults",
                 "turntable.interlock_open=[[0.5,1000]]")
    assert strict(proc.stdout)["legs"][0]["status"] == "failed"


def test_two_sigints_on_the_virtual_bench_are_an_emergency_stop(campaign_file, tmp_path):
    # issue 13 #8: the second SIGINT came after the (fast) controlled stop and did nothing
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", str(campaign_file), "--legs", "2",
                             "-o", str(run_dir)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        line = ""
        while "30.0%" not in line and time.monotonic() < deadline:  # progress lines (not a tty)
            line = proc.stderr.readline()
        proc.send_signal(signal.SIGINT)
        time.sleep(0.3)  # an operator's second press: the table is still decelerating (7 °/s at 0.7 °/s²)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "Traceback" not in err
    leg = strict((run_dir / "summary.json").read_text())["legs"][0]
    assert leg["status"] == "aborted" and "emergency stop" in leg["cause"]
    assert leg["table_final_mode"] == "ESTOP" and abs(leg["table_final_rate_dps"]) < 1e-3


def test_a_short_bus_off_inside_a_long_one_does_not_end_it(tmp_path):
    # found by bench chaos (seed 1000004): the emulator's second bus-off cut the first one short
    doc = {**DOC, "legs": [{**DOC["legs"][0], "duration": "1m"}]}
    run_campaign(campaign_from_dict(doc), RunOptions(run_dir=tmp_path / "run", progress=False,
                                                     faults="turntable.bus_off=[[30,1.5],[30.2,0.1]]"))
    (table,) = outage_events(RunLogReader(tmp_path / "run" / "leg1.mcap"), "table")
    assert table.data["start_s"] == pytest.approx(30.0, abs=0.02) and table.data["end_s"] == pytest.approx(31.5, abs=0.02)


def test_a_retried_leg_keeps_every_attempt_and_its_log(tmp_path):
    doc = {**DOC, "on_fault": "retry", "retries": 1, "legs": [{**DOC["legs"][0], "duration": "1m"}]}
    summary = run_campaign(campaign_from_dict(doc), RunOptions(run_dir=tmp_path / "run", progress=False,
                                                               faults="turntable.interlock_open=[[5,1000]]"))
    (leg,) = summary["legs"]
    assert leg["status"] == "failed" and "INTERLOCK" in leg["cause"]
    assert Path(leg["log"]).name == "leg1-attempt2.mcap"
    assert [Path(a["log"]).name for a in leg["attempts"]] == ["leg1.mcap"] and leg["attempts"][0]["status"] == "failed"
    for name in ("leg1.mcap", "leg1-attempt2.mcap"):  # both attempts on the record, each complete
        assert RunLogReader(tmp_path / "run" / name).scan().complete


def test_a_resume_refuses_a_changed_imu_spec_file(bench_cli, tmp_path):
    # the campaign's own text is the same, the IMU spec it names is not: another run
    spec = tmp_path / "fog.toml"
    spec.write_text("[gyro]\nbias_dph = 0.01\n")
    campaign_file = tmp_path / "c.toml"
    campaign_file.write_text(CAMPAIGN.replace('name = "record"', 'name = "record"\n[imu]\nspec = "fog.toml"'))
    run_dir = tmp_path / "run"
    assert bench_cli("run", str(campaign_file), "--legs", "1", "-o", str(run_dir)).returncode == 0
    spec.write_text("[gyro]\nbias_dph = 0.02\n")
    proc = bench_cli("run", str(campaign_file), "--resume", str(run_dir))
    assert proc.returncode == 2 and "campaign file" in proc.stderr, proc.stderr
