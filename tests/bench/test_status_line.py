"""Issue 16: the operator's status line during `bench run` (fake clock and streams; one pty run of the CLI)."""
import io
import os
import pty
import re
import select
import subprocess
import sys
import time

import pytest

from bench.run.runner import Progress, format_table
from tiny_campaign import tiny_campaign


class FakeWall:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class Tty(io.StringIO):
    def isatty(self):
        return True


def drive(progress, wall, total_sim_s, rtf_at, tick_s=0.1, homed_s=0.1):
    """Ticks as the lockstep clock makes them, the wall clock advancing at ``rtf_at(wall)``."""
    sim = 0.0
    etas = []
    while sim < total_sim_s:
        sim += tick_s
        wall.t += tick_s / rtf_at(wall.t)
        if homed_s is not None and sim >= homed_s:
            progress.homed(sim)
            homed_s = None
        progress.tick(sim)
        etas.append((wall.t, sim, progress.eta_s(wall.t, sim)))
    return etas


def test_the_eta_waits_for_a_measured_rate_and_is_then_right():
    # issue 16: the first line said "ETA 272292 s" (a slow first second at the start, extrapolated)
    wall = FakeWall()
    stream = Tty()
    total = 4 * 3600.0
    progress = Progress("leg 1", total, stream, wall=wall)
    rate = lambda w: 5.0 if w < 1.0 else 200.0  # noqa: E731 - a slow start (compiling), then x200
    etas = drive(progress, wall, 3600.0, rate)
    for w, sim, eta in etas:
        if w < Progress.ETA_AFTER_WALL_S and sim / (total + 0.1) < Progress.ETA_AFTER_FRACTION:
            assert eta is None
    shown = [(w, sim, eta) for w, sim, eta in etas if eta is not None]
    assert shown, "an ETA after 5 s"
    true_eta = lambda w, sim: (total + 0.1 - sim) / 200.0  # noqa: E731
    # never a wild value: within a factor 2 of the truth from the first one shown, and right after the first minute
    for w, sim, eta in shown:
        assert 0.5 * true_eta(w, sim) <= eta <= 2.0 * true_eta(w, sim)
        if w > Progress.ETA_WINDOW_S + 1.0:
            assert eta == pytest.approx(true_eta(w, sim), rel=0.02)
    first_line = stream.getvalue().split("\r")[1]
    assert "ETA —" in first_line


def test_the_eta_follows_a_change_of_rate_within_its_window():
    wall = FakeWall()
    progress = Progress("leg 1", 72 * 3600.0, Tty(), wall=wall)
    drive(progress, wall, 36000.0, lambda w: 1000.0 if w < 20.0 else 250.0, tick_s=1.0)
    w, sim = wall.t, 36000.0
    assert w > 20.0 + Progress.ETA_WINDOW_S
    assert progress.eta_s(w, sim) == pytest.approx((72 * 3600.0 + 1.0 - sim) / 250.0, rel=0.02)


def test_on_a_tty_at_most_5_redraws_a_second_and_the_status_only_when_drawn():
    wall = FakeWall()
    stream = Tty()
    calls = []
    progress = Progress("leg 1", 600.0, stream, wall=wall, status=lambda: calls.append(1) or "table POSITION 0.00°")
    drive(progress, wall, 600.0, lambda w: 50.0)  # 6000 ticks in 12 s of wall time
    redraws = stream.getvalue().count("\r")
    assert redraws == len(calls)
    assert 12 * 5 - 2 <= redraws <= 12 * 5 + 2
    assert "\n" not in stream.getvalue()  # redrawn in place until it ends
    progress.stopping()
    progress.done(600.5)
    out = stream.getvalue()
    assert out.endswith("\n") and out.count("\n") == 1
    last = out.split("\r")[-1]
    assert "leg 1: stop" in last and "100.0%" in last and "table POSITION 0.00°" in last
    # after the end, ticks draw nothing (the stop's ticks used to redraw after the newline)
    wall.t += 10.0
    progress.tick(601.0)
    assert stream.getvalue() == out


def test_a_shorter_line_blanks_what_the_longer_one_left():
    wall = FakeWall()
    stream = Tty()
    texts = iter(["x" * 40, "y"])
    progress = Progress("leg 1", 100.0, stream, wall=wall, status=lambda: next(texts))
    progress.tick(0.1)
    wall.t = 1.0
    progress.tick(0.2)
    first, second = stream.getvalue().split("\r")[1:]
    assert len(second) >= len(first) and second.rstrip().endswith("y")


def test_a_status_that_raises_is_shown_not_raised():
    progress = Progress("leg 1", 100.0, io.StringIO(), wall=FakeWall(), status=lambda: 1 / 0)
    progress.tick(0.1)
    assert "(status: ZeroDivisionError)" in progress.stream.getvalue()


def test_piped_a_plain_line_every_10_percent_and_no_carriage_return():
    wall = FakeWall()
    stream = io.StringIO()
    calls = []
    progress = Progress("leg 2 (7 °/s)", 240.0, stream, wall=wall, status=lambda: calls.append(1) or "table")
    drive(progress, wall, 241.0, lambda w: 100.0, homed_s=1.0)
    progress.stopping()
    progress.done(241.5)
    out = stream.getvalue()
    assert "\r" not in out
    lines = out.splitlines()
    assert [re.search(r"(\d+\.\d)%", line).group(1) for line in lines] == [f"{10.0 * k:.1f}" for k in range(11)]
    assert lines[0].startswith("leg 2 (7 °/s): homing")
    assert lines[5].startswith("leg 2 (7 °/s): alignment")
    assert len(calls) == 11


def test_piped_a_leg_cut_short_says_where_it_ended():
    wall = FakeWall()
    stream = io.StringIO()
    progress = Progress("leg 1", 240.0, stream, wall=wall)
    drive(progress, wall, 50.0, lambda w: 100.0)
    progress.stopping()
    progress.done(50.3)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 4 and lines[-1].startswith("leg 1: stop") and "20.9%" in lines[-1]


def test_phases_follow_homing_alignment_navigation_stop():
    wall = FakeWall()
    progress = Progress("leg 1", 240.0, io.StringIO(), wall=wall)
    assert progress.phase == "homing"
    progress.aligned()  # an alignment that ends before the table is home: still homing
    assert progress.phase == "homing"
    progress.homed(300.0)
    assert progress.phase == "navigation" and progress.end_s(301.0) == 540.0
    progress = Progress("leg 1", 240.0, None, wall=wall)
    progress.homed(0.2)
    assert progress.phase == "alignment"
    progress.aligned()
    assert progress.phase == "navigation"
    progress.stopping()
    assert progress.phase == "stop"
    progress.tick(1.0)
    progress.done()  # no stream: nothing, and no error


def test_on_a_tty_each_phase_is_drawn_when_it_starts_however_fast_it_passes():
    wall = FakeWall()  # the wall clock never moves: no periodic redraw is due after the first
    stream = Tty()
    progress = Progress("leg 1", 240.0, stream, wall=wall)
    progress.tick(0.1)
    progress.homed(0.2)
    progress.tick(0.3)
    progress.aligned()
    progress.stopping()
    drawn = [re.match(r"leg 1: (\w+)", line).group(1) for line in stream.getvalue().split("\r") if line]
    assert drawn == ["homing", "alignment", "navigation", "stop"]


def test_format_table_gives_each_leg_not_ok_its_one_line_cause():
    legs = [{"leg": 1, "rate_dps": 20.0, "accel_dps2": 5.6, "duration_s": 120.0, "max_position_error_nmi": 0.01,
             "final_position_error_nmi": 0.01, "status": "ok", "cause": ""},
            {"leg": 2, "rate_dps": 7.0, "accel_dps2": 0.7, "duration_s": 120.0, "max_position_error_nmi": None,
             "final_position_error_nmi": None, "status": "failed", "cause": "turntable: INTERLOCK\n  at 3 s"},
            {"leg": 3, "rate_dps": 7.0, "accel_dps2": 0.7, "duration_s": 120.0, "max_position_error_nmi": None,
             "final_position_error_nmi": None, "status": "aborted", "cause": ""}]
    lines = format_table(legs).splitlines()
    assert lines[-2:] == ["leg 2 failed: turntable: INTERLOCK at 3 s", "leg 3 aborted: no cause recorded"]
    assert len(lines) == 2 + 3 + 2


CAMPAIGN = tiny_campaign("status", alignment="2m", legs=((20.0, 5.6, "2m"),))


def test_on_a_terminal_the_table_starts_on_its_own_line_and_a_degraded_leg_says_why(tmp_path):
    # a pty for stdout and stderr, as an operator's terminal; an IMU port outage of 2 s in the navigation
    campaign = tmp_path / "status.toml"
    campaign.write_text(CAMPAIGN)
    master, slave = pty.openpty()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (os.getcwd(), os.environ.get("PYTHONPATH")) if p)}
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", str(campaign), "-o", str(tmp_path / "run"),
                             "--faults", "imu.port_outages=[[180,2]]"], stdout=slave, stderr=slave, env=env)
    os.close(slave)
    out = b""
    deadline = time.monotonic() + 300
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    chunk = os.read(master, 65536)
                except OSError:  # the child closed its side
                    break
                if not chunk:
                    break
                out += chunk
            elif proc.poll() is not None:
                break
        proc.wait(timeout=60)
    finally:
        proc.kill()
        os.close(master)
    text = out.decode("utf-8", "replace").replace("\r\n", "\n")  # the pty's line discipline adds the \r
    assert proc.returncode == 1, text
    assert "Traceback" not in text
    assert "\r" in text  # redrawn in place on a terminal
    lines = text.split("\n")
    header = "rate °/s | accel °/s² | duration"
    (i,) = [k for k, line in enumerate(lines) if header in line]
    assert lines[i].startswith(header)  # not glued to the last redraw
    last_status = lines[i - 1].split("\r")[-1]
    assert last_status.startswith("leg 1 (20 °/s): stop") and "100.0%" in last_status
    assert re.search(r"imu gaps \d+ crc \d+  gps bad \d+  table faults \d+ retries \d+", last_status)
    phases = {m for m in re.findall(r"\): (homing|alignment|navigation|stop) ", text)}
    assert {"alignment", "navigation", "stop"} <= phases
    (cause_line,) = [line for line in lines[i:] if line.startswith("leg 1 degraded: ")]
    assert "IMU data lost" in cause_line
    assert lines.index(cause_line) > i + 2  # under the table's rows


def test_a_warning_logged_while_the_line_is_drawn_gets_a_line_of_its_own(monkeypatch):
    # a driver's logging.warning (and a warnings.warn) used to be glued onto the redrawn line
    import logging
    import warnings
    monkeypatch.setattr(logging.getLogger(), "handlers", [])  # as under `bench run`: nobody configured logging
    wall = FakeWall()
    stream = Tty()
    progress = Progress("leg 1", 100.0, stream, wall=wall)
    progress.homed(0.1)
    wall.t = 1.0
    progress.tick(10.0)  # drawn
    logging.getLogger("drivers.test").warning("no IMU data yet")
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.warn("a library's warning")
    wall.t = 2.0
    progress.done(20.0)
    text = stream.getvalue()
    lines = [part.split("\r")[-1] for part in text.split("\n")]
    assert "no IMU data yet" in lines  # exactly the message on a line of its own, nothing of the status before it
    assert any(line.endswith("a library's warning") and "leg 1" not in line for line in lines)
    assert text.endswith("\n") and lines[-2].startswith("leg 1:")  # the line drawn again, and ended
    # after the leg, logging is as it was: nothing of ours is left on the root logger
    assert not any(type(h).__name__ == "_AboveStatusLine" for h in logging.getLogger().handlers)
