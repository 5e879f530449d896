"""`bench run --live` (bench/review/live.py): the served viewer fills while a virtual leg runs (headless
chromium), its ports listen on 127.0.0.1 only, a viewer that is not there or goes away never changes
how the leg ends, and the log and the summary are the same with and without --live (same seed)."""
from __future__ import annotations

import base64
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bench.log import RunLogReader
from bench.review import live
from headless_browser import CHROMIUM, NEEDS_CHROMIUM, free_port, open_page, plot_ink_fraction
from tiny_campaign import tiny_campaign

REPO = Path(__file__).resolve().parents[2]
# short legs: 1 min of alignment (sigma limit relaxed so the leg is ok), then the navigation
CAMPAIGN = tiny_campaign("live", max_heading_sigma_deg=5.0)
BROWSER_LEG = "15m"  # a few s of wall time at the bench's present speed (~600x): still running at PAUSE_AT_PCT
# and after PAUSE_AFTER_S (with "4m" the faster bench was paused with only its first batch streamed, once in 3)
PAUSE_AT_PCT = 40.0
PAUSE_AFTER_S = 3.0  # wall time since its ports listen: several of the pump's 0.5 s batches are out
# The start of the first plot (table angle: a live leg fills its planned axis from the left), below the
# welcome page's highlighted "Welcome to rerun" entry (saturated blue: a page that never connects must
# not pass). Measured: the welcome page 0.0; 30 s of a 5 min leg drawn 0.007; 2 min of 11 min 0.020.
PLOT_BOX = (0.01, 0.09, 0.15, 0.155)
INK = 0.004


def start(run_dir: Path, campaign: Path, *args) -> subprocess.Popen:
    """`bench run` in the background; its stderr (the URL, the progress lines) into RUN_DIR.err."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    err = open(f"{run_dir}.err", "w")
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", str(campaign), "--virtual", "--seed", "3",
                             "-o", str(run_dir), *args], stdout=subprocess.PIPE, stderr=err, text=True,
                            env=env, start_new_session=True)
    proc.err_path = Path(f"{run_dir}.err")
    err.close()
    return proc


def finish(proc: subprocess.Popen, timeout_s: float = 120) -> tuple[int, str, str]:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"bench run did not end within {timeout_s} s: {proc.err_path.read_text()[-2000:]}")
    return proc.returncode, out, proc.err_path.read_text()


def progress_pct(proc: subprocess.Popen) -> float:
    """The latest progress line's percentage (piped, the status line prints every 10 % of the leg)."""
    found = re.findall(r" (\d+\.\d)%  sim", proc.err_path.read_text())
    return float(found[-1]) if found else 0.0


def leg_of(run_dir: Path) -> dict:
    return json.loads((run_dir / "summary.json").read_text())["legs"][0]


def events_of(log: Path) -> list:
    return list(RunLogReader(log).events())


def nav_solutions(log: Path) -> list:
    return list(RunLogReader(log).nav_solutions())


def children_named(pid: int, name: str) -> list[int]:
    """Processes whose parent is ``pid`` and whose command is ``name`` (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            comm, rest = stat[stat.index("(") + 1:stat.rindex(")")], stat[stat.rindex(")") + 2:].split()
            if int(rest[1]) == pid and comm == name:
                found.append(int(entry.name))
    return found


def kill_server_mid_leg(proc: subprocess.Popen, port: int, result: dict) -> None:
    """Once the leg's server listens on both ports (the session has taken it as started: it polls every
    0.1 s), kill it (the process our leg started, by its pid): before the leg's first batch, so however fast
    the leg runs, its stream meets a dead server (waiting a second here let a fast leg send its last batch
    first, and the leg then rightly had nothing to report)."""
    deadline = time.monotonic() + 60
    servers = []
    while time.monotonic() < deadline and not servers and proc.poll() is None:
        up = live._accepts("127.0.0.1", port) and live._accepts("127.0.0.1", port + 1)
        servers = children_named(proc.pid, "rerun") if up else []
        time.sleep(0.05)
    time.sleep(0.3)
    result["killed_while_running"] = bool(servers) and proc.poll() is None
    if servers:
        os.kill(servers[0], signal.SIGKILL)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The browser leg with --live-port and its twin without --live (at once: 2 cores), then a leg sent
    to a port nobody listens on and a leg whose Rerun server is killed mid-leg."""
    tmp = tmp_path_factory.mktemp("live")
    short, long = tmp / "short.toml", tmp / "long.toml"
    short.write_text(CAMPAIGN)
    long.write_text(CAMPAIGN.replace('dwell_s = 10\nduration = "1m"', f'dwell_s = 10\nduration = "{BROWSER_LEG}"'))
    assert BROWSER_LEG in long.read_text()
    port, kill_port, nobody = free_port(), free_port(), free_port()
    result = {"tmp": tmp, "port": port}
    procs = {
        "live": start(tmp / "live", long, "--live", "--live-port", str(port)),
        "plain": start(tmp / "plain", long),
    }
    try:
        # the browser leg: while it runs, its ports and what chromium shows
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not live._accepts("127.0.0.1", port + 1):
            time.sleep(0.2)
        result["listening"] = (subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout
                               if shutil.which("ss") else None)
        result["ink"], result["ink_while_running"] = None, False

        def start_short_legs() -> threading.Thread:
            """The leg sent to nobody, and the leg whose server a thread kills once it listens."""
            procs["nobody"] = start(tmp / "nobody", short, "--live", "--live-connect",
                                    f"rerun+http://127.0.0.1:{nobody}/proxy")
            procs["killed"] = start(tmp / "killed", short, "--live", "--live-port", str(kill_port))
            thread = threading.Thread(target=kill_server_mid_leg, args=(procs["killed"], kill_port, result))
            thread.start()
            return thread

        if not CHROMIUM.exists():
            killer = start_short_legs()
        else:
            browser, session = open_page(tmp, live.view.web_viewer_url(port, port + 1))
            leg = procs["live"]
            try:
                # Chromium's software rasterizer needs from seconds (quiet host) to a minute (loaded) to
                # draw: once the leg is PAUSE_AT_PCT through and has streamed for PAUSE_AFTER_S (the
                # pump's first batch goes after 0.5 s), it is paused (SIGSTOP; lockstep, so wall time
                # changes nothing in it) until the page shows the plots, then goes on. The server and
                # the sender are processes of their own and keep serving meanwhile.
                streaming = time.monotonic()
                while leg.poll() is None and (progress_pct(leg) < PAUSE_AT_PCT
                                              or time.monotonic() - streaming < PAUSE_AFTER_S):
                    time.sleep(0.1)
                paused = leg.poll() is None
                assert paused, f"the leg ended before the viewer could be checked: lengthen BROWSER_LEG ({BROWSER_LEG})"
                os.kill(leg.pid, signal.SIGSTOP)
                killer = start_short_legs()  # while chromium draws
                ink, png = 0.0, b""
                deadline = time.monotonic() + 120
                while time.monotonic() < deadline and ink < INK:
                    time.sleep(1.0)
                    png = base64.b64decode(browser.call("Page.captureScreenshot", {"format": "png"}, session)["data"])
                    ink = plot_ink_fraction(png, PLOT_BOX)
                result["ink_while_running"] = paused and leg.poll() is None
                (tmp / "live_view.png").write_bytes(png)
                result["ink"] = ink
            finally:
                if leg.poll() is None:
                    os.kill(leg.pid, signal.SIGCONT)
                browser.close()
        killer.join(90)
        for name, proc in procs.items():
            result[name] = finish(proc)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    return result


@pytest.mark.skipif(not CHROMIUM.exists(), reason=NEEDS_CHROMIUM)
def test_the_served_viewer_fills_while_the_leg_runs(runs):
    assert runs["ink"] is not None and runs["ink"] >= INK, (
        f"table-angle panel not drawn (coloured share {runs['ink']}); see {runs['tmp']}/live_view.png")
    assert runs["ink_while_running"], "the plot filled only after the leg had ended"
    code, _, err = runs["live"]
    assert code == 0 and err.count("live view (127.0.0.1 only): http://127.0.0.1:") == 1  # the URL, once


def test_the_ports_listen_on_loopback_only(runs):
    if runs["listening"] is None:
        pytest.skip("needs ss (iproute2)")
    port = runs["port"]
    lines = [line for line in runs["listening"].splitlines() if f":{port} " in line or f":{port + 1} " in line]
    assert len(lines) >= 2, runs["listening"]  # both ports were listening while the leg ran
    assert all("127.0.0.1:" in line for line in lines), lines


def test_log_and_summary_are_the_same_with_and_without_live(runs):
    tmp = runs["tmp"]
    (code_live, _, _), (code_plain, _, _) = runs["live"], runs["plain"]
    assert code_live == code_plain == 0
    with_live, without = leg_of(tmp / "live"), leg_of(tmp / "plain")
    streamed = with_live.pop("live")
    assert streamed["updates_dropped"] == 0 and streamed["failure"] is None and streamed["updates_streamed"] > 100
    wall = {"wall_s", "real_time_factor", "log"}
    assert {k: v for k, v in with_live.items() if k not in wall} == {k: v for k, v in without.items() if k not in wall}
    a, b = nav_solutions(tmp / "live" / "leg1.mcap"), nav_solutions(tmp / "plain" / "leg1.mcap")
    assert len(a) > 1000 and a == b  # every field of every solution (NavSolution compares field by field)
    live_events = [e for e in events_of(tmp / "live" / "leg1.mcap") if e.name == "live"]
    assert len(live_events) == 1 and live_events[0].message.startswith("live view dropped 0 updates")
    others = [(e.time_s, e.name, e.message) for e in events_of(tmp / "live" / "leg1.mcap") if e.name != "live"]
    assert others == [(e.time_s, e.name, e.message) for e in events_of(tmp / "plain" / "leg1.mcap")]


def test_a_viewer_nobody_runs_does_not_change_how_the_leg_ends(runs):
    code, out, err = runs["nobody"]
    leg = leg_of(runs["tmp"] / "nobody")
    assert code == 0 and leg["status"] == "ok", (leg["status"], leg["cause"], err[-1000:])
    assert "nothing listens at rerun+http://127.0.0.1:" in leg["live"]["failure"]
    assert leg["live"]["updates_streamed"] == 0 and leg["live"]["updates_dropped"] > 100  # all of them, counted
    assert "live view: nothing listens at" in err and "Traceback" not in err
    event = [e for e in events_of(Path(leg["log"])) if e.name == "live"]
    assert len(event) == 1 and event[0].level == "warning"
    assert f"live view dropped {leg['live']['updates_dropped']} updates" in event[0].message


def test_a_server_killed_mid_leg_does_not_change_how_the_leg_ends(runs):
    assert runs["killed_while_running"]
    code, _, err = runs["killed"]
    leg = leg_of(runs["tmp"] / "killed")
    assert code == 0 and leg["status"] == "ok", (leg["status"], leg["cause"], err[-1000:])
    assert "the Rerun server exited" in leg["live"]["failure"] or "the live sender" in leg["live"]["failure"]
    assert leg["live"]["updates_dropped"] > 0 and "Traceback" not in err
    assert any(e.name == "live" and "dropped" in e.message for e in events_of(Path(leg["log"])))


def test_bad_live_arguments_give_one_line(tmp_path, capsys):
    from bench.cli import main

    campaign = tmp_path / "c.toml"
    campaign.write_text(CAMPAIGN)
    cases = [(["--live-port", "9000"], "live: --live-port and --live-connect go with --live"),
             (["--live", "--live-connect", "http://127.0.0.1:1/x"], "live-connect: 'http://127.0.0.1:1/x': expected"),
             (["--live", "--live-connect", "rerun+http://10.1.2.3:9876/proxy"], "only a viewer on this machine"),
             (["--live", "--live-port", "9000", "--live-connect", "rerun+http://127.0.0.1:9/proxy"], "not both")]
    for args, expected in cases:
        assert main(["run", str(campaign), "-o", str(tmp_path / "r"), *args]) == 2
        err = capsys.readouterr().err
        assert expected in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "r").exists()  # nothing ran


def test_buckets_are_the_min_and_max_of_each_bucket_however_the_batches_split():
    """The pump's envelope against a direct per-bucket min/max (numpy over each bucket's rows)."""
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 30.0, 0.005)
    v = rng.normal(size=(len(t), 2))
    buckets = live._Buckets(0.5, 2)
    parts = [buckets.add(t[a:b], v[a:b]) for a, b in ((0, 1), (1, 777), (777, 3001), (3001, len(t)))]
    parts.append(buckets.add(np.empty(0), np.empty((0, 2)), final=True))
    first = np.concatenate([p[0] for p in parts if p is not None])
    low = np.concatenate([p[1] for p in parts if p is not None])
    high = np.concatenate([p[2] for p in parts if p is not None])
    index = np.floor(t / 0.5).astype(int)
    assert len(first) == index.max() + 1
    for k in range(len(first)):
        rows = index == k
        assert first[k] == t[rows][0]
        np.testing.assert_array_equal(low[k], v[rows].min(axis=0))
        np.testing.assert_array_equal(high[k], v[rows].max(axis=0))


def test_a_full_buffer_drops_and_counts_instead_of_waiting():
    """A sender that never reads: the pump never empties the buffer. The tap keeps taking the bench's
    blocks at its own pace, drops what does not fit, and counts every update it could not stream."""
    from drivers.interfaces import IMU_SAMPLE_DTYPE, ImuBlock

    class NoViewer:
        problem, url, grpc_url = "", "http://127.0.0.1:1/", "rerun+http://127.0.0.1:2/proxy"

    tap = live.LiveTap(NoViewer(), "leg1", 3600.0, 200.0)
    block = ImuBlock(np.zeros(200, IMU_SAMPLE_DTYPE))
    fits = live.CAPACITY["imu"] // 200
    started = time.process_time()
    for _ in range(fits + 500):
        tap._on_imu(block)
    per_call_s = (time.process_time() - started) / (fits + 500)
    assert tap.dropped == 500  # exactly what did not fit
    assert per_call_s < 1e-3  # a copy, not a wait (generous: a loaded host)
    events = []
    record = tap.finish(10.0, lambda t, message, **kw: events.append((t, message, kw)))
    assert record["updates_dropped"] == fits + 500 and record["updates_streamed"] == 0  # the buffer never went out
    (event,) = events
    assert event[1].startswith(f"live view dropped {fits + 500} updates") and event[2]["level"] == "warning"
