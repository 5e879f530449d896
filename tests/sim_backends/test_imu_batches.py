"""The IMU in longer batches (``VirtualBench(imu_batch_s=...)``) against the reference stepping
(``step="tick"``, 1 s sensor batches, the IMU read every batch), in the same code.

With ``imu_batch_s`` the IMU's emulator is stepped and its driver read once per several sensor
batches, and the batches are replayed afterwards, each as at its own step. Nothing a consumer
sees may change, so the comparison is run against run (never against stored numbers): the
navigation (np.array_equal), the nav loop's events, the device counters, and the log: every IMU
block message and GPS fix byte for byte with its log time, the nav solutions' and table
statuses' rows, the events' texts and times. Legs with what the replay must get right: IMU
stalls (a bridged gap and one that makes the solution invalid), a garbage burst, an IMU port
outage, a GPS outage, a table fault; and a ship under way aligned on GNSS velocity with
dual-antenna headings and a lever arm.
"""
from __future__ import annotations

import collections
import math

import numpy as np
import pytest

from bench.log import RunLogWriter
from bench.log.reader import RunLogReader
from bench.rig.faults import parse_faults
from bench.rig.virtual import VirtualBench
from bench.run.runner import log_bench
from bench.run.scheme_executor import run_scheme
from drivers.turntable_920e.codec import fast_codec
from nav.imu_spec import load_imu_spec
from bench.run.runner import IMU_BATCH_S  # the batch `bench run` uses
from nav.loop import NavLoopConfig
from sim_backends.motion import RotationScheme
from sim_backends.trajectory import Leg, ShipTrajectory, Waves
from sim_backends.world import WorldConfig

LAT, LON = math.radians(45.7), math.radians(126.6)
HEARTBEAT_ID = fast_codec("TT_Heartbeat").frame_id
# the land leg's faults, apart so that batches are deferred between them (a table fault's window,
# 30 s of tick stepping, and an outage's edges are never deferred)
LAND_FAULTS = ("imu.stalls=[[24.0,0.3],[31.0,1.5]],imu.garbage_bursts=[[37.2,300]],gps.outages=[[41.0,3.5]],"
               "imu.port_outages=[[47.05,0.4]],turntable.bus_off=[[62.0,0.5]]")


def _solution_rows(solutions) -> np.ndarray:
    return np.array([(s.time_s, s.lat_rad, s.lon_rad, s.height_m, *s.vel_enu_mps, s.roll_rad, s.pitch_rad,
                      s.heading_rad, s.position_error_north_m, s.position_error_east_m, int(s.status),
                      s.table_angle_rad, math.nan if s.ship_heading_error_rad is None else s.ship_heading_error_rad)
                     for s in solutions], dtype=float)


def _configs(ship: bool, faults: str | None):
    if not ship:
        world = WorldConfig(load_imu_spec("harbin-fog"), lat_rad=LAT, lon_rad=LON, seed=7,
                            imu_faults=parse_faults(faults).imu if faults else None,
                            gps_faults=parse_faults(faults).gps if faults else None)
        nav = NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=20.0, coarse_align_s=10.0)
        return world, nav, 80.0
    lever = (0.4, 1.5, 2.0)
    route = ShipTrajectory(legs=(Leg(30.0, 4.0, 30.0), Leg(75.0, 6.0, 200.0)), lat_rad=LAT, lon_rad=LON,
                           turn_rate_dps=3.0, yaw_accel_dps2=1.0,
                           waves=Waves(roll_amplitude_deg=3.0, pitch_amplitude_deg=1.0, heave_amplitude_m=0.3))
    world = WorldConfig(load_imu_spec("harbin-fog"), lat_rad=LAT, lon_rad=LON, seed=11, ship=route,
                        ship_until_s=200.0, antenna_lever_arm_m=lever, gps_heading_sentences=("HDT",))
    nav = NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=30.0, coarse_align_s=10.0,
                        align_method="gnss-velocity", antenna_lever_arm_m=lever)
    return world, nav, 40.0


def _leg(log_path, step: str, imu_batch_s: float | None, ship: bool = False, faults: str | None = None) -> dict:
    world_cfg, nav_cfg, duration_s = _configs(ship, faults)
    parsed = parse_faults(faults) if faults else None
    bench = VirtualBench(world_cfg, nav_cfg, step=step, imu_batch_s=imu_batch_s, faults=parsed)
    imu_steps = []
    step_imu = bench.world.step_imu
    bench.world.step_imu = lambda until_s: (imu_steps.append(until_s - bench.world.imu.time_s), step_imu(until_s))[1]
    writer = RunLogWriter(log_path, metadata={"test": "imu batches"})
    log_bench(bench, writer)
    try:
        executor = run_scheme(bench, RotationScheme("eight-sequence", math.radians(20), math.radians(5.6),
                                                    dwell_s=5.0), nav_cfg.align_s + duration_s)
        writer.close()
        return dict(solutions=_solution_rows(bench.solutions), nav_events=[(e.kind, e.time_s, e.message)
                                                                            for e in bench.nav.events],
                    counters=bench.counters(), executor=[(e.kind, round(e.time_s, 6)) for e in executor.events],
                    samples=bench.nav.stats.samples, blocks=bench.nav.stats.blocks, imu_steps=imu_steps,
                    log=_log(log_path))
    finally:
        bench.close()


def _log(path) -> dict:
    """What a reader of the log gets: IMU blocks and GPS fixes message by message (log time, bytes);
    events (log time, text); nav solutions' and table statuses' rows as columns (a batch's end is
    the flusher's, on the wall clock); raw CAN rows per frame id and direction, heartbeats apart."""
    out = {"messages": collections.defaultdict(list), "can": collections.Counter(),
           "rows": collections.defaultdict(lambda: collections.defaultdict(list))}
    for m in RunLogReader(path).messages():
        msg = m.message
        if m.topic in ("/imu/block", "/gps/fix"):
            out["messages"][m.topic].append((m.log_time_ns, msg.SerializeToString()))
        elif m.topic == "/events":
            out["messages"][m.topic].append((m.log_time_ns, msg.name, msg.message))
        elif m.topic == "/raw/can":
            for frame_id, flags in zip(msg.id, msg.flags):
                out["can"][(frame_id, flags)] += 1
        else:
            for field in msg.DESCRIPTOR.fields:
                if field.is_repeated:
                    out["rows"][m.topic][field.name].extend(getattr(msg, field.name))
                else:
                    out["rows"][m.topic][field.name].append(getattr(msg, field.name))
    return out


@pytest.fixture(scope="module")
def land(tmp_path_factory):
    d = tmp_path_factory.mktemp("imu-batches")
    return (_leg(d / "ref.mcap", "tick", None, faults=LAND_FAULTS),
            _leg(d / "batched.mcap", "event", IMU_BATCH_S, faults=LAND_FAULTS))


@pytest.fixture(scope="module")
def ship(tmp_path_factory):
    d = tmp_path_factory.mktemp("imu-batches-ship")
    return _leg(d / "ref.mcap", "tick", None, ship=True), _leg(d / "batched.mcap", "event", IMU_BATCH_S, ship=True)


def _assert_same(ref: dict, fast: dict) -> None:
    assert np.array_equal(ref["solutions"], fast["solutions"], equal_nan=True)
    assert ref["nav_events"] == fast["nav_events"] and ref["executor"] == fast["executor"]
    assert ref["samples"] == fast["samples"] and ref["blocks"] == fast["blocks"]
    assert ref["counters"].imu == fast["counters"].imu and ref["counters"].gps == fast["counters"].gps
    a, b = ref["log"], fast["log"]
    assert a["messages"].keys() == b["messages"].keys()
    for topic in a["messages"]:
        assert a["messages"][topic] == b["messages"][topic], topic
    assert a["rows"].keys() == b["rows"].keys()
    for topic in a["rows"]:
        assert a["rows"][topic].keys() == b["rows"][topic].keys(), topic
        for name, values in a["rows"][topic].items():
            x, y = np.array(values), np.array(b["rows"][topic][name])
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (topic, name)
    # heartbeats go out at their due time with event stepping, polled with tick stepping (test_event_stepping)
    assert {k: n for k, n in a["can"].items() if k[0] != HEARTBEAT_ID} == \
        {k: n for k, n in b["can"].items() if k[0] != HEARTBEAT_ID}


def test_faulty_land_leg_is_the_same_with_the_imu_in_longer_batches(land):
    ref, fast = land
    assert len(ref["solutions"]) > 500
    kinds = {kind for kind, *_ in ref["nav_events"]}
    assert {"alignment", "imu_gap", "invalid", "gps_missing", "gps_back"} <= kinds  # the faults were seen
    assert ref["counters"].imu["reconnects"] == 1 and ref["counters"].imu["resyncs"] >= 1
    assert [kind for kind, _ in ref["executor"]] == ["fault", "recovery"]  # the bus-off, seen and recovered from
    _assert_same(ref, fast)


def test_the_imu_was_stepped_in_longer_batches_between_the_faults(land):
    ref, fast = land
    # the IMU's steps of a replay span several 1 s batches, at most IMU_BATCH_S; the reference never defers
    spans = np.array(fast["imu_steps"])
    assert ref["imu_steps"] == [] and len(spans) >= 5
    assert spans.max() == pytest.approx(IMU_BATCH_S) and spans.min() >= 1.0 - 1e-9


def test_ship_under_way_with_gnss_alignment_and_headings_is_the_same(ship):
    ref, fast = ship
    assert any(kind == "alignment" for kind, *_ in ref["nav_events"])
    assert np.isfinite(ref["solutions"][:, -1]).sum() >= 10  # INS minus dual-antenna heading, once a second
    assert len(fast["imu_steps"]) >= 5
    _assert_same(ref, fast)


def test_byte_errors_and_raw_byte_listeners_keep_the_imu_in_step():
    """Bit errors and dropped bytes are drawn per write, so the bytes depend on how the IMU's steps
    are cut: such a bench never defers. Nor does one whose raw IMU bytes someone logs (each read is
    stamped with the clock)."""
    world, nav, _ = _configs(False, "imu.ber=1e-6")
    bench = VirtualBench(world, nav, imu_batch_s=IMU_BATCH_S)
    try:
        assert bench.imu_batch_s is None
    finally:
        bench.close()
    world, nav, _ = _configs(False, None)
    bench = VirtualBench(world, nav, imu_batch_s=IMU_BATCH_S)
    try:
        assert bench._may_defer(1.0)
        bench.imu.on_bytes.append(lambda data, t: None)
        assert not bench._may_defer(1.0)
    finally:
        bench.close()
    with pytest.raises(ValueError, match="imu_batch_s"):
        VirtualBench(world, nav, imu_batch_s=0.0)


def test_a_batch_larger_than_the_pty_is_one_block():
    """At 1000 Hz a 1 s batch is 40 kB, about three times what a pty takes at once: the drain reads it
    in several rounds, which the kernel cuts as it gets to them. It is still one block per batch (a
    block per read made the navigation's per-block flags, and so the solutions, depend on the host)."""
    world = WorldConfig(load_imu_spec("harbin-fog"), lat_rad=LAT, lon_rad=LON, seed=3, imu_rate_hz=1000.0)
    nav = NavLoopConfig(LAT, LON, imu_rate_hz=1000.0, align_s=4.0, coarse_align_s=2.0)
    bench = VirtualBench(world, nav)
    try:
        bench.clock.sleep(8.0)
        bench.sync_sensors()
        assert bench.nav.stats.samples == 8000
        # the first step is at 0.1 s (0.1 s of samples), then one a second
        assert bench.nav.stats.blocks == 9 and bench.nav.stats.max_block_samples == 1000
    finally:
        bench.close()
