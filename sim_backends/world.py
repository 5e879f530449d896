"""The virtual bench's world: truth, IMU error model and the three device emulators, in lockstep.

One ``step(until_s)`` advances the table emulator first (its motion is the
truth the IMU sees), then the IMU emulator (increments of that motion + the
error model, framed onto its serial line), then the GPS emulator (fixes of the
truth position, NMEA on its serial line). Drivers on the other ends of the
links read what was written; nothing else connects them.

On a ship (``WorldConfig.ship``) the IMU's increments are the ship's motion and the table's
on its deck (the table angle is relative to the ship, as on a real deck), and the GPS reports
its antenna: the ship's reference point moved by C_b_n ``antenna_lever_arm_m`` (ship frame,
right-forward-up), with the velocity C_b_n (omega_nb^b x l) that lever adds, and the ship's
heading, roll and pitch for a dual-antenna receiver's sentences.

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

from drivers.interfaces import CanFrameBlock, CanFrameRun
from nav import earth
from nav.imu_spec import ImuErrors
from nav.paper import HARBIN_HEIGHT_M, HARBIN_LAT_DEG, HARBIN_LON_DEG
from nav.rotation import body_to_nav_vector
from sim_backends.fog_imu_emulator import FogImuEmulator, ImuFaults
from sim_backends.gps_emulator import GnssTruth, GpsEmulator, GpsFaults
from sim_backends.imu_errors import ImuErrorModel
from sim_backends.imu_truth import StationaryBase
from sim_backends.pty_link import open_pty
from sim_backends.trajectory import (
    TR_H,
    TR_HEADING,
    TR_LAT,
    TR_LON,
    TR_PITCH,
    TR_ROLL,
    TR_T,
    TR_VE,
    TR_VN,
    TR_VU,
    TR_WX,
    TR_WZ,
    TRUTH_COLUMNS,
    ShipTrajectory,
    ship_increments,
)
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
    back) on the bus, ``send_block`` a ``CanFrameBlock`` (frames of mixed ids: the table
    emulator's step); ``recv_frames`` hands either over whole, ``recv`` frame by frame.

    Periodic frames on simulated time: with a ``clock`` (``now()``), ``send_periodic`` is
    the lockstep form of the kernel's broadcast manager (``LockstepCyclicTask``): frame k of
    the task is due at start + k * period on that clock and exists only once the world
    steps past it, so nobody has to wake up every period to send it. A peer that steps
    the world takes what is due before ``until_s`` with ``take_scheduled`` (time, frame)
    and handles each at its time; any frame ``send`` puts on the bus first lets the due
    periodic frames go ahead of it, as they would have on the wire. Without a clock,
    python-can's thread-based task (wall time).
    """

    def __init__(self, channel: str = "lockstep", clock=None, **kwargs):
        self._rx: deque[can.Message] = deque()
        self._peers: list[LockstepCanBus] = []
        self._open = True
        self.clock = clock  # simulated time for send_periodic (None: python-can's wall-clock thread)
        self._cyclic: list[LockstepCyclicTask] = []
        self.channel_info = f"lockstep CAN {channel}"
        super().__init__(channel=channel, **kwargs)

    def connect(self, other: "LockstepCanBus") -> None:
        self._peers.append(other)
        other._peers.append(self)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        if self._cyclic:  # periodic frames due by now were on the wire before this one
            due = [msg for _, msg in self._due(self.clock.now(), inclusive=True)]
            for peer in self._peers:
                if peer._open:
                    peer._rx.extend(due)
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

    def send_block(self, block: CanFrameBlock, timeout: float | None = None) -> None:
        """Send the frames of ``block`` back to back, in its order (one record on the bus)."""
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        for peer in self._peers:
            if peer._open:
                peer._rx.append(block)

    def _send_periodic_internal(self, msgs, period, duration=None, autostart=True, modifier_callback=None):
        if self.clock is None or duration is not None or modifier_callback is not None:
            return super()._send_periodic_internal(msgs, period, duration, autostart, modifier_callback)
        task = LockstepCyclicTask(self, msgs, period, self.clock.now())
        self._cyclic.append(task)
        return task

    def _due(self, until_s: float, inclusive: bool) -> list[tuple[float, can.Message]]:
        """The periodic frames of this end's tasks due before ``until_s`` (at it too when
        ``inclusive``), in time order; each is sent (``on_send``) as it is taken."""
        out: list[tuple[float, can.Message]] = []
        for task in self._cyclic:
            out.extend(task.take(until_s, inclusive))
        if len(self._cyclic) > 1:
            out.sort(key=lambda item: item[0])
        return out

    def take_scheduled(self, until_s: float) -> list[tuple[float, can.Message]]:
        """The peers' periodic frames due before ``until_s`` (and by their clock's now): (due
        time, frame), in time order. Filters do not apply (the table end sets none)."""
        out: list[tuple[float, can.Message]] = []
        if not self._open:
            return out
        for peer in self._peers:
            if peer._cyclic and peer._open:
                # the sender's clock bounds its tasks: a world stepped past it (a controller that
                # froze) hears nothing the controller has not reached
                now = peer.clock.now()
                out.extend(peer._due(until_s, inclusive=False) if until_s <= now else peer._due(now, inclusive=True))
        return out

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
        kind = type(item)
        if kind is CanFrameRun or kind is CanFrameBlock:
            ids = [item.arbitration_id] * item.count if kind is CanFrameRun else item.ids.tolist()
            messages = [can.Message(arbitration_id=frame_id, is_extended_id=False, data=data,
                                    timestamp=item.timestamp) for frame_id, data in zip(ids, item.payloads())]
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

    def recv_frames(self, timeout: float | None = None) -> can.Message | CanFrameRun | CanFrameBlock | None:
        """Like ``recv``, but a run or block sent with ``send_run`` / ``send_block`` comes as it was
        sent (a bulk receive)."""
        if self._filters is not None:
            return self.recv()
        if not self._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        rx = self._rx
        return rx.popleft() if rx else None

    @property
    def pending(self) -> int:
        """Frames waiting to be received."""
        return sum(item.count if type(item) in (CanFrameRun, CanFrameBlock) else 1 for item in self._rx)

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            self._rx.clear()
        super().shutdown()
        self._cyclic.clear()


class LockstepCyclicTask:
    """A periodic send on simulated time (``LockstepCanBus.send_periodic`` with a clock): frame
    ``k % len(frames)`` is due at ``start_s + k * period_s`` (a product, not a running sum, so
    the due times do not drift). ``on_send(msg, time_s)``, if set, hears each frame as it goes
    (the driver's frame log and counter). ``lockstep`` tells a driver that no thread of its own
    sends the first frame late."""

    lockstep = True

    def __init__(self, bus: LockstepCanBus, msgs, period_s: float, start_s: float):
        if not period_s > 0:
            raise ValueError("period: must be > 0")
        self.bus, self.frames, self.period_s, self.start_s = bus, list(msgs), float(period_s), float(start_s)
        self.k = 0
        self.on_send = None
        self.stopped = False

    def take(self, until_s: float, inclusive: bool) -> list[tuple[float, can.Message]]:
        out = []
        if self.stopped:
            return out
        frames, on_send, start_s, period_s = self.frames, self.on_send, self.start_s, self.period_s
        count = len(frames)
        while True:
            t = start_s + self.k * period_s
            if t > until_s or (t == until_s and not inclusive):
                return out
            msg = frames[self.k % count]
            self.k += 1  # before on_send: a frame whose log write fails is gone, the next ones are not
            out.append((t, msg))
            if on_send is not None:
                on_send(msg, t)

    def stop(self) -> None:
        self.stopped = True
        if self in self.bus._cyclic:
            self.bus._cyclic.remove(self)


def lockstep_can_pair(channel: str = "lockstep", clock=None) -> tuple[LockstepCanBus, LockstepCanBus]:
    """Two connected ends (controller, table) of an in-process lockstep CAN bus; ``clock`` (the
    controller end's) makes its ``send_periodic`` run on simulated time."""
    a, b = LockstepCanBus(channel, clock=clock), LockstepCanBus(channel)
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
    ship: ShipTrajectory | None = None  # None: a base at rest at lat/lon/height/heading
    ship_until_s: float | None = None  # how long a route must be planned for (the run's length)
    antenna_lever_arm_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # GNSS antenna from the table axis, b frame
    gps_heading_sentences: tuple[str, ...] = ()  # a dual-antenna receiver's HDT / THS / PASHR

    def __post_init__(self):
        if self.ship is not None:
            per_epoch = self.imu_rate_hz / self.gps_rate_hz
            if abs(per_epoch - round(per_epoch)) > 1e-9:
                raise ValueError(f"gps_rate_hz: on a ship the GPS rate must divide the IMU rate "
                                 f"({self.imu_rate_hz:g} Hz / {self.gps_rate_hz:g} Hz)")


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
                               faults=cfg.gps_faults, heading_sentences=cfg.gps_heading_sentences)
        self._samples = 0
        self.time_s = 0.0
        self._ship = None if cfg.ship is None else _ShipTruth(cfg.ship, cfg.ship_until_s, self.dt,
                                                              round(cfg.imu_rate_hz / cfg.gps_rate_hz),
                                                              cfg.imu.lever_arm)
        self._antenna = np.array(cfg.antenna_lever_arm_m, dtype=float)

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
        if self._ship is None:
            dtheta, dv = self.base.increments(segments, k0, self.dt, n)
        else:
            dtheta, dv = self._ship.increments(segments, k0, n)
        if self.errors is not None:
            self.errors.apply(dtheta, dv)
        self._samples += n
        return dtheta, dv

    def _gps_truth(self, t_s: float):
        if self._ship is None:
            return GnssTruth(self.cfg.lat_rad, self.cfg.lon_rad, self.cfg.height_m, (0.0, 0.0, 0.0),
                             self.cfg.heading_rad % (2.0 * math.pi), 0.0, 0.0)
        row = self._ship.row_at(t_s)
        roll, pitch, heading = row[TR_ROLL], row[TR_PITCH], row[TR_HEADING]
        lever = self._antenna
        east, north, up = body_to_nav_vector(roll, pitch, heading, lever[0], lever[1], lever[2])
        w = row[TR_WX:TR_WZ + 1]
        lever_velocity = np.cross(w, lever)  # omega_nb^b x l, in b
        ve, vn, vu = body_to_nav_vector(roll, pitch, heading, *lever_velocity)
        r_m, r_n = earth.radii(row[TR_LAT])
        h = row[TR_H]
        return GnssTruth(row[TR_LAT] + north / (r_m + h), row[TR_LON] + east / ((r_n + h) * math.cos(row[TR_LAT])),
                         h + up, (row[TR_VE] + ve, row[TR_VN] + vn, row[TR_VU] + vu),
                         heading % (2.0 * math.pi), roll, pitch)

    def truth_position(self, t_s: float) -> tuple[float, float]:
        """The true (lat, lon) of the ship's reference point at ``t_s`` (at most the world's time)."""
        if self._ship is None:
            return self.cfg.lat_rad, self.cfg.lon_rad
        return self._ship.position_at(t_s)

    def truth_heading(self, t_s: float) -> float:
        """The ship's true heading at ``t_s``, clockwise from north, [0, 2 pi)."""
        if self._ship is None:
            return self.cfg.heading_rad % (2.0 * math.pi)
        return self._ship.latest_row(t_s)[TR_HEADING] % (2.0 * math.pi)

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

    def step_imu(self, until_s: float) -> None:
        """Advance only the IMU emulator to ``until_s`` (the table first if it is behind); the GPS and
        ``time_s`` stay where they are. ``step_sensors`` later steps the GPS up to the IMU: the IMU's
        frames, its truth and error model do not depend on how its steps are cut (nor on the GPS's)."""
        if until_s > self.turntable.time_s:
            self.turntable.step(until_s)
        self.imu.step(until_s)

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


class _ShipTruth:
    """The ship's truth as the world steps it: increments from ``ship_increments`` (the ship's and
    the table's motion, the IMU's lever arm), and a truth row at every GPS epoch, kept for the GPS
    emulator (which asks right after the IMU has been stepped to the same time) and the leg's truth
    errors."""

    KEEP_ROWS = 4096  # about an hour at 1 Hz: the GPS asks for the newest; the leg's stats for the last few

    def __init__(self, ship: ShipTrajectory, until_s: float | None, dt: float, per_epoch: int, lever_arm):
        self.heading, self.speed = ship.profiles(until_s=until_s)
        self.waves = ship.wave_params()
        self.h0, self.dt, self.per_epoch = ship.height_m, dt, per_epoch
        self.pos = np.array([ship.lat_rad, ship.lon_rad])
        self.lever = np.array(lever_arm, dtype=float)
        self.phase = 0
        self.rows: deque = deque(maxlen=self.KEEP_ROWS)
        self.rows.append(self._row_at_start(ship))  # t = 0: the GPS's first epoch comes before any sample

    def _row_at_start(self, ship: ShipTrajectory) -> np.ndarray:
        row = np.zeros(len(TRUTH_COLUMNS))
        row[TR_LAT], row[TR_LON], row[TR_H] = ship.lat_rad, ship.lon_rad, ship.height_m
        heading0 = float(self.heading[0, 1])
        speed0 = float(self.speed[0, 1])
        row[TR_VE], row[TR_VN] = speed0 * math.sin(heading0), speed0 * math.cos(heading0)
        row[TR_HEADING] = heading0  # the waves start at zero phase: level, on course
        return row

    def increments(self, segments: np.ndarray, k0: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        dtheta, dv = np.empty((n, 3)), np.empty((n, 3))
        out = np.empty((n // self.per_epoch + 1, len(TRUTH_COLUMNS)))
        rows, self.phase = ship_increments(self.heading, self.speed, segments, self.waves, self.h0, k0, self.dt,
                                           self.pos, dtheta, dv, self.per_epoch, self.phase, out, self.lever)
        self.rows.extend(out[:rows])
        return dtheta, dv

    def latest_row(self, t_s: float) -> np.ndarray:
        """The newest truth row at or before ``t_s`` (the oldest kept, if all are later)."""
        for row in reversed(self.rows):
            if row[TR_T] <= t_s + 1e-9:
                return row
        return self.rows[0]

    def row_at(self, t_s: float) -> np.ndarray:
        """The truth row of the epoch at ``t_s`` (the newest rows are searched first)."""
        for row in reversed(self.rows):
            if abs(row[TR_T] - t_s) <= 1e-6:
                return row
        raise LookupError(f"no ship truth at {t_s:.6f} s (rows {self.rows[0][TR_T]:.3f}-{self.rows[-1][TR_T]:.3f} s)")

    def position_at(self, t_s: float) -> tuple[float, float]:
        """(lat, lon) at ``t_s``: the latest epoch's row moved on by its velocity (< 1 epoch)."""
        row = self.latest_row(t_s)
        age = t_s - row[TR_T]
        r_m, r_n = earth.radii(row[TR_LAT])
        h = row[TR_H]
        return (row[TR_LAT] + row[TR_VN] * age / (r_m + h),
                row[TR_LON] + row[TR_VE] * age / ((r_n + h) * math.cos(row[TR_LAT])))
