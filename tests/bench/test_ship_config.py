"""The [ship] table (bench/rig/ship.py): every bad value is one line naming the field; recorded
tracks (NMEA GGA/RMC, GPX) are read as a receiver would, corrupt lines skipped."""
from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone

import pytest
from pynmeagps import NMEAMessage
from pynmeagps.nmeatypes_core import GET

from bench.rig.ship import KNOT_MPS, ShipSpec, load_ship_file, read_track, ship_from_table

ROUTE = {"mode": "route", "waypoints": [[45.70, 126.60], [45.72, 126.65]], "speed_kn": 8.0}


def test_a_route_is_read_in_si():
    spec = ship_from_table({**ROUTE, "waves": {"roll_deg": 5.0, "roll_period_s": 8.0}})
    assert spec.mode == "route" and spec.moving
    assert spec.speed_mps == pytest.approx(8.0 * 1852.0 / 3600.0)  # 1 kn = 1852 m/h (the nautical mile's definition)
    assert spec.waypoints_deg == ((45.70, 126.60), (45.72, 126.65))
    assert spec.waves.roll_amplitude_deg == 5.0 and spec.waves.roll_period_s == 8.0
    assert spec.waves.pitch_amplitude_deg == 0.0  # a missing wave is zero
    assert spec.start_deg() == (45.70, 126.60)


def test_a_moored_ship_takes_only_waves():
    spec = ship_from_table({"mode": "moored", "waves": {"heave_m": 0.5, "heave_period_s": 6.0}})
    assert not spec.moving and spec.start_deg() is None and spec.waves.heave_amplitude_m == 0.5


@pytest.mark.parametrize("table, message", [
    ({}, "ship.mode: missing"),
    ({"mode": "sailing"}, "ship.mode: 'sailing'; one of moored, route, track"),
    ({"mode": "moored", "speed_kn": 3}, "ship.speed_kn: unknown key"),
    ({**ROUTE, "speed_kn": -1.0}, "ship.speed_kn: -1 kn below 0 kn"),
    ({**ROUTE, "speed_kn": "8 kn"}, "ship.speed_kn: expected a number, got a string"),
    ({**ROUTE, "turn_rate_dps": 0.0}, "ship.turn_rate_dps: must be > 0"),
    ({**ROUTE, "waypoints": [[45.7, 126.6]]}, "ship.waypoints: expected at least two"),
    ({**ROUTE, "waypoints": [[45.7, 126.6], [91.0, 126.6]]}, "ship.waypoints[1]: latitude 91° is off the globe"),
    ({**ROUTE, "waypoints": [[45.7, 126.6], [45.7, 190.0]]}, "ship.waypoints[1]: longitude 190° is off the globe"),
    ({**ROUTE, "waypoints": [[45.7, 126.6], [45.7, 126.6]]}, "ship.waypoints[1]: the same point as the one before"),
    ({**ROUTE, "waypoints": [[45.7, 126.6], [45.8]]}, "ship.waypoints[1]: expected [lat_deg, lon_deg]"),
    ({"mode": "route", "speed_kn": 8.0}, "ship.waypoints: missing"),
    ({"mode": "moored", "waves": {"roll_deg": 5.0}}, "ship.waves.roll_period_s: missing"),
    ({"mode": "moored", "waves": {"roll_deg": 5.0, "roll_period_s": 0.0}}, "ship.waves.roll_period_s: 0 s below 1 s"),
    ({"mode": "moored", "waves": {"swell_m": 1.0}}, "ship.waves.swell_m: unknown key"),
    ({"mode": "track"}, "ship.file: missing"),
    ({"mode": "track", "file": "/nonexistent/trip.nmea"}, "ship.file: cannot read /nonexistent/trip.nmea"),
])
def test_a_bad_ship_is_one_line_naming_the_field(table, message):
    with pytest.raises(ValueError) as exc:
        ship_from_table(table)
    assert str(exc.value).startswith(message), str(exc.value)
    assert "\n" not in str(exc.value)


def _nmea_track(start: datetime, n: int, step_s: float = 1.0) -> list[str]:
    """GGA + RMC per epoch, 8 kn due north from 45.7° N (pynmeagps writes them: its format, not ours)."""
    lines = []
    for k in range(n):
        t = start + timedelta(seconds=k * step_s)
        lat = 45.7 + math.degrees(8.0 * KNOT_MPS * k * step_s / 6_367_000.0)
        for msg_id, extra in (("GGA", dict(quality=1, numSV=9, HDOP=0.9, alt=120.0, altUnit="M", sep=0.0,
                                            sepUnit="M")),
                              ("RMC", dict(status="A", spd=8.0, cog=0.0, date=t.date(), posMode="A"))):
            lines.append(NMEAMessage("GP", msg_id, GET, time=t.time(), lat=lat, NS="N", lon=126.6, EW="E",
                                     **extra).serialize().decode())
    return lines


def test_an_nmea_track_gives_one_fix_per_epoch_and_skips_corrupt_lines(tmp_path):
    lines = _nmea_track(datetime(2026, 6, 1, 23, 59, 50, tzinfo=timezone.utc), 20)  # across midnight
    lines.insert(5, "$GPGGA,garbage*00\r\n")
    lines.insert(9, lines[8][:20] + "\r\n")  # cut mid-sentence
    path = tmp_path / "trip.nmea"
    path.write_text("".join(lines))
    times, lat, lon = read_track(path)
    assert len(times) == 20 and times[0] == 0.0
    assert times[-1] == pytest.approx(19.0)  # midnight crossed: RMC's date carries it
    assert math.degrees(lat[-1]) > math.degrees(lat[0]) and math.degrees(lon[0]) == pytest.approx(126.6)


def test_a_gpx_track_is_read(tmp_path):
    start = datetime(2026, 6, 1, 8, 0, 0, tzinfo=timezone.utc)
    points = "".join(f'<trkpt lat="{45.7 + 1e-4 * k}" lon="126.6"><time>{(start + timedelta(seconds=2 * k)).isoformat()}'
                     f'</time></trkpt>' for k in range(5))
    path = tmp_path / "trip.gpx"
    path.write_text('<?xml version="1.0"?><gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1">'
                    f'<trk><trkseg>{points}<trkpt lat="45.8" lon="126.6"/></trkseg></trk></gpx>')
    times, lat, _ = read_track(path)
    assert list(times) == [0.0, 2.0, 4.0, 6.0, 8.0]  # the point without a time cannot be replayed
    assert math.degrees(lat[-1]) == pytest.approx(45.7004)


def test_a_track_with_fewer_than_two_fixes_is_refused(tmp_path):
    path = tmp_path / "one.nmea"
    path.write_text("".join(_nmea_track(datetime(2026, 6, 1, 8, tzinfo=timezone.utc), 1)))
    with pytest.raises(ValueError, match=r"^ship.file: .* holds 1 valid fix\(es\); a track needs at least two"):
        ship_from_table({"mode": "track", "file": str(path)})


def test_a_ship_file_for_bench_simulate(tmp_path):
    (tmp_path / "ship.toml").write_text('[ship]\nmode = "moored"\n[ship.waves]\npitch_deg = 2.0\npitch_period_s = 6.0\n')
    spec = load_ship_file(tmp_path / "ship.toml")
    assert isinstance(spec, ShipSpec) and spec.waves.pitch_amplitude_deg == 2.0
    (tmp_path / "bad.toml").write_text('[ship]\nmode = "moored"\n[site]\nlat_deg = 3\n')
    with pytest.raises(ValueError, match=r"^site: unknown key"):
        load_ship_file(tmp_path / "bad.toml")


def test_the_shipped_ship_campaign_loads_and_plans_its_72_h_route():
    import math
    from pathlib import Path

    from bench.run.campaign import load_campaign

    campaign = load_campaign(Path(__file__).parents[2] / "bench" / "campaigns" / "paper-experiment-ship.toml")
    assert campaign.ship.mode == "route" and campaign.align_method == "gnss-velocity"
    assert campaign.start_deg() == campaign.ship.waypoints_deg[0]
    ship = campaign.ship.trajectory(*(math.radians(x) for x in campaign.start_deg()), 0.0, 0.0,
                                    moored_s=campaign.alignment_s)
    course, speed = ship.profiles(until_s=campaign.alignment_s + 72 * 3600.0)
    assert len(course) > 100 and speed[0, 1] == 0.0  # many turns; moored at the start
