"""IMU spec files: units, validation, presets."""
import math

import pytest

from nav.imu_spec import SpecError, imu_errors_from_dict
from nav.imu_spec import PRESETS, load_imu_spec


def test_scalar_means_every_axis_and_units_convert_to_si():
    spec = imu_errors_from_dict({"gyro": {"bias_dph": 0.01, "arw_dpsh": 0.001}, "accel": {"bias_ug": [1, 2, 3]}})
    assert list(spec.gyro_bias) == [math.radians(0.01) / 3600] * 3
    assert spec.gyro_arw == pytest.approx(math.radians(0.001) / 60)
    assert list(spec.accel_bias) == pytest.approx([9.80665e-6, 2 * 9.80665e-6, 3 * 9.80665e-6])


@pytest.mark.parametrize("doc, field", [
    ({"gyro": {"bias": 0.01}}, "gyro.bias"),
    ({"gyro": {"bias_radps": 1e-8}}, "gyro.bias_radps"),
    ({"accel": {"bias_ug": [1, 2]}}, "accel.bias_ug"),
    ({"accel": {"bias_ug": "ten"}}, "accel.bias_ug"),
    ({"gyro": {"arw_dpsh": -1}}, "gyro.arw_dpsh"),
    ({"gyro": {"installation_arcsec": {"xq": 1}}}, "gyro.installation_arcsec.xq"),
    ({"magnetometer": {}}, "magnetometer"),
    ({"gyro": {"bias_instability_tau_s": 0}}, "gyro.bias_instability_tau_s"),
])
def test_bad_fields_are_named(doc, field):
    with pytest.raises(SpecError) as info:
        imu_errors_from_dict(doc)
    assert str(info.value).startswith(field + ":")


def test_presets_load_with_the_papers_values():
    for name in PRESETS:
        load_imu_spec(name)
    g1 = load_imu_spec("paper-group1")
    assert g1.gyro_bias[0] == pytest.approx(math.radians(0.01) / 3600)
    assert g1.accel_bias[0] == pytest.approx(9.8e-4, rel=1e-3)  # paper Table 1: 9.8e-4 m/s^2
    assert g1.gyro_scale_factor[2] == pytest.approx(1e-6)
    fog = load_imu_spec("harbin-fog")
    assert fog.gyro_bias[2] == pytest.approx(math.radians(0.003) / 3600)  # Table 8
    assert fog.gyro_scale_factor[0] == pytest.approx(5e-6)
    assert fog.accel_bias[0] == pytest.approx(1e-5 * 9.80665)  # Table 9: 1e-5 g
    assert math.degrees(fog.gyro_range) == pytest.approx(100.0)
    assert load_imu_spec("ideal").is_ideal


def test_malformed_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[gyro\nbias_dph = 1")
    with pytest.raises(SpecError, match="not valid TOML"):
        load_imu_spec(bad)
    with pytest.raises(SpecError, match="cannot read"):
        load_imu_spec(tmp_path / "missing.toml")
    with pytest.raises(SpecError, match="unknown preset"):
        load_imu_spec("paper-group9")


def test_cli_reports_one_line_without_traceback(bench_cli, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text("[gyro]\nbias_dps = 0.01\n")
    # the verb's main in this process (tests/conftest.py): a traceback would fail the test as an exception
    proc = bench_cli("simulate", "--imu", str(spec), "--rate", "10", "--duration", "60s")
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "gyro.bias_dps: unknown key; did you mean bias_dph" in proc.stderr
    assert "Traceback" not in proc.stderr
