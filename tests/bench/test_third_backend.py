"""A third backend written only from drivers/interfaces.py's Protocols, driven by the real bench code.

If the bench used anything the Protocols do not declare, this backend would lack it and the bench
would fail here: the Protocols are then the whole contract a new device (or a new emulator) has to
meet. Pure Python on a simulated clock: a table that moves on trapezoidal profiles, an ideal IMU on
it (Earth rate and gravity at the site, the table's turn), a GPS that reports the site; each with its
own device clock, as hardware has.
"""
from __future__ import annotations

import math

import can
import numpy as np
import pytest

from bench.rig import hardware
from bench.rig.hardware import HardwareBench
from bench.run.health import DeviceHealth
from bench.run.scheme_executor import SchemeExecutor, wrap_pi
from drivers.interfaces import (
    IMU_SAMPLE_DTYPE,
    Clock,
    FixQuality,
    GnssReceiver,
    GpsCounters,
    GpsFix,
    ImuBlock,
    ImuCounters,
    InertialSensor,
    TableEvent,
    TableFault,
    TableMode,
    TableStatus,
    Turntable,
)
from nav import earth
from nav.loop import NavLoop, NavLoopConfig

LAT, LON = math.radians(45.7), math.radians(126.6)
IMU_RATE_HZ, TABLE_STATUS_HZ = 200.0, 100.0
# each device keeps its own time: offsets to the host clock, as HardwareBench has to map them
IMU_CLOCK_S, TABLE_CLOCK_S, GPS_UTC_S = -5.0, -7.0, 43_200.0 - 1_000.0


class SimClock:
    """Simulated host clock: ``sleep`` moves time in steps and runs ``on_tick`` after each, as
    ``RealTimeClock.sleep`` services the devices every period."""

    realtime = False  # only sleep moves it

    def __init__(self, step_s: float = 0.005):
        self.t, self.step_s = 1_000.0, step_s
        self.on_tick: list = []

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        end = self.t + max(0.0, seconds)
        while True:
            for callback in self.on_tick:
                callback(self.t)
            if self.t >= end - 1e-12:
                return
            self.t = min(end, self.t + self.step_s)


class Profile:
    """The table's motion since its last command: angle and rate at host time t (trapezoid)."""

    def __init__(self, t0: float, angle0: float, delta: float = 0.0, rate: float = 1.0, accel: float = 1.0):
        self.t0, self.angle0, self.sign, self.d = t0, angle0, math.copysign(1.0, delta), abs(delta)
        self.v, self.a = (rate, accel) if self.d >= rate**2 / accel else (math.sqrt(self.d * accel), accel)
        self.ta = self.v / self.a
        self.duration = self.d / self.v + self.ta if self.d else 0.0

    def at(self, t: float) -> tuple[float, float]:
        tau = min(max(0.0, t - self.t0), self.duration)
        if tau < self.ta:
            s, w = 0.5 * self.a * tau**2, self.a * tau
        elif tau < self.duration - self.ta:
            s, w = 0.5 * self.a * self.ta**2 + self.v * (tau - self.ta), self.v
        else:
            rest = self.duration - tau
            s, w = self.d - 0.5 * self.a * rest**2, self.a * rest
        return self.angle0 + self.sign * s, self.sign * w

    def done(self, t: float) -> bool:
        return t >= self.t0 + self.duration


class SimTable:
    """``Turntable``: commands take effect (and are acknowledged) at once; statuses at 100 Hz."""

    def __init__(self, clock: Clock, angle_rad: float):
        self.clock = clock
        self.counters = _Counts()
        self.on_frame: list = []  # no frame-level wire: never called
        self.on_event = None
        self.mode = TableMode.OFF
        self.motion = Profile(clock.now(), angle_rad)
        self._next_status_s = clock.now()
        self._pending: list[TableStatus] = []
        self._status: TableStatus | None = None

    def angle_at(self, t: float) -> tuple[float, float]:
        return self.motion.at(t)

    def _status_at(self, t: float) -> TableStatus:
        angle, rate = self.motion.at(t)
        moving_mode = self.mode in (TableMode.POSITION, TableMode.RELATIVE)
        return TableStatus(t + TABLE_CLOCK_S, angle % (2 * math.pi), rate, self.mode,
                           moving_mode and self.motion.done(t), TableFault.NONE, self.counters.commands % 16)

    def _pump(self) -> None:
        while self._next_status_s <= self.clock.now():
            self._status = self._status_at(self._next_status_s)
            self._pending.append(self._status)
            self._next_status_s += 1.0 / TABLE_STATUS_HZ

    def _command(self, mode: TableMode, motion: Profile) -> None:
        self.counters.commands += 1
        self.mode, self.motion = mode, motion
        self._pump()
        self._status = self._status_at(self.clock.now())  # the acknowledgement's state

    def _hold(self, mode: TableMode) -> None:  # an ideal stop: at rest where it is
        self._command(mode, Profile(self.clock.now(), self.motion.at(self.clock.now())[0]))

    def enable(self) -> None:
        self._hold(TableMode.STOP)
        if self.on_event is not None:
            self.on_event(TableEvent(self.clock.now(), "fault_cleared", TableFault.NONE, "enabled"))

    def rate_mode(self, rate_rad_s: float, accel_rad_s2: float) -> None:
        raise NotImplementedError("not used by the bench")

    def move_absolute(self, angle_rad: float, rate_rad_s: float, accel_rad_s2: float) -> None:
        now = self.clock.now()
        angle = self.motion.at(now)[0]
        self._command(TableMode.POSITION, Profile(now, angle, wrap_pi(angle_rad - angle), rate_rad_s, accel_rad_s2))

    def move_relative(self, delta_rad: float, rate_rad_s: float, accel_rad_s2: float) -> None:
        now = self.clock.now()
        self._command(TableMode.RELATIVE, Profile(now, self.motion.at(now)[0], delta_rad, rate_rad_s, accel_rad_s2))

    def stop(self) -> None:
        self._hold(TableMode.STOP)

    def emergency_stop(self) -> None:
        self._hold(TableMode.ESTOP)

    def status(self) -> TableStatus | None:
        return self._status

    def poll(self) -> list[TableStatus]:
        self._pump()
        out, self._pending = self._pending, []
        return out

    def close(self) -> None:
        pass


class _Counts:
    def __init__(self):
        self.commands = 0


class SimImu:
    """``InertialSensor``: ideal increments of the IMU on ``table`` (s turned by the table angle about
    up, ship level and heading north), integrated over each sample with Simpson's rule."""

    def __init__(self, clock: Clock, table: SimTable):
        self.clock, self.table = clock, table
        self.counters = ImuCounters()
        self.on_bytes: list = []  # no byte stream: never called
        self._open = False
        self._last_k = math.floor(clock.now() * IMU_RATE_HZ)
        self._w_n = earth.earth_rate_n(LAT)  # east, north, up
        self._g = earth.gravity(LAT, 0.0)

    @property
    def connected(self) -> bool:
        return self._open

    def open(self) -> None:
        self._open = True

    def _increment(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        (a0, _), (am, _), (a1, _) = (self.table.angle_at(t) for t in (t0, 0.5 * (t0 + t1), t1))
        dt = t1 - t0
        sin_int = dt * (math.sin(a0) + 4 * math.sin(am) + math.sin(a1)) / 6
        cos_int = dt * (math.cos(a0) + 4 * math.cos(am) + math.cos(a1)) / 6
        # omega_s = Rz(-theta) omega_n + [0, 0, theta']; f_s = [0, 0, g] (the turn is about up)
        we, wn, wu = self._w_n
        dtheta = (we * cos_int + wn * sin_int, -we * sin_int + wn * cos_int, wu * dt + (a1 - a0))
        return np.array(dtheta), np.array((0.0, 0.0, self._g * dt))

    def read_block(self, max_samples: int | None = None) -> ImuBlock:
        k_now = math.floor(self.clock.now() * IMU_RATE_HZ + 1e-9)
        ks = range(self._last_k + 1, k_now + 1)
        if max_samples is not None:
            ks = ks[:max_samples]
        samples = np.zeros(len(ks), IMU_SAMPLE_DTYPE)
        for i, k in enumerate(ks):
            t1 = k / IMU_RATE_HZ
            samples["dtheta_rad"][i], samples["dv_mps"][i] = self._increment(t1 - 1 / IMU_RATE_HZ, t1)
        samples["device_time_s"] = np.array(ks, float) / IMU_RATE_HZ + IMU_CLOCK_S
        samples["sequence"] = np.array(ks) % 128
        if len(ks):
            self._last_k = ks[-1]
        self.counters.frames += len(ks)
        return ImuBlock(samples)

    def close(self) -> None:
        self._open = False


class SimGps:
    """``GnssReceiver``: a 1 Hz fix at the site, stamped in UTC seconds of day."""

    def __init__(self, clock: Clock):
        self.clock = clock
        self.counters = GpsCounters()
        self.on_bytes: list = []
        self._open = False
        # the first fix a second after the start, when the IMU has been heard: a fix before the first
        # IMU block is stamped on HardwareBench's provisional time line (seconds since it opened), and
        # the health monitor would take the jump to IMU time for a GPS outage
        self._next_s = math.floor(clock.now()) + 1.0

    @property
    def connected(self) -> bool:
        return self._open

    def open(self) -> None:
        self._open = True

    def read_fixes(self) -> list[GpsFix]:
        fixes = []
        while self._next_s <= self.clock.now():
            fixes.append(GpsFix(self._next_s + GPS_UTC_S, LAT, LON, 0.0, quality=FixQuality.GPS, satellites=9,
                                hdop=0.8, sigma_horizontal_m=1.0, received_time_s=self.clock.now()))
            self._next_s += 1.0
        self.counters.fixes += len(fixes)
        return fixes

    def close(self) -> None:
        self._open = False


def test_the_shipped_drivers_and_the_third_backend_meet_the_protocols():
    from drivers.fog_imu.driver import FogImu
    from drivers.gps_nmea.driver import NmeaGps
    from drivers.turntable_920e.driver import Turntable920E

    clock = SimClock()
    table = SimTable(clock, 0.0)
    assert isinstance(table, Turntable) and isinstance(SimImu(clock, table), InertialSensor)
    assert isinstance(SimGps(clock), GnssReceiver) and isinstance(clock, Clock)
    # the drivers the benches use declare everything the Protocols say (ports are not opened)
    with can.Bus(interface="virtual", channel="third-backend-protocols") as bus:
        real_table = Turntable920E(bus=bus, heartbeat="off")
        assert isinstance(real_table, Turntable)
        real_table.close()
    assert isinstance(FogImu("/dev/null-not-opened"), InertialSensor)
    assert isinstance(NmeaGps("/dev/null-not-opened"), GnssReceiver)
    # and a device missing one declared hook is not taken for one
    del table.on_event
    assert not isinstance(table, Turntable)


def test_the_bench_navigates_and_runs_a_scheme_on_the_third_backend(monkeypatch):
    clock = SimClock()
    # HardwareBench takes arrival times from the host clock: the simulated one here
    monkeypatch.setattr(hardware.time, "monotonic", clock.now)
    table = SimTable(clock, math.radians(30.0))  # not at the reference position: homing must move it
    imu, gps = SimImu(clock, table), SimGps(clock)
    imu.open()
    gps.open()
    nav = NavLoop(NavLoopConfig(LAT, LON, 0.0, IMU_RATE_HZ, align_s=4.0, coarse_align_s=2.0))
    solutions, health_events = [], []
    nav.subscribe(solutions.extend)
    bench = HardwareBench(table, imu, gps, nav, clock)
    health = DeviceHealth(IMU_RATE_HZ, log_time=bench.log_time,
                          on_event=lambda t, message, **kw: health_events.append((kw["name"], message)))
    health.attach(bench)

    rate, accel = math.radians(45.0), math.radians(90.0)
    moves = (math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2)
    executor = SchemeExecutor(bench.table, clock, moves, rate, accel, dwell_s=1.0)
    bench.table.enable()
    assert executor.home(0.0, timeout_s=10.0)
    st = table.status()
    assert st.in_position and abs(wrap_pi(st.angle_rad)) < 1e-9
    start = clock.now()
    executor.run(start + 14.5)  # first dwell 1 s, then 2.5 s moves with 1 s dwells: 4 moves
    bench.service(clock.now())  # the last data in
    health.finish(bench.log_time(clock.now()))
    end = clock.now()

    # the scheme: moves confirmed on time at their targets, nothing late or off target
    assert executor.moves_done == 4 and executor.recoveries == 0
    assert {e.kind for e in executor.events} <= {"arrived"}
    # the nav loop got every IMU sample and every status, aligned, and navigated through the moves
    assert nav.stats.samples == imu.counters.frames > (end - start) * IMU_RATE_HZ
    assert nav.alignment is not None and nav.nav_start_time_s is not None
    assert abs(math.degrees(wrap_pi(nav.alignment.heading_rad))) < 0.1
    navigating = [s for s in solutions if s.time_s > nav.nav_start_time_s]
    assert navigating[-1].time_s > nav.nav_start_time_s + 9.0
    # the ship stays put and level, heading north, while the table turns under the IMU
    assert max(s.position_error_horizontal_m for s in navigating) < 0.5
    assert max(abs(math.degrees(wrap_pi(s.heading_rad))) for s in navigating) < 0.1
    # the table angle the nav loop used (statuses mapped from table onto IMU time) followed the moves
    # to 180° and back to 0°
    angles = np.degrees(np.unwrap([s.table_angle_rad for s in navigating]))
    assert angles.max() == pytest.approx(180.0, abs=1e-6) and abs(angles[-1]) < 1e-6
    # the bench's counters and health read the devices only through the Protocols
    counters = bench.counters()
    assert counters.table["commands"] == table.counters.commands == 6  # enable, home, 4 moves
    assert counters.imu["frames"] == imu.counters.frames and counters.gps["fixes"] == gps.counters.fixes >= 15
    assert health.counters()["imu_outages"] == health.counters()["table_status_outages"] == 0
    assert health.counters()["gps_outages"] == 0
    assert health.table_events == {"fault_cleared": 1}  # heard through on_event
    assert [name for name, _ in health_events] == ["turntable.fault_cleared"]
    bench.close()
    assert not imu.connected and not gps.connected and table.status().mode == TableMode.STOP
