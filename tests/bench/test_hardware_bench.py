"""HardwareBench's clock model: device times onto one time line, and its latency bound.

Fake devices on a fake host clock, so the timing is exact: the IMU's device clock is the host's
minus 5 s, the table's the host's minus 7 s, and each arrives 1 ms after it was stamped. One IMU
read is slow (the process was preempted mid-read for 40 ms) and drains the frames that arrived
meanwhile — the case that once pulled the offset estimate 40 ms early.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench import hardware_bench
from bench.hardware_bench import HardwareBench, RealTimeClock
from drivers.interfaces import IMU_SAMPLE_DTYPE, ImuBlock, TableStatus

IMU_CLOCK_S, TABLE_CLOCK_S, TRANSPORT_S, RATE_HZ = -5.0, -7.0, 0.001, 1000.0


class Host:
    now = 100.0


class FakeImu:
    def __init__(self):
        self.sent_until = Host.now  # host time up to which frames have been stamped
        self.slow_read_at = Host.now + 0.5

    def read_block(self) -> ImuBlock:
        if self.slow_read_at is not None and Host.now >= self.slow_read_at:
            self.slow_read_at = None
            Host.now += 0.040  # preempted mid-read; frames keep arriving and the read drains them
        arrived_until = Host.now - TRANSPORT_S
        stamps = np.arange(math.floor(self.sent_until * RATE_HZ) + 1, math.floor(arrived_until * RATE_HZ) + 1) / RATE_HZ
        self.sent_until = max(self.sent_until, stamps[-1]) if len(stamps) else self.sent_until
        samples = np.zeros(len(stamps), IMU_SAMPLE_DTYPE)
        samples["device_time_s"] = stamps + IMU_CLOCK_S
        return ImuBlock(samples)


class FakeTable:
    def __init__(self):
        self.next_s = Host.now

    def poll(self) -> list[TableStatus]:
        out = []
        while self.next_s <= Host.now - TRANSPORT_S:
            # the fake carries its host stamp (minus 100 s) in the angle, to check the mapping
            out.append(TableStatus(self.next_s + TABLE_CLOCK_S, self.next_s - 100.0, 0.0))
            self.next_s += 0.01
        return out


class FakeGps:
    def read_fixes(self):
        return []


class RecordingNav:
    def __init__(self):
        self.statuses: list[TableStatus] = []

    def on_table(self, statuses):
        self.statuses += statuses

    def on_imu(self, block):
        Host.now += 0.0002  # the update itself

    def on_gps(self, fixes):
        pass


def test_table_times_land_on_imu_time_and_the_latency_bound_holds(monkeypatch):
    monkeypatch.setattr(hardware_bench.time, "monotonic", lambda: Host.now)
    nav = RecordingNav()
    bench = HardwareBench(FakeTable(), FakeImu(), FakeGps(), nav, RealTimeClock())
    for _ in range(1500):  # 1.5 s of 1 ms services
        bench.service(Host.now)
        Host.now += 0.001
    # a table status stamped at host time h is IMU time h + IMU_CLOCK_S: both clocks' offsets are
    # estimated from their least-delayed arrivals (1 ms transport each), so the mapping is right to
    # the estimate's slack (the 200 ppm creep allowance, the 0.2 ms update) -- not 40 ms off
    after_slow_read = [s for s in nav.statuses if s.angle_rad > 0.6]
    errors = [abs(s.time_s - (s.angle_rad + 100.0 + IMU_CLOCK_S)) for s in after_slow_read]
    assert after_slow_read and max(errors) < 0.5e-3
    # latency bound: a block's frames arrived after the previous read began, one service period
    # earlier (1 ms sleep + 0.2 ms update), and are in the state 0.2 ms after this read: 1.4 ms;
    # the slow read's block waited 40 ms more
    latency = bench.latency.percentiles_ms()
    assert latency["p50"] == pytest.approx(1.4, abs=0.01)
    assert latency["max"] == pytest.approx(41.4, abs=0.01)
