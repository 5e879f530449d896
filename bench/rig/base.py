"""What the virtual and the hardware bench share: three devices behind their driver interfaces,
the nav loop they feed, the hooks the logger listens on, the counters, and a safe close."""
from __future__ import annotations

from dataclasses import dataclass, field

from drivers.interfaces import GnssReceiver, InertialSensor, TableStatusColumns, Turntable
from nav.loop import NavLoop


@dataclass
class BenchCounters:
    imu: dict = field(default_factory=dict)
    gps: dict = field(default_factory=dict)
    table: dict = field(default_factory=dict)


class DeviceBench:
    table: Turntable
    imu: InertialSensor
    gps: GnssReceiver
    nav: NavLoop

    def _init_hooks(self) -> None:
        # what the drivers delivered, for the logger: callbacks get each batch as the nav loop does
        self.on_imu_block: list = []
        self.on_table_statuses: list = []
        self.on_gps_fixes: list = []

    # the one fan-out of both benches: the nav loop first, then whoever listens (the logger)
    def _deliver_table(self, statuses) -> None:
        """``statuses``: a list of TableStatus or TableStatusColumns (the lockstep bench's); the
        listeners get it as it is (both give TableStatus records by index and iteration)."""
        if type(statuses) is TableStatusColumns:
            self.nav.on_table_columns(statuses.nav_rows)
        else:
            self.nav.on_table(statuses)
        for callback in self.on_table_statuses:
            callback(statuses)

    def _deliver_imu(self, block) -> None:
        self.nav.on_imu(block)  # an empty block too: the nav loop keeps its own time
        if len(block):
            for callback in self.on_imu_block:
                callback(block)

    def _deliver_gps(self, fixes: list) -> None:
        self.nav.on_gps(fixes)
        if fixes:
            for callback in self.on_gps_fixes:
                callback(fixes)

    def log_time(self, clock_s: float) -> float:
        """A time on the bench's clock as a time on the log's time line (the IMU's device time);
        the lockstep world has one time for all."""
        return clock_s

    def counters(self) -> BenchCounters:
        return BenchCounters(imu=vars(self.imu.counters).copy(), gps=vars(self.gps.counters).copy(),
                             table=vars(self.table.counters).copy())

    def _close_devices(self) -> None:
        """Stop the table (best effort), then close all three drivers."""
        try:
            self.table.stop()
        except Exception:  # noqa: BLE001 - closing must not raise over a stop that failed
            pass
        self.table.close()
        self.imu.close()
        self.gps.close()
