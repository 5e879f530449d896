"""Event stepping of the virtual bench against tick stepping (the reference), in the same code.

Event stepping merges the tick grid's steps at which nothing a caller sees happens; the
heartbeat then goes out as the lockstep bus's periodic task on the simulated clock. What
must not change, and is compared here run against run (never against stored numbers, so
a new noise generator does not matter): the navigation (np.array_equal), the summary
numbers, every frame the table sends and every command it receives (bytes and times), the
log's channels and messages per channel. What changes, and is bounded: the heartbeat goes
out at its due time k x 0.1 s instead of at the first poll at or after it (tick stepping
polls at every step, steps are at most one tick apart, so a polled beat is at most one
tick late; the table's watchdog allows 0.5 s).
"""
from __future__ import annotations

import collections
import math

import can
import numpy as np
import pytest

from bench.log import RunLogWriter
from bench.log.reader import RunLogReader
from bench.rig.faults import parse_faults
from bench.rig.virtual import VirtualBench
from bench.run.runner import log_bench
from bench.run.scheme_executor import run_scheme
from nav.imu_spec import load_imu_spec
from nav.loop import NavLoopConfig
from sim_backends.motion import RotationScheme
from sim_backends.world import LockstepCanBus, lockstep_can_pair
from drivers.turntable_920e.codec import fast_codec
from table_frames import record_received, record_sent

LAT, LON = math.radians(45.7), math.radians(126.6)
TICK_S = 0.1
HEARTBEAT_ID = fast_codec("TT_Heartbeat").frame_id


def _solution_rows(solutions) -> np.ndarray:
    return np.array([(s.time_s, s.lat_rad, s.lon_rad, s.height_m, *s.vel_enu_mps, s.roll_rad, s.pitch_rad,
                      s.heading_rad, s.position_error_north_m, s.position_error_east_m, int(s.status),
                      s.table_angle_rad) for s in solutions], dtype=float)


def _leg(step: str, log_path, duration_s: float = 90.0, faults: str | None = None):
    """A short leg as ``bench run`` wires it (log included), recording the table's side of the wire."""
    from sim_backends.world import WorldConfig

    world_cfg = WorldConfig(load_imu_spec("harbin-fog"), lat_rad=LAT, lon_rad=LON, seed=5)
    nav_cfg = NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=40.0, coarse_align_s=10.0)
    bench = VirtualBench(world_cfg, nav_cfg, step=step, faults=parse_faults(faults) if faults else None)
    emulator = bench.world.turntable
    sent, received, step_times = record_sent(emulator), record_received(emulator), []
    bench.clock.on_tick.append(step_times.append)
    writer = RunLogWriter(log_path, metadata={"test": "event stepping"})
    log_bench(bench, writer)
    try:
        executor = run_scheme(bench, RotationScheme("eight-sequence", math.radians(20), math.radians(5.6), dwell_s=10.0),
                              duration_s)
        writer.close()
        c = bench.counters()
        return dict(solutions=_solution_rows(bench.solutions), sent=sent, received=received, steps=bench.clock.steps,
                    step_times=step_times, counters=c, moves=executor.moves_done,
                    events=[(e.kind, round(e.time_s, 6)) for e in executor.events],
                    recoveries=executor.recoveries, samples=bench.nav.stats.samples, end_s=bench.clock.now(),
                    emulator=emulator.counters)
    finally:
        bench.close()


@pytest.fixture(scope="module")
def legs(tmp_path_factory):
    d = tmp_path_factory.mktemp("event-stepping")
    return {step: dict(_leg(step, d / f"{step}.mcap"), log=d / f"{step}.mcap") for step in ("tick", "event")}


def test_navigation_and_summary_identical(legs):
    tick, event = legs["tick"], legs["event"]
    assert len(tick["solutions"]) > 100
    assert np.array_equal(tick["solutions"], event["solutions"], equal_nan=True)
    assert tick["end_s"] == event["end_s"] and tick["samples"] == event["samples"]
    assert tick["moves"] == event["moves"] >= 4 and tick["events"] == event["events"]
    assert tick["counters"].imu == event["counters"].imu and tick["counters"].gps == event["counters"].gps
    table_tick = {k: v for k, v in tick["counters"].table.items() if k != "heartbeats_sent"}
    table_event = {k: v for k, v in event["counters"].table.items() if k != "heartbeats_sent"}
    assert table_tick == table_event


def test_event_stepping_takes_fewer_steps(legs):
    # the executor sleeps in 0.25 s pieces during a dwell: tick stepping cuts each in 3, event stepping
    # takes its end and the 1 s sensor batches only
    assert legs["event"]["steps"] < 0.5 * legs["tick"]["steps"]


def test_table_sends_the_same_frames_and_hears_the_same_commands(legs):
    tick, event = legs["tick"], legs["event"]
    assert [f[:2] for f in tick["sent"]] == [f[:2] for f in event["sent"]]  # every status and state frame
    assert len(tick["sent"]) >= 100 * (tick["end_s"] - 1.0)  # 100 Hz status frames at least (blocks included)
    commands = {step: [r for r in legs[step]["received"] if r[0] != HEARTBEAT_ID] for step in legs}
    assert commands["tick"] == commands["event"] and len(commands["tick"]) >= 6  # bytes and times


def test_heartbeat_on_time_and_at_most_a_tick_late_when_polled(legs):
    period = 0.1
    beats = {step: [r for r in legs[step]["received"] if r[0] == HEARTBEAT_ID] for step in legs}
    for step, rows in beats.items():
        counters = [data[0] for _, data, _ in rows]
        assert counters == [k & 0xFF for k in range(len(rows))], step  # the rolling counter, none lost
    event_times = np.array([t for *_, t in beats["event"]])
    # as the lockstep periodic task sends it: beat k handled at its due time k x period
    assert np.array_equal(event_times, np.arange(len(event_times)) * period)
    tick_times = np.array([t for *_, t in beats["tick"]])
    gaps = np.diff(tick_times)
    assert gaps.max() < period + TICK_S + 1e-9 and gaps.min() > 0  # polled: at most one tick late
    n = min(len(tick_times), len(event_times))
    lag = tick_times[:n] - event_times[:n]
    assert lag.min() >= -1e-9
    assert abs(len(tick_times) - len(event_times)) <= 1 + legs["tick"]["end_s"] / 30.0


def _log_rows(path) -> collections.Counter:
    """Rows per channel (raw CAN: per frame id and direction). Not messages: the writer's flusher
    ends a batch on the wall clock (a crash loses at most a second), so how many messages hold
    the rows depends on the host's speed, in either stepping."""
    rows = collections.Counter()
    reader = RunLogReader(path)
    for m in reader.messages():
        msg = m.message
        if m.topic == "/raw/can":
            for frame_id, flags in zip(msg.id, msg.flags):
                rows[(m.topic, frame_id, flags)] += 1
            continue
        repeated = [f.name for f in msg.DESCRIPTOR.fields if f.is_repeated]
        rows[m.topic] += max((len(getattr(msg, name)) for name in repeated), default=1)
    return rows


def test_log_channels_and_rows_match(legs):
    rows = {step: _log_rows(legs[step]["log"]) for step in legs}
    heartbeats = {step: sum(n for key, n in rows[step].items() if isinstance(key, tuple) and key[1] == HEARTBEAT_ID)
                  for step in rows}
    for step in rows:
        for key in [k for k in rows[step] if isinstance(k, tuple) and k[1] == HEARTBEAT_ID]:
            del rows[step][key]
    assert rows["tick"] == rows["event"]
    assert len({k if isinstance(k, str) else k[0] for k in rows["tick"]}) >= 5  # raw CAN, IMU, status, GPS, nav ...
    assert heartbeats["event"] == len([r for r in legs["event"]["received"] if r[0] == HEARTBEAT_ID])
    assert abs(heartbeats["tick"] - heartbeats["event"]) <= 1 + legs["tick"]["end_s"] / 30.0


def test_fault_window_steps_every_tick(tmp_path):
    """A table fault opens a window of tick stepping: the driver and executor react at the tick's
    cadence, as they did, and the leg's record is the same as with tick stepping."""
    spec = "turntable.bus_off=[[55.0,1.0]]"
    event = _leg("event", tmp_path / "e.mcap", duration_s=60.0, faults=spec)
    tick = _leg("tick", tmp_path / "t.mcap", duration_s=60.0, faults=spec)
    times = np.array(event["step_times"])
    window = times[(times >= 55.0) & (times <= 55.0 + VirtualBench.FAULT_WINDOW_S)]
    assert len(window) > 0 and np.diff(window).max() <= TICK_S + 1e-9
    assert np.diff(times[times < 50.0]).max() > 0.2  # merged before the fault
    assert event["recoveries"] == tick["recoveries"] >= 1
    assert [k for k, _ in event["events"]] == [k for k, _ in tick["events"]]
    assert event["emulator"].rx_dropped == tick["emulator"].rx_dropped > 0


def test_lockstep_periodic_task_runs_on_the_clock():
    class Clock:
        t = 0.0

        def now(self):
            return self.t

    clock = Clock()
    controller, table = lockstep_can_pair(clock=clock)
    frames = [can.Message(arbitration_id=HEARTBEAT_ID, is_extended_id=False, data=[i]) for i in range(3)]
    clock.t = 0.05
    task = controller.send_periodic(frames, 0.1)
    seen = []
    task.on_send = lambda msg, t: seen.append((msg.data[0], t))
    clock.t = 0.25
    assert [(m.data[0], t) for t, m in table.take_scheduled(0.25)] == [(0, 0.05), (1, 0.05 + 0.1)]
    assert table.take_scheduled(0.25) == []  # taken once
    # a world stepped past the sender's clock (a frozen controller) gets what is due by that clock only
    assert [(m.data[0], t) for t, m in table.take_scheduled(5.0)] == [(2, 0.05 + 2 * 0.1)]
    clock.t = 0.05 + 3 * 0.1  # a frame sent now comes after the periodic frames due by now, now included
    controller.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=[9] * 8))
    assert [table.recv().data[0] for _ in range(2)] == [0, 9]
    assert seen == [(k % 3, 0.05 + k * 0.1) for k in range(4)]
    task.stop()
    assert table.take_scheduled(10.0) == [] and table.recv() is None
    controller.shutdown()
    table.shutdown()
    # without a clock: python-can's own (wall-clock thread) task
    plain = LockstepCanBus()
    wall_task = plain.send_periodic(frames, 0.1)
    assert not getattr(wall_task, "lockstep", False)
    wall_task.stop()
    plain.shutdown()
