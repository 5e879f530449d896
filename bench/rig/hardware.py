"""The bench in real time: real (or real-time emulated) devices, the same drivers and nav loop.

One thread does everything, like the lockstep bench: the controller's waits
go through ``RealTimeClock.sleep`` (``bench.rig.clock``), which services the drivers every
``service_period_s`` (1 ms) — drain the table status, the IMU port and the GPS
port into the nav loop — and sleeps in between. Whatever arrived since the
last service is processed as one block, so when the loop falls behind it
processes larger blocks; nothing is queued without bound and nothing is
dropped. Latency and block sizes are measured and exposed. Table statuses that come
before the first IMU block (no time offset to map them with yet) are held, bounded, until it does.
"""
from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from bench.rig import realtime
from bench.rig.clock import RealTimeClock  # lived here: callers import it from here as before
from bench.rig.base import BenchCounters, DeviceBench
from drivers.interfaces import GnssReceiver, InertialSensor, TableStatus, Turntable
from nav.loop import NavLoop

_log = logging.getLogger(__name__)


@dataclass
class LatencyStats:
    """A latency per processed IMU block, in a bounded ring so a 72 h run does not grow."""

    capacity: int = 100_000
    values_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    count: int = 0
    max_block_samples: int = 0

    def __post_init__(self):
        self.values_s = np.zeros(self.capacity)

    def add(self, latency_s: float, samples: int) -> None:
        self.values_s[self.count % self.capacity] = latency_s
        self.count += 1
        self.max_block_samples = max(self.max_block_samples, samples)

    def percentiles_ms(self) -> dict:
        v = self.values_s[: min(self.count, self.capacity)]
        if not len(v):
            return {"p50": None, "p99": None, "max": None, "blocks": 0}
        return {"p50": float(np.percentile(v, 50) * 1e3), "p99": float(np.percentile(v, 99) * 1e3),
                "max": float(v.max() * 1e3), "blocks": self.count, "max_block_samples": self.max_block_samples}


class DeviceTimeOffset:
    """Offset host time - device time, from arrivals: the least-delayed arrival bounds it.

    The estimate follows the smallest (arrival - device time) seen, and may creep up by
    ``drift_ppm`` so two free-running crystals (tens of ppm apart) stay tracked over 72 h.
    """

    def __init__(self, drift_ppm: float = 200.0):
        self.drift = drift_ppm * 1e-6
        self.offset_s: float | None = None
        self._t_host = 0.0

    def observe(self, host_s: float, device_s: float) -> float:
        obs = host_s - device_s
        if self.offset_s is None or obs < self.offset_s:
            self.offset_s = obs
        else:
            self.offset_s = min(obs, self.offset_s + self.drift * (host_s - self._t_host))
        self._t_host = host_s
        return self.offset_s


class HardwareBench(DeviceBench):
    """Real devices (or emulators in real time) through the drivers into the nav loop.

    Device clocks differ: the table's status times are mapped onto the IMU's device time
    through each one's offset to the host clock, so the nav loop interpolates the table
    angle on IMU time as it does on the virtual bench (where all share the simulated time).
    """

    # table statuses that arrive before the first IMU block (no IMU offset yet to map them with)
    # are held, up to this much table time, and delivered when it comes; older ones are dropped
    # and counted (``early_statuses_dropped``). The count cap bounds memory whatever the stamps.
    EARLY_STATUS_WINDOW_S = 5.0
    EARLY_STATUS_MAX = 5_000  # 5 s at 1 kHz; the table sends ~110 Hz

    def __init__(self, table: Turntable, imu: InertialSensor, gps: GnssReceiver, nav: NavLoop,
                 clock: RealTimeClock, realtime_session: realtime.RealtimeSession | None = None):
        self.table, self.imu, self.gps, self.nav, self.clock = table, imu, gps, nav, clock
        self.realtime = realtime_session  # undone at close
        # Frame arrival -> nav state updated, bounded per block: the previous read drained the port,
        # so every frame read now arrived after it began. (A model from device time stamps would
        # also count the device's own output latency and tick, which are not the nav loop's.)
        self.latency = LatencyStats()
        self._init_hooks()
        self._imu_offset = DeviceTimeOffset()
        self._table_offset = DeviceTimeOffset()
        self._early_statuses: deque[TableStatus] = deque()  # table device time, before the IMU offset
        self.early_statuses_dropped = 0
        self._previous_read = self._opened_s = time.monotonic()
        clock.on_tick.append(self.service)

    def counters(self) -> BenchCounters:
        counters = super().counters()
        counters.table["early_statuses_dropped"] = self.early_statuses_dropped
        return counters

    def _hold_early(self, statuses: list[TableStatus]) -> None:
        early = self._early_statuses
        early.extend(statuses)
        dropped = 0
        newest_s = early[-1].time_s
        while len(early) > self.EARLY_STATUS_MAX or newest_s - early[0].time_s > self.EARLY_STATUS_WINDOW_S:
            early.popleft()
            dropped += 1
        if dropped:
            if not self.early_statuses_dropped:
                _log.warning("no IMU data yet: table statuses older than %g s are dropped (not logged) "
                             "until it comes", self.EARLY_STATUS_WINDOW_S)
            self.early_statuses_dropped += dropped

    def service(self, now: float) -> None:
        statuses = self.table.poll()
        read_start = time.monotonic()
        block = self.imu.read_block()
        if len(block):
            # the last frame was there when the read returned (not when it began: a read drains
            # the port, and frames arriving meanwhile come with it)
            self._imu_offset.observe(time.monotonic(), float(block.device_time_s[-1]))
        if statuses:
            host = time.monotonic()
            self._table_offset.observe(host, statuses[-1].time_s)
            if self._imu_offset.offset_s is None:
                self._hold_early(statuses)
                statuses = []
        if self._imu_offset.offset_s is not None and (statuses or self._early_statuses):
            if self._early_statuses:
                # the held ones first, in order, with this batch's shift: the table offset estimate
                # now is the least-delayed of all arrivals so far, theirs included, so it is at least
                # as good as the one at their arrival, and one shift keeps the time line continuous
                statuses = [*self._early_statuses, *statuses]
                self._early_statuses.clear()
                if self.early_statuses_dropped:
                    _log.warning("%d table statuses before the first IMU block were dropped (beyond %g s)",
                                 self.early_statuses_dropped, self.EARLY_STATUS_WINDOW_S)
            shift = self._table_offset.offset_s - self._imu_offset.offset_s
            statuses = [s._replace(time_s=s.time_s + shift) for s in statuses]
            self._deliver_table(statuses)
        if len(block):
            self.nav.on_imu(block)
            self.latency.add(time.monotonic() - self._previous_read, len(block))
            for callback in self.on_imu_block:
                callback(block)
        self._previous_read = read_start
        self._deliver_gps(self.gps.read_fixes())

    def log_time(self, clock_s: float) -> float:
        """A host time on the log's time line (the IMU's device time), through the IMU's offset to
        the host clock; before the IMU is heard, seconds since the bench opened."""
        offset = self._imu_offset.offset_s
        return clock_s - (self._opened_s if offset is None else offset)

    def close(self) -> None:
        self._close_devices()
        if self.realtime is not None:
            self.realtime.leave()
            self.realtime = None


def warm_up_kernels(nav_cfg) -> None:
    """Compile (or load from numba's cache) the nav kernels now, at normal priority (FogImu.open
    does the decoder's).

    Compiling takes seconds of a full core; done on the first frames under SCHED_FIFO it
    would starve the host, and the first frames would wait for it.
    """
    from nav.imu_spec import load_imu_spec
    from sim_backends.memory_feed import MemoryFeed
    from sim_backends.motion import RotationScheme
    from sim_backends.fast_path import SimulationConfig

    sim = SimulationConfig(load_imu_spec("ideal"), RotationScheme("eight-sequence", math.radians(10.0)),
                           duration_s=4.0, imu_rate_hz=nav_cfg.imu_rate_hz, lat_rad=nav_cfg.lat_rad,
                           lon_rad=nav_cfg.lon_rad)
    # through coarse and fine alignment into navigation, with GPS comparison
    nav = NavLoop(replace(nav_cfg, align_s=2.0, coarse_align_s=1.0))
    for block in MemoryFeed(sim, block_s=0.5):
        nav.on_table(block.table)
        nav.on_imu(block.imu)
        nav.on_gps(block.gps)


def open_hardware_bench(devices, nav: NavLoop, imu_rate_hz: float) -> HardwareBench:
    """A HardwareBench on the devices of a campaign's [devices] table (bench.rig.device_config.DeviceConfig)."""
    from drivers.fog_imu.driver import FogImu
    from drivers.gps_nmea.driver import NmeaGps
    from drivers.turntable_920e.driver import Turntable920E

    for name in ("turntable", "imu", "gps"):
        if getattr(devices, name) is None:
            raise ValueError(f"devices.{name}: missing; --hardware needs all three devices configured")
    warm_up_kernels(nav.cfg)  # before the ports open: nothing queues up meanwhile
    clock = RealTimeClock()
    table = Turntable920E.from_config(devices.turntable.driver_options(), clock=clock)
    imu = FogImu(devices.imu.port, devices.imu.baudrate, rate_hz=imu_rate_hz, read_timeout_s=0.0, clock=clock)
    gps = NmeaGps(devices.gps.port, devices.gps.baud, clock=clock, reconnect_attempts=None)  # GPS may come back
    imu.open()
    gps.open()
    host = devices.host
    return HardwareBench(table, imu, gps, nav, clock, realtime.enter(host.realtime_priority, host.lock_memory))
