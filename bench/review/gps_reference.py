"""The GPS reference of a logged leg, for the report and the viewer alike: the valid fixes among
the log's /gps/fix batches, and their velocity held onto the nav solutions' rows."""
from __future__ import annotations

import numpy as np


def _fix_velocity_en_mps(fix) -> tuple[float, float] | None:
    """East/north velocity of a foxglove.LocationFix as written by RunLogWriter, or None
    for an invalid fix (quality in its metadata). Read from the protobuf directly:
    the full GpsFix conversion costs more than the rest of the pass."""
    for entry in fix.metadata:
        if entry.key == "quality":
            if entry.value == "INVALID":
                return None
            break
    return fix.velocity.x, fix.velocity.y


GPS_FIELDS = ["velocity_x", "velocity_y", "quality_invalid", "latitude", "longitude"]  # read_chunks' LocationFix columns


def gps_velocity_fixes(batches) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(file order, east/north velocity (n, 2), latitude/longitude in degrees (n, 2)) of the
    valid GPS fixes among ``batches`` (``LogBatch``es of /gps/fix from
    ``RunLogReader.read_chunks``, as columns (``GPS_FIELDS``) or as LocationFix messages)."""
    order, velocity, position = [np.empty(0, np.int64)], [np.empty((0, 2))], [np.empty((0, 2))]
    for batch in batches:
        if batch.rows is not None:
            valid = ~batch["quality_invalid"]
            order.append(batch.order[valid])
            velocity.append(np.column_stack([batch["velocity_x"][valid], batch["velocity_y"][valid]]))
            position.append(np.column_stack([batch["latitude"][valid], batch["longitude"][valid]]))
            continue
        for at, fix in zip(batch.order.tolist(), batch.messages):
            fix_velocity = _fix_velocity_en_mps(fix)
            if fix_velocity is not None:
                order.append(np.array([at], np.int64))
                velocity.append(np.array([fix_velocity]))
                position.append(np.array([[fix.latitude, fix.longitude]]))
    return np.concatenate(order), np.concatenate(velocity), np.concatenate(position)


def held_gps_velocity(nav, fix_order: np.ndarray, fix_velocity: np.ndarray,
                      held_en_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order hold (GPS 1 Hz, nav 10 Hz): per row of the ``nav`` batch, the velocity of
    the latest valid fix before its message in file order; ``held_en_mps`` (the last one
    of the earlier chunks) before the first. Returns (east, north) per row."""
    latest = np.searchsorted(fix_order, nav.order) - 1
    per_message = np.broadcast_to(held_en_mps, (len(nav.order), 2))
    if len(fix_order):
        per_message = np.where((latest >= 0)[:, None], fix_velocity[np.maximum(latest, 0)], per_message)
    per_row = np.repeat(per_message, nav.rows, axis=0)
    return per_row[:, 0], per_row[:, 1]
