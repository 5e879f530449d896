"""bench study: Monte Carlo determinism and draws, Dask == local pool bit for bit, the paper study
on a reduced grid, bad inputs naming the field."""
import argparse
import json
import math

import numpy as np
import pytest

from bench.studies import study
from nav.imu_spec import imu_errors_from_dict


def parser():
    ap = argparse.ArgumentParser(prog="bench")
    sub = ap.add_subparsers(dest="verb", required=True)
    study.add_parser(sub)
    return ap


SPEC = imu_errors_from_dict({
    "gyro": {"bias_dph": [0.01, 0.02, 0.005], "scale_factor_ppm": [1.0, 2.0, 3.0], "scale_factor_asym_ppm": 0.5,
             "installation_arcsec": {"xy": 2.0, "xz": 3.0, "yx": 4.0, "yz": 5.0, "zx": 6.0, "zy": 7.0},
             "arw_dpsh": 0.001},
    "accel": {"bias_ug": [50.0, 100.0, 150.0], "scale_factor_ppm": 20.0, "misalignment_arcsec": 10.0,
              "vrw_ugpsqrthz": 5.0},
}, name="sigma-test")

FIELDS = ("gyro_bias", "gyro_scale_factor", "gyro_scale_factor_asym", "gyro_installation",
          "accel_bias", "accel_scale_factor", "accel_misalignment")


def test_draws_are_seeded_and_have_the_spec_sigma():
    n = 4000
    draws = [study.draw_errors(SPEC, 11, i) for i in range(n)]
    again = [study.draw_errors(SPEC, 11, i) for i in (0, 1, 2, n - 1)]
    for (a, sa), (b, sb) in zip([draws[0], draws[1], draws[2], draws[-1]], again):
        assert sa == sb
        for f in FIELDS:
            assert np.array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(draws[0][0].gyro_bias, draws[1][0].gyro_bias)
    assert not np.array_equal(draws[0][0].gyro_bias, study.draw_errors(SPEC, 12, 0)[0].gyro_bias)
    assert len({s for _, s in draws}) == n  # distinct noise seeds per run
    for f in FIELDS:
        x = np.array([getattr(d, f) for d, _ in draws])
        sigma = np.abs(getattr(SPEC, f))
        std = x.std(axis=0)
        nz = sigma > 0
        # 4000 samples: relative standard error of a std is 1/sqrt(2n) = 1.1 %; allow 5 sigma
        np.testing.assert_allclose(std[nz], sigma[nz], rtol=0.056, err_msg=f)
        assert np.all(np.abs(x.mean(axis=0)[nz]) < 5 * sigma[nz] / math.sqrt(n)), f
        assert np.all(x[:, ~nz] == 0.0), f  # zero in the spec: zero in every draw (diagonal of D)
    d0 = draws[0][0]
    assert d0.gyro_arw == SPEC.gyro_arw and d0.accel_vrw == SPEC.accel_vrw  # noise densities kept


MC = dict(imu="harbin-fog", runs=2, rates="7,20", duration="10min", seed=3, workers=1, imu_rate=100)


def test_montecarlo_deterministic_for_a_seed():
    a = study.run_montecarlo(**MC)
    b = study.run_montecarlo(**{**MC, "workers": 2})
    assert a["per_run"] == b["per_run"] and a["envelope"] == b["envelope"]
    c = study.run_montecarlo(**{**MC, "seed": 4})
    assert c["per_run"] != a["per_run"]
    assert [e["rate_dps"] for e in a["envelope"]] == [7.0, 20.0]
    for e, pr in zip(a["envelope"], a["per_run"]):
        v = np.array(pr["max_position_error_nmi"])
        assert len(v) == 2 and e["median_nmi"] == float(np.median(v)) and e["p95_nmi"] == float(np.percentile(v, 95))


def test_dask_equals_local_bit_for_bit():
    distributed = pytest.importorskip("distributed", reason="dask.distributed is not installed")
    local = study.run_montecarlo(**MC)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        addr = cluster.scheduler_address
        assert addr.startswith("tcp://127.0.0.1:")
        assert all(w.address.startswith("tcp://127.0.0.1:") for w in cluster.workers.values())
        remote = study.run_montecarlo(**{**MC, "scheduler": addr})
    assert "dask" in remote["timing_s"]["engine"]
    assert remote["per_run"] == local["per_run"]  # exact float equality
    assert remote["envelope"] == local["envelope"]


def test_paper_study_reduced_grid(tmp_path, capsys):
    out = tmp_path / "paper"
    args = parser().parse_args(["study", "paper", "--duration", "1h", "--rates", "7.2,21.6", "-o", str(out),
                                "--json"])
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    md = (out / "study.md").read_text()
    saved = json.loads((out / "study.json").read_text())
    assert saved["table4"] == doc["table4"]
    assert [r["paper_optimal_rate_dps"] for r in doc["table4"][:3]] == [21.6, 64.8, 7.2]
    assert all(r["ours_optimal_rate_dps"] > 0 for r in doc["table4"])
    assert [t["table"] for t in doc["tables_5_7"]] == [5, 6, 7]
    t5 = doc["tables_5_7"][0]["rows"]
    assert [(r["rate_dps"], r["paper_nmi"]) for r in t5] == [(7.2, 1.2), (21.6, 0.6)]
    for t in doc["tables_5_7"]:
        for r in t["rows"]:
            assert r["difference_nmi"] == pytest.approx(r["ours_nmi"] - r["paper_nmi"])
            assert r["ours_nmi"] > r["no_z_bias_nmi"] > 0  # the z bias adds error
    assert [(r["rate_dps"], r["accel_dps2"], r["paper_nmi"]) for r in doc["table11"]] == \
        [(2.0, 0.1, 14.7), (7.0, 0.7, 6.4), (20.0, 5.6, 19.6)]
    assert doc["imu_rate_check"]["imu_rates_hz"] == [100.0, 200.0]
    for needle in ("Table 4", "Table 5", "Table 7", "Table 11", "| 21.6 | 0.6 |", "| 2 | 0.1 | 14.7 |", "back-and-forth",
                   "gyro z bias 0"):
        assert needle in md
    assert doc["plots"]  # PNG names or the one-line matplotlib note
    for p in doc["plots"]:
        if p.endswith(".png"):
            assert (out / p).stat().st_size > 1000


@pytest.mark.parametrize("argv, field", [
    (["paper", "--imu-rate", "5000"], "imu-rate"),
    (["paper", "--imu-rate", "fast"], "imu-rate"),
    (["paper", "--duration", "soon"], "duration"),
    (["paper", "--workers", "0"], "workers"),
    (["paper", "--scheduler", "http://127.0.0.1:8786"], "scheduler"),
    (["paper", "--rates", "500"], "rates"),
    (["montecarlo", "--imu", "no-such-imu", "--runs", "2"], "imu"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "0"], "runs"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "many"], "runs"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--seed", "-1"], "seed"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--rates", "1:2"], "rates"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--rates", "150"], "rates"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--duration=-3h"], "duration"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--scheme", "spin"], "scheme"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--dwell", "0"], "dwell"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--accel", "-1"], "accel"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--lat", "95"], "lat"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--imu-rate", "10"], "imu-rate"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--workers", "x"], "workers"),
    (["montecarlo", "--imu", "paper-group1", "--runs", "2", "--scheduler", "tcp://host"], "scheduler"),
])
def test_bad_input_names_the_field(argv, field, tmp_path):
    if argv[0] == "paper":
        argv = [*argv, "-o", str(tmp_path / "out")]
    args = parser().parse_args(["study", *argv])
    with pytest.raises(ValueError) as exc:
        args.func(args)
    msg = str(exc.value)
    assert msg.startswith(f"{field}:") and "\n" not in msg
    assert not (tmp_path / "out").exists()
