"""`bench characterize` on the virtual bench: the presets' true errors inside the intervals it reports.

The truth is the preset itself (nav/imu_presets, loaded with nav.imu_spec), the reported values
come back through the MCAP logs and the analysis. Short steps (4 × 60 s static, ±1/10/100 °/s
for 20 s): ~10 s of CPU per preset.
"""
from __future__ import annotations

import json
import math
import os

import pytest

from bench.cli import main
from bench.strict_json import loads_strict
from nav import earth
from nav.imu_spec import ARCSEC, DEG_PER_H, UG, load_imu_spec

# One fixed seed each. With a dozen terms at 95 %, about half the seeds have every interval holding
# the truth; the seed is one of those (seed 1 of benchmarks/characterize_coverage.py's run). How
# often the intervals hold over seeds is that benchmark's figure (docs/characterization.md).
FOG_SEED = 1
SHORT = ["--static-duration", "60s", "--rate-duration", "20s", "--rates", "1,10,100", "--quiet"]


def _truth(preset: str) -> dict:
    t = load_imu_spec(preset)
    return {
        "gyro.bias_dph[x]": t.gyro_bias[0] / DEG_PER_H, "gyro.bias_dph[y]": t.gyro_bias[1] / DEG_PER_H,
        "gyro.bias_dph[z]": t.gyro_bias[2] / DEG_PER_H,
        "gyro.scale_factor_ppm[z]": t.gyro_scale_factor[2] * 1e6,
        "gyro.scale_factor_asym_ppm[z]": t.gyro_scale_factor_asym[2] * 1e6,
        # nav.imu_spec's D matrix: the x gyro sees +δxy ω_z (D[0, 2]), the y gyro −δyx ω_z (D[1, 2])
        "gyro.installation_arcsec.xy": t.gyro_installation[0, 2] / ARCSEC,
        "gyro.installation_arcsec.yx": -t.gyro_installation[1, 2] / ARCSEC,
        "accel.bias_ug[x]": t.accel_bias[0] / UG, "accel.bias_ug[y]": t.accel_bias[1] / UG,
        "accel.bias_ug[z]": t.accel_bias[2] / UG,
        "gyro.arw_dpsh": t.gyro_arw * math.degrees(1.0) * 60.0, "accel.vrw_ugpsqrthz": t.accel_vrw / UG,
    }


def _characterize(tmp_path_factory, preset: str, seed: int):
    out = tmp_path_factory.mktemp(preset) / "char"
    assert main(["characterize", "--imu", preset, "--virtual", "-o", str(out), "--seed", str(seed), *SHORT]) == 0
    return out


@pytest.fixture(scope="module")
def fog(tmp_path_factory):
    return _characterize(tmp_path_factory, "harbin-fog", FOG_SEED)


@pytest.fixture(scope="module")
def group1(tmp_path_factory):
    return _characterize(tmp_path_factory, "paper-group1", 0)


def _terms(out) -> dict:
    return loads_strict((out / "imu_spec.uncertainty.json").read_text())


@pytest.mark.parametrize("which, preset", [("fog", "harbin-fog"), ("group1", "paper-group1")])
def test_recovered_terms_inside_the_reported_intervals(which, preset, request):
    out = request.getfixturevalue(which)
    terms, truth = _terms(out), _truth(preset)
    measured = {k for k, v in terms.items() if v.get("measured")}
    # what a vertical axis measures is measured (ARW/VRW only where the preset has noise)
    assert {k for k in truth if not k.endswith(("arw_dpsh", "vrw_ugpsqrthz"))} <= measured
    for name in sorted(measured & truth.keys()):
        term = terms[name]
        assert term["low"] <= truth[name] <= term["high"], f"{name}: {truth[name]} outside {term}"
        assert term["high"] > term["low"]


def test_fog_intervals_are_informative(fog):
    """Not just wide: the scale factor to better than 0.1 ppm, the ARW to 1 %, the x/y biases to
    a few ARW/√T (0.0005 °/√h over 4 × 56 s: σ ≈ 0.002 °/h)."""
    t = _terms(fog)
    assert t["gyro.scale_factor_ppm[z]"]["high"] - t["gyro.scale_factor_ppm[z]"]["low"] < 0.2
    assert t["gyro.arw_dpsh"]["high"] - t["gyro.arw_dpsh"]["low"] < 0.01 * 0.0005 * 2
    assert t["gyro.bias_dph[x]"]["high"] - t["gyro.bias_dph[x]"]["low"] < 0.02


def test_absent_terms_hold_zero_or_are_not_identified(fog, group1):
    for out in (fog, group1):
        t = _terms(out)
        asym = t["gyro.scale_factor_asym_ppm[z]"]
        assert asym["low"] <= 0.0 <= asym["high"]  # neither preset has an asymmetric scale factor
        assert t["gyro.bias_instability_dph"]["identified"] is False
        assert t["accel.bias_instability_ug"]["identified"] is False
    g1 = _terms(group1)  # group 1 has no random walk at all
    assert g1["gyro.arw_dpsh"]["identified"] is False and g1["accel.vrw_ugpsqrthz"]["identified"] is False


def test_earth_rate_and_heading_checks(fog):
    checks = loads_strict((fog / "summary.json").read_text())["results"]["checks"]
    north = checks["earth_rate_north_dph"]
    # Ω cos L at the campaign's site (Harbin, 45.7° N): the horizontal Earth rate the gyros must see
    expected = earth.OMEGA_IE * math.cos(math.radians(45.7)) / DEG_PER_H
    assert north["low"] <= expected <= north["high"]
    assert abs((checks["heading_deg"] + 180.0) % 360.0 - 180.0) < 0.5  # the virtual site's heading is 0


def test_spec_feeds_bench_design(fog, capsys):
    spec = fog / "imu_spec.toml"
    loaded = load_imu_spec(spec)
    assert loaded.gyro_scale_factor[2] / 1e-6 == pytest.approx(5.0, abs=0.2)
    assert "# measured" in spec.read_text() and "NOT measured" in spec.read_text()
    capsys.readouterr()
    assert main(["design", "--imu", str(spec), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["imu"] == loaded.name and result["optimal_rate_dps"] > 0
    # the correlation time is a field (read back), the nonlinearity a comment with its uncertainty
    text = spec.read_text()
    assert text.count("bias_instability_tau_s = ") == 2
    assert loaded.gyro_bias_instability_tau_s == load_imu_spec("harbin-fog").gyro_bias_instability_tau_s
    nonlin = _terms(fog)["gyro.nonlinearity_ppm_fs[z]"]
    assert nonlin["report_only"] and 0 <= nonlin["value"] <= nonlin["upper_bound_95"] and nonlin["u"] > 0
    assert "# z nonlinearity (no schema field" in text and f"{nonlin['value']:.3g} ±" in text


def test_outputs_written(fog):
    names = {p.name for p in fog.iterdir()}
    assert {"imu_spec.toml", "imu_spec.uncertainty.json", "report.md", "summary.json", "allan.png",
            "rate_residuals.png"} <= names
    assert sum(n.endswith(".mcap") for n in names) == 4 + 6  # a log per step
    report = (fog / "report.md").read_text()
    assert "cannot separate" in report and "![allan.png](allan.png)" in report


def test_resume_redoes_nothing(fog, capsys):
    before = {p.name: p.stat().st_mtime_ns for p in fog.glob("*.mcap")}
    assert main(["characterize", "--imu", "harbin-fog", "--virtual", "--resume", str(fog), "--seed", str(FOG_SEED),
                 *SHORT]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in fog.glob("*.mcap")} == before


def test_resume_with_a_prior_analyses_again_and_marks_the_prior(fog, capsys, tmp_path):
    """The steps are not rerun; the terms one vertical axis cannot see come from the prior, marked.
    The prior is paper-group1 with correlation times of its own (the schema's default is 3600 s)."""
    from importlib import resources
    preset = (resources.files("nav") / "imu_presets" / "paper-group1.toml").read_text()
    prior = tmp_path / "paper-group1.toml"
    prior.write_text(preset.replace("[gyro]\n", "[gyro]\nbias_instability_tau_s = 1234.0\n")
                     .replace("[accel]\n", "[accel]\nbias_instability_tau_s = 567.0\n"))
    assert main(["characterize", "--imu", "harbin-fog", "--virtual", "--resume", str(fog), "--seed", str(FOG_SEED),
                 "--prior", str(prior), *SHORT]) == 0
    text = (fog / "imu_spec.toml").read_text()
    spec = load_imu_spec(fog / "imu_spec.toml")
    assert spec.gyro_scale_factor[0] / 1e-6 == pytest.approx(1.0)  # paper-group1's, not measured
    assert spec.gyro_scale_factor[2] / 1e-6 == pytest.approx(5.0, abs=0.2)  # measured: harbin-fog's
    assert f"from the prior {prior}" in text
    # the prior's correlation times were given to the Allan fit, and are written as such
    assert (spec.gyro_bias_instability_tau_s, spec.accel_bias_instability_tau_s) == (1234.0, 567.0)
    assert "bias_instability_tau_s = " in text and "given to the Allan fit" in text


def _one_line_error(argv, capsys, *words):
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    for w in words:
        assert w in err, err
    return err


def test_bad_inputs_are_one_line(tmp_path, fog, capsys):
    _one_line_error(["characterize", "--imu", "harbin-fog", "-o", str(tmp_path / "a"), "--rates", "1,150"],
                    capsys, "rates", "150", "range")
    _one_line_error(["characterize", "--imu", "harbin-fog", "-o", str(tmp_path / "b"), "--rates", "1,250"],
                    capsys, "rates", "250", "table")
    _one_line_error(["characterize", "--imu", "harbin-fog", "-o", str(fog), *SHORT], capsys, "not empty")
    _one_line_error(["characterize", "--imu", "harbin-fog", "--resume", str(fog), "--seed", "2", *SHORT],
                    capsys, "resume", "another characterization")
    campaign = tmp_path / "c.toml"
    campaign.write_text('[imu]\nspec = "harbin-fog"\n[characterize]\nstatic_durations = "1h"\n')
    _one_line_error(["characterize", str(campaign), "-o", str(tmp_path / "c")], capsys,
                    "characterize.static_durations", "unknown key")
    campaign.write_text('[characterize]\nrates_dps = [1, "10"]\n')
    _one_line_error(["characterize", str(campaign), "-o", str(tmp_path / "d")], capsys, "characterize.rates_dps[1]")
    campaign.write_text('[imu]\nspec = "harbin-fog"\n')
    _one_line_error(["characterize", str(campaign), "--hardware", "-o", str(tmp_path / "e")], capsys, "devices")
    assert not any((tmp_path / n).exists() for n in "abcde")
    assert os.listdir(tmp_path) == ["c.toml"]
