"""Rotation schemes of the paper's Fig. 8 and the trapezoidal rate profile."""
import math

import numpy as np
import pytest

from sim_backends.motion import RotationScheme, angle_rate_at, move_duration_s, move_pieces

DEG = math.pi / 180


def dwell_positions_deg(scheme: RotationScheme) -> list[float]:
    """Table angle in the middle of every dwell of one cycle, in degrees."""
    pieces, _ = scheme.cycle()
    dwells = [p for p in pieces if p[2] == 0.0 and p[3] == 0.0]
    mids = np.array([p[0] + scheme.dwell_s / 2 for p in dwells])
    angle, rate = angle_rate_at(pieces, mids)
    assert np.all(rate == 0.0)
    return [round(math.degrees(a) % 360.0, 9) for a in angle]


def test_eight_sequence_visits_four_orthogonal_positions_twice():
    scheme = RotationScheme("eight-sequence", 10 * DEG, 5 * DEG, 45.0)
    # moves +180, +90, -180, -90, -180, -90, +180, +90 from 0
    assert dwell_positions_deg(scheme) == [0.0, 180.0, 270.0, 90.0, 0.0, 180.0, 90.0, 270.0]


def test_back_and_forth_sequence():
    scheme = RotationScheme("back-and-forth", 10 * DEG, math.inf, 45.0)
    assert dwell_positions_deg(scheme) == [0.0, 90.0, 180.0, 270.0, 180.0, 90.0]


def test_cycle_period_is_dwells_plus_trapezoid_moves():
    rate, accel, dwell = 7 * DEG, 0.7 * DEG, 45.0
    scheme = RotationScheme("eight-sequence", rate, accel, dwell)
    _, period = scheme.cycle()
    # trapezoid: |d|/w + w/a per move (Fig. 8 moves: four of 180°, four of 90°)
    expected = 8 * dwell + 4 * (math.pi / rate + rate / accel) + 4 * (math.pi / 2 / rate + rate / accel)
    assert period == pytest.approx(expected, rel=1e-12)


def test_triangular_profile_when_the_move_is_short():
    # 90° at 20°/s with 0.1°/s^2 never reaches 20°/s: t = 2 sqrt(d / a)
    assert move_duration_s(math.pi / 2, 20 * DEG, 0.1 * DEG) == pytest.approx(2 * math.sqrt(90 / 0.1))
    scheme = RotationScheme("back-and-forth", 20 * DEG, 0.1 * DEG, 45.0)
    pieces, period = scheme.cycle()
    t = np.linspace(0, period, 20001)
    _, rate = angle_rate_at(pieces, t)
    peak = math.sqrt(90 * 0.1) * DEG  # sqrt(d a), below the 20°/s demand
    assert peak * (1 - 1e-3) < np.max(np.abs(rate)) <= peak * (1 + 1e-12)


@pytest.mark.parametrize("delta_deg, rate_dps, accel_dps2", [
    (90.0, 20.0, 5.6), (-180.0, 10.0, 0.7), (90.0, 20.0, 0.1), (-0.3, 20.0, 5.6), (1e-9, 1.0, 1.0), (270.0, 7.0, math.inf),
])
def test_the_trapezoid_ends_at_rest_on_its_target_when_its_duration_says(delta_deg, rate_dps, accel_dps2):
    """One rest-to-rest move for the schemes, the ship's turns and the table emulator: its pieces join
    up (angle and rate continuous but for an instantaneous rate step), it ends at rest exactly on the
    target, when move_duration_s says, and without the rest piece it is the same move."""
    t0, angle0, delta = 12.5, 0.4, delta_deg * DEG
    rate, accel = rate_dps * DEG, accel_dps2 * DEG
    pieces = move_pieces(t0, angle0, delta, rate, accel, rest_piece=True)
    assert pieces[:-1] == move_pieces(t0, angle0, delta, rate, accel)
    assert pieces[-1][1:] == (angle0 + delta, 0.0, 0.0)
    assert pieces[-1][0] - t0 == pytest.approx(move_duration_s(delta, rate, accel), rel=1e-12)
    for (ta, a, w, acc), (tb, b, wb, _) in zip(pieces, pieces[1:]):
        tau = tb - ta
        assert a + w * tau + 0.5 * acc * tau * tau == pytest.approx(b, abs=1e-12)
        if not math.isinf(accel):
            assert w + acc * tau == pytest.approx(wb, abs=1e-12)
    assert max(abs(p[2]) for p in pieces) <= rate
    assert move_pieces(t0, angle0, 0.0, rate, accel) == []
    assert move_pieces(t0, angle0, 0.0, rate, accel, rest_piece=True) == [(t0, angle0, 0.0, 0.0)]


def test_angle_and_rate_are_continuous_and_limited():
    rate, accel = 21.6 * DEG, 5.6 * DEG
    scheme = RotationScheme("eight-sequence", rate, accel, 45.0)
    seg = scheme.segments(1000.0, 5000.0)
    t = np.arange(1000.0, 5000.0, 0.001)
    angle, r = angle_rate_at(seg, t)
    unwrapped = np.unwrap(angle)
    assert np.max(np.abs(np.diff(unwrapped))) <= rate * 0.001 * (1 + 1e-9)
    assert np.max(np.abs(r)) <= rate * (1 + 1e-12)
    assert np.max(np.abs(np.diff(r))) <= accel * 0.001 * (1 + 1e-9)


def test_segments_are_periodic_over_many_cycles():
    scheme = RotationScheme("eight-sequence", 64.8 * DEG, math.inf, 45.0)
    _, period = scheme.cycle()
    t = np.array([12.3, 100.0, 200.0])
    a0, _ = angle_rate_at(scheme.segments(0, 300), t)
    a1, _ = angle_rate_at(scheme.segments(680 * period, 680 * period + 300), t + 680 * period)
    assert np.allclose(a0, a1, atol=1e-9)


def test_continuous_rotation_keeps_its_rate():
    scheme = RotationScheme("continuous", 10 * DEG, 1 * DEG, 45.0)
    seg = scheme.segments(3600.0, 3700.0)
    angle, rate = angle_rate_at(seg, np.array([3600.0, 3650.0]))
    assert np.allclose(rate, 10 * DEG)
    # spin-up lasts 10 s and covers 50°: angle(t) = 50° + 10°/s (t - 10 s)
    assert math.degrees(angle[1]) == pytest.approx((50 + 10 * 3640) % 360, abs=1e-6)


def test_invalid_schemes_name_the_field():
    with pytest.raises(ValueError, match="scheme"):
        RotationScheme("spiral", 1.0)
    with pytest.raises(ValueError, match="rate"):
        RotationScheme("eight-sequence", 0.0)
    with pytest.raises(ValueError, match="dwell"):
        RotationScheme("eight-sequence", 1.0, math.inf, 0.0)
