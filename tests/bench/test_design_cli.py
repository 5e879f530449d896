"""bench design: parser, JSON contract, bad inputs naming the field, a short simulation run."""
import argparse
import json

import pytest

from bench import design


def parser():
    ap = argparse.ArgumentParser(prog="bench")
    sub = ap.add_subparsers(dest="verb", required=True)
    design.add_parser(sub)
    return ap


def run(argv, capsys):
    args = parser().parse_args(["design", *argv])
    assert args.func(args) == 0
    return capsys.readouterr().out


def test_analytic_json_contract(capsys):
    doc = json.loads(run(["--imu", "paper-group1", "--rates", "0.5:50:40", "--json"], capsys))
    for key in ("optimal_rate_dps", "curve", "method", "amplitude_definition"):
        assert key in doc
    assert doc["method"] == "analytic"
    assert len(doc["curve"]) == 40
    entry = doc["curve"][0]
    assert set(entry) >= {"rate_dps", "amplitude_mps", "by_source"}
    assert set(entry["by_source"]) == {"gyro_bias", "accel_bias", "gyro_scale_factor", "gyro_installation"}
    assert [p["rate_dps"] for p in doc["paper_rates"]] == [7.2, 21.6, 45.0, 64.8]
    assert 0.5 < doc["optimal_rate_dps"] < 50
    assert doc["optimal_amplitude_mps"] <= min(e["amplitude_mps"] for e in doc["curve"]) + 1e-12


def test_analytic_text_and_plot_note(capsys, tmp_path):
    out = run(["--imu", "paper-group2", "--rates", "1:100:20", "--plot", str(tmp_path / "a.png")], capsys)
    assert "optimal rate" in out and "64.8" in out
    assert "plot:" in out  # either written or the one-line matplotlib note


@pytest.mark.parametrize("argv, field", [
    (["--imu", "no-such-imu"], "imu"),
    (["--imu", "paper-group1", "--rates", "1:2"], "rates"),
    (["--imu", "paper-group1", "--rates", "0.001:10:5"], "rates"),
    (["--imu", "paper-group1", "--rates", "5:1:10"], "rates"),
    (["--imu", "paper-group1", "--rates", "1:200:10"], "rates"),
    (["--imu", "paper-group1", "--lat", "95"], "lat"),
    (["--imu", "paper-group1", "--lat", "north"], "lat"),
    (["--imu", "paper-group1", "--lat", "0"], "lat"),
    (["--imu", "paper-group1", "--method", "guess"], "method"),
    (["--imu", "paper-group1", "--scheme", "spin"], "scheme"),
    (["--imu", "paper-group1", "--dwell", "-1"], "dwell"),
    (["--imu", "paper-group1", "--accel", "0"], "accel"),
    (["--imu", "paper-group1", "--duration", "soon"], "duration"),
    (["--imu", "paper-group1", "--plot", "curve.pdf"], "plot"),
])
def test_bad_input_names_the_field(argv, field):
    args = parser().parse_args(["design", *argv])
    with pytest.raises(ValueError) as exc:
        args.func(args)
    msg = str(exc.value)
    assert msg.startswith(f"{field}:") and "\n" not in msg


def test_simulation_method_two_rates_short(capsys):
    out = run(["--imu", "paper-group1", "--method", "simulation", "--rates", "10,40", "--duration", "1h",
               "--imu-rate", "100", "--json"], capsys)
    doc = json.loads(out)
    assert doc["method"] == "simulation"
    assert [c["rate_dps"] for c in doc["curve"]] == [10.0, 40.0]
    errs = [c["max_position_error_nmi"] for c in doc["curve"]]
    assert doc["optimal_rate_dps"] == [10.0, 40.0][errs.index(min(errs))]
    assert all(c["amplitude_mps"] > 0 for c in doc["curve"])
