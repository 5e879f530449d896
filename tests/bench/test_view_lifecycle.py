"""`bench view` as a process: --web stops its server and removes its temp dir on SIGTERM/SIGINT, a
taken port is one plain line naming `port`, and an unwritable --save is one line before any log is read."""
from __future__ import annotations

import importlib.util
import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("view_report_benchmark", REPO / "benchmarks" / "view_report.py")
view_report = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(view_report)
ANSI_ESCAPE = "\x1b["


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("view_life") / "leg1.mcap"
    view_report.write_synthetic_leg(path, 60, raw_can=False)
    return path


def can_bind(port: int) -> bool:
    """True when nothing listens on 127.0.0.1:port (SO_REUSEADDR, as servers bind: TIME_WAIT does not count)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def free_port_pair() -> int:
    """N with N and N+1 free (HTTP and gRPC)."""
    for _ in range(200):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port < 65535 and can_bind(port) and can_bind(port + 1):
            return port
    raise RuntimeError("no free port pair")


class ViewProcess:
    """`bench view LOG --web --port N` with its own TMPDIR, stdout read line by line in a thread."""

    def __init__(self, log: Path, port: int, tmpdir: Path):
        env = dict(os.environ, TMPDIR=str(tmpdir))
        self.process = subprocess.Popen([sys.executable, "-m", "bench.cli", "view", str(log), "--web", "--port",
                                         str(port)], cwd=REPO, env=env, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.process.stdout:
            self.lines.put(line)
        self.lines.put(None)

    def wait_for(self, text: str, timeout: float) -> str:
        deadline = time.monotonic() + timeout
        seen = []
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                break
            seen.append(line)
            if text in line:
                return line
        self.kill()
        raise AssertionError(f"no {text!r} line within {timeout} s; stdout {seen}, "
                             f"stderr {self.process.stderr.read() if self.process.poll() is not None else ''}")

    def kill(self):
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(timeout=10)


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def kill_listeners(*ports: int) -> None:
    """After a failure: end a server a broken `bench view` left on our ports (found by port, killed
    by pid), so a failing test does not leave it running."""
    if shutil.which("ss") is None:
        return
    for port in ports:
        listing = subprocess.run(["ss", "-ltnpH", f"sport = :{port}"], capture_output=True, text=True).stdout
        for pid in {int(p) for p in re.findall(r"pid=(\d+)", listing)}:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def bench_view_temp_dirs(tmpdir: Path) -> list[str]:
    return sorted(p.name for p in tmpdir.iterdir() if p.name.startswith("bench_view_"))


@pytest.mark.parametrize("first, second", [(signal.SIGTERM, signal.SIGINT)], ids=["sigterm-then-sigint"])
def test_signal_stops_the_web_server_frees_its_ports_and_removes_its_temp_dir(small_log, tmp_path, first, second):
    port = free_port_pair()
    for signum in (first, second):  # the second start on the same port proves the first freed it
        view = ViewProcess(small_log, port, tmp_path)
        try:
            view.wait_for("web viewer (127.0.0.1 only)", timeout=120)
            assert listening(port) and listening(port + 1)
            assert len(bench_view_temp_dirs(tmp_path)) == 1
            view.process.send_signal(signum)
            returncode = view.process.wait(timeout=20)
            assert returncode == 0, view.process.stderr.read()
            freed = can_bind(port) and can_bind(port + 1)
        finally:
            view.kill()
            if not (can_bind(port) and can_bind(port + 1)):
                kill_listeners(port, port + 1)
        assert freed, f"port {port} or {port + 1} still held after {signum!r}"
        assert bench_view_temp_dirs(tmp_path) == []


@pytest.mark.parametrize("taken", [0, 1], ids=["http-port", "grpc-port"])
def test_port_in_use_is_one_plain_line_naming_port(small_log, tmp_path, taken):
    port = free_port_pair()
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", port + taken))
        holder.listen()
        proc = subprocess.run([sys.executable, "-m", "bench.cli", "view", str(small_log), "--web", "--port",
                               str(port)], cwd=REPO, env=dict(os.environ, TMPDIR=str(tmp_path)),
                              capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("bench view: error: port: ") and str(port + taken) in lines[0], lines[0]
    assert ANSI_ESCAPE not in proc.stderr and "Traceback" not in proc.stderr
    assert bench_view_temp_dirs(tmp_path) == []


@pytest.mark.parametrize("make_path", [
    lambda tmp: tmp / "no-such-dir" / "out.rrd",
    lambda tmp: tmp / "a-file.txt" / "out.rrd",
    lambda tmp: tmp / "is-a-dir.rrd",
    lambda tmp: Path("/sys/out.rrd"),  # not writable even for root
], ids=["missing-dir", "parent-is-file", "path-is-dir", "unwritable-dir"])
def test_unwritable_save_is_one_line_before_reading_the_logs(bench_cli, monkeypatch, tmp_path, make_path):
    (tmp_path / "a-file.txt").write_text("x")
    (tmp_path / "is-a-dir.rrd").mkdir()
    not_a_log = tmp_path / "notes.mcap"  # reading it would fail with "not an MCAP file"
    not_a_log.write_text("hello\n")
    before = sorted(p.name for p in tmp_path.iterdir())
    monkeypatch.chdir(REPO)
    # main in this process (tests/conftest.py): it fails before reading, so it cannot serve or block
    proc = bench_cli("view", str(not_a_log), "--save", str(make_path(tmp_path)))
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bench view: error: save: "), proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before
