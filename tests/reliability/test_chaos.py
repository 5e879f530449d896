"""`bench chaos`: the fixed CI set of random fault schedules, and checks that its checker can fail."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.run.campaign import load_campaign
from bench.studies.chaos import ChaosOptions, check_run, draw_schedule, record_digest, run_schedule, schedule_spec
from bench.rig.faults import parse_faults

CAMPAIGN = Path(__file__).with_name("chaos-campaign.toml")


def chaos(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "bench.cli", "chaos", str(CAMPAIGN), *args],
                          capture_output=True, text=True, timeout=timeout)


def test_the_ci_set_of_schedules_keeps_every_invariant():
    proc = chaos("--schedules", "16", "--seed", "0", "--json")
    result = json.loads(proc.stdout, parse_constant=lambda c: 1 / 0)
    assert result["schedules"] == 16 and result["cpu_s"] > 0
    assert result["violations"] == [], json.dumps(result["violations"], indent=1)
    assert proc.returncode == 0


def test_kill_9_at_random_instants_then_resume_keeps_every_invariant():
    proc = chaos("--schedules", "2", "--seed", "700", "--kills", "--json")
    result = json.loads(proc.stdout, parse_constant=lambda c: 1 / 0)
    assert result["kills"] == 2 and result["violations"] == [], json.dumps(result["violations"], indent=1)


def test_schedules_are_reproducible_and_cover_every_fault_kind():
    assert draw_schedule(5, 180.0) == draw_schedule(5, 180.0)
    seen = set()
    for seed in range(400):
        schedule = draw_schedule(seed, 180.0)
        parse_faults(schedule_spec(schedule))  # every schedule is a valid --faults spec
        seen |= {f"{device}.{key}" for device, section in schedule.items() for key in section}
        for windows in (schedule.get("imu", {}).get("port_outages", []), schedule.get("turntable", {}).get("bus_off", [])):
            assert all(0.0 <= start <= 181.0 for start, _ in windows)
    kinds = {"imu.ber", "imu.drop_byte_probability", "imu.stalls", "imu.garbage_bursts", "imu.port_outages",
             "gps.outages", "gps.bad_checksum_probability", "gps.garbage_probability", "turntable.bus_off",
             "turntable.tx_drop_probability", "turntable.rx_drop_probability", "turntable.interlock_open",
             "turntable.overspeed", "turntable.encoder_glitch", "turntable.amplifier_fault", "turntable.drop_tx",
             "turntable.drop_rx", "turntable.delay_tx"}
    assert kinds <= seen


@pytest.fixture(scope="module")
def outage_run(tmp_path_factory):
    """One schedule with a 2 s IMU port outage: the leg is degraded, its record consistent."""
    work = tmp_path_factory.mktemp("chaos")
    schedule = {"imu": {"port_outages": [[80.0, 2.0]]}}
    violations = run_schedule(load_campaign(CAMPAIGN), 3, schedule, ChaosOptions(str(CAMPAIGN)), work,
                              determinism=True)
    return work / "s3", schedule, violations


def test_a_real_outage_run_is_consistent_and_deterministic(outage_run):
    run_dir, _, violations = outage_run
    assert violations == []
    leg = json.loads((run_dir / "summary.json").read_text())["legs"][0]
    assert leg["status"] == "degraded"


def test_the_checker_catches_a_leg_that_says_ok_with_less(outage_run, tmp_path):
    run_dir, schedule, _ = outage_run
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(run_dir, bad)
    summary = json.loads((bad / "summary.json").read_text())
    summary["legs"][0].update(status="ok", cause="", lost_s=0.0, solution_invalid=False)
    (bad / "summary.json").write_text(json.dumps(summary))
    found = {v.invariant for v in check_run(bad, schedule)}
    # the injected 2 s outage is longer than the nav loop bridges, and the log's verdict says degraded
    assert "ok-means-whole" in found and "log-ends-with-verdict" in found
    summary["legs"][0]["max_position_error_m"] = float("nan")
    (bad / "summary.json").write_text(json.dumps(summary))  # json writes a bare NaN
    assert [v.invariant for v in check_run(bad, schedule)] == ["summary-strict-json"]


def test_the_checker_catches_an_injected_outage_missing_from_the_record(outage_run):
    run_dir, _, _ = outage_run
    claimed = {"imu": {"port_outages": [[80.0, 2.0]]}, "gps": {"outages": [[100.0, 20.0]]}}
    found = [v for v in check_run(run_dir, claimed) if v.invariant == "fault-is-an-event"]
    assert len(found) == 1 and "gps outage 100-120" in found[0].detail
    # and an outage in the record whose cause is not in the schedule
    assert {v.invariant for v in check_run(run_dir, {})} == {"no-unexplained-outage"}


def test_the_record_digest_sees_a_changed_row(outage_run, tmp_path):
    run_dir, _, _ = outage_run
    import shutil
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    assert record_digest(copy) == record_digest(run_dir)
    summary = json.loads((copy / "summary.json").read_text())
    summary["legs"][0]["navigated_s"] += 1e-9
    (copy / "summary.json").write_text(json.dumps(summary))
    assert record_digest(copy) != record_digest(run_dir)


def test_replay_keeps_the_run_and_bad_options_are_one_line(bench_cli, tmp_path):
    # `bench chaos` through its main in this process (tests/conftest.py); the CI set above is a real process
    proc = bench_cli("chaos", CAMPAIGN, "--replay", "4", "-o", str(tmp_path / "keep"), "--json")
    result = json.loads(proc.stdout)
    assert result["schedules"] == 1 and (tmp_path / "keep" / "run4" / "s4" / "summary.json").is_file()
    for args, field in ((["--schedules", "-1"], "schedules"), (["--leg-duration", "1s"], "leg-duration"),
                        (["--alignment", "2s"], "alignment")):
        proc = bench_cli("chaos", CAMPAIGN, *args)
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and field in proc.stderr, proc.stderr
