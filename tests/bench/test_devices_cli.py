"""`bench devices emulate|check` from the outside (issue 3, CLI contract).

The emulator runs as a separate process in real time; our own drivers talk to
it over its links exactly as they would to hardware: the turntable through
python-can's ``slcan`` interface, the IMU and GPS as serial ports. Every wait
is bounded.
"""
from __future__ import annotations

import json
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from drivers.fog_imu.codec import warm_up as warm_up_imu_kernels
from drivers.fog_imu.driver import FogImu
from drivers.gps_nmea.driver import NmeaGps
from drivers.interfaces import FixQuality
from drivers.turntable_920e.driver import Turntable920E

REPO = Path(__file__).resolve().parents[2]
D = math.radians
ARCSEC_DEG = 1.0 / 3600.0
IMU_RATE_HZ = 400.0
SITE_LAT_DEG, SITE_LON_DEG = 45.7, 126.6  # the world's default site (Harbin)


def bench(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)


class Emulator:
    """`bench devices emulate` in a subprocess, with its stdout read by a thread (no blocking reads)."""

    def __init__(self, tmp_path: Path, *extra: str, duration: str = "45s"):
        self.links = {"turntable": tmp_path / "tt-can", "imu": tmp_path / "imu", "gps": tmp_path / "gps"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.cli", "devices", "emulate", "--duration", duration,
             "--can-link", str(self.links["turntable"]), "--imu-link", str(self.links["imu"]),
             "--gps-link", str(self.links["gps"]), "--imu-rate", f"{IMU_RATE_HZ:g}", "--seed", "3", *extra],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.stdout: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))
        self.lines.put(None)

    def wait_ready(self, timeout_s: float = 20.0) -> None:
        """Until the banner (links, faults, usage hints; the check hint comes last) is printed."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=max(deadline - time.monotonic(), 0.01))
            except queue.Empty:
                break
            if line is None:
                break
            self.stdout.append(line)
            if line.startswith("  bench devices check"):
                return
        self.stop()
        pytest.fail(f"emulator not ready: stdout {self.stdout!r} stderr {self.proc.stderr.read()!r}")

    def config(self, path: Path) -> Path:
        path.write_text(f"""
[devices.turntable]
interface = "slcan"
channel = "{self.links['turntable']}"
bitrate = 1000000
bus_options = {{ sleep_after_open = 0 }}

[devices.imu]
port = "{self.links['imu']}"
baudrate = 921600
rate_hz = {IMU_RATE_HZ:g}

[devices.gps]
port = "{self.links['gps']}"
baud = 115200
""")
        return path

    def interrupt(self, timeout_s: float = 10.0) -> int:
        self.proc.send_signal(signal.SIGINT)
        return self.proc.wait(timeout=timeout_s)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)

    def rest_of_stdout(self) -> list[str]:
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                break
            self.stdout.append(line)
        return self.stdout


@pytest.fixture(scope="module")
def emulator(tmp_path_factory):
    # the decoder's kernels compile (seconds on a fresh clone) before the emulator streams, as `bench run
    # --hardware` compiles before it opens the ports: else the IMU port opens on seconds of backlog
    warm_up_imu_kernels()
    emu = Emulator(tmp_path_factory.mktemp("links"))
    try:
        emu.wait_ready()
        yield emu
    finally:
        emu.stop()


class SerialReaders:
    """Reads the IMU and GPS links continuously in a thread, as a bench would."""

    def __init__(self, imu_port: str, gps_port: str):
        self.imu = FogImu(imu_port, rate_hz=IMU_RATE_HZ, read_timeout_s=0.002)
        self.gps = NmeaGps(gps_port)
        self.imu.open()
        self.gps.open()
        self.blocks: list[np.ndarray] = []
        self.fixes = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.started_s = time.monotonic()
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            block = self.imu.read_block()
            if len(block):
                self.blocks.append(block.samples)
            self.fixes += self.gps.read_fixes()
            self._stop.wait(0.002)

    def close(self) -> float:
        self._stop.set()
        self._thread.join(timeout=5)
        self.imu.close()
        self.gps.close()
        return time.monotonic() - self.started_s

    def samples(self) -> np.ndarray:
        return np.concatenate(self.blocks)


def test_drivers_talk_to_the_emulator_then_check_passes(emulator, tmp_path):
    links = emulator.links
    assert all(os.path.islink(p) and os.readlink(p).startswith("/dev/pts/") for p in links.values())
    assert any(f"turntable: {links['turntable']} -> /dev/pts/" in line for line in emulator.stdout)
    assert f"  python -m can.viewer -i slcan -c {links['turntable']} -b 1000000" in emulator.stdout

    readers = SerialReaders(str(links["imu"]), str(links["gps"]))
    table = Turntable920E(interface="slcan", channel=str(links["turntable"]), bitrate=1_000_000, sleep_after_open=0)
    try:
        table.enable()
        table.poll()
        start_deg = math.degrees(table.status().angle_rad)
        table.move_relative(D(90.0), D(100.0), D(100.0))
        assert table.wait_in_position(5.0)
        table.wait_until(lambda s: False, 0.3)  # settle: the IMU records the table at rest again
        table.poll()
        moved_deg = (math.degrees(table.status().angle_rad) - start_deg) % 360.0
        assert abs(moved_deg - 90.0) <= 3 * ARCSEC_DEG
        table.rate_mode(D(-20.0), D(100.0))
        assert table.wait_until(lambda s: abs(math.degrees(s.rate_rad_s) + 20.0) < 0.01, 3.0)
        table.stop()
        assert table.wait_until(lambda s: s.rate_rad_s == 0.0, 3.0)
        table.poll()
        assert table.counters.status_frames > 100 and not table.faults
        end_deg = math.degrees(table.status().angle_rad)
        # GPS at 1 Hz: the first fix completes when the second epoch starts
        deadline = time.monotonic() + 4.0
        while len([f for f in readers.fixes if f.valid]) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        table.close()
        listened_s = readers.close()

    samples = readers.samples()
    c = readers.imu.counters
    assert c.crc_errors == 0 and c.sequence_gaps == 0, c
    device_rate_hz = (len(samples) - 1) / (samples["device_time_s"][-1] - samples["device_time_s"][0])
    assert device_rate_hz == pytest.approx(IMU_RATE_HZ, rel=1e-3)
    assert len(samples) == pytest.approx(IMU_RATE_HZ * listened_s, rel=0.15)  # real time, not a burst
    # The IMU sits on the table: its z gyro integrates the table's turn (+ a little earth rate).
    turned_deg = math.degrees(samples["dtheta_rad"][:, 2].sum())
    expected_deg = (end_deg - start_deg + 180.0) % 360.0 - 180.0
    assert abs(turned_deg - expected_deg) < 0.05, (turned_deg, expected_deg)

    valid = [f for f in readers.fixes if f.valid]
    assert len(valid) >= 2 and readers.gps.counters.bad_checksums == 0
    for fix in valid:
        assert fix.quality == FixQuality.GPS
        assert abs(math.degrees(fix.lat_rad) - SITE_LAT_DEG) * 111e3 < 20.0
        assert abs(math.degrees(fix.lon_rad) - SITE_LON_DEG) * 111e3 * math.cos(D(SITE_LAT_DEG)) < 20.0

    proc = bench("devices", "check", "--config", str(emulator.config(tmp_path / "devices.toml")), "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout)
    assert report["ok"] and report["failed"] == []
    dev = report["devices"]
    assert dev["turntable"]["line"].startswith("turntable: mode ")
    assert dev["turntable"]["status_rate_hz"] == pytest.approx(100.0, rel=0.05)
    assert dev["turntable"]["angle_deg"] == pytest.approx(end_deg % 360.0, abs=1e-3)
    assert dev["imu"]["rate_hz"] == pytest.approx(IMU_RATE_HZ, rel=1e-3) and dev["imu"]["crc_errors"] == 0
    assert dev["gps"]["quality"] == "GPS" and dev["gps"]["age_s"] < 2.0


def test_check_names_the_failing_device_and_sigint_stops_cleanly(tmp_path):
    emu = Emulator(tmp_path, "--faults", "gps.outages=[[0,600]]")  # the receiver never gets a fix
    config = emu.config(tmp_path / "devices.toml")
    try:
        emu.wait_ready()
        assert "faults: gps.outages=[[0, 600]]" in emu.stdout

        proc = bench("devices", "check", "--config", str(config))
        assert proc.returncode == 1, proc.stdout + proc.stderr
        lines = proc.stdout.strip().splitlines()
        assert [line.split(":")[0] for line in lines] == ["turntable", "imu", "gps"]
        assert lines[1].startswith(f"imu: {IMU_RATE_HZ:.1f} Hz")
        assert lines[2].startswith(f"gps: no valid fix from {emu.links['gps']}")
        assert proc.stderr.strip() == "bench devices check: failed: gps"

        assert emu.interrupt() == 0
        out = emu.rest_of_stdout()
        assert any(line.startswith("bench devices emulate: stopped (SIGINT)") for line in out), out
        assert "Traceback" not in emu.proc.stderr.read()
        assert not any(os.path.lexists(p) for p in emu.links.values())
    finally:
        emu.stop()

    proc = bench("devices", "check", "--config", str(config))
    assert proc.returncode == 1
    lines = proc.stdout.strip().splitlines()
    assert lines[0].startswith(f"turntable: cannot open slcan {emu.links['turntable']}")
    assert lines[1].startswith(f"imu: cannot open {emu.links['imu']}")
    assert lines[2].startswith(f"gps: cannot open {emu.links['gps']}")
    assert proc.stderr.strip() == "bench devices check: failed: turntable, imu, gps"
    assert "Traceback" not in proc.stderr


def test_duration_ends_the_run(tmp_path):
    emu = Emulator(tmp_path, duration="1.5s")
    try:
        emu.wait_ready()
        assert emu.proc.wait(timeout=10) == 0
        assert any("stopped (duration) after 1.5 s" in line for line in emu.rest_of_stdout())
        assert not any(os.path.lexists(p) for p in emu.links.values())
    finally:
        emu.stop()


BAD_CONFIGS = [
    ('[devices.imu]\nport = "/dev/null"\nbaudrate = "fast"\n', "devices.imu.baudrate: expected an integer"),
    ('[devices.imu]\nport = "/dev/null"\nrate_hz = 5000\n', "devices.imu.rate_hz:"),
    ('[devices.gps]\nport = "/dev/null"\nspeed = 9600\n', "devices.gps.speed: unknown key"),
    ('[devices.gps]\nport = "/dev/null"\nbaud = 4800\n', "devices.gps.baud:"),
    ('[devices.gps]\nbaud = 9600\n', "devices.gps.port: missing"),
    ('[devices.turntable]\ninterface = "slcn"\n', "devices.turntable.interface: unknown python-can interface"),
    ('[devices.turntable]\nbitrate = 1e6\n', "devices.turntable.bitrate: expected an integer"),
    ('[devices.turntable]\nmax_accel_dps2 = -1\n', "devices.turntable.max_accel_dps2:"),
    ('[devices.lidar]\nport = "x"\n', "devices.lidar: unknown key"),
    ('[devices]\nimu = 3\n', "devices.imu: expected a table"),
    ('[devices.host]\nrealtime_priority = 120\n', "devices.host.realtime_priority: must be 0-99"),
    ('[devices.host]\nrealtime_priority = "high"\n', "devices.host.realtime_priority: expected an integer"),
    ('[devices.host]\nlock_memory = 1\n', "devices.host.lock_memory: expected true or false"),
    ('[devices.host]\nnice = -5\n', "devices.host.nice: unknown key"),
    ('[devices.imu\n', "config:"),
    ('[campaign]\nname = "x"\n', "config:"),
]


def run_main(capsys, *args: str) -> tuple[int, str, str]:
    """bench.cli.main in this process (what the subprocess runs, minus the interpreter start-up)."""
    try:
        code = main(list(args))
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("text, message", BAD_CONFIGS)
def test_bad_config_is_one_line_naming_the_field(tmp_path, capsys, text, message):
    config = tmp_path / "devices.toml"
    config.write_text(text)
    code, out, err = run_main(capsys, "devices", "check", "--config", str(config))
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err


def test_bad_config_from_the_command_line_has_no_traceback(bench_cli, tmp_path):
    # the command line's main in this process (tests/conftest.py): a traceback would be an exception here;
    # both verbs run as real processes in the tests above
    config = tmp_path / "devices.toml"
    config.write_text('[devices.imu]\nport = "/dev/null"\nbaudrate = "fast"\n')
    for verb in ("check", "emulate"):
        proc = bench_cli("devices", verb, "--config", str(config))
        assert proc.returncode == 2 and proc.stdout == ""
        assert proc.stderr.strip().splitlines() == [
            "bench devices: error: devices.imu.baudrate: expected an integer, got a string"], proc.stderr


BAD_EMULATE_ARGS = [
    (["--faults", "imu.bogus=1"], "faults: imu.bogus: unknown key"),
    (["--faults", "turntable.warp_drive=true"], "faults: turntable.warp_drive: unknown key"),
    (["--faults", "lidar.ber=0.1"], "faults: lidar: unknown key"),
    (["--faults", "gps.bad_checksum_probability=2"], "faults: gps.bad_checksum_probability:"),
    (["--faults", "imu.ber=0.7"], "faults: imu.ber:"),
    (["--faults", "turntable.drop_tx=[1,TT_Nope,3]"], "faults: turntable.drop_tx: unknown CAN message"),
    (["--faults", "FAULTS_FILE"], "faults: gps.outage: unknown key"),
    (["--imu-rate", "50"], "imu-rate:"),
    (["--realtime-priority", "100"], "realtime-priority: must be 0-99"),
    (["--duration", "forever"], "duration:"),
    (["--imu", "paper-group9"], "imu: unknown preset"),
    (["--config", "CONFIG_FILE"], "devices.imu.rate_hz: expected a number"),
]


@pytest.mark.parametrize("args, message", BAD_EMULATE_ARGS)
def test_bad_emulate_input_is_one_line_and_creates_no_link(tmp_path, capsys, args, message):
    (tmp_path / "faults.toml").write_text("[gps]\noutage = [[1, 2]]\n")
    (tmp_path / "devices.toml").write_text('[devices.imu]\nport = "/dev/null"\nrate_hz = "fast"\n')
    args = [{"FAULTS_FILE": str(tmp_path / "faults.toml"), "CONFIG_FILE": str(tmp_path / "devices.toml")}.get(a, a)
            for a in args]
    links = [tmp_path / "imu", tmp_path / "gps", tmp_path / "can"]
    code, out, err = run_main(capsys, "devices", "emulate", "--duration", "1s", "--imu-link", str(links[0]),
                              "--gps-link", str(links[1]), "--can-link", str(links[2]), *args)
    assert code == 2, out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert not any(os.path.lexists(p) for p in links)


def test_bad_faults_from_the_command_line_has_no_traceback(bench_cli, tmp_path):
    proc = bench_cli("devices", "emulate", "--duration", "1s", "--imu-link", str(tmp_path / "imu"),
                 "--gps-link", str(tmp_path / "gps"), "--can-link", str(tmp_path / "can"),
                 "--faults", "imu.ber=1e-6,imu.bit_flips=3")
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bench devices: error: faults: imu.bit_flips: unknown key"), proc.stderr
    assert not any(os.path.lexists(tmp_path / name) for name in ("imu", "gps", "can"))


def test_emulate_refuses_to_replace_a_regular_file(tmp_path, capsys):
    precious = tmp_path / "notes.txt"
    precious.write_text("keep me")
    code, _, err = run_main(capsys, "devices", "emulate", "--duration", "1s", "--imu-link", str(precious),
                            "--gps-link", str(tmp_path / "gps"), "--can-link", str(tmp_path / "can"))
    assert code == 2 and "imu-link:" in err and "not a symlink" in err
    assert precious.read_text() == "keep me"
