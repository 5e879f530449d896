"""`bench report` (bench/review/report.py): Table-11 numbers, the ramp + two-sinusoid fit, truncated and foreign inputs."""
from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main as bench_main
from bench.review import gps_reference, report

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("view_report_benchmark", REPO / "benchmarks" / "view_report.py")
view_report = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(view_report)


def write_leg(path, hours: float, **kwargs) -> dict:
    """A synthetic leg at low rates (the fit only needs the nav stream): fast to write."""
    defaults = dict(imu_rate_hz=2, table_rate_hz=2, nav_rate_hz=1, raw_can=False, block_s=60)
    defaults.update(kwargs)
    return view_report.write_synthetic_leg(path, hours * 3600, **defaults)


@pytest.fixture(scope="module")
def leg72(tmp_path_factory):
    path = tmp_path_factory.mktemp("report") / "leg1.mcap"
    truth = write_leg(path, 72, ramp_nmi_per_h=0.3, schuler_amplitude_nmi=0.4, earth_amplitude_nmi=0.8,
                      earth_period_s=86164.1, noise_m=20.0)
    return path, truth


def test_fit_recovers_ramp_periods_and_amplitudes(leg72, tmp_path):
    path, truth = leg72
    out = tmp_path / "out"
    assert bench_main(["report", str(path), "-o", str(out)]) == 0
    leg = json.loads((out / "report.json").read_text())["legs"][0]
    fit = leg["fit"]
    # Tolerances: 2 % on the ramp and amplitudes, 0.5 % on the periods (noise 20 m, 72 h of 1-min means).
    assert fit["ramp_nmi_per_h"] == pytest.approx(truth["ramp_nmi_per_h"], rel=0.02)
    assert fit["schuler"]["period_min"] == pytest.approx(truth["schuler_period_s"] / 60, rel=0.005)
    assert fit["schuler"]["amplitude_nmi"] == pytest.approx(truth["schuler_amplitude_nmi"], rel=0.02)
    assert fit["earth"]["period_h"] == pytest.approx(truth["earth_period_s"] / 3600, rel=0.005)
    assert fit["earth"]["amplitude_nmi"] == pytest.approx(truth["earth_amplitude_nmi"], rel=0.02)
    assert fit["offset_nmi"] == pytest.approx(truth["offset_nmi"], abs=0.02)
    # Table 11 fields: rate/acceleration from the log's metadata, a 72 h leg is not scaled.
    assert leg["rate_dps"] == 21.6 and leg["accel_dps2"] == 10.0
    assert leg["duration_h"] == pytest.approx(72.0, abs=0.01)
    assert leg["scaled_to_72h"] is None and leg["complete"]
    t = np.linspace(0, 72 * 3600, 100001)
    model = (truth["offset_nmi"] + truth["ramp_nmi_per_h"] * t / 3600
             + truth["schuler_amplitude_nmi"] * np.sin(2 * np.pi * t / truth["schuler_period_s"])
             + truth["earth_amplitude_nmi"] * np.sin(2 * np.pi * t / truth["earth_period_s"]))
    assert leg["max_error_nmi"] == pytest.approx(model.max(), abs=0.05)
    assert leg["final_error_nmi"] == pytest.approx(model[-1], abs=0.05)
    # Markdown beside the JSON, and the plots.
    md = (out / "report.md").read_text()
    assert "| leg1 |" in md and "Earth" in md
    for name in ("position_error_leg1.png", "position_error_all_legs.png", "velocity_error.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_short_leg_is_scaled_and_says_the_24h_term_is_not_resolved(tmp_path, capsys):
    path = tmp_path / "leg2.mcap"
    write_leg(path, 6, earth_amplitude_nmi=0.0)
    assert bench_main(["report", str(path), "-o", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "not resolved" in printed and "shorter than one 24 h period" in printed
    leg = json.loads((tmp_path / "out" / "report.json").read_text())["legs"][0]
    assert leg["fit"]["earth"] is None
    assert leg["scaled_to_72h"]["label"] == "scaled linearly to 72 h from 6.00 h"
    assert leg["scaled_to_72h"]["max_error_nmi_per_72h"] == pytest.approx(leg["max_error_nmi"] * 72 / leg["duration_h"])
    assert leg["fit"]["schuler"]["period_min"] == pytest.approx(84.4, rel=0.01)


def test_run_dir_with_two_legs_and_json_output(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    write_leg(run / "leg1.mcap", 3)
    write_leg(run / "leg2.mcap", 3, ramp_nmi_per_h=1.0, seed=2)
    assert bench_main(["report", str(run), "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert [leg["label"] for leg in document["legs"]] == ["leg1", "leg2"]
    assert (run / "report" / "report.md").exists()


def test_truncated_log_is_reported_up_to_the_cut(leg72, tmp_path, capsys):
    path, _ = leg72
    cut = tmp_path / "crashed.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])
    assert bench_main(["report", str(cut), "-o", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "truncated" in printed and "recovered" in printed
    leg = json.loads((tmp_path / "out" / "report.json").read_text())["legs"][0]
    assert not leg["complete"] and 35 < leg["duration_h"] < 50


def test_a_file_that_is_not_mcap_is_refused_in_one_line(tmp_path, capsys):
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("not a log\n")
    assert bench_main(["report", str(bogus)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "not an MCAP file" in err and "Traceback" not in err
    assert bench_main(["report", str(tmp_path / "missing.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_fit_alone_on_clean_data():
    t = np.arange(0, 30 * 3600, 60.0)
    e = 0.2 + 0.5 * t / 3600 + 0.3 * np.sin(2 * np.pi * t / (84.0 * 60) + 1.0) + 0.6 * np.sin(2 * np.pi * t / 86000)
    fit = report.fit_error(t, e)
    assert fit.ramp_nmi_per_h == pytest.approx(0.5, rel=1e-3)
    assert fit.schuler.period_min == pytest.approx(84.0, rel=1e-4)
    assert fit.schuler.phase_rad == pytest.approx(1.0, abs=1e-3)
    assert fit.earth.period_s == pytest.approx(86000, rel=1e-3)
    assert math.isclose(fit.earth.amplitude_nmi, 0.6, rel_tol=1e-3)


def test_nav_rows_hold_the_latest_gps_velocity_before_them_in_file_order():
    from bench.log import LogBatch

    # Messages in file order: nav@1 (2 rows), fix@2, nav@5 (1 row), fix@7, nav@9 (3 rows).
    nav = LogBatch("/nav/solution", np.zeros(3, np.int64), np.zeros(3, np.int64), np.array([1, 5, 9]),
                   rows=np.array([2, 1, 3]))
    fix_order, fix_velocity = np.array([2, 7]), np.array([[1.0, -1.0], [2.0, -2.0]])
    east, north = gps_reference.held_gps_velocity(nav, fix_order, fix_velocity, held_en_mps=np.array([0.5, -0.5]))
    assert east.tolist() == [0.5, 0.5, 1.0, 2.0, 2.0, 2.0]
    assert north.tolist() == [-0.5, -0.5, -1.0, -2.0, -2.0, -2.0]
    east, _ = gps_reference.held_gps_velocity(nav, np.empty(0, np.int64), np.empty((0, 2)), np.array([3.0, 0.0]))
    assert east.tolist() == [3.0] * 6  # no fix in this chunk: the one held from before
