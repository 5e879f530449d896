"""Campaign files: the shipped experiment, and one clear line for every kind of bad input."""
import math
import subprocess
import sys
import textwrap

import pytest

from bench.run.campaign import CampaignError, campaign_from_dict, load_campaign

GOOD_LEG = {"rate_dps": 7.0, "accel_dps2": 0.7, "dwell_s": 45, "duration": "72h"}


def test_the_paper_experiment_ships_as_the_paper_describes_it():
    c = load_campaign("bench/campaigns/paper-experiment.toml")
    assert [(leg.rate_dps, leg.accel_dps2) for leg in c.legs] == [(2.0, 0.1), (7.0, 0.7), (20.0, 5.6)]
    assert all(leg.duration_s == 72 * 3600 and leg.dwell_s == 45 for leg in c.legs)
    assert all(leg.positions_deg == (0.0, 90.0, 180.0, 270.0) for leg in c.legs)
    assert (c.lat_deg, c.lon_deg) == (45.7, 126.6)
    assert c.legs[0].imu.name == "harbin-fog"
    assert c.alignment_s == 600.0


@pytest.mark.parametrize("change, field", [
    ({"colour": "red"}, "colour"),
    ({"site": {"lat_deg": "45.7N"}}, "site.lat_deg"),
    ({"site": {"latitude": 45.7}}, "site.latitude"),
    ({"legs": [{**GOOD_LEG, "rate_dps": 250.0}]}, "legs[0].rate_dps"),   # beyond the table's 200 °/s
    ({"legs": [{**GOOD_LEG, "rate_dps": 150.0}]}, "legs[0].rate_dps"),   # beyond the IMU's ±100 °/s
    ({"legs": [{**GOOD_LEG, "rate_dps": 0.001}]}, "legs[0].rate_dps"),   # below the table's 0.005 °/s
    ({"legs": [{**GOOD_LEG, "accel_dps2": 500.0}]}, "legs[0].accel_dps2"),
    ({"legs": [{**GOOD_LEG, "dwell_s": 0}]}, "legs[0].dwell_s"),
    ({"legs": [{**GOOD_LEG, "duration": "forever"}]}, "legs[0].duration"),
    ({"legs": [{**GOOD_LEG, "rate": 7.0}]}, "legs[0].rate"),
    ({"legs": [{**GOOD_LEG, "scheme": "spin"}]}, "legs[0].scheme"),
    ({"legs": [{**GOOD_LEG, "imu_spec": "paper-group9"}]}, "legs[0].imu_spec"),
    ({"legs": []}, "legs"),
    ({"on_fault": "panic"}, "on_fault"),
    ({"imu": {"rate_hz": 5000}}, "imu.rate_hz"),
])
def test_bad_fields_are_named(change, field):
    doc = {"legs": [GOOD_LEG], **change}
    with pytest.raises(CampaignError) as info:
        campaign_from_dict(doc)
    assert str(info.value).startswith(field + ":"), str(info.value)


def test_bench_run_rejects_a_bad_file_before_touching_anything(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(textwrap.dedent("""
        [[legs]]
        rate_dps = 120
        accel_dps2 = 1
        duration = "1h"
    """))
    proc = subprocess.run([sys.executable, "-m", "bench.cli", "run", str(bad), "-o", str(tmp_path / "run")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "bench run: error: legs[0].rate_dps: 120 °/s beyond the IMU's ±100 °/s range"]
    assert not (tmp_path / "run").exists()


def _campaign_with_calibration(tmp_path, value: str) -> str:
    path = tmp_path / "c.toml"
    path.write_text(textwrap.dedent(f"""
        [imu]
        calibration = {value}
        [[legs]]
        rate_dps = 7
        accel_dps2 = 0.7
        duration = "1h"
    """))
    return str(path)


def test_imu_calibration_is_read_relative_to_the_campaign_file(tmp_path):
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "fog.toml").write_text("[gyro]\nbias_dph = [0.01, 0.02, 0.03]\n[accel]\nbias_ug = 50\n")
    c = load_campaign(_campaign_with_calibration(tmp_path, '"cal/fog.toml"'))
    assert c.calibration.errors.gyro_bias == pytest.approx([math.radians(x) / 3600 for x in (0.01, 0.02, 0.03)])
    assert c.calibration.errors.accel_bias == pytest.approx([50e-6 * 9.80665] * 3)
    assert load_campaign("bench/campaigns/paper-experiment.toml").calibration is None  # optional


@pytest.mark.parametrize("value, content, reason", [
    ('"missing.toml"', None, "cannot read {tmp}/missing.toml: No such file or directory"),
    ("3", None, "expected the path of a .toml file in the IMU-spec form"),
    ('"cal.toml"', "[gyro]\nbias_dh = 0.01\n", "gyro.bias_dh: unknown key"),
    ('"cal.toml"', "[gyro\n", "{tmp}/cal.toml is not valid TOML"),
])
def test_a_bad_imu_calibration_is_one_line_naming_it(tmp_path, value, content, reason):
    if content is not None:
        (tmp_path / "cal.toml").write_text(content)
    with pytest.raises(CampaignError) as info:
        load_campaign(_campaign_with_calibration(tmp_path, value))
    message = str(info.value)
    assert message.startswith("imu.calibration: " + reason.format(tmp=tmp_path)) and "\n" not in message, message


def test_bench_run_names_a_bad_calibration_path_in_one_line(bench_cli, tmp_path):
    path = _campaign_with_calibration(tmp_path, '"nowhere/cal.toml"')
    # the verb's main in this process (tests/conftest.py); the test above runs it as a real process
    proc = bench_cli("run", path, "-o", str(tmp_path / "run"))
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"bench run: error: imu.calibration: cannot read {tmp_path}/nowhere/cal.toml: No such file or directory"]
    assert not (tmp_path / "run").exists()
