"""`bench simulate --export-imu FILE` (issue 16): the increments another INS package would integrate,
true and with the IMU's errors, readable without our code (numpy's .npz, plain CSV)."""
from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest

from nav import earth
from nav.imu_spec import load_imu_spec

LAT_DEG = 45.7


def export(bench_cli, tmp_path, name: str, *extra: str) -> subprocess.CompletedProcess:
    """`bench simulate --export-imu` through its main in this process (tests/conftest.py; the verb's
    process is tested in test_cli_simulate.py)."""
    return bench_cli("simulate", "--imu", "harbin-fog", "--scheme", "none", "--duration", "10m", "--lat", str(LAT_DEG),
                     "--export-imu", str(tmp_path / name), "--json", *extra)


def test_the_exported_increments_are_the_earth_and_gravity_and_carry_the_specs_errors(bench_cli, tmp_path):
    assert export(bench_cli, tmp_path, "imu.npz").returncode == 0
    data = np.load(tmp_path / "imu.npz")
    samples, trajectory = data["samples"], data["trajectory"]
    assert samples.shape == (10 * 60 * 200, 14) and "frames: s = sensor" in str(data["header"])
    dt = 1.0 / 200.0
    assert np.allclose(np.diff(samples[:, 0]), dt)
    # at rest, heading 0, table at 0 (s = n): the gyros sense the Earth rate (0, Ω cos L, Ω sin L), the
    # accelerometers the reaction to gravity (0, 0, g) (Titterton & Weston 2004 §3.5, the ENU frame)
    lat = math.radians(LAT_DEG)
    true_rate = samples[:, 2:5].mean(axis=0) / dt
    assert true_rate == pytest.approx([0.0, earth.OMEGA_IE * math.cos(lat), earth.OMEGA_IE * math.sin(lat)],
                                      abs=1e-12)
    assert samples[:, 5:8].mean(axis=0) / dt == pytest.approx([0.0, 0.0, earth.gravity(lat, 0.0)], rel=1e-9,
                                                               abs=1e-9)
    # the measured increments differ by the spec's bias, within what its white noise leaves in the mean
    spec = load_imu_spec("harbin-fog")
    n = len(samples)
    gyro_bias = (samples[:, 8:11] - samples[:, 2:5]).mean(axis=0) / dt
    gyro_noise = spec.gyro_arw / math.sqrt(n * dt)  # ARW N: the mean rate over T has σ = N / √T
    assert np.all(np.abs(gyro_bias - spec.gyro_bias) < 5 * gyro_noise + 0.1 * np.abs(spec.gyro_bias))
    assert not np.allclose(samples[:, 8:11], samples[:, 2:5])
    # the truth trajectory at the output rate (1 Hz): at rest at the site
    assert trajectory.shape == (600, 4)
    assert np.allclose(trajectory[:, 1], lat) and np.all(trajectory[:, 3] == 0.0)


def test_csv_holds_the_same_numbers_and_bad_paths_are_one_line(bench_cli, tmp_path):
    assert export(bench_cli, tmp_path, "imu.npz", "--seed", "4").returncode == 0
    assert export(bench_cli, tmp_path, "imu.csv", "--seed", "4").returncode == 0
    text = (tmp_path / "imu.csv").read_text().splitlines()
    assert text[0].startswith("# RSINS bench IMU export") and text[6].startswith("t_s,table_angle_rad,")
    csv = np.loadtxt(tmp_path / "imu.csv", delimiter=",", comments="#", skiprows=7)
    assert np.array_equal(csv, np.load(tmp_path / "imu.npz")["samples"])  # %.17g round-trips a double
    assert (tmp_path / "imu.trajectory.csv").exists()
    proc = export(bench_cli, tmp_path, "imu.mat")
    assert proc.returncode == 2 and proc.stderr.strip().endswith("export-imu: '" + str(tmp_path / "imu.mat")
                                                                 + "' must end in .npz or .csv")
    proc = export(bench_cli, tmp_path / "missing", "imu.npz")
    assert proc.returncode == 2 and "export-imu: directory" in proc.stderr and len(proc.stderr.splitlines()) == 1
