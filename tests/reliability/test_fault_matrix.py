"""Issue 8's fault matrix on the virtual bench: each row injects one fault and checks the stated outcome.

Legs are short (2 min alignment + a few minutes) so the whole matrix stays in the CI budget.
"""
import json
import math
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from bench.run.campaign import campaign_from_dict
from bench.rig.faults import parse_faults
from bench.log import RunLogReader
from bench.run.runner import RunOptions, run_campaign
from bench.rig.virtual import VirtualBench
from bench.run.scheme_executor import run_scheme
from drivers.interfaces import TableFault
from nav.loop import NavLoopConfig
from nav.imu_spec import load_imu_spec
from sim_backends.motion import RotationScheme
from sim_backends.world import WorldConfig

LEG = {"rate_dps": 20.0, "accel_dps2": 5.6, "dwell_s": 10, "duration": "5m"}
DOC = {"name": "faults", "alignment": {"duration": "2m"}, "legs": [LEG]}


def run(tmp_path, faults=None, doc=DOC, seed=1):
    campaign = campaign_from_dict(doc)
    summary = run_campaign(campaign, RunOptions(run_dir=tmp_path / "run", faults=faults, seed=seed))
    return summary["legs"]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return run(tmp_path_factory.mktemp("clean"))[0]


@pytest.mark.parametrize("ber", [1e-6, 1e-4])
def test_imu_bit_errors_are_rejected_and_the_nav_carries_on(tmp_path, clean, ber):
    leg = run(tmp_path, f"imu.ber={ber}")[0]
    assert leg["status"] == "ok" and not leg["solution_invalid"]
    frames = 200 * (120 + 300)
    if ber >= 1e-4:  # 320 bits a frame: ~3 % of the frames are hit
        assert leg["counters"]["crc_errors"] > 0.01 * frames
    # a corrupt float (exponent bit) reaching the nav would throw it kilometres off; bridging the lost
    # samples with the previous one costs centimetres
    assert abs(leg["truth"]["final_position_error_m"] - clean["truth"]["final_position_error_m"]) < 2.0
    assert leg["counters"]["imu_gaps"] >= leg["counters"]["crc_errors"] > 0 or ber < 1e-5


def test_a_garbage_burst_is_resynced_and_costs_no_frame(tmp_path, clean):
    leg = run(tmp_path, "imu.garbage_bursts=[[200, 10000]]")[0]
    assert leg["status"] == "ok"
    assert leg["counters"]["resyncs"] >= 1
    assert leg["counters"]["imu_gaps"] == 0  # garbage between frames: every frame still arrives
    assert leg["truth"]["final_position_error_m"] == pytest.approx(clean["truth"]["final_position_error_m"], abs=1e-6)


def test_a_five_second_imu_stall_is_a_gap_event_and_the_leg_continues_degraded(tmp_path):
    leg = run(tmp_path, "imu.stalls=[[200, 5]]")[0]
    # 5 s is beyond the nav loop's 1 s limit: flagged, not hidden, and the leg is not ok
    assert leg["status"] == "degraded" and "5.00 s of IMU data lost" in leg["cause"]
    assert leg["nav_events"].get("imu_gap") == 1
    assert leg["solution_invalid"]
    assert leg["navigated_s"] == pytest.approx(300.0, abs=0.5)
    assert leg["counters"]["imu_outages"] == 1 and leg["counters"]["imu_lost_s"] == pytest.approx(5.0, abs=0.01)


def test_gps_outage_and_garbage_leave_the_navigation_untouched(tmp_path, clean):
    leg = run(tmp_path, "gps.outages=[[130, 120]],gps.bad_checksum_probability=0.2,gps.garbage_probability=0.2")[0]
    assert leg["status"] == "ok"
    assert leg["nav_events"].get("gps_missing", 0) >= 1
    assert leg["counters"]["gps_bad_sentences"] > 0
    # GPS is only the reference: the inertial solution is the same to the last bit
    assert leg["truth"]["final_position_error_m"] == clean["truth"]["final_position_error_m"]


def test_can_frame_loss_is_retried_without_duplicate_moves():
    faults = parse_faults("turntable.tx_drop_probability=0.01,turntable.rx_drop_probability=0.01", default_seed=3)
    lat, lon = math.radians(45.7), math.radians(126.6)
    bench = VirtualBench(WorldConfig(load_imu_spec("harbin-fog"), lat, lon, seed=3),
                         NavLoopConfig(lat, lon, align_s=0.0), faults=faults)
    try:
        bench.executor = run_scheme(bench, RotationScheme("eight-sequence", math.radians(20), math.radians(5.6), 10.0), 600.0)
        executed_moves = [c for c in bench.world.turntable.executed if c.mode.name == "RELATIVE"]
        assert bench.executor.moves_done >= 16
        assert len(executed_moves) == bench.executor.moves_done  # each move executed once, retries or not
        assert bench.world.turntable.counters.rx_dropped + bench.world.turntable.counters.tx_dropped > 0
    finally:
        bench.close()


def test_bus_off_is_a_table_status_gap_and_the_leg_continues(tmp_path):
    leg = run(tmp_path, "turntable.bus_off=[[200, 2]]")[0]
    assert leg["status"] == "ok"
    assert leg["nav_events"].get("table_stale", 0) >= 1


@pytest.mark.parametrize("policy, statuses", [("abort", ["failed"]), ("skip-leg", ["failed", "ok"])])
def test_interlock_mid_leg_stops_the_leg_and_the_policy_decides(tmp_path, policy, statuses):
    doc = {**DOC, "on_fault": policy, "legs": [LEG, {**LEG, "duration": "1m"}]}
    # the interlock opens at 200 s of leg 1 and closes at 210 s
    legs = run(tmp_path, "turntable.interlock_open=[[200, 10]]", doc=doc)
    assert [leg["status"] for leg in legs][: len(statuses)] == statuses
    assert "INTERLOCK_OPEN" in legs[0]["cause"]


def test_a_frozen_controller_lets_the_watchdog_stop_the_table():
    lat, lon = math.radians(45.7), math.radians(126.6)
    bench = VirtualBench(WorldConfig(load_imu_spec("ideal"), lat, lon), NavLoopConfig(lat, lon, align_s=0.0))
    try:
        bench.table.enable()
        bench.table.rate_mode(math.radians(20.0), math.radians(5.6))
        bench.clock.sleep(10.0)
        table = bench.world.turntable
        t_frozen = bench.clock.now()
        # the controller freezes: no more polls, so no heartbeat; the world goes on
        decel_s = math.radians(20.0) / table.emergency_decel  # rad/s over rad/s^2
        t = t_frozen
        while t < t_frozen + 0.6 + decel_s + 0.05:
            t += 0.01
            bench.world.step_table(t)
        angle, rate = table.angle_rate(t)
        assert rate == 0.0
        assert table.faults & TableFault.WATCHDOG
    finally:
        bench.close()


CAMPAIGN = textwrap.dedent("""
    name = "kill"
    [alignment]
    duration = "2m"
    [[legs]]
    rate_dps = 20.0
    accel_dps2 = 5.6
    dwell_s = 10
    duration = "40m"
""")


def _start(tmp_path, *extra):
    path = tmp_path / "c.toml"
    path.write_text(CAMPAIGN)
    return subprocess.Popen([sys.executable, "-m", "bench.cli", "run", str(path), "-o", str(tmp_path / "run"), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(proc, text, timeout_s=120):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if text in line:
            return
    raise AssertionError(f"no {text!r} from bench run")


def test_kill_9_mid_leg_leaves_a_readable_log_and_resume_completes(bench_cli, tmp_path):
    proc = _start(tmp_path)
    try:
        # mid-leg whatever the machine's speed: at ~700x the 42 min leg has ~1.8 s of wall time left
        # after its 50 % line (a 1.5 s sleep after it outlived a 22 min leg on a quiet machine)
        _wait_for(proc, "50.0%")
        time.sleep(0.3)
        killed_at_ns = time.time_ns()
        proc.kill()
        proc.wait(timeout=30)
    finally:
        proc.kill()
    reader = RunLogReader(tmp_path / "run" / "leg1.mcap")
    report = reader.scan()
    assert not report.complete and report.messages > 0
    last_publish_ns = max(m.publish_time_ns for m in reader.messages())
    assert killed_at_ns - last_publish_ns <= 1_000_000_000  # at most the last second is lost
    proc = bench_cli("run", tmp_path / "c.toml", "--resume", tmp_path / "run")  # in this process (tests/conftest.py)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [leg["status"] for leg in summary["legs"]] == ["ok"]


def test_sigint_stops_in_a_controlled_way_and_a_second_one_forces_an_emergency_stop(tmp_path):
    import os

    from bench.run.runner import StopRequest, run_leg

    campaign = campaign_from_dict(DOC)
    results = {}
    for presses in (1, 2):
        stop = StopRequest()
        stop.install()
        try:
            for _ in range(presses):
                os.kill(os.getpid(), signal.SIGINT)  # handled here, in the main thread, between statements
                time.sleep(0.01)
            results[presses] = run_leg(campaign, campaign.legs[0], 60.0, 1, tmp_path / f"{presses}.mcap",
                                               stop, 0.1)
        finally:
            stop.restore()
    assert results[1]["status"] == "aborted" and results[1]["table_final_mode"] == "STOP"
    assert "emergency" not in results[1]["cause"]
    assert results[2]["status"] == "aborted" and results[2]["table_final_mode"] == "ESTOP"
    assert "emergency stop" in results[2]["cause"]


def test_disk_full_while_logging_stops_the_table_and_the_summary_says_why(tmp_path):
    mount = tmp_path / "small"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        path = tmp_path / "c.toml"
        path.write_text(CAMPAIGN)
        proc = subprocess.run([sys.executable, "-m", "bench.cli", "run", str(path), "-o", str(mount / "run")],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 1
        assert "Traceback" not in proc.stderr
        leg = json.loads((mount / "run" / "summary.json").read_text())["legs"][0]
        assert leg["status"] == "failed"
        assert "No space left on device" in leg["cause"]
        assert leg["table_final_mode"] == "STOP"
        assert RunLogReader(mount / "run" / "leg1.mcap").scan().messages > 0  # what reached the disk is readable
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)


def test_imu_port_closes_and_reopens_and_the_driver_reconnects_within_2_s(tmp_path):
    from drivers.fog_imu.driver import FogImu

    links = {name: tmp_path / name for name in ("can", "imu", "gps")}
    emulate = subprocess.Popen([sys.executable, "-m", "bench.cli", "devices", "emulate", "--can-link", str(links["can"]),
                                "--imu-link", str(links["imu"]), "--gps-link", str(links["gps"]), "--duration", "20s",
                                "--faults", "imu.port_outages=[[4.0, 1.0]]"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not links["imu"].exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        imu = FogImu(str(links["imu"]), rate_hz=200, read_timeout_s=0.0)
        imu.open()
        t0 = time.monotonic()
        frames_at = []  # (wall time, frames so far)
        while time.monotonic() - t0 < 9.0:  # the outage at 4-5 s, the reconnection, then data again
            block = imu.read_block()
            if len(block):
                frames_at.append((time.monotonic() - t0, imu.counters.frames))
            time.sleep(0.005)
        imu.close()
        assert imu.counters.reconnects >= 1
        assert imu.counters.crc_errors <= 1  # at most the frame cut by the close
        # the longest silence: the 1 s outage plus the reconnection, which must take under 2 s
        times = [t for t, _ in frames_at]
        longest_gap = max(b - a for a, b in zip(times, times[1:]))
        assert 0.9 < longest_gap < 1.0 + 2.0
        assert frames_at[-1][0] > 8.0  # data flowed again to the end
    finally:
        emulate.send_signal(signal.SIGINT)
        try:
            emulate.wait(timeout=15)
        except subprocess.TimeoutExpired:
            emulate.kill()
