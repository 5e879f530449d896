"""The table path's bulk forms (#18) against the per-frame forms they stand for, in the same code.

* the lockstep leg whose scheme executor checks a quiet dwell every 5 s instead of every 0.25 s
  (``SchemeExecutor.quiet_sleep_end``) against the same leg checked every 0.25 s: the same
  navigation (np.array_equal), events, table frames and commands (bytes and times), the same
  log but for the time the driver read each received frame, which moves later by less than
  one sensor batch (derived below);
* the emulator's step as one ``CanFrameBlock`` against the same emulator sending frame by frame;
* the driver's one-call decode of a block into ``TableStatusColumns`` against the same frames
  one by one (odd frames included), and the log's writes of both.
"""
from __future__ import annotations

import math
import random

import can
import numpy as np
import pytest

from bench.log import RunLogWriter
from bench.log.reader import RunLogReader
from bench.rig.faults import parse_faults
from bench.rig.virtual import VirtualBench
from bench.run.runner import log_bench
from bench.run.scheme_executor import SLEEP_PIECE_S, run_scheme
from drivers.interfaces import CanFrameBlock, TableFault, TableMode, TableStatus, TableStatusColumns
from drivers.turntable_920e.codec import fast_codec
from drivers.turntable_920e.driver import Turntable920E
from nav.imu_spec import load_imu_spec
from nav.loop import NavLoopConfig
from sim_backends.motion import RotationScheme
from sim_backends.turntable_emulator import TurntableEmulator
from sim_backends.world import WorldConfig, lockstep_can_pair
from table_frames import record_received, record_sent, record_syncs

LAT, LON = math.radians(45.7), math.radians(126.6)
STATUS, STATE = fast_codec("TT_Status"), fast_codec("TT_State")
HEARTBEAT, COMMAND = fast_codec("TT_Heartbeat"), fast_codec("TT_Command")
FAULT_AT_S = 45.0  # inside the leg's third dwell: quiet pieces before it, 0.25 s pieces in its window


def _leg(quiet: bool, log_path, dwell_s: float = 10.0, faults: str = f"turntable.bus_off=[[{FAULT_AT_S},1.0]]"):
    world_cfg = WorldConfig(load_imu_spec("harbin-fog"), lat_rad=LAT, lon_rad=LON, seed=7)
    nav_cfg = NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=30.0, coarse_align_s=10.0)
    bench = VirtualBench(world_cfg, nav_cfg, faults=parse_faults(faults) if faults else None)
    emulator = bench.world.turntable
    sent, received = record_sent(emulator), record_received(emulator)
    step_times, syncs = [], record_syncs(bench)  # where the sensors are caught up
    bench.clock.on_tick.append(step_times.append)
    writer = RunLogWriter(log_path, metadata={"test": "table blocks"})
    log_bench(bench, writer)
    try:
        options = {} if quiet else {"quiet_sleep_end": None}
        executor = run_scheme(bench, RotationScheme("eight-sequence", math.radians(20), math.radians(5.6),
                                                    dwell_s=dwell_s), 60.0, **options)
        writer.close()
        solutions = np.array([(s.time_s, s.lat_rad, s.lon_rad, s.height_m, *s.vel_enu_mps, s.roll_rad, s.pitch_rad,
                               s.heading_rad, s.table_angle_rad) for s in bench.solutions])
        return dict(solutions=solutions, sent=[frame[:2] for frame in sent], received=received, steps=np.array(step_times), syncs=syncs,
                    events=[(e.kind, e.time_s, e.message) for e in executor.events], moves=executor.moves_done,
                    recoveries=executor.recoveries, counters=bench.counters(), end_s=bench.clock.now(),
                    batch_s=bench.sensor_batch_s)
    finally:
        bench.close()


@pytest.fixture(scope="module")
def legs(tmp_path_factory):
    d = tmp_path_factory.mktemp("table-blocks")
    return {quiet: dict(_leg(quiet, d / f"{quiet}.mcap"), log=d / f"{quiet}.mcap") for quiet in (True, False)}


def test_quiet_pieces_change_nothing_the_leg_sees(legs):
    quiet, pieces = legs[True], legs[False]
    assert len(quiet["solutions"]) > 100
    assert np.array_equal(quiet["solutions"], pieces["solutions"], equal_nan=True)
    assert quiet["events"] == pieces["events"] and quiet["recoveries"] == pieces["recoveries"] >= 1  # the bus-off
    assert quiet["moves"] == pieces["moves"] >= 3 and quiet["end_s"] == pieces["end_s"]
    assert quiet["counters"] == pieces["counters"]
    assert quiet["sent"] == pieces["sent"] and len(quiet["sent"]) >= 100 * 60  # 100 Hz statuses and more
    assert quiet["received"] == pieces["received"]  # commands and heartbeats, bytes and times
    assert quiet["syncs"] == pieces["syncs"]  # the sensors caught up at the same times
    # before the fault (its window steps every tick in both): the dwells' 0.25 s checks are left out
    before = {leg: np.count_nonzero(legs[leg]["steps"] < FAULT_AT_S) for leg in legs}
    assert before[True] < 0.5 * before[False]


def test_a_short_last_piece_across_a_sensor_batch_stays_a_sleep_of_its_own(tmp_path):
    """With 2.07 s dwells a dwell's last piece (0.07 s, within one tick: one clock step) crosses a
    sensor batch's time, so the sensors are caught up at its end, not at the batch's time: the
    long sleeps must keep that piece a sleep of its own, and every other catch-up where it was."""
    quiet, pieces = (_leg(q, tmp_path / f"{q}.mcap", dwell_s=2.07, faults=None) for q in (True, False))
    inner = np.array(pieces["syncs"][1:-1])  # not the first (homing) and the last (the leg's end)
    assert np.any(np.abs(inner - np.round(inner)) > 1e-6)  # a catch-up at a piece's end, off the batch grid
    assert quiet["syncs"] == pieces["syncs"]
    assert np.array_equal(quiet["solutions"], pieces["solutions"], equal_nan=True)
    assert quiet["events"] == pieces["events"] and quiet["sent"] == pieces["sent"]
    assert len(quiet["steps"]) < 0.5 * len(pieces["steps"])


def _rows(path):
    reader = RunLogReader(path)
    out = {}
    for m in reader.messages():
        if m.topic == "/raw/can":  # the rows, each with its direction and the time the driver read it
            rows = out.setdefault(m.topic, [])
            data, offset = bytes(m.message.data), 0
            for t, frame_id, flags, n in zip(m.message.time_s, m.message.id, m.message.flags, m.message.length_bytes):
                rows.append((t, frame_id, flags, data[offset:offset + n]))
                offset += n
        elif m.topic.startswith("/table") or m.topic.startswith("/nav") or m.topic.startswith("/imu"):
            fields = [f.name for f in m.message.DESCRIPTOR.fields if f.is_repeated]
            if len(fields) == len(m.message.DESCRIPTOR.fields):  # a batch of rows; NaN (a nav solution's unset
                # ship-heading error) as a value equal to itself
                columns = ([("nan" if v != v else v) for v in getattr(m.message, f)] for f in fields)
                out.setdefault(m.topic, []).extend(zip(*columns))
            else:
                out.setdefault(m.topic, []).append(m.message.SerializeToString())
    return out


def test_the_log_is_the_same_but_when_a_received_frame_was_read(legs):
    quiet, pieces = _rows(legs[True]["log"]), _rows(legs[False]["log"])
    assert set(quiet) == set(pieces) and {"/raw/can", "/table/status", "/table/state"} <= set(quiet)
    for topic in quiet:
        if topic != "/raw/can":
            assert quiet[topic] == pieces[topic], topic
    tx = [(r[0], r[1], r[3]) for r in quiet["/raw/can"] if r[2]]
    assert tx == [(r[0], r[1], r[3]) for r in pieces["/raw/can"] if r[2]]  # sent frames: at their own times
    rx_quiet = [r for r in quiet["/raw/can"] if not r[2]]
    rx_pieces = [r for r in pieces["/raw/can"] if not r[2]]
    assert [r[1:] for r in rx_quiet] == [r[1:] for r in rx_pieces] and len(rx_quiet) >= 100 * 60
    # A received frame is logged at the clock step that drains it. With 0.25 s pieces the first step
    # at or after the frame is taken; the quiet pieces leave out only steps that are neither a sensor
    # batch (every batch_s) nor a fault-window tick, so the drain is the same or a later step, before
    # the next batch: 0 <= delay < batch_s.
    delay = np.array([q[0] for q in rx_quiet]) - np.array([p[0] for p in rx_pieces])
    batch_s = legs[True]["batch_s"]
    assert delay.min() >= 0.0 and delay.max() < batch_s + 1e-9 and delay.max() > SLEEP_PIECE_S


def _frames(block_bus: bool, seed: int = 5) -> tuple[list, object]:
    """Every frame an emulator sends through moves, commands, heartbeats and a fault, stepped unevenly."""
    clock = _Clock(0.0)
    controller, table_bus = lockstep_can_pair(clock=clock)
    if not block_bus:
        table_bus.send_block = None  # a bus without the bulk send: frame by frame (and status runs)
    table = TurntableEmulator(table_bus, seed=seed)
    frames, t, counter, rnd = [], 0.0, 0, random.Random(3)
    beats = controller.send_periodic([can.Message(arbitration_id=HEARTBEAT.frame_id, is_extended_id=False,
                                                  data=HEARTBEAT.encode({"Counter": k})) for k in range(256)], 0.1)
    for i in range(2500):
        if i % 7 == 0 and i < 500:  # polled beats besides (a controller sending both)
            controller.send(can.Message(arbitration_id=HEARTBEAT.frame_id, is_extended_id=False,
                                        data=HEARTBEAT.encode({"Counter": i & 0xFF})))
        if i == 2200:
            beats.stop()  # the controller goes silent: the watchdog trips 0.5 s later
        if i % 400 == 50:
            counter = (counter + 1) & 0xF
            controller.send(can.Message(arbitration_id=COMMAND.frame_id, is_extended_id=False, data=COMMAND.encode(
                {"Mode": int(TableMode.RELATIVE), "FaultReset": 1, "Counter": counter, "RateDemand_dps": 20.0,
                 "PositionDemand_deg": 90.0, "AccelLimit_dps2": 5.6})))
        if i == 1500:
            table.inject_encoder_glitch(0.5, 0.05)  # outside a step: its state frame goes at once
        if i == 1800:
            table.delay_tx("TT_State", 0.3, 2)
        t += rnd.choice((0.001, 0.013, 0.02, 0.1, 0.137, 1.0))
        clock.t = t
        table.step(t)
        while (msg := controller.recv(timeout=0)) is not None:
            frames.append((msg.arbitration_id, bytes(msg.data)))
    controller.shutdown()
    table_bus.shutdown()
    return frames, table.counters


def test_emulator_blocks_hold_the_frames_it_sends_one_by_one():
    block, block_counters = _frames(True)
    single, single_counters = _frames(False)
    assert len(single) > 10_000 and {STATUS.frame_id, STATE.frame_id} <= {f for f, _ in single}
    assert block == single and block_counters == single_counters
    assert block_counters.heartbeats > 1000 and block_counters.commands_accepted >= 5
    states = [STATE.decode(data) for frame_id, data in single if frame_id == STATE.frame_id]
    assert any(s["Fault_Encoder"] for s in states) and states[-1]["Fault_Watchdog"] == 1


def _status_frame(angle_deg: float, rate_dps: float, stamp_ms: float) -> tuple[int, bytes]:
    return STATUS.frame_id, STATUS.encode({"Angle_deg": angle_deg, "Rate_dps": rate_dps, "TimeStamp_ms": stamp_ms})


def _state_frame(mode: TableMode, in_position: int, ack: int, stamp_ms: float, watchdog: int = 0) -> tuple[int, bytes]:
    values = {name: 0 for name in STATE.signal_names}
    values.update(Mode=int(mode), InPosition=in_position, AckCounter=ack, TimeStamp_ms=stamp_ms,
                  Fault_Watchdog=watchdog, HeartbeatAlive=1)
    return STATE.frame_id, STATE.encode(values)


def _odd_block() -> list[tuple[int, bytes]]:
    """Statuses across the time stamp's wrap, state changes (a fault raised and cleared) between
    them, a status whose raw angle is beyond 360°, a foreign controller frame and an unknown id."""
    rnd = random.Random(11)
    wrap_ms = STATUS.message.get_signal_by_name("TimeStamp_ms").scale * 2 ** 18  # 26.2 s
    frames = [_state_frame(TableMode.RATE, 0, 1, 0.0)]
    for k in range(300):
        stamp = (26_000.0 + 10.0 * k) % wrap_ms
        frames.append(_status_frame(rnd.uniform(0, 359.9), rnd.uniform(-20, 20), round(stamp, 1)))
        if k == 40:
            frames.append(_state_frame(TableMode.STOP, 0, 2, stamp, watchdog=1))
        if k == 41:
            frames.append((COMMAND.frame_id, bytes(8)))
        if k == 90:
            frames.append((STATUS.frame_id, (2 ** 22 - 1).to_bytes(8, "little")))  # angle raw at its maximum
        if k == 120:
            frames.append((0x7FF, bytes(8)))
        if k == 200:
            frames.append(_state_frame(TableMode.POSITION, 1, 3, stamp))
    # a block of state frames only (status() takes the newest state's fields)
    frames += [_state_frame(TableMode.STOP, 0, 4, 0.0), _state_frame(TableMode.RATE, 0, 5, 0.0, watchdog=1)]
    return frames


class _Clock:
    realtime = False

    def __init__(self, t: float = 26.0):
        self.t = t

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds


def _driver_reading(frames, as_block: bool, cuts: list[int]):
    controller, table_bus = lockstep_can_pair()
    driver = Turntable920E(bus=controller, clock=_Clock(), heartbeat="off")
    logged = []
    driver.on_frame.append(lambda frame, _t, _sent: logged.append(type(frame)))
    statuses, status_after = [], []
    try:
        for part_frames in np.split(np.array(frames, dtype=object), cuts):
            if as_block:
                table_bus.send_block(CanFrameBlock([f for f, _ in part_frames], 8, b"".join(d for _, d in part_frames)))
                statuses.append(driver.poll_columns())
            else:
                for frame_id, data in part_frames:
                    table_bus.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=data))
                statuses.append(TableStatusColumns.from_statuses(driver.poll()))
            status_after.append(driver.status())
        return (TableStatusColumns.concat(statuses), status_after, vars(driver.counters).copy(),
                [(e.kind, int(e.faults)) for e in driver.events], logged)
    finally:
        driver.close()
        controller.shutdown()
        table_bus.shutdown()


def test_driver_decodes_a_block_as_its_frames_one_by_one():
    frames = _odd_block()
    cuts = [100, 200, len(frames) - 2]
    block, block_after, block_counters, block_events, block_logged = _driver_reading(frames, True, cuts)
    single, single_after, single_counters, single_events, _ = _driver_reading(frames, False, cuts)
    assert block_logged == [CanFrameBlock] * 4
    assert single_after[-1].mode == TableMode.RATE and single_after[-1].ack_counter == 5
    assert len(single) == 300 and single_counters["out_of_range"] == 1 and single_counters["foreign_frames"] == 1
    assert single_counters["unknown_id"] == 1
    assert single_events == [("fault_raised", 4), ("fault_cleared", 0), ("fault_raised", 4)]
    for name in TableStatusColumns.FIELDS:
        assert np.array_equal(getattr(block, name), getattr(single, name)), name
    assert list(block) == list(single) and block_after == single_after
    assert block_counters == single_counters and block_events == single_events
    t = single.time_s
    assert np.all(np.diff(t) > 0) and t[-1] > 26.2 + 2.0  # unwrapped across the wrap: increasing
    modes = single.mode.tolist()
    assert modes[0] == TableMode.RATE and modes[-1] == TableMode.POSITION and TableMode.STOP in modes
    assert single.faults.tolist().count(int(TableFault.WATCHDOG)) == 200 - 40  # from the fault's state frame on


def test_table_status_columns_read_as_records():
    statuses = [TableStatus(1.0 + k, 0.5 * k, -0.1, TableMode.RELATIVE, bool(k % 2), TableFault.NONE, k)
                for k in range(5)]
    columns = TableStatusColumns.from_statuses(statuses)
    assert len(columns) == 5 and list(columns) == statuses and columns[-1] == statuses[-1]
    assert np.array_equal(columns.nav_rows, np.array([s[:3] for s in statuses]).T)
    both = TableStatusColumns.concat([columns, TableStatusColumns.empty(), columns])
    assert list(both) == statuses + statuses and len(TableStatusColumns.concat([])) == 0


def test_log_writes_columns_and_blocks_as_records_and_frames(tmp_path):
    frames = _odd_block()
    statuses = list(_driver_reading(frames, False, [])[0])
    paths = {}
    for form in ("records", "columns"):
        path = paths[form] = tmp_path / f"{form}.mcap"
        with RunLogWriter(path, wall_clock_ns=lambda: 0) as log:
            for part in (statuses[:100], statuses[100:]):
                log.write_table_status(part if form == "records" else TableStatusColumns.from_statuses(part))
            if form == "records":
                for frame_id, data in frames:
                    log.write_can_frame(can.Message(arbitration_id=frame_id, is_extended_id=False, data=data),
                                        time_s=3.0, bus="turntable", tx=False)
            else:
                log.write_can_frame(CanFrameBlock([f for f, _ in frames], 8, b"".join(d for _, d in frames)),
                                    time_s=3.0, bus="turntable", tx=False)
    records, columns = _rows(paths["records"]), _rows(paths["columns"])
    assert records == columns and len(records["/table/status"]) == 300 and len(records["/table/state"]) >= 3
    assert len(records["/raw/can"]) == len(frames)
