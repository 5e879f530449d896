"""Protobuf log messages -> the bench's data types (drivers.interfaces)."""
from __future__ import annotations

import json
import math
from typing import Any, Callable

import numpy as np

from drivers.interfaces import (
    IMU_SAMPLE_DTYPE,
    FixQuality,
    GpsFix,
    ImuBlock,
    TableFault,
    TableMode,
    TableStatus,
)
from nav.solution import NavSolution, NavStatus
from bench.log.schema import (
    EVENT_DATA_SEPARATOR,
    LEVEL_NAMES,
    CanFrameRecord,
    LogEvent,
    SerialChunkRecord,
    TableStateRecord,
)

def _imu_block_from(message) -> ImuBlock:
    n = len(message.device_time_s)
    samples = np.zeros(n, IMU_SAMPLE_DTYPE)
    samples["device_time_s"] = np.fromiter(message.device_time_s, np.float64, n)
    for axis, suffix in enumerate("xyz"):
        samples["dtheta_rad"][:, axis] = np.fromiter(getattr(message, f"dtheta_{suffix}_rad"), np.float64, n)
        samples["dv_mps"][:, axis] = np.fromiter(getattr(message, f"dv_{suffix}_mps"), np.float64, n)
    samples["sequence"] = np.fromiter(message.sequence, np.uint32, n)
    samples["status"] = np.fromiter(message.status, np.uint32, n)
    samples["temperature_c"] = np.fromiter(message.temperature_c, np.float32, n)
    return ImuBlock(samples)


def _table_statuses_from(m) -> list[TableStatus]:
    return [TableStatus(time_s=t, angle_rad=a, rate_rad_s=r, mode=TableMode(mode), in_position=p,
                        faults=TableFault(f), ack_counter=ack)
            for t, a, r, mode, p, f, ack in zip(m.time_s, m.angle_rad, m.rate_rad_s, m.mode, m.in_position,
                                                m.faults, m.ack_counter, strict=True)]


def _table_state_from(m) -> TableStateRecord:
    return TableStateRecord(time_s=m.time_s, mode=TableMode(m.mode), in_position=m.in_position,
                            faults=TableFault(m.faults), fault_names=tuple(m.fault_names), reason=m.reason)


def _gps_fix_from(m) -> GpsFix:
    extra = {kv.key: kv.value for kv in m.metadata}
    time_s = float(extra["time_s"]) if "time_s" in extra else m.timestamp.ToNanoseconds() * 1e-9
    return GpsFix(
        time_s=time_s,
        lat_rad=float(extra["lat_rad"]) if "lat_rad" in extra else math.radians(m.latitude),
        lon_rad=float(extra["lon_rad"]) if "lon_rad" in extra else math.radians(m.longitude),
        height_m=m.altitude,
        vel_enu_mps=(m.velocity.x, m.velocity.y, m.velocity.z),
        quality=FixQuality[extra["quality"]] if "quality" in extra else FixQuality.GPS,
        satellites=int(extra.get("satellites", 0)),
        hdop=float(extra.get("hdop", 0.0)),
        sigma_horizontal_m=float(extra.get("sigma_horizontal_m", "nan")),
        received_time_s=float(extra.get("received_time_s", "nan")),
        heading_rad=_optional_float(extra.get("heading_rad")),
        heading_roll_rad=_optional_float(extra.get("heading_roll_rad")),
        heading_pitch_rad=_optional_float(extra.get("heading_pitch_rad")),
        heading_valid=extra.get("heading_valid") == "True",
    )


def _optional_float(text: str | None) -> float | None:
    """A metadata number, None when the key is absent (the writer leaves out an absent heading)."""
    return None if text is None else float(text)


def _nav_solutions_from(m) -> list[NavSolution]:
    heading_error = m.ship_heading_error_rad or [math.nan] * len(m.time_s)  # a batch without a GNSS heading
    return [NavSolution(time_s=t, lat_rad=lat, lon_rad=lon, height_m=h, vel_enu_mps=(ve, vn, vu), roll_rad=roll,
                        pitch_rad=pitch, heading_rad=heading, position_error_north_m=en, position_error_east_m=ee,
                        status=NavStatus(status), table_angle_rad=table,
                        ship_heading_error_rad=he if he == he else None)
            for t, lat, lon, h, ve, vn, vu, roll, pitch, heading, en, ee, status, table, he in zip(
                m.time_s, m.lat_rad, m.lon_rad, m.height_m, m.vel_east_mps, m.vel_north_mps, m.vel_up_mps,
                m.roll_rad, m.pitch_rad, m.heading_rad, m.position_error_north_m, m.position_error_east_m,
                m.status, m.table_angle_rad, heading_error, strict=True)]


def log_event_from(m) -> LogEvent:
    text, data = m.message, {}
    head, sep, tail = text.rpartition(EVENT_DATA_SEPARATOR)
    if sep:
        try:
            data, text = json.loads(tail), head
        except ValueError:
            pass  # not our JSON: keep the whole text
    return LogEvent(time_s=m.timestamp.ToNanoseconds() * 1e-9, level=LEVEL_NAMES.get(m.level, "unknown"),
                    name=m.name, message=text, data=data)


def _can_frames_from(m) -> list[CanFrameRecord]:
    data, offset, out = bytes(m.data), 0, []
    for t, bus_t, frame_id, flags, length in zip(m.time_s, m.bus_time_s, m.id, m.flags, m.length_bytes, strict=True):
        out.append(CanFrameRecord(bus_time_s=bus_t, arbitration_id=frame_id, data=data[offset:offset + length],
                                  flags=flags, bus=m.bus, time_s=t))
        offset += length
    return out


def _serial_chunk_from(m) -> SerialChunkRecord:
    return SerialChunkRecord(port=m.port, time_s=m.time_s, data=bytes(m.data), offset_bytes=m.offset_bytes)


CONVERTERS: dict[str, Callable[[Any], Any]] = {
    "rsins.ImuBlock": _imu_block_from,
    "rsins.TableStatusBatch": _table_statuses_from,
    "rsins.TableState": _table_state_from,
    "foxglove.LocationFix": _gps_fix_from,
    "rsins.NavSolutionBatch": _nav_solutions_from,
    "foxglove.Log": log_event_from,
    "rsins.CanFrameBatch": _can_frames_from,
    "rsins.SerialChunk": _serial_chunk_from,
}
