"""The river trial as it happened (issue 15): campaigns on a ship, moored and under way, on the
virtual bench through the real drivers. GNSS-velocity alignment on the swaying deck, the GPS at
its antenna on a mast, a dual-antenna heading reference, and the errors against all of them."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from bench.log import TOPIC_GPS_FIX, RunLogReader

# the experiment's FOG, 5° roll at 8 s (the moored case) and a 1° pitch at 6.5 s
SHIP_CAMPAIGN = """
name = "{name}"
[site]
lat_deg = 45.7
lon_deg = 126.6
heading_deg = 30.0
[imu]
spec = "harbin-fog"
rate_hz = 200
[alignment]
duration = "10m"
[gps]
antenna_lever_arm_m = [0.0, 5.0, 10.0]
heading_sentences = {sentences}
[ship]
{ship}
[ship.waves]
roll_deg = 5.0
roll_period_s = 8.0
pitch_deg = 1.0
pitch_period_s = 6.5
[[legs]]
rate_dps = 20.0
accel_dps2 = 5.6
duration = "{duration}"
"""


def run_ship(bench_cli, tmp_path, name: str, ship: str, sentences: str, duration: str) -> dict:
    """`bench run --json` of the ship campaign, through its main in this process (tests/conftest.py)."""
    path = tmp_path / f"{name}.toml"
    path.write_text(SHIP_CAMPAIGN.format(name=name, ship=textwrap.dedent(ship).strip(), sentences=sentences,
                                         duration=duration))
    proc = bench_cli("run", path, "-o", tmp_path / name, "--json")
    assert proc.returncode == 0, proc.stderr[-2000:]
    (leg,) = json.loads(proc.stdout)["legs"]
    return leg


def test_a_moored_ship_aligns_on_gnss_velocity_and_its_heading_matches_the_gnss_heading(bench_cli, tmp_path):
    leg = run_ship(bench_cli, tmp_path, "moored", 'mode = "moored"', '["HDT"]', "5m")
    assert leg["status"] == "ok", leg["cause"]
    align = leg["alignment"]
    # the default on a ship, and the goal: <= 0.05° after 10 min moored with 5° roll at 8 s
    assert align["method"] == "gnss-velocity" and align["status"] == "aligned"
    assert abs(align["heading_error_deg"]) <= 0.05, align
    # INS ship heading minus HDT: the receiver's 0.05° noise (its sigma) plus an INS heading error of
    # 0.01°-ish; a lag or a wrong table angle would show as a bias or as degrees
    heading = leg["ship_heading_error"]
    assert heading["solutions"] >= 290  # one per GNSS epoch of the 5 min
    assert 0.03 < heading["rms_deg"] < 0.08, heading
    # the antenna is 10 m up a mast: uncompensated, a 5° roll would swing it ±0.9 m against the INS
    assert leg["max_position_error_m"] < 20.0 and leg["truth"]["max_position_error_m"] < 20.0


def test_a_route_is_sailed_with_its_antenna_and_heading_sentences_in_the_log(bench_cli, tmp_path):
    route = """
        mode = "route"
        waypoints = [[45.70, 126.60], [45.71, 126.61], [45.70, 126.62]]
        speed_kn = 8.0
        turn_rate_dps = 1.0
    """
    leg = run_ship(bench_cli, tmp_path, "route", route, '["THS", "PASHR"]', "12m")
    assert leg["status"] == "ok", leg["cause"]
    assert abs(leg["alignment"]["heading_error_deg"]) <= 0.05  # moored at the first waypoint for it
    # 12 min of free inertial at 8 kn through a turn: tens of metres, not kilometres, against the truth
    # and against the GPS at its antenna (lever arm compensated) alike
    assert leg["truth"]["max_position_error_m"] < 100.0
    assert abs(leg["max_position_error_m"] - leg["truth"]["max_position_error_m"]) < 15.0
    assert leg["ship_heading_error"]["rms_deg"] < 0.1
    # the log keeps the dual-antenna heading with every fix, and the ship moved (~1.5 km in 12 min)
    reader = RunLogReader(leg["log"])
    fixes = [fix for fix in reader.gps_fixes() if fix.valid]
    assert sum(fix.heading_valid for fix in fixes) >= 0.95 * len(fixes)
    moved_deg = abs(fixes[-1].lat_rad - fixes[0].lat_rad) + abs(fixes[-1].lon_rad - fixes[0].lon_rad)
    assert moved_deg > 1e-4
    assert TOPIC_GPS_FIX in reader.topics()
    # bench report gives the ship-heading error beside the position error, from the log alone
    proc = subprocess.run([sys.executable, "-m", "bench.cli", "report", str(tmp_path / "route"), "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    reported = json.loads(proc.stdout)["legs"][0]["ship_heading_error"]
    assert reported["rms_deg"] == pytest.approx(leg["ship_heading_error"]["rms_deg"], rel=0.05)


@pytest.mark.parametrize("ship, message", [
    ('mode = "route"\nwaypoints = [[45.7, 126.6], [45.71, 126.61]]\nspeed_kn = 8.0\n[alignment]\nmethod = "zero-velocity"',
     "alignment.method: zero-velocity cannot align a ship under way"),
    ('mode = "moored"\n[gps]\nantenna_lever_arm_m = [0, 5]', "gps.antenna_lever_arm_m: expected [x, y, z]"),
    ('mode = "moored"\n[gps]\nheading_sentences = ["HDG"]', "gps.heading_sentences[0]: 'HDG'; one of HDT, THS, PASHR"),
])
def test_a_bad_ship_campaign_is_one_line_before_anything_runs(bench_cli, tmp_path, ship, message):
    path = tmp_path / "bad.toml"
    path.write_text(f'[ship]\n{ship}\n[[legs]]\nrate_dps = 7.0\naccel_dps2 = 0.7\nduration = "10m"\n')
    proc = bench_cli("run", str(path), "-o", str(tmp_path / "run"))  # main in this process (tests/conftest.py)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "run").exists()
