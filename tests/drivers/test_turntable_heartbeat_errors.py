"""A failing frame callback (the log on a full disk) never costs a heartbeat on a lockstep bus.

The lockstep bus's periodic task calls the driver for each beat from inside the world's take of
the due beats; an error raised there would leave the take with the beats already sent (the table
never hears them, and its watchdog stops it after 0.5 s without one). The driver keeps the error
and raises it, unchanged, from its next poll; every beat still goes out and is heard by the
other callbacks.
"""
from __future__ import annotations

import pytest

from drivers.turntable_920e.codec import load_dbc
from drivers.turntable_920e.driver import Turntable920E
from sim_backends.world import lockstep_can_pair

HEARTBEAT_ID = load_dbc().get_message_by_name("TT_Heartbeat").frame_id


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


class _FailingLog:
    """A frame callback whose ``fail_at``-th call raises, like the runner's guarded log write."""

    def __init__(self, fail_at: int) -> None:
        self.calls, self.fail_at, self.rows = 0, fail_at, []

    def __call__(self, frame, time_s: float, sent: bool) -> None:
        self.calls += 1
        if self.calls == self.fail_at:
            raise OSError(28, "No space left on device")
        self.rows.append((bytes(frame.data), round(time_s, 9), sent))


def _bench(fail_at: int):
    clock = _Clock()
    controller, table = lockstep_can_pair(clock=clock)
    driver = Turntable920E(controller, clock=clock, heartbeat="periodic")
    log, other = _FailingLog(fail_at), []
    driver.on_frame += [log, lambda frame, t, sent: other.append(bytes(frame.data))]
    return clock, controller, table, driver, log, other


@pytest.mark.parametrize("fail_at", [0, 3])  # 0: never fails (the reference)
def test_every_beat_goes_out_and_the_error_comes_from_the_next_poll(fail_at):
    clock, controller, table, driver, log, other = _bench(fail_at)
    try:
        clock.t = 1.0  # a world stepped 1 s at once: ten beats due in one take (at 0, 0.1, ... 0.9 s)
        taken = table.take_scheduled(1.0)  # does not raise: the beats are the world's
        beats = [(t, m) for t, m in taken if m.arbitration_id == HEARTBEAT_ID]
        assert len(beats) == 10
        assert [m.data[0] for _, m in beats] == list(range(10))  # the rolling counter, none skipped
        assert [t for t, _ in beats] == pytest.approx([0.1 * k for k in range(10)])
        assert driver.counters.heartbeats_sent == 10
        assert other == [bytes(m.data) for _, m in beats]  # the other callbacks heard every beat
        # the failing callback: every beat but the one it failed on
        assert [row[0] for row in log.rows] == [bytes(m.data) for k, (_, m) in enumerate(beats) if k + 1 != fail_at]
        if fail_at:
            with pytest.raises(OSError, match="No space left on device"):
                driver.poll()
        assert driver.poll() == []  # raised once, then the driver goes on
        clock.t = 1.2
        assert [m.data[0] for t, m in table.take_scheduled(1.2) if m.arbitration_id == HEARTBEAT_ID] == [10, 11]
    finally:
        driver.close()
        controller.shutdown()
        table.shutdown()
