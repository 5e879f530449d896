"""`bench devices check`: open the configured devices read-only (no commands, no heartbeat:
checking must never move the table or arm its watchdog), listen for a bounded time and
print one status line per device."""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.rig.device_config import DeviceConfig, DeviceConfigError, load_device_config_file
from bench.devices.emulate import EXAMPLE_CONFIG


# bounded waits (s)
LISTEN_S = 1.0  # at least this long, to measure rates
TABLE_TIMEOUT_S = 2.0  # TT_State comes at 10 Hz
IMU_TIMEOUT_S = 2.0
GPS_TIMEOUT_S = 3.5  # 1 Hz receivers; the first epoch completes when the second begins
RATE_TOLERANCE = 0.05  # measured IMU rate vs configured


@dataclass
class ProbeResult:
    device: str
    ok: bool
    line: str
    details: dict[str, Any] = field(default_factory=dict)


def _fmt_deg(x_rad: float) -> str:
    return f"{math.degrees(x_rad):.4f}°"


class _TableProbe:
    name = "turntable"

    def __init__(self, cfg):
        self.cfg = cfg
        self.driver = None
        self.records: list = []

    def open(self) -> None:
        from drivers.turntable_920e.driver import Turntable920E

        # Listen only: no heartbeat, no command (a check must not arm the table's watchdog or move it).
        self.driver = Turntable920E.from_config(self.cfg.driver_options(), heartbeat="off")

    def poll(self) -> None:
        self.records += self.driver.poll()

    def ready(self) -> bool:
        return self.driver.counters.state_frames > 0 and len(self.records) > 1

    def result(self, listened_s: float) -> ProbeResult:
        d = self.driver
        where = self.cfg.describe()
        if d.counters.state_frames == 0:
            heard = f" (heard {d.counters.frames} other frames)" if d.counters.frames else ""
            return ProbeResult(self.name, False, f"{self.name}: no TT_State from {where} within {listened_s:.1f} s{heard}")
        st = d.status()
        if st is None or len(self.records) < 2:
            return ProbeResult(self.name, False, f"{self.name}: no TT_Status from {where} within {listened_s:.1f} s")
        span_s = self.records[-1].time_s - self.records[0].time_s
        status_rate_hz = (len(self.records) - 1) / span_s if span_s > 0 else float("nan")
        faults = "none" if not st.faults else str(st.faults).split(".", 1)[-1]
        line = (f"{self.name}: mode {st.mode.name}, angle {_fmt_deg(st.angle_rad)}, rate "
                f"{math.degrees(st.rate_rad_s):.4f} °/s, in position {'yes' if st.in_position else 'no'}, "
                f"faults {faults}, status {status_rate_hz:.0f} Hz ({where})")
        return ProbeResult(self.name, True, line, {
            "mode": st.mode.name, "angle_deg": math.degrees(st.angle_rad), "rate_dps": math.degrees(st.rate_rad_s),
            "in_position": st.in_position, "faults": faults, "status_rate_hz": status_rate_hz,
            "frames": d.counters.frames})

    def close(self) -> None:
        if self.driver is not None:
            self.driver.close()


class _ImuProbe:
    name = "imu"

    def __init__(self, cfg):
        self.cfg = cfg
        self.imu = None
        self.frames = 0
        self.device_times_s: list = []  # arrays of device time stamps, for the rate

    def open(self) -> None:
        from drivers.fog_imu.driver import FogImu

        self.imu = FogImu(self.cfg.port, self.cfg.baudrate, read_timeout_s=0.0, reconnect=False)
        self.imu.open()

    def poll(self) -> None:
        block = self.imu.read_block()
        if len(block):
            self.device_times_s.append(block.device_time_s.copy())
            self.frames += len(block)

    def ready(self) -> bool:
        return self.frames > 10

    def result(self, listened_s: float) -> ProbeResult:
        c = self.imu.counters
        if self.frames == 0:
            junk = f" ({c.discarded_bytes} bytes without a valid frame, {c.crc_errors} CRC errors)" if c.discarded_bytes else ""
            return ProbeResult(self.name, False,
                               f"{self.name}: no frames from {self.cfg.port} within {listened_s:.1f} s{junk}")
        # The median device-time step: immune to host jitter, to a backlog read in one burst and to lost frames.
        steps_s = np.diff(np.concatenate(self.device_times_s))
        steps_s = steps_s[steps_s > 0]
        rate_hz = 1.0 / float(np.median(steps_s)) if steps_s.size else float("nan")
        counters = (f"{self.frames} frames, CRC errors {c.crc_errors}, resyncs {c.resyncs}, "
                    f"sequence gaps {c.sequence_gaps}, discarded bytes {c.discarded_bytes}")
        details = {"rate_hz": rate_hz, "frames": self.frames, "crc_errors": c.crc_errors, "resyncs": c.resyncs,
                   "sequence_gaps": c.sequence_gaps, "discarded_bytes": c.discarded_bytes,
                   "configured_rate_hz": self.cfg.rate_hz}
        expected = self.cfg.rate_hz
        if expected and not abs(rate_hz - expected) <= RATE_TOLERANCE * expected:
            return ProbeResult(self.name, False, f"{self.name}: rate {rate_hz:.1f} Hz, configured {expected:g} Hz "
                                                 f"({counters}; {self.cfg.port})", details)
        return ProbeResult(self.name, True, f"{self.name}: {rate_hz:.1f} Hz, {counters} ({self.cfg.port})", details)

    def close(self) -> None:
        if self.imu is not None:
            self.imu.close()


class _GpsProbe:
    name = "gps"

    def __init__(self, cfg):
        self.cfg = cfg
        self.gps = None

    def open(self) -> None:
        from drivers.gps_nmea.driver import NmeaGps

        from drivers.gps_nmea.driver import GpsLinkError

        self.gps = NmeaGps(self.cfg.port, self.cfg.baud, reconnect_attempts=0)
        try:
            self.gps.open()
        except GpsLinkError as exc:  # its message repeats the port; keep the cause only
            raise OSError(str(exc.__cause__ or exc)) from None

    def poll(self) -> None:
        self.gps.read_fixes()

    def ready(self) -> bool:
        return self.gps.last_valid_fix is not None

    def result(self, listened_s: float) -> ProbeResult:
        g, c = self.gps, self.gps.counters
        counts = f"{c.sentences} sentences, {c.bad_checksums} bad checksums"
        if c.sentences == 0:
            return ProbeResult(self.name, False, f"{self.name}: no NMEA sentences from {self.cfg.port} within "
                                                 f"{listened_s:.1f} s ({c.unparsed} unparsed lines)")
        fix = g.last_valid_fix
        if fix is None:
            quality = g.last_quality.name
            return ProbeResult(self.name, False, f"{self.name}: no valid fix from {self.cfg.port} within "
                                                 f"{listened_s:.1f} s (quality {quality}, {counts})")
        lat, lon = math.degrees(fix.lat_rad), math.degrees(fix.lon_rad)
        age_s = g.age_s()
        line = (f"{self.name}: fix {fix.quality.name}, {abs(lat):.6f}° {'N' if lat >= 0 else 'S'} "
                f"{abs(lon):.6f}° {'E' if lon >= 0 else 'W'}, height {fix.height_m:.1f} m, {fix.satellites} satellites, "
                f"HDOP {fix.hdop:.1f}, age {age_s:.1f} s, {counts} ({self.cfg.port})")
        return ProbeResult(self.name, True, line, {
            "quality": fix.quality.name, "lat_deg": lat, "lon_deg": lon, "height_m": fix.height_m,
            "satellites": fix.satellites, "hdop": fix.hdop, "age_s": age_s, "sentences": c.sentences,
            "bad_checksums": c.bad_checksums})

    def close(self) -> None:
        if self.gps is not None:
            self.gps.close()


_TIMEOUTS_S = {"turntable": TABLE_TIMEOUT_S, "imu": IMU_TIMEOUT_S, "gps": GPS_TIMEOUT_S}


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text


def check_devices(config: DeviceConfig) -> list[ProbeResult]:
    """Open the configured devices, listen (bounded) and return one result per device."""
    probes = []
    for cls, cfg in ((_TableProbe, config.turntable), (_ImuProbe, config.imu), (_GpsProbe, config.gps)):
        if cfg is not None:
            probes.append(cls(cfg))
    results: dict[str, ProbeResult] = {}
    live = []
    for probe in probes:
        try:
            probe.open()
            live.append(probe)
        except Exception as exc:  # noqa: BLE001 - any backend's failure is reported as one line
            where = probe.cfg.describe() if probe.name == "turntable" else probe.cfg.port
            results[probe.name] = ProbeResult(probe.name, False, f"{probe.name}: cannot open {where}: {_one_line(exc)}")
    start = time.monotonic()
    pending = list(live)
    try:
        while pending:
            now = time.monotonic()
            elapsed = now - start
            for probe in list(pending):
                try:
                    probe.poll()
                except Exception as exc:  # noqa: BLE001 - a link that dies mid-check is that device's failure
                    results[probe.name] = ProbeResult(probe.name, False, f"{probe.name}: lost: {_one_line(exc)}")
                    pending.remove(probe)
                    continue
                if (elapsed >= LISTEN_S and probe.ready()) or elapsed >= _TIMEOUTS_S[probe.name]:
                    results[probe.name] = probe.result(elapsed)
                    pending.remove(probe)
            time.sleep(0.005)
    finally:
        for probe in probes:
            try:
                probe.close()
            except Exception:  # noqa: BLE001 - closing a dead link; it is gone either way
                pass
    return [results[p.name] for p in probes]


def cmd_check(args) -> int:
    path = Path(args.config) if args.config else EXAMPLE_CONFIG
    config = load_device_config_file(path)
    if config.turntable is None and config.imu is None and config.gps is None:
        raise DeviceConfigError(f"config: {path} configures no device ([devices.turntable], [devices.imu], [devices.gps])")
    results = check_devices(config)
    failed = [r.device for r in results if not r.ok]
    missing = [name for name in ("turntable", "imu", "gps") if getattr(config, name) is None]
    if args.json:
        print(json.dumps({"ok": not failed, "config": str(path), "failed": failed, "not_configured": missing,
                          "devices": {r.device: {"ok": r.ok, "line": r.line, **r.details} for r in results}}))
    else:
        for r in results:
            print(r.line)
        for name in missing:
            print(f"{name}: not configured in {path}")
    if failed:
        print(f"bench devices check: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
