"""The batched lockstep of the virtual bench: deterministic, lossless, same bytes on every wire."""
from __future__ import annotations

import dataclasses
import math

import pytest

from bench.rig.virtual import VirtualBench
from bench.run.scheme_executor import run_scheme
from nav.loop import NavLoopConfig
from nav.imu_spec import load_imu_spec
from sim_backends.motion import RotationScheme
from sim_backends.world import WorldConfig

LAT, LON = math.radians(45.7), math.radians(126.6)


def _run(duration_s: float = 150.0, **bench_kwargs):
    world_cfg = WorldConfig(load_imu_spec("harbin-fog"), lat_rad=LAT, lon_rad=LON, seed=3)
    bench = VirtualBench(world_cfg, NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=60.0, coarse_align_s=20.0),
                         **bench_kwargs)
    raw = bytearray()
    link = bench.world.imu_link
    write = link.write
    link.write = lambda data: (raw.extend(data[: (n := write(data))]), n)[1]  # record what reached the pty
    try:
        bench.executor = run_scheme(bench, RotationScheme("eight-sequence", math.radians(20), math.radians(5.6)), duration_s)
        bench.t_end = bench.clock.now()  # run_scheme returns with every sensor frame up to now consumed
        bench.frames_at_end = bench.imu.counters.frames
        return bench, [dataclasses.astuple(s) for s in bench.solutions], bytes(raw)
    finally:
        bench.close()


@pytest.fixture(scope="module")
def reference():
    return _run()


def test_deterministic_and_lossless(reference):
    bench, solutions, raw = reference
    again, solutions2, raw2 = _run()
    assert raw == raw2 and solutions == solutions2
    now = bench.t_end
    imu = bench.imu.counters
    assert bench.frames_at_end == math.floor(now * 200.0 + 1e-6)  # every frame up to the end reached the driver
    assert imu.frames == bench.world.imu.stats.frames_sent
    assert imu.crc_errors == imu.sequence_gaps == imu.resyncs == 0
    assert bench.nav.stats.samples == imu.frames
    assert bench.table.counters.status_frames >= 100.0 * now - 1  # 100 Hz statuses, none lost
    assert bench.executor.moves_done >= 2 and not [e for e in bench.executor.events if e.kind == "late"]
    assert len(solutions) > 0


def test_batching_and_transport_change_no_byte_on_the_wire(reference):
    _, solutions, raw = reference
    for kwargs in ({"sensor_batch_s": None}, {"can_transport": "virtual"}, {"sensor_batch_s": 0.5}):
        _, solutions2, raw2 = _run(**kwargs)
        assert raw2 == raw, kwargs  # the IMU's bytes do not depend on how the sensors are stepped
        if kwargs.get("can_transport"):
            assert solutions2 == solutions  # same schedule: bit-identical navigation
