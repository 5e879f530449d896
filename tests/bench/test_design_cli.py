"""bench design: parser, JSON contract, bad inputs naming the field, a short simulation run."""
import argparse
import json

import pytest

from bench.studies import design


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
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate,speed"], "optimize"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate,rate"], "optimize"),
    (["--imu", "paper-group1", "--optimize", "rate"], "optimize"),
    (["--imu", "paper-group1", "--method", "simulation", "--scheme", "continuous", "--optimize", "dwell"], "optimize"),
    (["--imu", "paper-group1", "--method", "simulation", "--rate-range", "1:10"], "optimize"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--rate-range", "0:10"], "rate-range"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--rate-range", "1:500"], "rate-range"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--rate-range", "fast"], "rate-range"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "accel", "--accel-range", "5:1"], "accel-range"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "accel", "--accel-range", "1:900"], "accel-range"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "dwell", "--dwell-range", "0:30"], "dwell-range"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--dwell-range", "1:30"], "dwell-range"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--grid", "1"], "grid"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--grid", "many"], "grid"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--budget", "-2"], "budget"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--seed", "x"], "seed"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate,accel,dwell", "--grid", "8"], "grid"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--rates", "5"], "rates"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "accel", "--accel", "5"], "accel"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "dwell", "--rates", "5,6"], "rates"),
    (["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate", "--scheduler", "localhost"], "scheduler"),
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


JOINT = ["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate,accel,dwell", "--duration", "20m",
         "--imu-rate", "100", "--grid", "2", "--budget", "3", "--rate-range", "5:50", "--accel-range", "2:100",
         "--dwell-range", "10:60", "--json"]


def test_joint_optimisation_short_is_bounded_deterministic_and_reports_every_point(capsys):
    doc = json.loads(run(JOINT, capsys))
    assert doc["optimize"] == ["rate", "accel", "dwell"]
    pts = doc["evaluated"]
    assert [p["phase"] for p in pts[:8]] == ["grid"] * 8 and len(pts) <= 8 + 3
    assert {(p["rate_dps"], p["accel_dps2"], p["dwell_s"]) for p in pts[:8]} == {
        (r, a, d) for r in (5.0, 50.0) for a in (2.0, 100.0) for d in (10.0, 60.0)}
    for p in pts:
        assert 5.0 <= p["rate_dps"] <= 50.0 and 2.0 <= p["accel_dps2"] <= 100.0 and 10.0 <= p["dwell_s"] <= 60.0
    best = min(pts, key=lambda p: p["max_position_error_nmi"])
    assert doc["optimum"] == best
    assert (doc["optimal_rate_dps"], doc["optimal_accel_dps2"], doc["optimal_dwell_s"]) == (
        best["rate_dps"], best["accel_dps2"], best["dwell_s"])
    # the optimum really is the run with those settings: rerun it alone through bench simulate's fast path
    from bench.studies import jobs
    from nav.imu_spec import load_imu_spec
    alone = jobs.run_job({"imu": load_imu_spec("paper-group1"), "scheme": "eight-sequence", "rate_dps": best["rate_dps"],
                           "accel_dps2": best["accel_dps2"], "dwell_s": best["dwell_s"], "duration_s": 1200.0,
                           "imu_rate_hz": 100.0, "lat_deg": 45.7, "seed": 0})
    assert alone["max_position_error_nmi"] == best["max_position_error_nmi"]
    again = json.loads(run(JOINT, capsys))
    assert again["evaluated"] == [{**p, "wall_s": q["wall_s"]} for p, q in zip(doc["evaluated"], again["evaluated"])]


def test_joint_optimisation_of_one_knob_keeps_the_others_fixed(capsys):
    doc = json.loads(run(["--imu", "paper-group1", "--method", "simulation", "--optimize", "dwell", "--rates", "20",
                          "--accel", "10", "--duration", "10m", "--imu-rate", "100", "--grid", "3", "--budget", "2",
                          "--dwell-range", "5:80", "--json"], capsys))
    assert doc["fixed"] == {"rate_dps": 20.0, "accel_dps2": 10.0}
    assert all(p["rate_dps"] == 20.0 and p["accel_dps2"] == 10.0 for p in doc["evaluated"])
    assert [p["dwell_s"] for p in doc["evaluated"][:3]] == [5.0, 20.0, 80.0]
    text = run(["--imu", "paper-group1", "--method", "simulation", "--optimize", "dwell", "--rates", "20",
                "--duration", "10m", "--imu-rate", "100", "--grid", "2", "--budget", "0"], capsys)
    assert "optimum" in text and "grid" in text


def test_joint_optimisation_on_a_local_dask_cluster_equals_the_local_run(capsys):
    distributed = pytest.importorskip("distributed")
    argv = ["--imu", "paper-group1", "--method", "simulation", "--optimize", "rate,dwell", "--duration", "10m",
            "--imu-rate", "100", "--grid", "2", "--budget", "2", "--rate-range", "5:40", "--dwell-range", "10:40",
            "--json"]
    local = json.loads(run(argv, capsys))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = json.loads(run([*argv, "--scheduler", cluster.scheduler_address], capsys))
    assert "dask" in remote["timing_s"]["engine"]
    strip = lambda pts: [{k: v for k, v in p.items() if k != "wall_s"} for p in pts]  # noqa: E731
    assert strip(remote["evaluated"]) == strip(local["evaluated"])  # exact float equality
    assert remote["optimum"]["max_position_error_nmi"] == local["optimum"]["max_position_error_nmi"]


def test_analytic_reports_the_installation_terms(capsys, tmp_path):
    import math
    spec = tmp_path / "installed.toml"
    spec.write_text('[gyro]\nbias_dph = 0.003\nscale_factor_asym_ppm = [0, 0, 1.0]\n'
                    '[mounting]\nlever_arm_m = [0.06, 0.08, 0.2]\n[table]\ntime_offset_ms = 2.0\n')
    doc = json.loads(run(["--imu", str(spec), "--rates", "1:100:30", "--scheme", "back-and-forth", "--dwell", "30",
                          "--json"], capsys))
    assert {"lever_arm", "gyro_scale_factor_asym"} <= set(doc["curve"][0]["by_source"])
    eff = {round(e["rate_dps"], 6): e for e in doc["installation_effects"]}
    e = eff[21.6]
    w = math.radians(21.6)
    assert e["lever_arm_peak_velocity_mps"] == pytest.approx(w * 0.1)  # |r_h| = 0.1 m, instantaneous steps
    assert e["ship_heading_bias_moving_arcsec"] == pytest.approx(math.degrees(w * 2e-3) * 3600)
    # back-and-forth, instantaneous: 3 pi turned per cycle of 6 (dwell + (pi/2)/w)
    drift = 1e-6 * 3 * math.pi / (6 * (30.0 + (math.pi / 2) / w))
    assert e["asym_sf_heading_drift_dph"] == pytest.approx(math.degrees(drift) * 3600)
    plain = json.loads(run(["--imu", "paper-group1", "--rates", "1:100:5", "--json"], capsys))
    assert plain["installation_effects"] is None


def test_analytic_reports_both_objectives_the_bound_and_the_sub_schuler_flag(capsys):
    doc = json.loads(run(["--imu", "paper-group3", "--rates", "0.005:100:80", "--json"], capsys))
    assert doc["modulating_bound_dps"] == pytest.approx(2 * doc["schuler_rate_dps"])
    assert doc["modulating_margin"] == 2.0
    assert set(doc["objectives"]) == {"signed", "rss"}
    signed, rss = doc["objectives"]["signed"], doc["objectives"]["rss"]
    assert doc["optimal_rate_dps"] == signed["optimal_rate_dps"] >= doc["modulating_bound_dps"]
    assert doc["optimal_rate_rss_dps"] == rss["optimal_rate_dps"] >= doc["modulating_bound_dps"]
    assert doc["optimum_rss"]["rate_dps"] == rss["optimal_rate_dps"]
    assert doc["optimum_rss"]["rss_mps"] == pytest.approx(doc["optimal_rss_mps"], rel=1e-9)
    sub = doc["sub_schuler_minimum"]
    assert sub == signed["sub_schuler_minimum"] and sub["rate_dps"] < doc["schuler_rate_dps"]
    assert sub["amplitude_mps"] < doc["optimal_amplitude_mps"] and sub["reason"]
    assert set(sub["sign_monte_carlo"]) >= {"samples", "spec_signs_quantile", "lower_than_optimum_fraction"}
    assert rss["sub_schuler_minimum"] is None
    assert all("rss_mps" in e for e in doc["curve"])
    assert [p["rate_dps"] for p in doc["paper_rates"]] == [7.2, 21.6, 45.0, 64.8]
    text = run(["--imu", "paper-group3", "--rates", "0.005:100:80"], capsys)
    assert "modulating regime" in text and "FLAG sub-Schuler minimum (signed)" in text
    assert "rss" in text and "signed" in text


def test_analytic_grid_below_the_modulating_regime_names_rates(capsys):
    args = parser().parse_args(["design", "--imu", "paper-group1", "--rates", "0.005:0.1:10"])
    with pytest.raises(ValueError, match="^rates:"):
        args.func(args)
