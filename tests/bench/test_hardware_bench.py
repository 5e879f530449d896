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

from bench.rig import hardware
from bench.rig.hardware import HardwareBench, RealTimeClock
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
    monkeypatch.setattr(hardware.time, "monotonic", lambda: Host.now)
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


class Counted:
    def __init__(self):
        self.frames = 0


class LateImu(FakeImu):
    """An IMU whose first frame comes ``start_after_s`` after the bench starts servicing."""

    def __init__(self, start_after_s: float):
        super().__init__()
        self.slow_read_at = None
        self.start_at = Host.now + start_after_s
        self.counters = Counted()

    def read_block(self) -> ImuBlock:
        if Host.now < self.start_at:
            return ImuBlock.empty()
        self.sent_until = max(self.sent_until, self.start_at)  # no frames from before it started
        return super().read_block()


class SlowStartTable(FakeTable):
    """The table's statuses from its first ``slow_s`` arrive 20 ms late (the bus busy at start-up);
    later ones 1 ms after their stamp, like FakeTable's. The bus delivers in order. Every status
    polled is kept in ``sent`` (in table device time)."""

    def __init__(self, slow_s: float = 0.2):
        super().__init__()
        self.slow_until = Host.now + slow_s
        self.sent: list[TableStatus] = []
        self.counters = Counted()

    def poll(self) -> list[TableStatus]:
        out = []
        while True:
            lag_s = 0.020 if self.next_s < self.slow_until else TRANSPORT_S
            if self.next_s > Host.now - lag_s:
                break
            out.append(TableStatus(self.next_s + TABLE_CLOCK_S, self.next_s - 100.0, 0.0))
            self.next_s += 0.01
        self.sent += out
        return out


class CountedGps(FakeGps):
    def __init__(self):
        self.counters = Counted()


def _run(bench, seconds: float) -> None:
    for _ in range(round(seconds / 0.001)):  # 1 ms services
        bench.service(Host.now)
        Host.now += 0.001


def test_table_statuses_before_the_first_imu_block_are_delivered_on_imu_time(monkeypatch):
    # the IMU's first frame comes 0.3 s after the table's first status; those 0.3 s of statuses were
    # once dropped (neither the nav loop nor the log saw them)
    monkeypatch.setattr(hardware.time, "monotonic", lambda: Host.now)
    monkeypatch.setattr(Host, "now", 100.0)
    nav, logged = RecordingNav(), []
    table = SlowStartTable()
    bench = HardwareBench(table, LateImu(start_after_s=0.3), CountedGps(), nav, RealTimeClock())
    bench.on_table_statuses.append(logged.extend)
    _run(bench, 1.0)
    early = [s for s in table.sent if s.angle_rad + 100.0 < bench.imu.start_at]
    assert len(early) >= 29  # 0.3 s at 100 Hz
    # every status reached the log and the nav loop, in order, early ones first
    assert [s.angle_rad for s in logged] == [s.angle_rad for s in table.sent]
    assert nav.statuses == logged
    times = np.array([s.time_s for s in logged])
    assert np.all(np.diff(times) > 0)
    # on IMU time: a status stamped at host time h is at h + IMU_CLOCK_S. The early ones too: their
    # shift comes from the least-delayed table arrival seen by the time the IMU offset is known, not
    # from the 20 ms late arrivals of the first 0.2 s (19 ms off). What is left is the IMU offset's
    # first estimate, from one block's last frame: up to one IMU frame period (1 ms) late
    errors = np.abs(times - (np.array([s.angle_rad for s in logged]) + 100.0 + IMU_CLOCK_S))
    assert errors.max() < 1.0 / RATE_HZ + 0.5e-3
    later = [e for s, e in zip(logged, errors) if s.angle_rad > 0.6]  # once both estimates settled
    assert later and max(later) < 0.5e-3
    assert bench.early_statuses_dropped == 0


def test_early_table_statuses_are_bounded_and_the_dropped_ones_counted(monkeypatch, caplog):
    monkeypatch.setattr(hardware.time, "monotonic", lambda: Host.now)
    monkeypatch.setattr(Host, "now", 100.0)
    nav, logged = RecordingNav(), []
    table = SlowStartTable(slow_s=0.0)
    bench = HardwareBench(table, LateImu(start_after_s=8.0), CountedGps(), nav, RealTimeClock())
    bench.on_table_statuses.append(logged.extend)
    with caplog.at_level("WARNING", logger="bench.rig.hardware"):
        _run(bench, 8.5)
    window_s = HardwareBench.EARLY_STATUS_WINDOW_S
    held = [s for s in table.sent if s.angle_rad + 100.0 < bench.imu.start_at]
    dropped = len(table.sent) - len(logged)
    # 8 s before the IMU: about 3 s of the oldest dropped and counted; the newest 5 s delivered
    assert dropped == bench.early_statuses_dropped == bench.counters().table["early_statuses_dropped"]
    assert 290 <= dropped <= 310
    assert [s.angle_rad for s in logged] == [s.angle_rad for s in table.sent[dropped:]]
    assert held[-1].time_s - table.sent[dropped].time_s <= window_s
    assert any(str(dropped) in r.getMessage() for r in caplog.records)
    errors = [abs(s.time_s - (s.angle_rad + 100.0 + IMU_CLOCK_S)) for s in logged]
    assert max(errors) < 1.0 / RATE_HZ + 0.5e-3
