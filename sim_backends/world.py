"""The virtual bench's world: truth, IMU error model and the three device emulators, in lockstep.

One ``step(until_s)`` advances the table emulator first (its motion is the
truth the IMU sees), then the IMU emulator (increments of that motion + the
error model, framed onto its serial line), then the GPS emulator (fixes of the
truth position, NMEA on its serial line). Drivers on the other ends of the
links read what was written; nothing else connects them.

Transports: the table on a python-can ``virtual`` bus (one process) or as an
slcan adapter on a pty (another process); the IMU and GPS on pty pairs whose
slave paths the drivers open like ``/dev/ttyUSB0``.
"""
from __future__ import annotations

import itertools
import math
import os
import shutil
import tempfile
from collections import deque
from dataclasses import dataclass, field

import can
import numpy as np

from drivers.interfaces import CanFrameRun
from nav.imu_spec import ImuErrors
from nav.paper import HARBIN_HEIGHT_M, HARBIN_LAT_DEG, HARBIN_LON_DEG
from sim_backends.fog_imu_emulator import FogImuEmulator, ImuFaults
from sim_backends.gps_emulator import GpsEmulator, GpsFaults
from sim_backends.imu_errors import ImuErrorModel
from sim_backends.imu_truth import StationaryBase
from sim_backends.pty_link import open_pty
from sim_backends.turntable_emulator import TurntableEmulator

_channels = itertools.count()


class LockstepCanBus(can.BusABC):
    """One end of an in-process CAN bus for one-process lockstep runs (a python-can ``BusABC``).

    What python-can's ``virtual`` interface does for two ends in one thread,
    without its per-frame costs (a deepcopy of every message, a locked queue
    per receiver): ``send`` appends the message to each peer's receive deque,
    ``recv`` pops it. Frames are delivered in order, none is lost, nothing
    blocks. The message object itself is delivered, not a copy: every sender
    in the bench builds a fresh ``can.Message`` per frame and no receiver
    mutates one (``send_periodic``, which reuses its frames, only runs with
    the wall clock). Filters set on a bus are honoured (python-can's
    ``_matches_filters``). Make a connected pair with ``lockstep_can_pair``.

    Bulk transfer: ``send_run`` puts a ``CanFrameRun`` (frames of one id, back to
    back) on the bus; ``recv_frames`` hands it over whole, ``recv`` frame by frame.
    """

    def __init__(self, channel: str = "lockstep", **kwargs):
        self._rx: deque[can.Message] = deque()
        self._peers: list[LockstepCanBus] = []
        self._open = True
        self.channel_info = f"lockstep CAN {channel}"
        super().__init__(channel=channel, **kwargs)

    def connect(self, other: "LockstepCanBus") -> None:
        self._peers.append(other)
        other._peers.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        for peer in self._peers:
            if peer._open:
                peer._rx.append(msg)

    def send_run(self, run: CanFrameRun, timeout: float | None = None) -> None:
        """Send the frames of ``run`` back to back (one record on the bus)."""
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        for peer in self._peers:
            if peer._open:
                peer._rx.append(run)

    def _recv_internal(self, timeout: float | None):
        return self._next_message(), False

    def _next_message(self) -> can.Message | None:
        """The next frame as a ``can.Message`` (a received run is split into its frames)."""
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        rx = self._rx
        if not rx:
            return None
        item = rx.popleft()
        if type(item) is CanFrameRun:
            messages = [can.Message(arbitration_id=item.arbitration_id, is_extended_id=False, data=data,
                                    timestamp=item.timestamp) for data in item.payloads()]
            rx.extendleft(reversed(messages[1:]))
            return messages[0]
        return item

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next received frame that passes the filters, or None; never blocks (in lockstep
        nothing can arrive while the receiver waits, so ``timeout`` is irrelevant)."""
        while True:
            msg = self._next_message()
            if msg is None or self._filters is None or self._matches_filters(msg):
                return msg

    def recv_frames(self, timeout: float | None = None) -> can.Message | CanFrameRun | None:
        """Like ``recv``, but a run sent with ``send_run`` comes as it was sent (a bulk receive)."""
        if self._filters is not None:
            return self.recv()
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        rx = self._rx
        return rx.popleft() if rx else None

    @property
    def pending(self) -> int:
        """Frames waiting to be received."""
        return sum(item.count if type(item) is CanFrameRun else 1 for item in self._rx)

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            self._rx.clear()
        super().shutdown()


def lockstep_can_pair(channel: str = "lockstep") -> tuple[LockstepCanBus, LockstepCanBus]:
    """Two connected ends (controller, table) of an in-process lockstep CAN bus."""
    a, b = LockstepCanBus(channel), LockstepCanBus(channel)
    a.connect(b)
    return a, b


@dataclass(frozen=True)
class WorldConfig:
    imu: ImuErrors
    lat_rad: float = math.radians(HARBIN_LAT_DEG)
    lon_rad: float = math.radians(HARBIN_LON_DEG)
    height_m: float = HARBIN_HEIGHT_M
    heading_rad: float = 0.0
    imu_rate_hz: float = 200.0
    table_status_rate_hz: float = 100.0
    gps_rate_hz: float = 1.0
    seed: int = 0
    can_channel: str | None = None  # python-can virtual channel; None: a fresh private one
    imu_link: str | None = None  # symlink to create for the IMU pty
    gps_link: str | None = None
    imu_faults: ImuFaults | None = None
    gps_faults: GpsFaults | None = None
    turntable_options: dict = field(default_factory=dict)


class VirtualWorld:
    def __init__(self, cfg: WorldConfig, table_bus: can.BusABC | None = None):
        self.cfg = cfg
        self.dt = 1.0 / cfg.imu_rate_hz
        self.base = StationaryBase(cfg.lat_rad, cfg.lon_rad, cfg.height_m, cfg.heading_rad, lever_arm_m=cfg.imu.lever_arm)
        self.errors = None if cfg.imu.is_ideal else ImuErrorModel(cfg.imu, self.dt, cfg.seed)
        self.can_channel = cfg.can_channel or f"rsins-world-{os.getpid()}-{next(_channels)}"
        self._own_bus = table_bus is None
        self.table_bus = table_bus or can.Bus(interface="virtual", channel=self.can_channel)
        self.turntable = TurntableEmulator(self.table_bus, seed=cfg.seed, status_rate_hz=cfg.table_status_rate_hz,
                                           **cfg.turntable_options)
        # The IMU port is reached through a link with a fixed name, as /dev/ttyUSB0 is: a port outage
        # closes the pty (the link disappears) and the device comes back on a new pty at the same name.
        self._link_dir = None if cfg.imu_link else tempfile.mkdtemp(prefix="rsins-world-")
        self._imu_link_path = cfg.imu_link or os.path.join(self._link_dir, "imu")
        self.imu_link = open_pty(self._imu_link_path)
        self.gps_link = open_pty(cfg.gps_link)
        self.imu = FogImuEmulator(self._imu_source, self.imu_link, rate_hz=cfg.imu_rate_hz, faults=cfg.imu_faults,
                                  sink_factory=lambda: open_pty(self._imu_link_path),
                                  on_port_change=self._imu_port_changed)
        self.gps = GpsEmulator(self._gps_truth, self.gps_link, rate_hz=cfg.gps_rate_hz, seed=cfg.seed,
                               faults=cfg.gps_faults)
        self._samples = 0
        self.time_s = 0.0

    def _imu_port_changed(self, sink) -> None:
        if sink is not None:
            self.imu_link = sink

    @property
    def imu_port(self) -> str:
        """The link the driver opens (it survives port outages; the pty behind it does not)."""
        return self._imu_link_path

    @property
    def gps_port(self) -> str:
        return self.cfg.gps_link or self.gps_link.slave_path

    def _imu_source(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        k0 = self._samples
        # the IMU's frame times (k dt) and the table's stepped time may differ by rounding: clamp
        t1 = min((k0 + n) * self.dt, max(self.turntable.time_s, (k0 + n) * self.dt - 1e-6))
        segments = self.turntable.motion_segments(k0 * self.dt, t1)
        dtheta, dv = self.base.increments(segments, k0, self.dt, n)
        if self.errors is not None:
            self.errors.apply(dtheta, dv)
        self._samples += n
        return dtheta, dv

    def _gps_truth(self, t_s: float):
        return self.cfg.lat_rad, self.cfg.lon_rad, self.cfg.height_m, (0.0, 0.0, 0.0)

    def step(self, until_s: float) -> None:
        """Advance the whole world to ``until_s``: table, then IMU, then GPS."""
        if until_s <= self.time_s:
            return
        self.step_table(until_s)
        self.step_sensors(until_s)

    def step_table(self, until_s: float) -> None:
        """Advance only the table emulator (process its commands, send its frames) to ``until_s``.

        The IMU and GPS may then lag behind the table (``step_sensors`` catches
        them up): the table's motion is kept as exact pieces for
        ``turntable_options['max_history_s']`` (600 s), so the IMU integrates the
        same truth whenever it is stepped, and both emulators give the same
        bytes however their steps are cut.
        """
        if until_s > self.turntable.time_s:
            self.turntable.step(until_s)

    def step_sensors(self, until_s: float) -> None:
        """Advance the IMU, then the GPS emulator, to ``until_s`` (the table first if it is behind)."""
        if until_s <= self.time_s:
            return
        if until_s > self.turntable.time_s:
            self.turntable.step(until_s)
        self.imu.step(until_s)
        self.gps.step(until_s)
        self.time_s = until_s

    @property
    def next_gps_epoch_s(self) -> float:
        return self.gps.next_epoch_time_s

    @property
    def next_sensor_cut_s(self) -> float:
        """Where a batched reader must drain the sensors to see what a reader in real time sees:
        the next GPS epoch, and the edges of an IMU port outage (``FogImuEmulator.next_port_cut_s``)."""
        return min(self.gps.next_epoch_time_s, self.imu.next_port_cut_s(self.time_s))

    def close(self) -> None:
        self.imu_link.close()
        self.gps_link.close()
        if self._link_dir is not None:
            shutil.rmtree(self._link_dir, ignore_errors=True)
        if self._own_bus:
            self.table_bus.shutdown()
