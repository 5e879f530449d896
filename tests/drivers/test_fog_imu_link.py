"""FOG IMU driver <-> emulator over real transports: pty pair, socket:// and loop:// URLs."""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from drivers.fog_imu.codec import FrameDecoder
from drivers.fog_imu.driver import FogImu
from drivers.interfaces import ImuBlock, InertialSensor
from sim_backends.fog_imu_emulator import (
    ByteSink,
    FogImuEmulator,
    ImuFaults,
    LoopbackTcpSink,
    earth_rate_gravity_source,
)
from sim_backends.pty_link import open_pty

RATE_HZ = 1000.0
SOURCE_DTHETA = np.array([0.0, 6.3e-8, 3.6e-8])  # ~ Earth rate at 30 deg per 1 ms
SOURCE_DV = np.array([0.0, 0.0, 9.79e-3])  # ~ gravity per 1 ms


def counting_source():
    """Synthetic source whose samples can be recognised: x gyro increment = sample number * 1e-9."""
    state = {"k": 0}

    def source(n: int):
        k = state["k"] + 1 + np.arange(n)
        state["k"] += n
        dtheta = np.tile(SOURCE_DTHETA, (n, 1))
        dtheta[:, 0] = k * 1e-9
        return dtheta, np.tile(SOURCE_DV, (n, 1))

    return source


def assert_samples_are_emulated(block: ImuBlock) -> np.ndarray:
    """Each sample is exactly the one the emulator encoded for its sample number."""
    k = np.rint(block.device_time_s * RATE_HZ).astype(np.int64)
    np.testing.assert_allclose(block.device_time_s, k / RATE_HZ, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(block.dtheta_rad[:, 0], np.float32(k * 1e-9))
    expected_dtheta_yz = np.tile(SOURCE_DTHETA[1:], (len(k), 1))
    np.testing.assert_array_equal(block.dtheta_rad[:, 1:], np.float32(expected_dtheta_yz))
    np.testing.assert_array_equal(block.dv_mps, np.float32(np.tile(SOURCE_DV, (len(k), 1))))
    return k


def pump(emulator, driver, until_s, step_s=0.01, settle_s=1.0) -> list[ImuBlock]:
    """Lockstep: advance the emulator in small steps, read the driver after each."""
    blocks = []
    t = emulator.time_s
    for _ in range(int(math.ceil((until_s - t) / step_s)) + 1):
        t = min(t + step_s, until_s)
        emulator.step(t)
        blocks.append(driver.read_block())
        if t >= until_s:
            break
    # collect what is still in flight (pty/socket buffers), bounded in time
    deadline = time.monotonic() + settle_s
    while time.monotonic() < deadline:
        emulator.flush()
        block = driver.read_block()
        blocks.append(block)
        if not len(block) and not emulator.outbox_bytes:
            if driver.counters.frames + driver.counters.missing_frames >= emulator.stats.frames_sent:
                break
    return blocks


def cat(blocks) -> ImuBlock:
    return ImuBlock(np.concatenate([b.samples for b in blocks]))


@pytest.fixture
def pty_pair(tmp_path):
    link_path = str(tmp_path / "imu")
    links = [open_pty(link_path)]

    def factory():
        links.append(open_pty(link_path))
        return links[-1]

    yield link_path, links, factory
    for link in links:
        link.close()


# --------------------------------------------------------------------------- transports
def test_driver_reads_emulator_over_a_pty_pair(pty_pair):
    link_path, links, _ = pty_pair
    emulator = FogImuEmulator(counting_source(), links[0], rate_hz=RATE_HZ)
    driver = FogImu(links[0].slave_path, rate_hz=RATE_HZ)  # the /dev/pts/N path itself
    assert isinstance(driver, InertialSensor)
    driver.open()
    try:
        block = cat(pump(emulator, driver, 0.5))
    finally:
        driver.close()
    assert len(block) == 500
    k = assert_samples_are_emulated(block)
    np.testing.assert_array_equal(k, np.arange(1, 501))
    np.testing.assert_array_equal(block.samples["sequence"], np.arange(500) % 128)
    c = driver.counters
    assert (c.frames, c.crc_errors, c.missing_frames, c.discarded_bytes) == (500, 0, 0, 0)


def test_driver_reads_emulator_over_socket_url():
    sink = LoopbackTcpSink()
    assert sink.url.startswith("socket://127.0.0.1:")
    emulator = FogImuEmulator(counting_source(), sink, rate_hz=RATE_HZ)
    driver = FogImu(sink.url)
    driver.open()
    try:
        block = cat(pump(emulator, driver, 0.3))
    finally:
        driver.close()
        sink.close()
    assert len(block) == 300
    np.testing.assert_array_equal(assert_samples_are_emulated(block), np.arange(1, 301))
    assert driver.counters.missing_frames == 0 and driver.counters.crc_errors == 0


def test_driver_reads_emulator_over_loop_url():
    driver = FogImu("loop://", read_timeout_s=0.0)
    driver.open()
    try:
        emulator = FogImuEmulator(counting_source(), driver.port, rate_hz=200.0)
        emulator.step(0.1)  # 20 frames written into the loopback port
        blocks = [driver.read_block() for _ in range(5)]
    finally:
        driver.close()
    block = cat(blocks)
    assert len(block) == 20
    np.testing.assert_allclose(block.device_time_s, np.arange(1, 21) / 200.0, atol=1e-9)


def test_realtime_thread_loses_nothing(pty_pair):
    link_path, links, _ = pty_pair
    emulator = FogImuEmulator(earth_rate_gravity_source(RATE_HZ), links[0], rate_hz=RATE_HZ)
    driver = FogImu(link_path)
    driver.open()
    stop = threading.Event()
    thread = threading.Thread(target=emulator.run_realtime, args=(stop,), kwargs={"duration_s": 0.4})
    thread.start()
    got = 0
    deadline = time.monotonic() + 5.0
    try:
        while time.monotonic() < deadline:
            got += len(driver.read_block())
            if not thread.is_alive() and got >= emulator.stats.frames_sent:
                break
    finally:
        stop.set()
        thread.join(2.0)
        driver.close()
    assert emulator.stats.frames_sent == 400
    assert got == 400 and driver.counters.missing_frames == 0


# --------------------------------------------------------------------------- reconnect
def test_pty_close_and_reopen_reconnects_within_two_seconds(pty_pair):
    link_path, links, factory = pty_pair
    emulator = FogImuEmulator(counting_source(), links[0], rate_hz=RATE_HZ, sink_factory=factory)
    driver = FogImu(link_path, reconnect_min_s=0.02, reconnect_max_s=0.5)
    driver.open()
    try:
        before = cat(pump(emulator, driver, 0.2))
        assert len(before) == 200

        emulator.close_port()
        # the port is gone for a while: the driver notices, keeps returning, backs off
        t_gone = time.monotonic()
        while time.monotonic() - t_gone < 0.8:
            assert len(driver.read_block()) == 0
        assert not driver.connected and driver.last_error
        emulator.step(0.5)  # 300 frames sampled while the port is away: lost

        emulator.reopen_port()
        t_back = time.monotonic()
        while driver.counters.reconnects == 0 and time.monotonic() - t_back < 3.0:
            driver.read_block()
        assert driver.counters.reconnects == 1
        assert time.monotonic() - t_back < 2.0

        after = cat(pump(emulator, driver, 0.7))
    finally:
        driver.close()
    assert len(after) == 200
    np.testing.assert_array_equal(assert_samples_are_emulated(after), np.arange(501, 701))
    c = driver.counters
    assert emulator.stats.frames_lost == 300
    assert c.sequence_gaps == 1 and c.missing_frames == 300  # > 128: device time resolves it


def test_port_outage_fault_over_socket_reconnects():
    sink = LoopbackTcpSink()
    faults = ImuFaults(port_outages=((0.1, 0.2),))
    emulator = FogImuEmulator(counting_source(), sink, rate_hz=RATE_HZ, faults=faults)
    driver = FogImu(sink.url, reconnect_min_s=0.01, reconnect_max_s=0.1)
    driver.open()
    got = []
    try:
        for i in range(1, 51):
            emulator.step(i * 0.01)
            got.append(driver.read_block())
            if 0.1 <= emulator.time_s <= 0.3:
                # give the backoff wall time to run while the port is away, and after
                # it comes back until the driver is connected again (bounded)
                deadline = time.monotonic() + (0.01 if emulator.time_s < 0.3 else 2.0)
                while time.monotonic() < deadline and not (
                    emulator.time_s >= 0.3 and driver.counters.reconnects
                ):
                    got.append(driver.read_block())
                    time.sleep(0.002)
        deadline = time.monotonic() + 2.0
        while driver.counters.frames + driver.counters.missing_frames < 500 and time.monotonic() < deadline:
            emulator.flush()
            got.append(driver.read_block())
    finally:
        driver.close()
        sink.close()
    block = cat(got)
    assert emulator.stats.port_closes == 1 and emulator.stats.port_reopens == 1
    assert driver.counters.reconnects == 1
    k = assert_samples_are_emulated(block)
    assert k[0] == 1 and k[-1] == 500
    # frames 100..299 (sample times in [0.1, 0.3)) went nowhere; the few written after the
    # server came back but before the driver had reconnected fell on an open line
    assert emulator.stats.frames_lost == 200
    assert sink.bytes_unheard % 40 == 0
    lost = emulator.stats.frames_lost + sink.bytes_unheard // 40
    assert len(block) == 500 - lost
    assert driver.counters.missing_frames == lost and driver.counters.sequence_gaps == 1


# --------------------------------------------------------------------------- faults end to end
def test_bit_errors_over_pty_are_counted_and_never_returned(pty_pair):
    link_path, links, _ = pty_pair
    faults = ImuFaults(ber=2e-4, seed=42)  # ~6 % of frames hit
    emulator = FogImuEmulator(counting_source(), links[0], rate_hz=RATE_HZ, faults=faults)
    driver = FogImu(link_path)
    driver.open()
    try:
        block = cat(pump(emulator, driver, 2.0))
    finally:
        driver.close()
    assert emulator.stats.bit_errors > 50
    assert_samples_are_emulated(block)  # every returned sample is one that was sent
    c = driver.counters
    assert c.crc_errors > 0 and c.resyncs > 0
    assert 0 < c.missing_frames <= emulator.stats.bit_errors
    assert c.frames + c.missing_frames <= 2000
    assert c.frames >= 2000 - emulator.stats.bit_errors - 1


def test_garbage_drops_and_stalls_through_a_byte_sink():
    faults = ImuFaults(
        garbage_bursts=((0.05, 10_000),),
        stalls=((0.1, 0.05),),
        drop_byte_probability=0.0,
        seed=1,
    )
    sink = ByteSink()
    emulator = FogImuEmulator(counting_source(), sink, rate_hz=RATE_HZ, faults=faults)
    emulator.step(0.2)
    decoder = FrameDecoder()
    data = bytes(sink.data)
    block = cat([decoder.feed(data[i : i + 1000]) for i in range(0, len(data), 1000)])
    c = decoder.counters
    assert emulator.stats.garbage_bytes == 10_000 and emulator.stats.frames_lost == 50
    assert len(block) == 150 and c.resyncs == 1 and c.discarded_bytes == 10_000
    assert c.sequence_gaps == 1 and c.missing_frames == 50


def test_frozen_stall_keeps_the_sequence_and_jumps_the_time():
    faults = ImuFaults(stalls=((0.1, 0.05),), stall_sequence_advances=False)
    sink = ByteSink()
    emulator = FogImuEmulator(counting_source(), sink, rate_hz=RATE_HZ, faults=faults)
    emulator.step(0.2)
    block = FrameDecoder().feed(bytes(sink.data))
    assert len(block) == 150 and emulator.stats.frames_frozen == 50
    np.testing.assert_array_equal(block.samples["sequence"], np.arange(150) % 128)
    assert np.diff(block.device_time_s).max() == pytest.approx(0.051)


def test_dropped_bytes_fault_is_survived():
    faults = ImuFaults(drop_byte_probability=1e-3, seed=3)
    sink = ByteSink()
    emulator = FogImuEmulator(counting_source(), sink, rate_hz=RATE_HZ, faults=faults)
    emulator.step(2.0)
    decoder = FrameDecoder()
    block = decoder.feed(bytes(sink.data))
    dropped = emulator.stats.bytes_dropped
    assert dropped > 0
    assert_samples_are_emulated(block)
    assert 2000 - 2 * dropped <= len(block) <= 2000 - 1
    assert decoder.counters.crc_errors > 0


def test_faults_are_deterministic_for_a_seed():
    def run(seed):
        sink = ByteSink()
        faults = ImuFaults(ber=1e-3, drop_byte_probability=1e-3, garbage_bursts=((0.1, 500),), seed=seed)
        emulator = FogImuEmulator(counting_source(), sink, rate_hz=500.0, faults=faults)
        for t in np.arange(1, 21) * 0.025:
            emulator.step(float(t))
        return bytes(sink.data)

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_temperature_drift_and_default_rate():
    sink = ByteSink()
    emulator = FogImuEmulator(counting_source(), sink, temperature_c=30.0, temperature_drift_c_per_s=0.5)
    assert emulator.rate_hz == 200.0
    emulator.step(2.0)
    block = FrameDecoder().feed(bytes(sink.data))
    assert len(block) == 400
    np.testing.assert_allclose(block.samples["temperature_c"], 30.0 + 0.5 * block.device_time_s, atol=0.006)


# --------------------------------------------------------------------------- driver behaviour
def test_read_block_never_waits_past_its_timeout_and_honours_max_samples(pty_pair):
    link_path, links, _ = pty_pair
    driver = FogImu(link_path, read_timeout_s=0.02)
    driver.open()
    try:
        t0 = time.monotonic()
        assert len(driver.read_block()) == 0
        assert time.monotonic() - t0 < 0.5
        emulator = FogImuEmulator(counting_source(), links[0], rate_hz=RATE_HZ)
        emulator.step(0.05)
        first = driver.read_block(max_samples=20)
        rest = [driver.read_block(max_samples=20) for _ in range(5)]
    finally:
        driver.close()
    assert len(first) == 20
    assert sum(len(b) for b in rest) == 30
    assert max(len(b) for b in rest) <= 20


def test_driver_uses_the_given_clock_for_its_timeout(pty_pair):
    link_path, _, _ = pty_pair

    class SimClock:
        def __init__(self):
            self.t = 0.0
            self.slept = 0.0

        def now(self):
            return self.t

        def sleep(self, seconds):
            self.t += seconds
            self.slept += seconds

    clock = SimClock()
    driver = FogImu(link_path, read_timeout_s=0.5, clock=clock)
    driver.open()
    t0 = time.monotonic()
    try:
        assert len(driver.read_block()) == 0
    finally:
        driver.close()
    assert clock.slept == pytest.approx(0.5)
    assert time.monotonic() - t0 < 0.4  # simulated waiting costs no wall time


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"rate_hz": 50}, "rate_hz"),
        ({"rate_hz": 2000}, "rate_hz"),
        ({"baudrate": 0}, "baudrate"),
        ({"read_timeout_s": 5}, "read_timeout_s"),
        ({"reconnect_min_s": 0}, "reconnect_min_s"),
    ],
)
def test_driver_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        FogImu("loop://", **kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [({"rate_hz": 99}, "rate_hz"), ({"rate_hz": 1001}, "rate_hz"), ({"temperature_c": 200}, "temperature_c")],
)
def test_emulator_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        FogImuEmulator(counting_source(), ByteSink(), **kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"ber": -1}, "ber"),
        ({"drop_byte_probability": 1.5}, "drop_byte_probability"),
        ({"stalls": ((0, -1),)}, "stalls"),
    ],
)
def test_fault_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ImuFaults(**kwargs)


def test_open_fails_clearly_for_a_missing_port(tmp_path):
    import serial

    driver = FogImu(str(tmp_path / "no-such-port"))
    with pytest.raises(serial.SerialException):
        driver.open()
