"""Device health during a leg: every outage of a device's data is an event with its start and end.

Each device's data carries its time on the log's time line (IMU device time, table status time
mapped onto it, GPS arrival time through the bench's ``log_time``). A jump in that time longer
than the device's normal spacing is an outage from the last datum to the next; data that never
comes back is an outage open until the leg's end. Reconnects (a driver's counter) and table faults (the driver's events)
are events too. The monitor only listens: it changes nothing the devices or the nav loop see.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from drivers.interfaces import FixQuality, TableEvent

def _max_step_numpy(times: np.ndarray) -> float:
    """The largest step between consecutive times (NaN if any step is NaN, -inf for fewer than two)."""
    return float(np.diff(times).max()) if len(times) > 1 else -math.inf


try:  # per delivered batch (three a simulated second): numpy's diff and max cost ~15 us there, this ~1
    import numba

    @numba.njit(cache=True, nogil=True)
    def _max_step(times):  # pragma: no cover - compiled
        m = -np.inf
        for i in range(1, times.shape[0]):
            d = times[i] - times[i - 1]
            if d != d:
                return d  # NaN, as numpy's max gives it
            if d > m:
                m = d
        return m
except ImportError:  # pragma: no cover - numba is a dependency; the reference stays usable
    _max_step = _max_step_numpy

# Outage thresholds: longer than normal spacing and jitter, shorter than anything that matters.
IMU_OUTAGE_S = 0.05  # 10 samples at 200 Hz; single lost frames are sequence gaps, counted by the driver
TABLE_OUTAGE_S = 0.1  # 10 status periods at 100 Hz
GPS_OUTAGE_EPOCHS = 2.5  # two or more epochs in a row without a valid fix


@dataclass
class Outage:
    device: str
    start_s: float
    end_s: float
    open: bool = False  # still going at the leg's end

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass
class _Track:
    device: str
    gap_s: float
    last_s: float | None = None
    outages: list[Outage] = field(default_factory=list)


class DeviceHealth:
    """Wire with ``attach(bench)``; ``on_event(time_s, message, level, name, data)`` gets each event."""

    def __init__(self, imu_rate_hz: float, gps_rate_hz: float = 1.0, log_time: Callable[[float], float] = float,
                 on_event: Callable[..., None] | None = None, start_s: float | None = None):
        """``log_time``: the bench's clock time -> the log's time line (GPS arrivals and driver events
        are stamped on the clock). ``start_s``: when every device's data should begin (the lockstep
        world's t = 0), so silence from the leg's first instant is an outage too; None where the
        device time lines start unknown."""
        self.log_time = log_time
        self.on_event = on_event or (lambda *a, **k: None)
        self.tracks = {"imu": _Track("imu", max(IMU_OUTAGE_S, 1.5 / imu_rate_hz)),
                       "table": _Track("table", TABLE_OUTAGE_S),
                       "gps": _Track("gps", GPS_OUTAGE_EPOCHS / gps_rate_hz)}
        for track in self.tracks.values():
            track.last_s = start_s
        self.reconnects = {"imu": 0, "gps": 0}
        self.table_events: dict[str, int] = {}
        self._bench = None

    # ------------------------------------------------------------------ wiring
    def attach(self, bench) -> None:
        self._bench = bench
        bench.on_imu_block.append(self._imu)
        bench.on_table_statuses.append(self._table)
        bench.on_gps_fixes.append(self._gps)
        bench.table.on_event = self._table_event

    def _imu(self, block) -> None:
        self._data("imu", block.device_time_s)
        self._reconnects("imu", self._bench.imu.counters.reconnects, float(block.device_time_s[0]))

    def _table(self, statuses) -> None:
        times = getattr(statuses, "time_s", None)  # TableStatusColumns (the lockstep bench's): the column itself
        self._data("table", times if times is not None else np.fromiter((s.time_s for s in statuses), float,
                                                                         len(statuses)))

    def _gps(self, fixes) -> None:
        times = [self.log_time(f.received_time_s) for f in fixes if f.quality != FixQuality.INVALID]
        if times:
            self._data("gps", np.asarray(times))
        if fixes:
            self._reconnects("gps", self._bench.gps.counters.reconnects, self.log_time(fixes[0].received_time_s))

    def _table_event(self, event: TableEvent) -> None:
        self.table_events[event.kind] = self.table_events.get(event.kind, 0) + 1
        level = "error" if event.kind == "fault_raised" else "warning"
        self.on_event(self.log_time(event.time_s), f"turntable {event.kind.replace('_', ' ')}: {event.detail}",
                      level=level, name=f"turntable.{event.kind}", data={"faults": int(event.faults)})

    # ------------------------------------------------------------------ outages
    def _data(self, device: str, times: np.ndarray) -> None:
        """A batch of data times (ascending): each jump longer than the device's spacing is an outage."""
        track = self.tracks[device]
        first_s, last_s = float(times[0]), float(times[-1])
        if track.last_s is not None and first_s - track.last_s > track.gap_s:
            self._outage(track, track.last_s, first_s)
        if _max_step(times) > track.gap_s:  # rare: only then the steps themselves
            steps = np.diff(times)
            for i in np.nonzero(steps > track.gap_s)[0]:
                self._outage(track, float(times[i]), float(times[i + 1]))
        track.last_s = last_s if track.last_s is None else max(track.last_s, last_s)

    def _outage(self, track: _Track, start_s: float, end_s: float, open_: bool = False) -> None:
        outage = Outage(track.device, start_s, end_s, open_)
        track.outages.append(outage)
        what = {"imu": "IMU data", "table": "table status", "gps": "GPS fixes"}[track.device]
        tail = " and did not come back before the leg's end" if open_ else ""
        self.on_event(start_s, f"{what} lost {start_s:.3f}-{end_s:.3f} s ({end_s - start_s:.3f} s){tail}",
                      level="warning", name=f"{track.device}.outage",
                      data={"start_s": start_s, "end_s": end_s, "duration_s": end_s - start_s, "open": open_})

    def _reconnects(self, device: str, count: int, time_s: float) -> None:
        while self.reconnects[device] < count:
            self.reconnects[device] += 1
            self.on_event(time_s, f"{device.upper()} port reconnected", level="warning", name=f"{device}.reconnect",
                          data={"reconnects": self.reconnects[device]})

    def finish(self, now_s: float) -> None:
        """At the leg's end (after the last data was delivered; ``now_s`` on the log's time line): a
        device whose data stopped is an outage still open."""
        for track in self.tracks.values():
            last = 0.0 if track.last_s is None else track.last_s
            if now_s - last > track.gap_s:
                self._outage(track, last, now_s, open_=True)

    # ------------------------------------------------------------------ summary
    def lost_s(self, device: str, longer_than_s: float = 0.0, window: tuple[float, float] = (-math.inf, math.inf)) -> float:
        """Seconds of ``device`` outages longer than ``longer_than_s``, within ``window``."""
        lo, hi = window
        return sum(max(0.0, min(o.end_s, hi) - max(o.start_s, lo)) for o in self.tracks[device].outages
                   if o.duration_s > longer_than_s)

    def counters(self) -> dict:
        out = {}
        for device, track in self.tracks.items():
            key = "table_status" if device == "table" else device
            out[f"{key}_outages"] = len(track.outages)
            out[f"{key}_lost_s"] = round(sum(o.duration_s for o in track.outages), 6)
        out["imu_reconnects"] = self.reconnects["imu"]
        out["gps_reconnects"] = self.reconnects["gps"]
        out["table_events"] = dict(sorted(self.table_events.items()))
        return out
