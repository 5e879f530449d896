"""The virtual bench: emulated devices, the real drivers, the nav loop, one lockstep clock.

Everything right of the wire is the code a river trial runs: the turntable
driver on a python-can bus, the IMU and GPS drivers on serial ports (pty
pairs here), the navigation loop fed only through the driver interfaces.
The controller (``bench.run.scheme_executor``) drives the table through the
driver while the nav loop aligns and navigates.
"""
from __future__ import annotations

import math
import time

import can
import numpy as np

from bench.rig.clock import STEP_MODES, LockstepClock
from bench.rig.base import DeviceBench
from drivers.fog_imu.codec import concat_samples
from drivers.fog_imu.driver import FogImu
from drivers.gps_nmea.driver import NmeaGps
from drivers.interfaces import ImuBlock, TableStatusColumns
from nav.solution import NavSolution
from drivers.turntable_920e.driver import Turntable920E
from nav.loop import NavLoop, NavLoopConfig
from sim_backends.world import VirtualWorld, WorldConfig, lockstep_can_pair


MAX_DRAIN_POLLS = 5000
DRAIN_POLL_S = 20e-6


def _first_grid_point(t: float, tick: float) -> float:
    """The first point k * tick of ``LockstepClock``'s grid at or after ``t`` (the product, as the clock forms it)."""
    k = math.ceil(t / tick)
    while k > 0 and (k - 1) * tick >= t:
        k -= 1
    while k * tick < t:
        k += 1
    return k * tick


class _LineAccount:
    """Bytes an emulator's pty accepted against bytes its driver read.

    A pty hands a write to the reader through a kernel worker, and a read that comes first finds
    nothing: which bytes a batch holds, or a port outage drops, would then depend on the host's
    timing, and the record on more than the seed. A drain waits until the driver has read all."""

    def __init__(self, driver, link_of):
        self.driver, self.link_of = driver, link_of
        self.link = link_of()
        self.base, self.read = self.link.bytes_written, 0
        self.reconnects = driver.counters.reconnects
        driver.on_bytes.append(self._count)

    def _count(self, data: bytes, _time_s: float) -> None:
        self.read += len(data)

    def behind(self) -> bool:
        link = self.link_of()
        if link is not self.link or self.driver.counters.reconnects != self.reconnects:
            # a new pty, or the driver opened the port again: what the line held was flushed at the open
            self.link, self.reconnects = link, self.driver.counters.reconnects
            self.base, self.read = link.bytes_written, 0
            return False
        return self.driver.connected and self.read < link.bytes_written - self.base

    def settled(self) -> bool:
        """The driver, still on the same open line, has read every byte the line accepted: its next
        read would find nothing (``behind`` without the resets)."""
        link = self.link_of()
        return (link is self.link and self.driver.counters.reconnects == self.reconnects and self.driver.connected
                and self.read == link.bytes_written - self.base)


class VirtualBench(DeviceBench):
    """Emulators, drivers and the nav loop on one lockstep clock.

    Two rates, one clock. Every clock tick (``tick_s``, and every driver or
    controller sleep) steps the table emulator and drains the table driver:
    the controller sees the table exactly as in real time, commands and
    acknowledgements included. The IMU and GPS emulators, their drivers and
    the nav loop are caught up in batches of ``sensor_batch_s`` of simulated
    time (cut at every GPS epoch, so a fix reaches the nav loop right after
    the IMU samples up to its epoch, as in real time), and when a caller
    ``sync_sensors()``. Nothing waits on the sensors, and the emulators' output
    does not depend on how their steps are cut, so batching changes no byte
    on any wire; it only lets the drivers and the nav loop work on blocks
    (1 s = 200 samples) instead of 20 samples. ``sensor_batch_s=None``
    catches them up every tick.

    ``keep_solutions``: keep every NavSolution in ``solutions`` (tests); a long
    campaign leg subscribes to the nav loop instead and keeps nothing.

    ``can_transport``: "lockstep" (default) connects driver and table through
    ``sim_backends.world.LockstepCanBus`` (in-process, no copies); "virtual"
    uses python-can's ``virtual`` interface on ``world.can_channel``.

    ``step``: "event" (default on the lockstep bus) takes only the clock's steps at
    which something happens to what a caller sees: a sensor batch (and so a delivery
    to the nav loop) is due, a fault window is open (``FAULT_WINDOW_S`` after each
    turntable fault injected, the whole run with a turntable setting such as a drop
    probability), the IMU port is gone, or the caller's sleep ends. The steps between
    are merged: the table emulator sends the same frames however its steps are cut,
    the driver's heartbeat goes out on the simulated clock as the lockstep bus's
    periodic task (the same frames at the same 10 Hz, due at k x 0.1 s instead of at
    the first poll after), and the driver drains the bus at the next step taken, which
    comes before anyone reads it. "tick": every step of the ``tick_s`` grid, the
    heartbeat polled (the reference the tests compare event stepping with). On
    python-can's ``virtual`` bus (no lockstep periodic send) it is always "tick".

    ``imu_batch_s`` (event stepping only; None: off): the IMU's emulator and driver work in
    batches of up to this much simulated time, and everything else exactly as with 1 s
    batches. A sensor batch that falls due is then deferred: its table statuses are put
    aside and nothing is stepped; when ``imu_batch_s`` of them have gathered (or something
    forces it) the IMU is stepped once, read once, and the deferred batches are replayed in
    order, each as at its own step (``LockstepClock.as_of``): the GPS stepped to each epoch
    and read, and the nav loop and the log given the same table statuses, the same IMU
    sub-blocks (the samples up to each cut: the frames the emulator would have written by
    then) and the same fixes as before, in the same order. What forces the replay: a caller's
    ``sync_sensors()``, a clock step someone else asked for (a progress line, a table fault's
    window: they may look), an IMU port outage's edge in the batch, the driver disconnected.
    Never deferred, because their bytes depend on how the IMU's steps are cut: byte-error and
    dropped-byte faults (drawn per write), and a listener on the IMU's raw bytes (the raw
    serial log stamps each read).
    """

    FAULT_WINDOW_S = 30.0  # tick stepping after a table fault: the driver and executor react as before

    def __init__(self, world_cfg: WorldConfig, nav_cfg: NavLoopConfig, tick_s: float = 0.1,
                 sensor_batch_s: float | None = 1.0, can_transport: str = "lockstep", keep_solutions: bool = True,
                 faults=None, step: str = "event", imu_batch_s: float | None = None):
        if sensor_batch_s is not None and not sensor_batch_s > 0:
            raise ValueError("sensor_batch_s: must be > 0 (or None)")
        if imu_batch_s is not None and not (imu_batch_s > 0 and math.isfinite(imu_batch_s)):
            raise ValueError("imu_batch_s: must be > 0 and finite (or None)")
        if step not in STEP_MODES:
            raise ValueError(f"step: must be one of {', '.join(STEP_MODES)}, not {step!r}")
        if can_transport != "lockstep":
            step = "tick"  # the polled heartbeat needs every tick
        if can_transport == "lockstep":
            controller_bus, table_bus = lockstep_can_pair()
        elif can_transport == "virtual":
            controller_bus = table_bus = None
        else:
            raise ValueError(f"can_transport must be 'lockstep' or 'virtual', not {can_transport!r}")
        self.world = VirtualWorld(world_cfg, table_bus=table_bus)
        if controller_bus is None:
            controller_bus = can.Bus(interface="virtual", channel=self.world.can_channel)
        self._table_bus_owned = table_bus  # VirtualWorld does not shut down a bus it was given
        # turntable faults (bench.devices.EmulatorFaults) at their simulated times; IMU/GPS faults are in world_cfg
        self._table_actions = sorted(faults.table_actions) if faults is not None else []
        self._fault_window_until_s = -math.inf
        if faults is not None:
            for key, value in faults.table_settings.items():
                setattr(self.world.turntable, key, value)
            if faults.table_settings:
                self._fault_window_until_s = math.inf
        self.clock = LockstepClock(self._step_table, tick_s, step=step)
        self.clock.step_at.append(self._takes_step)
        if step == "event":
            controller_bus.clock = self.clock  # its send_periodic then runs on simulated time
        self.table = Turntable920E(bus=controller_bus, clock=self.clock,
                                   heartbeat="periodic" if step == "event" else "poll", poll_interval_s=0.02)
        self._controller_bus = controller_bus
        self.imu = FogImu(self.world.imu_port, rate_hz=world_cfg.imu_rate_hz, read_timeout_s=0.0, clock=self.clock)
        self.gps = NmeaGps(self.world.gps_port, clock=self.clock, reconnect_attempts=None)
        self.imu.open()
        self.gps.open()
        self._imu_line = _LineAccount(self.imu, lambda: self.world.imu_link)
        self._gps_line = _LineAccount(self.gps, lambda: self.world.gps_link)
        self.nav = NavLoop(nav_cfg)
        self._init_hooks()
        self.on_fault_injected: list = []  # callback(bench.devices.TableAction) as each is applied
        self.solutions: list[NavSolution] | None = [] if keep_solutions else None
        if keep_solutions:
            self.nav.subscribe(self.solutions.extend)
        self.sensor_batch_s = sensor_batch_s
        self._next_sync_s = 0.0
        self._table_backlog: list = []  # statuses polled (TableStatusColumns) but not yet given to the nav loop
        imu_faults = world_cfg.imu_faults
        self.imu_batch_s = None if (imu_batch_s is None or step != "event" or sensor_batch_s is None or (
            imu_faults is not None and (imu_faults.ber > 0 or imu_faults.drop_byte_probability > 0))) else imu_batch_s
        self._deferred: list[tuple[float, list]] = []  # sensor batches due but not yet done: (time, statuses)
        self.clock.on_tick.append(self.service)

    def _step_table(self, until_s: float) -> None:
        while self._table_actions and self._table_actions[0].time_s <= until_s:
            action = self._table_actions.pop(0)
            self.world.step_table(action.time_s)
            action.apply(self.world.turntable)
            self._fault_window_until_s = max(self._fault_window_until_s, action.time_s + self.FAULT_WINDOW_S)
            for callback in self.on_fault_injected:
                callback(action)
        self.world.step_table(until_s)

    def _takes_step(self, t: float) -> bool:
        """Event stepping: must the clock stop at the grid point ``t``? Where tick stepping's
        ``service`` would catch the sensors up, where a table fault is due or its window is
        open, and while the IMU port is gone (its driver is read every tick then)."""
        return (t >= self._next_sync_s - 1e-9 or self.sensor_batch_s is None or t < self._fault_window_until_s
                or (self._table_actions and self._table_actions[0].time_s <= t) or not self.imu.connected)

    def quiet_sleep_end(self, now: float, t_end: float, piece_s: float, max_pieces: int) -> float:
        """How far a controller sleeping in pieces (ends ``e + min(piece_s, t_end - e)`` from
        ``now``: ``SchemeExecutor``'s checks) may sleep at once with the same outcome: the end of
        the last of at most ``max_pieces`` pieces such that at no piece end left out could anything
        be seen or be done differently. Nothing can be seen before the next table fault injected
        or the IMU port's next cut, nor while a fault's window is open, the IMU port is gone or
        the sensors are caught up every step. A piece end left out is no clock step: it must not
        be where tick or event stepping would catch the sensors up (the first step at or after a
        batch's time; a grid step comes first unless the piece end is within 1e-9 s of it), and
        a piece within one tick (a single clock step) stays a sleep of its own. The ends are the
        same float sums, and the clock lands on the last exactly (else the run ends before it).
        Event stepping only: with tick stepping the driver's heartbeat goes out from the steps."""
        end = now + min(piece_s, t_end - now)
        if (self.clock.step_mode != "event" or self.sensor_batch_s is None or not self.imu.connected
                or now < self._fault_window_until_s):
            return end  # tick stepping (the reference) polls the heartbeat at every step: its pieces stay
        quiet_s = min(self._table_actions[0].time_s if self._table_actions else math.inf,
                      self.world.imu.next_port_cut_s(self.world.time_s))
        tick, batch, next_sync = self.clock.tick_s, self.sensor_batch_s, self._next_sync_s
        grid = _first_grid_point(next_sync - 1e-9, tick)  # where the clock catches the sensors up next
        for _ in range(max_pieces - 1):
            if end >= t_end - 1e-9 or end >= quiet_s:
                break
            after = end + min(piece_s, t_end - end)
            if after - end <= tick + 1e-12 or now + (after - now) != after:
                break
            while grid < end - 1e-9:  # caught up at that grid step, before the piece end
                next_sync = (math.floor(grid / batch + 1e-9) + 1) * batch
                grid = _first_grid_point(next_sync - 1e-9, tick)
            if end >= next_sync - 1e-9 or grid <= end + 1e-9:
                break  # a step at this piece end catches the sensors up (or nearly at a grid step): keep it
            end = after
        return end

    def service(self, now: float) -> None:
        """After each world tick: drain the table driver; catch the sensors up when a batch is due."""
        statuses = self.table.poll_columns()  # columns: no record per status on the way to the nav loop and log
        if len(statuses):
            self._table_backlog.append(statuses)
        # while the IMU port is gone the driver is read every tick, as a real-time loop reads it every
        # millisecond, so it reconnects within its own backoff and not at the next batch
        if self.sensor_batch_s is None or now >= self._next_sync_s - 1e-9 or not self.imu.connected:
            if self._may_defer(now):
                self._deferred.append((now, self._table_backlog))
                self._table_backlog = []
                self._next_sync_s = (math.floor(now / self.sensor_batch_s + 1e-9) + 1) * self.sensor_batch_s
                if now - self.world.time_s < self.imu_batch_s - 1e-9:
                    return
            self.sync_sensors(now)

    def _may_defer(self, now: float) -> bool:
        """May the sensor batch due at ``now`` wait for the IMU's longer batch (``imu_batch_s``)?"""
        if self.imu_batch_s is None or not self.imu.connected or len(self.imu.on_bytes) > 1:
            return False  # (the one listener on the raw bytes is the line account)
        if self.world.imu.next_port_cut_s(self.world.time_s) <= now + 1e-9:
            return False  # an outage's edge: the driver must see it as it happens
        # a step someone else asked for (a progress line, a table fault or its window) may look at the nav loop
        return not any(wants(now) for wants in self.clock.step_at if wants != self._takes_step) and not (
            now < self._fault_window_until_s or (self._table_actions and self._table_actions[0].time_s <= now))

    def _replay_deferred(self) -> None:
        """The deferred sensor batches, in order, each as at its own step: the IMU stepped and read
        once, then per batch and GPS epoch what ``sync_sensors`` would have delivered then."""
        deferred, self._deferred = self._deferred, []
        if not deferred:
            return
        world, emulator = self.world, self.world.imu
        world.step_imu(deferred[-1][0])
        samples = self._read_imu_all()
        times = samples["device_time_s"]
        start = 0
        backlog: list = []  # statuses of a batch that had nothing to step carry on to the next, as before
        for k, (until, statuses) in enumerate(deferred):
            backlog = backlog + statuses if backlog else statuses
            with self.clock.as_of(until):
                while world.time_s < until:
                    t_cut = world.next_sensor_cut_s
                    t = t_cut if world.time_s < t_cut < until else until
                    world.step_sensors(t)  # the IMU is there already: the GPS only
                    if backlog:
                        self._deliver_table(TableStatusColumns.concat(backlog))
                        backlog = []
                    last = k == len(deferred) - 1 and t >= until
                    # the frames written by t: sample times up to it (half a period of margin)
                    end = len(times) if last else int(times.searchsorted(
                        emulator.frame_time_s(emulator.sample_index_until(t) + 0.5), side="right"))
                    self._deliver_imu(ImuBlock(samples[start:end]))
                    start = end
                    self._drain_gps()
        if start < len(times):  # (never seen: the last batch always has a cut) nothing is left behind
            with self.clock.as_of(deferred[-1][0]):
                self._deliver_imu(ImuBlock(samples[start:]))
        if backlog:  # before what was polled since the last deferred batch
            self._table_backlog = backlog + self._table_backlog

    def _read_imu_all(self) -> np.ndarray:
        """Everything the IMU's line holds, decoded (the emulator's outbox may exceed what the pty takes)."""
        parts = []
        for _ in range(MAX_DRAIN_POLLS):
            block = self.imu.read_block()
            if len(block):
                parts.append(block.samples)
            if self.world.imu.outbox_bytes:
                self.world.imu.flush()
            elif not self._imu_line.behind():
                break
            elif len(block) == 0:
                time.sleep(DRAIN_POLL_S)
        if not parts:
            return ImuBlock.empty().samples
        return concat_samples(parts)

    def sync_sensors(self, until_s: float | None = None) -> None:
        """Step the IMU and GPS emulators to ``until_s`` (default: now) and feed everything to the nav loop."""
        until = self.clock.now() if until_s is None else until_s
        self._replay_deferred()
        world = self.world
        while world.time_s < until:
            t_cut = world.next_sensor_cut_s
            t = t_cut if world.time_s < t_cut < until else until
            world.step_sensors(t)
            self._drain_sensors()
        if self.sensor_batch_s is not None:
            self._next_sync_s = (math.floor(until / self.sensor_batch_s + 1e-9) + 1) * self.sensor_batch_s

    def _drain_sensors(self) -> None:
        """Everything the drivers have into the nav loop: table statuses, IMU blocks, then GPS fixes."""
        if self._table_backlog:
            self._deliver_table(TableStatusColumns.concat(self._table_backlog))
            self._table_backlog = []
        # What one open line gave in this drain is one block, however the pty's reads cut it: a pty takes
        # ~14 kB at once (a 1 s batch at 1000 Hz is 40 kB) and hands bytes to the reader when the kernel
        # gets to it, so blocks cut at the reads made the navigation (its flags are per block) depend on
        # the host's timing. A block from a line the driver opened again in this drain is a block apart.
        held: list = []
        held_line = None
        for _ in range(MAX_DRAIN_POLLS):
            block = self.imu.read_block()
            line = (self.imu.counters.reconnects, id(self.world.imu_link))
            if len(block):
                if held and line != held_line:
                    self._deliver_held(held)
                held.append(block.samples)
                held_line = line
            if held and not self.imu.connected:
                self._deliver_held(held)
            if self.world.imu.outbox_bytes:  # the emulator's outbox may exceed what the pty holds at once
                self.world.imu.flush()
            elif len(block) and self.world.imu.port_open and self._imu_line.settled():
                break  # all read on a steady line: the read after it would be empty (it cost a call a batch)
            elif len(block) == 0:
                if not self._imu_line.behind():
                    break
                time.sleep(DRAIN_POLL_S)
        if held:
            self._deliver_held(held)
        self._drain_gps()

    def _deliver_held(self, held: list) -> None:
        """The held samples to the nav loop and the log as one block (and ``held`` emptied)."""
        self._deliver_imu(ImuBlock(held[0] if len(held) == 1 else np.concatenate(held)))
        held.clear()

    def _drain_gps(self) -> None:
        for _ in range(MAX_DRAIN_POLLS):
            fixes = self.gps.read_fixes()
            self._deliver_gps(fixes)
            if not self._gps_line.behind():
                break
            if not fixes:
                time.sleep(DRAIN_POLL_S)

    def close(self) -> None:
        self._close_devices()
        self._controller_bus.shutdown()  # given to the driver, so not the driver's to close
        self.world.close()
        if self._table_bus_owned is not None:
            self._table_bus_owned.shutdown()
