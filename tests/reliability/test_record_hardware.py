"""Issue 13 on the hardware path: `bench run --hardware` against the standalone emulators in real time,
with faults, a kill -9 of the bench and a kill -9 of the emulators. Short legs (tens of seconds)."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from bench.studies.chaos import check_run

# on the emulators' clock (from their start; the leg runs from about 2.5 s to 27 s of it)
EMULATOR_FAULTS = {"imu": {"port_outages": [[12.0, 1.0]]}, "gps": {"outages": [[14.0, 4.0]]},
                   "turntable": {"bus_off": [[21.0, 0.3]]}}


def strict(text: str):
    return json.loads(text, parse_constant=lambda c: 1 / 0)


def spec(schedule: dict) -> str:
    return ",".join(f"{d}.{k}={json.dumps(v)}" for d, section in schedule.items() for k, v in section.items())


class Emulators:
    """`bench devices emulate` in its own process, its links in tmp_path."""

    def __init__(self, tmp_path: Path, faults: dict | None = None, duration_s: float = 120.0):
        self.links = {name: tmp_path / name for name in ("can", "imu", "gps")}
        args = [sys.executable, "-m", "bench.cli", "devices", "emulate", "--can-link", str(self.links["can"]),
                "--imu-link", str(self.links["imu"]), "--gps-link", str(self.links["gps"]),
                "--duration", f"{duration_s:g}s"]
        if faults:
            args += ["--faults", spec(faults)]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 30
        while not all(p.exists() for p in self.links.values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert all(p.exists() for p in self.links.values()), "emulators did not publish their links"

    def campaign(self, path: Path, duration: str = "12s") -> Path:
        path.write_text(textwrap.dedent(f"""
            name = "hw"
            [alignment]
            duration = "12s"
            max_heading_sigma_deg = 5.0  # a smoke test's short alignment
            [devices.turntable]
            interface = "slcan"
            channel = "{self.links['can']}"
            bitrate = 1000000
            bus_options = {{ sleep_after_open = 0 }}
            [devices.imu]
            port = "{self.links['imu']}"
            rate_hz = 200
            [devices.gps]
            port = "{self.links['gps']}"
            [[legs]]
            rate_dps = 30.0
            accel_dps2 = 20.0
            dwell_s = 2
            duration = "{duration}"
            [[legs]]
            rate_dps = 25.0
            accel_dps2 = 20.0
            dwell_s = 2
            duration = "{duration}"
        """))
        return path

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()


@pytest.fixture
def emulators(tmp_path, request):
    emu = Emulators(tmp_path, getattr(request, "param", None))
    yield emu
    emu.close()


def run_hardware(campaign: Path, *args, timeout=180):
    return subprocess.run([sys.executable, "-m", "bench.cli", "run", str(campaign), "--hardware", *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("emulators", [EMULATOR_FAULTS], indirect=True)
def test_faults_in_real_time_keep_the_invariants(emulators, tmp_path):
    # The emulators' fault times are on their own clock, the IMU's device time: the log's time line.
    campaign = emulators.campaign(tmp_path / "hw.toml")
    proc = run_hardware(campaign, "--legs", "1", "-o", str(tmp_path / "run"))
    assert "Traceback" not in proc.stderr
    leg = strict((tmp_path / "run" / "summary.json").read_text())["legs"][0]
    assert check_run(tmp_path / "run", EMULATOR_FAULTS) == []
    counters = leg["counters"]
    assert counters["imu_outages"] >= 1 and counters["imu_reconnects"] >= 1
    assert counters["gps_outages"] >= 1 and counters["table_status_outages"] >= 1
    assert leg["status"] in ("ok", "degraded") and leg["table_final_mode"] in ("STOP", "ESTOP")


@pytest.mark.long_realtime
def test_kill_9_of_bench_run_hardware_then_resume(emulators, tmp_path):
    campaign = emulators.campaign(tmp_path / "hw.toml")
    run_dir = tmp_path / "run"
    args = [sys.executable, "-m", "bench.cli", "run", str(campaign), "--hardware"]
    proc = subprocess.Popen(args + ["-o", str(run_dir)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:  # leg 2 under way
            if (run_dir / "leg2.mcap").exists():
                break
            time.sleep(0.05)
        time.sleep(3.0)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
    summary = strict((run_dir / "summary.json").read_text())  # strict JSON at the kill
    leg1 = summary["legs"][0]
    assert [leg["status"] for leg in summary["legs"]] == [leg1["status"], "running"]
    leg1_log = (run_dir / "leg1.mcap").read_bytes()
    resumed = run_hardware(campaign, "--resume", str(run_dir))
    assert "Traceback" not in resumed.stderr
    summary = strict((run_dir / "summary.json").read_text())
    if leg1["status"] == "ok":
        assert summary["legs"][0] == leg1 and (run_dir / "leg1.mcap").read_bytes() == leg1_log
    leg2 = summary["legs"][1]
    assert leg2["attempts"][0]["status"] == "interrupted" and Path(leg2["log"]).name == "leg2-attempt2.mcap"
    assert leg2["status"] == "ok", leg2["cause"]  # the table's watchdog stopped it; the resume reset it
    assert check_run(run_dir, {}) == []


@pytest.mark.long_realtime
def test_kill_9_of_the_emulators_ends_the_leg_with_a_cause(emulators, tmp_path):
    campaign = emulators.campaign(tmp_path / "hw.toml", duration="60s")
    run_dir = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", str(campaign), "--hardware", "--legs", "1",
                             "-o", str(run_dir)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (run_dir / "leg1.mcap").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(6.0)  # the table turning, the alignment under way
        emulators.proc.send_signal(signal.SIGKILL)  # the devices die, links and all
        emulators.proc.wait(timeout=10)
        out, err = proc.communicate(timeout=150)  # bounded: the bench gives up, it does not hang
    finally:
        proc.kill()
    assert proc.returncode == 1 and "Traceback" not in err
    leg = strict((run_dir / "summary.json").read_text())["legs"][0]
    assert leg["status"] == "failed" and leg["cause"]
    assert "\n" not in leg["cause"]
    assert leg["counters"]["imu_outages"] >= 1  # the IMU stopped and never came back: said
