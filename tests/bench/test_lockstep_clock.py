"""The lockstep clock's event stepping and ``as_of``, against their definitions.

Event stepping takes, of the tick grid k * tick_s, exactly the points some ``step_at`` callable
wants, plus every sleep's end (``LockstepClock`` docstring); ``as_of(t)`` makes ``now()`` read
``t`` inside and the clock's own time after, also when the work inside raises."""
from __future__ import annotations

import math

import pytest

from bench.rig.clock import LockstepClock


def _reference_steps(start: float, target: float, tick: float, wanted) -> list[float]:
    """The definition: the grid points in (start, target - tick] that any callable wants, then the
    target itself (the last step ends there)."""
    steps = []
    t = start
    while True:
        if target - t <= tick + 1e-12:
            return steps + [target]
        t = (math.floor(t / tick + 1e-9) + 1) * tick
        if any(w(t) for w in wanted):
            steps.append(t)


@pytest.mark.parametrize("wanted", [
    [],  # nobody: one step, at the sleep's end
    [lambda t: round(t * 10) % 7 == 0],  # one asker (the virtual bench's own)
    [lambda t: round(t * 10) % 7 == 0, lambda t: round(t * 10) % 11 == 0],  # and a second (a status line)
])
def test_event_steps_are_the_grid_points_asked_for(wanted):
    taken: list[float] = []
    clock = LockstepClock(taken.append, tick_s=0.1, step="event")
    clock.step_at.extend(wanted)
    expected = []
    for seconds in (0.05, 3.0, 0.25, 12.34, 0.1):
        expected += _reference_steps(clock.now(), clock.now() + seconds, 0.1, wanted)
        clock.sleep(seconds)
    assert taken == expected
    assert clock.steps == len(expected)
    # nobody asking: one step a sleep; else the cases do ask for steps between the sleeps' ends
    assert len(expected) == 5 if not wanted else len(expected) > 15


def test_as_of_reads_the_earlier_time_inside_and_restores_it():
    clock = LockstepClock(lambda t: None, tick_s=0.1, step="event")
    clock.sleep(5.0)
    with clock.as_of(2.0):
        assert clock.now() == 2.0
        with clock.as_of(3.5):  # nested: the inner one's end gives the outer one's time back
            assert clock.now() == 3.5
        assert clock.now() == 2.0
    assert clock.now() == 5.0
    with pytest.raises(RuntimeError):
        with clock.as_of(1.0):
            raise RuntimeError("work inside failed")
    assert clock.now() == 5.0
