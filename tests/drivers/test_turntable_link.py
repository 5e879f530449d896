"""Turntable driver <-> emulator over python-can virtual (lockstep), slcan on a
pty (another process) and socketcan vcan0 (where it exists)."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import serial

from drivers.interfaces import AckTimeout, LimitError, TableFault, TableFaultError, TableMode, Turntable
from drivers.turntable_920e.driver import CommandRejected, Turntable920E, TurntableLimits
from sim_backends.pty_link import open_pty
from sim_backends.slcan_server import SlcanPtyBus
from sim_backends.turntable_emulator import TurntableEmulator

D = math.radians
ARCSEC_DEG = 1.0 / 3600.0
REPO = Path(__file__).resolve().parents[2]


class TtLockstepClock:
    """Simulated time: sleeping advances the emulator (the lockstep bench in miniature)."""

    realtime = False

    def __init__(self, emulator: TurntableEmulator):
        self.t = emulator.time_s
        self.emulator = emulator

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds
        self.emulator.step(self.t)


class TtRig:
    def __init__(self, seed: int = 7, **driver_kwargs):
        self.channel = f"tt-{uuid.uuid4().hex}"
        self.emu_bus = can.Bus(interface="virtual", channel=self.channel)
        self.emulator = TurntableEmulator(self.emu_bus, seed=seed)
        self.clock = TtLockstepClock(self.emulator)
        self.sniffer = can.Bus(interface="virtual", channel=self.channel)
        self.driver = Turntable920E(interface="virtual", channel=self.channel, clock=self.clock, **driver_kwargs)

    def run(self, seconds: float, dt: float = 0.01) -> list:
        """Advance the world, polling the driver like the bench controller does."""
        out = []
        for _ in range(int(round(seconds / dt))):
            self.clock.sleep(dt)
            out += self.driver.poll()
        return out

    def sniffed(self) -> list[can.Message]:
        frames = []
        while (msg := self.sniffer.recv(timeout=0)) is not None:
            frames.append(msg)
        return frames

    def close(self):
        self.driver.close()
        for bus in (self.emu_bus, self.sniffer):
            bus.shutdown()


@pytest.fixture
def rig():
    r = TtRig()
    yield r
    r.close()


def test_driver_implements_the_interface(rig):
    assert isinstance(rig.driver, Turntable)


def test_rate_mode_reaches_rate_within_table_accuracy(rig):
    rig.driver.enable()
    rig.driver.rate_mode(D(20.0), D(50.0))
    statuses = rig.run(2.0)
    assert len(statuses) >= 195  # 100 Hz
    st = rig.driver.status()
    assert st.mode == TableMode.RATE and st.faults == TableFault.NONE
    assert abs(math.degrees(st.rate_rad_s) - 20.0) <= 20.0 * 5e-5 + 1e-4
    times = np.array([s.time_s for s in statuses])
    assert np.allclose(np.diff(times), 0.01, atol=1e-6)
    # over a full turn the mean rate is within 5e-5 (Table 10)
    rig.run(18.0, dt=0.05)
    t_a, a_a = rig.driver.status().time_s, rig.emulator.angle_rate(rig.driver.status().time_s)[0]
    rig.run(18.0, dt=0.05)
    t_b = rig.driver.status().time_s
    a_b = rig.emulator.angle_rate(t_b)[0]
    assert abs((a_b - a_a) / (t_b - t_a) / D(20.0) - 1.0) <= 5e-5


@pytest.mark.parametrize("target_deg", [90.0, 180.0, 270.0, 0.0, 359.9])
def test_absolute_moves_arrive_within_3_arcsec(rig, target_deg):
    rig.driver.enable()
    rig.driver.move_absolute(D(target_deg), D(30.0), D(60.0))
    assert rig.driver.wait_in_position(20.0)
    rig.run(0.05)
    reported = math.degrees(rig.driver.status().angle_rad)
    error_deg = (reported - target_deg + 180.0) % 360.0 - 180.0
    assert abs(error_deg) <= 3 * ARCSEC_DEG
    assert abs(math.degrees(rig.driver.status().rate_rad_s)) < 1e-4


def test_relative_moves_go_as_commanded_and_arrive_within_3_arcsec(rig):
    rig.driver.enable()
    expected = 0.0
    for delta in (180.0, 90.0, -180.0, -90.0):
        rig.driver.move_relative(D(delta), D(21.6), D(50.0))
        assert rig.driver.wait_in_position(30.0)
        expected += delta
        truth_deg = math.degrees(rig.emulator.angle_rate()[0])
        assert abs(truth_deg - expected) <= 3 * ARCSEC_DEG * 4  # errors of four moves add up
        reported = math.degrees(rig.driver.status().angle_rad)
        assert abs((reported - truth_deg + 180) % 360 - 180) <= 1e-4


@pytest.mark.parametrize(
    "call, limit_words",
    [
        (lambda d: d.rate_mode(D(250.0), D(10.0)), "table maximum rate"),
        (lambda d: d.rate_mode(D(-150.0), D(10.0)), "IMU range"),
        (lambda d: d.rate_mode(D(0.001), D(10.0)), "table minimum rate"),
        (lambda d: d.rate_mode(D(10.0), D(500.0)), "acceleration limit"),
        (lambda d: d.rate_mode(D(10.0), 0.0), "acceleration"),
        (lambda d: d.move_absolute(D(90.0), 0.0, D(10.0)), "table minimum rate"),
        (lambda d: d.move_relative(D(720.0), D(10.0), D(10.0)), "relative move range"),
        (lambda d: d.move_absolute(float("nan"), D(10.0), D(10.0)), "finite"),
    ],
)
def test_limits_raise_before_anything_is_sent(rig, call, limit_words):
    rig.driver.enable()
    rig.run(0.2)
    rig.sniffed()
    with pytest.raises(LimitError) as info:
        call(rig.driver)
    message = str(info.value)
    assert limit_words in message and "\n" not in message
    assert rig.sniffed() == []


def test_imu_range_is_configurable(rig):
    driver = Turntable920E(rig.emu_bus.__class__(channel=rig.channel), clock=rig.clock,
                           limits=TurntableLimits(imu_max_rate_dps=150.0))
    try:
        driver.enable()
        driver.rate_mode(D(120.0), D(100.0))  # allowed now; the table limit still applies
        with pytest.raises(LimitError, match="table maximum"):
            driver.rate_mode(D(201.0), D(100.0))
    finally:
        driver.close()
        driver.bus.shutdown()


def test_zero_rate_means_stop(rig):
    rig.driver.enable()
    rig.driver.rate_mode(D(10.0), D(50.0))
    rig.run(0.5)
    rig.driver.rate_mode(0.0, D(50.0))
    rig.run(0.5)
    assert rig.driver.status().rate_rad_s == 0.0


def test_watchdog_stops_the_table_within_half_a_second_plus_decel(rig):
    events = []
    rig.driver.on_event = events.append
    rig.driver.enable()
    rig.driver.rate_mode(D(50.0), D(100.0))
    rig.run(1.0)
    assert math.degrees(rig.driver.status().rate_rad_s) == pytest.approx(50.0, rel=1e-4)
    rig.driver.stop_heartbeat()
    t_silent = rig.clock.now()  # the last heartbeat went out at or before this
    statuses = rig.run(1.5)
    decel_s = 50.0 / 200.0  # emulator emergency deceleration 200 °/s²
    stopped = [s for s in statuses if s.rate_rad_s == 0.0]
    assert stopped, "the table never stopped"
    assert stopped[0].time_s <= t_silent + 0.5 + decel_s + 0.02
    assert all(s.rate_rad_s > 0 for s in statuses if s.time_s < t_silent + 0.5)  # not before the timeout
    assert rig.driver.faults & TableFault.WATCHDOG
    assert any(e.kind == "fault_raised" and e.faults & TableFault.WATCHDOG for e in events)
    with pytest.raises(TableFaultError) as info:
        rig.driver.rate_mode(D(10.0), D(50.0))
    assert info.value.faults & TableFault.WATCHDOG
    # heartbeat back, reset, run again
    rig.driver.start_heartbeat()
    rig.run(0.1)
    rig.driver.enable()
    rig.driver.rate_mode(D(10.0), D(50.0))
    rig.run(0.5)
    assert rig.driver.faults == TableFault.NONE and rig.driver.status().rate_rad_s > 0


def test_motion_is_refused_without_heartbeat():
    r = TtRig(heartbeat="off")
    try:
        r.driver.enable()  # STOP is always accepted
        with pytest.raises(CommandRejected) as info:
            r.driver.rate_mode(D(10.0), D(50.0))
        assert info.value.reason == "NO_HEARTBEAT"
    finally:
        r.close()


def test_interlock_opens_stops_and_faults(rig):
    events = []
    rig.driver.on_event = events.append
    rig.driver.enable()
    rig.driver.rate_mode(D(40.0), D(100.0))
    rig.run(1.0)
    rig.emulator.set_interlock(True)
    rig.run(0.5)
    st = rig.driver.status()
    assert st.faults & TableFault.INTERLOCK_OPEN and st.rate_rad_s == 0.0
    assert any(e.faults & TableFault.INTERLOCK_OPEN for e in events if e.kind == "fault_raised")
    with pytest.raises(TableFaultError):
        rig.driver.move_relative(D(90.0), D(10.0), D(10.0))
    with pytest.raises(TableFaultError):  # reset cannot clear an open interlock
        rig.driver.enable()
    rig.emulator.set_interlock(False)
    rig.driver.enable()
    assert rig.driver.faults == TableFault.NONE
    assert any(e.kind == "fault_cleared" for e in events)


@pytest.mark.parametrize("lose", ["ack", "command"])
def test_lost_frames_are_retried_without_a_duplicate_move(rig, lose):
    rig.driver.enable()
    rig.run(0.2)
    if lose == "ack":
        # the immediate ack and the periodic (10 Hz) states within the 0.2 s ack timeout
        rig.emulator.drop_tx("TT_State", 3)
    else:
        rig.emulator.drop_rx("TT_Command", 1)
    rig.driver.move_relative(D(90.0), D(30.0), D(60.0))
    assert rig.driver.counters.retries >= 1
    assert rig.driver.wait_in_position(20.0)
    rig.run(3.0)  # would show a second 90° if the retry had executed again
    moves = [c for c in rig.emulator.executed if c.mode == TableMode.RELATIVE]
    assert len(moves) == 1
    assert rig.emulator.counters.command_retries == (1 if lose == "ack" else 0)
    assert abs(math.degrees(rig.driver.status().angle_rad) - 90.0) <= 3 * ARCSEC_DEG


def test_bus_off_times_out_with_ack_timeout(rig):
    rig.driver.enable()
    rig.emulator.inject_bus_off(5.0)
    t0 = rig.clock.now()
    with pytest.raises(AckTimeout):
        rig.driver.rate_mode(D(10.0), D(10.0))
    assert rig.clock.now() - t0 <= (1 + rig.driver.ack_retries) * rig.driver.ack_timeout_s + 0.05
    assert rig.driver.counters.ack_timeouts == 1


def test_delayed_state_frames_still_acknowledge(rig):
    rig.driver.enable()
    rig.emulator.delay_tx("TT_State", 0.05, count=3)
    rig.driver.rate_mode(D(5.0), D(10.0))
    assert rig.emulator.counters.tx_delayed >= 1


@pytest.mark.parametrize("fault", ["overspeed", "encoder", "amplifier"])
def test_drive_faults_stop_the_table(rig, fault):
    rig.driver.enable()
    rig.driver.rate_mode(D(100.0), D(100.0))
    rig.run(1.5)
    getattr(rig.emulator, {"overspeed": "inject_overspeed", "encoder": "inject_encoder_glitch",
                           "amplifier": "inject_amplifier_fault"}[fault])()
    rig.run(2.0)
    expected = {"overspeed": TableFault.OVERSPEED, "encoder": TableFault.ENCODER,
                "amplifier": TableFault.AMPLIFIER}[fault]
    assert rig.driver.faults & expected
    assert rig.driver.status().rate_rad_s == 0.0
    with pytest.raises(TableFaultError):
        rig.driver.rate_mode(D(10.0), D(10.0))
    rig.driver.enable()
    assert rig.driver.faults == TableFault.NONE


def test_overspeed_is_visible_before_the_stop(rig):
    rig.driver.enable()
    rig.driver.rate_mode(D(100.0), D(100.0))
    rig.run(1.5)
    rig.emulator.inject_overspeed()
    peak = max(abs(s.rate_rad_s) for s in rig.run(2.0))
    assert math.degrees(peak) >= 219.0


def test_bad_frames_are_counted_and_skipped(rig):
    rig.driver.enable()
    noise = can.Bus(interface="virtual", channel=rig.channel)
    try:
        noise.send(can.Message(arbitration_id=0x555, is_extended_id=False, data=b"\x01\x02"))
        noise.send(can.Message(arbitration_id=0x180, is_extended_id=False, data=b"\x01\x02\x03"))
        noise.send(can.Message(arbitration_id=0x180, is_extended_id=True, data=bytes(8)))
        noise.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(4)))
        noise.send(can.Message(arbitration_id=0x180, is_extended_id=False, data=b"\xff" * 8))  # angle 419°
        rig.run(0.05)
    finally:
        noise.shutdown()
    c = rig.driver.counters
    assert c.unknown_id == 2 and c.bad_dlc == 2 and c.out_of_range == 1
    assert all(0 <= s.angle_rad < 2 * math.pi for s in rig.driver.poll())


def test_motion_segments_are_the_truth(rig):
    rig.driver.enable()
    rig.driver.rate_mode(D(20.0), D(40.0))
    rig.run(1.0)
    rig.driver.move_relative(D(-90.0), D(30.0), D(60.0))
    rig.driver.wait_in_position(20.0)
    t1 = rig.clock.now()
    seg = rig.emulator.motion_segments(0.5, t1)
    assert seg.dtype == np.float64 and seg.ndim == 2 and seg.shape[1] == 4
    assert seg[0, 0] <= 0.5 and np.all(np.diff(seg[:, 0]) > 0) and seg[-1, 0] <= t1
    # continuity: each piece ends where the next begins
    tau = np.diff(seg[:, 0])
    end_angle = seg[:-1, 1] + seg[:-1, 2] * tau + 0.5 * seg[:-1, 3] * tau**2
    end_rate = seg[:-1, 2] + seg[:-1, 3] * tau
    assert np.allclose(end_angle, seg[1:, 1], atol=1e-12)
    assert np.allclose(end_rate, seg[1:, 2], atol=1e-12)
    # the encoder shows the same motion
    st = rig.driver.status()
    i = np.searchsorted(seg[:, 0], st.time_s, side="right") - 1
    tau_s = st.time_s - seg[i, 0]
    angle = seg[i, 1] + seg[i, 2] * tau_s + 0.5 * seg[i, 3] * tau_s**2
    assert abs(math.degrees(angle) % 360.0 - math.degrees(st.angle_rad)) <= 1e-4
    # the history older than what was asked for is gone; asking again from later is fine
    rig.run(0.1)
    rig.emulator.motion_segments(t1, rig.clock.now())
    with pytest.raises(ValueError):
        rig.emulator.motion_segments(0.0, t1)
    with pytest.raises(ValueError):
        rig.emulator.motion_segments(t1, rig.clock.now() + 1.0)  # the future is not truth yet


def _scripted_run(seed: int) -> tuple[np.ndarray, list]:
    r = TtRig(seed=seed)
    try:
        r.driver.enable()
        r.driver.rate_mode(D(21.6), D(50.0))
        r.run(1.0)
        r.driver.move_absolute(D(180.0), D(21.6), D(50.0))
        r.driver.wait_in_position(20.0)
        statuses = r.run(0.3)
        return r.emulator.motion_segments(0.0, r.clock.now()), [(s.time_s, s.angle_rad) for s in statuses]
    finally:
        r.close()


def test_deterministic_for_a_seed():
    a_seg, a_st = _scripted_run(11)
    b_seg, b_st = _scripted_run(11)
    c_seg, _ = _scripted_run(12)
    assert np.array_equal(a_seg, b_seg) and a_st == b_st
    assert not np.array_equal(a_seg, c_seg)


def test_bus_from_python_can_environment(monkeypatch):
    channel = f"tt-env-{uuid.uuid4().hex}"
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    monkeypatch.setenv("CAN_BITRATE", "1000000")
    emu_bus = can.Bus(interface="virtual", channel=channel)
    emulator = TurntableEmulator(emu_bus)
    driver = Turntable920E.from_config({"ack_timeout_s": 0.1, "imu_max_rate_dps": 90.0},
                                       clock=TtLockstepClock(emulator))
    try:
        assert driver.bus.channel_info == f"Virtual bus channel {channel}"
        assert driver.limits.imu_max_rate_dps == 90.0
        driver.enable()
    finally:
        driver.close()
        emu_bus.shutdown()


def test_wall_clock_heartbeat_uses_send_periodic():
    """Hardware mode: the emulator in a real-time thread, the driver on the wall
    clock; send_periodic keeps the watchdog quiet without any poll() calls."""
    channel = f"tt-rt-{uuid.uuid4().hex}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    emulator = TurntableEmulator(emu_bus, seed=3)
    stop = threading.Event()
    thread = threading.Thread(target=emulator.run_realtime, args=(stop,), daemon=True)
    thread.start()
    driver = Turntable920E(interface="virtual", channel=channel)
    try:
        assert driver.heartbeat_mode == "periodic" and driver.clock.realtime
        driver.enable()
        driver.rate_mode(D(30.0), D(100.0))
        time.sleep(1.0)  # no poll(): only the periodic task talks
        driver.poll()
        assert driver.faults == TableFault.NONE
        assert math.degrees(driver.status().rate_rad_s) == pytest.approx(30.0, rel=1e-4)
        driver.stop()
    finally:
        driver.close()
        stop.set()
        thread.join(5)
        emu_bus.shutdown()


# ----------------------------------------------------------------------------- slcan on a pty
def _slcan_exchange(port: serial.Serial, bus: SlcanPtyBus, line: bytes, received: list | None = None) -> bytes:
    port.write(line)
    port.flush()
    deadline = time.monotonic() + 2.0
    reply = b""
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.01)
        if msg is not None and received is not None:
            received.append(msg)
        reply += port.read(port.in_waiting or 1)
        if reply.endswith((b"\r", b"\a")):
            return reply
    return reply


def test_slcan_adapter_answers_lawicel_commands():
    link = open_pty()
    bus = SlcanPtyBus(link)
    port = serial.Serial(link.slave_path, timeout=0.01)
    try:
        assert _slcan_exchange(port, bus, b"C\r") == b"\r"
        assert _slcan_exchange(port, bus, b"S8\r") == b"\r" and bus.bitrate == 1_000_000
        assert _slcan_exchange(port, bus, b"\r") == b"\r"
        assert _slcan_exchange(port, bus, b"V\r") == b"V1013\r"
        assert _slcan_exchange(port, bus, b"N\r") == b"NTT92\r"
        assert _slcan_exchange(port, bus, b"t1010\r") == b"\a"  # channel still closed
        assert _slcan_exchange(port, bus, b"O\r") == b"\r"
        assert _slcan_exchange(port, bus, b"S6\r") == b"\a"  # bitrate while open
        frames: list = []
        assert _slcan_exchange(port, bus, b"t10112A\r", frames) == b"z\r"
        assert _slcan_exchange(port, bus, b"T123456782BEEF\r", frames) == b"Z\r"
        assert _slcan_exchange(port, bus, b"d1011AA\r") == b"\a"  # FD: classic only
        assert _slcan_exchange(port, bus, b"t10\xff\r") == b"\a"
        assert _slcan_exchange(port, bus, b"t1012A\r", frames) == b"\a"  # short data
        frames.append(bus.recv(timeout=0))
        assert len(frames) == 3 and frames[0].arbitration_id == 0x101 and bytes(frames[0].data) == b"\x2a"
        assert frames[1].is_extended_id and bytes(frames[1].data) == b"\xbe\xef"
        assert frames[2] is None
        bus.send(can.Message(arbitration_id=0x180, is_extended_id=False, data=b"\x01\x02"))
        time.sleep(0.01)
        assert port.read(64) == b"t18020102\r"
        assert bus.counters.errors == 5
    finally:
        port.close()
        bus.shutdown()


def test_a_garbled_slcan_line_is_counted_and_the_next_frame_still_arrives():
    """A serial overrun can cut an slcan line; python-can's slcan parser then raises on the
    mangled text. The driver counts it and keeps draining (bad input is counted, not fatal)."""
    from drivers.turntable_920e.codec import load_dbc

    link = open_pty()
    driver = Turntable920E(interface="slcan", channel=link.slave_path, bitrate=1_000_000, sleep_after_open=0)
    try:
        status = load_dbc().get_message_by_name("TT_Status")
        data = status.encode({"Angle_deg": 12.5, "Rate_dps": 0.0, "TimeStamp_ms": 100.0})
        good = f"t{status.frame_id:03X}8{data.hex().upper()}\r".encode()
        # a line cut by an overrun and run into the next one, then a whole frame
        link.write(good[:7] + good + good)
        deadline = time.monotonic() + 5.0
        statuses = []
        while len(statuses) < 1 and time.monotonic() < deadline:
            statuses += driver.poll()
            time.sleep(0.01)
        assert driver.counters.garbled_frames == 1
        assert len(statuses) == 1 and math.degrees(statuses[0].angle_rad) == pytest.approx(12.5, abs=1e-4)
    finally:
        driver.close()
        link.close()


def test_slcan_on_pty_from_another_process(tmp_path):
    """The emulator as an slcan adapter in a separate process; the driver uses
    python-can's own slcan interface on the pty path, on the wall clock."""
    link = tmp_path / "turntable-can"
    server = subprocess.Popen(
        [sys.executable, "-m", "sim_backends.slcan_server", "--link", str(link), "--duration", "30", "--seed", "5"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    driver = None
    try:
        banner = server.stdout.readline()
        assert "slcan turntable on /dev/pts/" in banner, server.stderr.read() if server.poll() is not None else banner
        driver = Turntable920E(interface="slcan", channel=str(link), bitrate=1_000_000, sleep_after_open=0)
        # python-can's slcan reads byte by byte with the port's timeout: non-zero, every empty poll would
        # stall the 1 kHz nav service for that long
        assert driver.bus.serialPortOrig.timeout == 0
        driver.enable()
        driver.move_relative(D(90.0), D(100.0), D(100.0))
        assert driver.wait_in_position(5.0)
        driver.poll()
        assert abs(math.degrees(driver.status().angle_rad) - 90.0) <= 3 * ARCSEC_DEG
        driver.rate_mode(D(-45.0), D(100.0))
        assert driver.wait_until(lambda s: abs(math.degrees(s.rate_rad_s) + 45.0) < 0.01, 3.0)
        driver.stop()
        assert driver.wait_until(lambda s: s.rate_rad_s == 0.0, 3.0)
        assert driver.counters.status_frames > 100 and driver.faults == TableFault.NONE
    finally:
        if driver is not None:
            driver.close()
        server.terminate()
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait(timeout=5)
    assert server.returncode == 0


# ----------------------------------------------------------------------------- socketcan
@pytest.mark.skipif(not os.path.exists("/sys/class/net/vcan0"),
                    reason="no vcan0 here (sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0)")
def test_socketcan_vcan0():
    emu_bus = can.Bus(interface="socketcan", channel="vcan0")
    emulator = TurntableEmulator(emu_bus, seed=4)
    stop = threading.Event()
    thread = threading.Thread(target=emulator.run_realtime, args=(stop,), daemon=True)
    thread.start()
    driver = Turntable920E(interface="socketcan", channel="vcan0", bitrate=1_000_000)
    try:
        driver.enable()
        driver.move_relative(D(45.0), D(90.0), D(100.0))
        assert driver.wait_in_position(5.0)
        assert abs(math.degrees(driver.status().angle_rad) - 45.0) <= 3 * ARCSEC_DEG
    finally:
        driver.close()
        stop.set()
        thread.join(5)
        emu_bus.shutdown()
