"""Initial alignment: analytic coarse alignment and the zero-velocity Kalman filter.

Gyrocompassing accuracy bound (Titterton & Weston §10.2.2): an east gyro error
eps gives a heading error eps / (Omega cos L); for the experiment's FOG
(0.003 °/h, paper Table 8) at 45.7° N that is ~0.016° before rotation averages
it down — the 0.05° requirement of issue 4 leaves room for noise.
"""
import json
import math

import numpy as np
import pytest

from nav import earth
from nav.alignment import coarse_alignment
from nav.rotation import body_to_nav_dcm, euler_from_body_to_nav
from nav.imu_spec import load_imu_spec
from sim_backends.motion import RotationScheme
from sim_backends.fast_path import SimulationConfig, simulate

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


def test_cli_reports_the_alignment(bench_cli):
    # the verb's main in this process (tests/conftest.py); test_cli_simulate.py runs it as a process
    proc = bench_cli("simulate", "--imu", "harbin-fog", "--rate", "7", "--accel", "0.7", "--duration", "60s", "--align",
                     "--heading", "45", "--json")
    assert proc.returncode == 0, proc.stderr
    a = json.loads(proc.stdout)["alignment"]
    assert abs(a["heading_deg"] - 45.0) < 0.05
    assert abs(a["heading_error_deg"]) < 0.05
    assert a["duration_s"] == pytest.approx(600.0)


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def test_compiled_kalman_step_is_the_textbook_filter():
    """One propagate + zero-velocity update against the matrix equations written out with numpy:
    Phi = I + F T + (F T)^2 / 2, P = Phi P Phi^T + Q; K = P H^T (H P H^T + R)^-1, Joseph form
    (Groves §3.2.2, eq. 3.58), with F of the error model in nav.alignment's docstring."""
    from nav import strapdown
    from nav.alignment import FineAlignment, FineAlignmentConfig
    from nav.rotation import dcm_to_quat, quat_mul, quat_to_dcm, rotvec_quat

    rng = np.random.default_rng(7)
    cfg = FineAlignmentConfig()
    kf = FineAlignment(cfg)
    A = rng.normal(size=(10, 10)) * 1e-3
    kf.P = A @ A.T + np.diag(np.full(10, 1e-6))
    kf.x = rng.normal(size=10) * 1e-4
    state = strapdown.new_state(dcm_to_quat(body_to_nav_dcm(0.01, -0.02, 1.1)), (0.0, 0.0, 0.0), LAT, 0.3, 0.0)
    state[strapdown.V0], state[strapdown.V0 + 1] = 0.003, -0.002
    f_n = np.array([1e-3, -2e-3, 9.8])
    T = 0.1
    x, P, st = kf.x.copy(), kf.P.copy(), state.copy()

    C = quat_to_dcm(st[strapdown.Q0 : strapdown.Q0 + 4])
    w_ie = earth.OMEGA_IE * np.array([0.0, math.cos(LAT), math.sin(LAT)])
    F = np.zeros((10, 10))
    F[0:3, 0:3] = -_skew(w_ie)
    F[0:3, 5:8] = -C
    F[3:5, 0:3] = _skew(f_n)[0:2, :]
    F[3:5, 8:10] = C[0:2, 0:2]
    F[3:5, 3:5] = -_skew(2.0 * w_ie)[0:2, 0:2]
    Phi = np.eye(10) + F * T + 0.5 * (F @ F) * T**2
    Q = np.diag([cfg.arw_radpsqrts**2 * T] * 3 + [cfg.vrw_mpspsqrts**2 * T] * 2 + [0.0] * 5)
    x, P = Phi @ x, Phi @ P @ Phi.T + Q
    H = np.zeros((2, 10))
    H[0, 3] = H[1, 4] = 1.0
    R = np.eye(2) * cfg.velocity_sigma_mps**2
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    x = x + K @ (st[strapdown.V0 : strapdown.V0 + 2] - x[3:5])
    P = (np.eye(10) - K @ H) @ P @ (np.eye(10) - K @ H).T + K @ R @ K.T
    q_fed_back = quat_mul(np.array(rotvec_quat(*x[0:3])), st[strapdown.Q0 : strapdown.Q0 + 4])
    v_fed_back = st[strapdown.V0 : strapdown.V0 + 2] - x[3:5]

    kf.propagate(state, f_n, T)
    kf.update_zero_velocity(state)
    assert np.allclose(kf.P, P, rtol=1e-12, atol=1e-20)
    assert np.allclose(kf.x[5:], x[5:], rtol=1e-12, atol=1e-20)  # bias estimates stay in the filter
    assert not np.any(kf.x[0:5])  # attitude and velocity errors were fed back and reset
    assert np.allclose(state[strapdown.Q0 : strapdown.Q0 + 4], q_fed_back, rtol=0, atol=1e-15)
    assert np.allclose(state[strapdown.V0 : strapdown.V0 + 2], v_fed_back, rtol=0, atol=1e-15)
    assert kf.elapsed_s == T
