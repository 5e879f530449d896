"""The clocks declare the kind of time they keep, and the turntable driver picks its heartbeat by it.

The hardware bench's RealTimeClock is wall time: the driver must hand the heartbeat to python-can's
``send_periodic`` (it once polled it, because that clock is not a MonotonicClock). The virtual
bench's LockstepClock is simulated time: the heartbeat goes out from the driver's own polls.
"""
from __future__ import annotations

import time
import uuid

import can
import pytest

from bench.rig import clock as clock_module
from bench.rig.clock import LockstepClock
from bench.rig.hardware import RealTimeClock
from drivers.interfaces import MonotonicClock
from drivers.turntable_920e.driver import Turntable920E


def _heartbeat_id() -> int:
    from drivers.turntable_920e.codec import load_dbc

    return load_dbc().get_message_by_name("TT_Heartbeat").frame_id


def _heartbeats(bus: can.BusABC, want: int, wait_s: float) -> list[can.Message]:
    """Heartbeat frames seen on ``bus`` within ``wait_s`` (stops early once ``want`` came)."""
    beats, deadline, hb_id = [], time.monotonic() + wait_s, _heartbeat_id()
    while len(beats) < want and (remaining := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(0.05, remaining))
        if msg is not None and msg.arbitration_id == hb_id:
            beats.append(msg)
    return beats


@pytest.fixture
def channel():
    name = f"tt-clock-{uuid.uuid4().hex}"
    other_end = can.Bus(interface="virtual", channel=name)
    yield name, other_end
    other_end.shutdown()


def test_every_clock_says_what_kind_of_time_it_keeps():
    assert getattr(clock_module, "RealTimeClock", None) is RealTimeClock  # moved there, importable here
    assert RealTimeClock().realtime is True
    assert MonotonicClock().realtime is True
    assert LockstepClock(lambda t: None).realtime is False


def test_lockstep_clock_counts_the_world_steps_it_took():
    stepped = []
    clock = LockstepClock(stepped.append, tick_s=0.1)
    clock.sleep(0.25)  # on the grid, the last step ends at the target
    clock.sleep(0.05)  # within one tick: one step, not cut at the grid
    assert stepped == pytest.approx([0.1, 0.2, 0.25, 0.3])
    assert clock.steps == len(stepped) == 4 and clock.now() == pytest.approx(0.3)


def test_hardware_bench_clock_heartbeat_is_send_periodic(channel):
    name, other_end = channel
    driver = Turntable920E(interface="virtual", channel=name, clock=RealTimeClock())
    try:
        assert driver.heartbeat_mode == "periodic"
        assert len(driver.bus._periodic_tasks) == 1  # python-can's task list on the bus
        # nobody polls: the periodic task alone talks, 10 Hz with a rolling counter
        beats = _heartbeats(other_end, want=4, wait_s=2.0)
        assert len(beats) == 4
        counters = [driver._msg_heartbeat.decode(m.data)["Counter"] for m in beats]
        assert counters == list(range(counters[0], counters[0] + 4))
    finally:
        driver.close()
    assert not _heartbeats(other_end, want=1, wait_s=0.3)  # close stopped it


def test_lockstep_clock_heartbeat_is_polled(channel):
    name, other_end = channel
    clock = LockstepClock(lambda t: None, tick_s=0.05)
    driver = Turntable920E(interface="virtual", channel=name, clock=clock)
    try:
        assert driver.heartbeat_mode == "poll"
        assert driver.bus._periodic_tasks == []
        clock.sleep(1.0)  # simulated time passes without a poll: no heartbeat
        assert not _heartbeats(other_end, want=1, wait_s=0.3)
        for _ in range(5):  # 0.5 s of polls at 10 Hz
            driver.poll()
            clock.sleep(0.1)
        assert len(_heartbeats(other_end, want=5, wait_s=1.0)) == 5
    finally:
        driver.close()


@pytest.mark.parametrize("clock_kind, heartbeat", [("realtime", "poll"), ("lockstep", "periodic"), ("realtime", "off")])
def test_an_explicit_heartbeat_overrides_the_clock(channel, clock_kind, heartbeat):
    name, _ = channel
    clock = RealTimeClock() if clock_kind == "realtime" else LockstepClock(lambda t: None)
    driver = Turntable920E(interface="virtual", channel=name, clock=clock, heartbeat=heartbeat)
    try:
        assert driver.heartbeat_mode == heartbeat
        assert len(driver.bus._periodic_tasks) == (heartbeat == "periodic")
    finally:
        driver.close()
