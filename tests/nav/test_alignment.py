"""Initial alignment: analytic coarse alignment and the zero-velocity Kalman filter.

Gyrocompassing accuracy bound (Titterton & Weston §10.2.2): an east gyro error
eps gives a heading error eps / (Omega cos L); for the experiment's FOG
(0.003 °/h, paper Table 8) at 45.7° N that is ~0.016° before rotation averages
it down — the 0.05° requirement of issue 4 leaves room for noise.
"""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from nav import earth
from nav.alignment import coarse_alignment
from nav.rotation import body_to_nav_dcm, euler_from_body_to_nav
from sim_backends.imu_errors import load_imu_spec
from sim_backends.motion import RotationScheme
from sim_backends.simulation import SimulationConfig, simulate

LAT = math.radians(45.7)


def test_coarse_alignment_recovers_an_exact_attitude():
    roll, pitch, heading = math.radians(1.5), math.radians(-2.0), math.radians(237.0)
    C_b_n = body_to_nav_dcm(roll, pitch, heading)
    w_n = earth.OMEGA_IE * np.array([0.0, math.cos(LAT), math.sin(LAT)])
    f_n = np.array([0.0, 0.0, earth.gravity(LAT, 0.0)])
    C = coarse_alignment(C_b_n.T @ w_n * 60.0, C_b_n.T @ f_n * 60.0)
    assert np.allclose(euler_from_body_to_nav(C), (roll, pitch, heading), atol=1e-12)


@pytest.mark.parametrize("heading_deg, seed", [(0.0, 1), (37.0, 2), (200.0, 3), (315.0, 4)])
def test_ten_minute_alignment_of_the_harbin_fog_is_within_0_05_degrees(heading_deg, seed):
    cfg = SimulationConfig(load_imu_spec("harbin-fog"), RotationScheme("eight-sequence", math.radians(7), math.radians(0.7)),
                           duration_s=60.0, imu_rate_hz=200.0, heading_rad=math.radians(heading_deg), seed=seed,
                           align_s=600.0)
    a = simulate(cfg).alignment
    error_deg = (math.degrees(a.heading_rad) - heading_deg + 180.0) % 360.0 - 180.0
    assert abs(error_deg) < 0.05
    # the filter's own sigma is honest: the error is within 4 of them
    assert abs(error_deg) < 4 * math.degrees(a.heading_sigma_rad)
    assert abs(math.degrees(a.roll_rad)) < 0.01 and abs(math.degrees(a.pitch_rad)) < 0.01


def test_cli_reports_the_alignment():
    proc = subprocess.run([sys.executable, "-m", "bench.cli", "simulate", "--imu", "harbin-fog", "--rate", "7",
                           "--accel", "0.7", "--duration", "60s", "--align", "--heading", "45", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    a = json.loads(proc.stdout)["alignment"]
    assert abs(a["heading_deg"] - 45.0) < 0.05
    assert abs(a["heading_error_deg"]) < 0.05
    assert a["duration_s"] == pytest.approx(600.0)
