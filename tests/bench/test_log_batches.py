"""The run log's messages serialised without protobuf's message objects (bench/log/writer.py): the
bytes ``SerializeToString`` gives for the same rows or fix, and the table-status batch cuts (a batch
ends at its first row one ``batch_span_s`` after its first, or at ``max_batch_rows``; the rest on the
flush)."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from mcap.reader import make_reader

from bench.log import TOPIC_GPS_FIX, TOPIC_NAV_SOLUTION, TOPIC_TABLE_STATUS, RunLogReader, RunLogWriter, proto
from bench.log.schema import seconds_to_ns
from bench.log.writer import (GPS_TRACK_RGBA, _string_field, location_fix_message_bytes, nav_solution_batch_bytes,
                              table_status_batch_bytes)
from drivers.interfaces import FixQuality, GpsFix, TableStatusColumns

# doubles protobuf must carry bit for bit: NaNs (a payload too), signed zero, infinities, extremes
EDGE_DOUBLES = [math.nan, struct.unpack("<d", b"\x01\x00\x00\x00\x00\x00\xf8\x7f")[0], -0.0, 0.0, math.inf,
                -math.inf, 5e-324, -2.2250738585072014e-308, 1.7976931348623157e308, 1e-300, 2 * math.pi]


def _random_columns(rng, n: int, small: bool = True) -> dict[str, np.ndarray]:
    """``n`` rows as TableStatusColumns' arrays; ``small``: modes, faults, counters as the bench has
    them, else values up to uint32's top (the protobuf path)."""
    doubles = [rng.choice(EDGE_DOUBLES + list(rng.normal(0.0, 10.0, 8)), n) for _ in range(3)]
    doubles[0] = np.sort(rng.uniform(0.0, 1e6, n))
    top = 4096 if small else 2**32
    return dict(time_s=doubles[0], angle_rad=doubles[1], rate_rad_s=doubles[2],
                mode=rng.choice([0, 1, 2, 3, 127, 128, 4095] if small else [0, 5000, 2**31 - 1], n).astype(np.int64),
                in_position=rng.random(n) < 0.5,
                faults=rng.choice([0, 1, 31, 200, top - 1], n).astype(np.int64),
                ack_counter=rng.integers(0, top, n, dtype=np.int64))


def _protobuf_bytes(columns: dict) -> bytes:
    return proto.TableStatusBatch(**{name: np.asarray(v).tolist() for name, v in columns.items()}).SerializeToString()


@pytest.mark.parametrize("small", [True, False], ids=["bench_values", "large_values"])
def test_table_status_batch_bytes_are_protobufs(small):
    rng = np.random.default_rng(11)
    for n in (1, 2, 15, 16, 17, 100, 1000):  # lengths around a varint's 1- and 2-byte edge (16 doubles: 128 bytes)
        columns = _random_columns(rng, n, small)
        assert table_status_batch_bytes(**columns) == _protobuf_bytes(columns), n
        # one value in every row (the common batch) and views (a pending batch's tail)
        same = {name: np.repeat(v[:1], n) for name, v in columns.items()}
        assert table_status_batch_bytes(**same) == _protobuf_bytes(same), n
        view = {name: v[n // 2:] for name, v in columns.items()}
        assert table_status_batch_bytes(**view) == _protobuf_bytes(view), n


def test_a_value_protobuf_refuses_is_refused_as_protobuf_refuses_it():
    columns = _random_columns(np.random.default_rng(2), 5)
    columns["faults"][3] = 2**32  # not a uint32
    with pytest.raises(ValueError):
        _protobuf_bytes(columns)
    with pytest.raises(ValueError):
        table_status_batch_bytes(**columns)


def _expected_batches(time_s: np.ndarray, span_s: float, max_rows: int) -> list[tuple[int, int]]:
    """The cuts worked out row by row: a batch ends before the first row >= its first + span, or at max rows."""
    cuts, start = [], 0
    while start < len(time_s):
        end = start + 1
        while end < len(time_s) and time_s[end] < time_s[start] + span_s and end - start < max_rows:
            end += 1
        cuts.append((start, end))
        start = end
    return cuts


@pytest.mark.parametrize("span_s, max_rows", [(1.0, 10_000), (0.37, 25)])
def test_a_leg_of_table_columns_is_cut_and_written_as_protobuf_would(tmp_path, monkeypatch, span_s, max_rows):
    """Irregular parts (1 to 150 rows, gaps) as the driver hands them over, written through the log,
    flushed at the end: each message is protobuf's bytes of its rows, and the cuts are the spans'."""
    # no wall-clock flusher: its forced flushes would cut batches wherever the test's own speed puts them
    monkeypatch.setattr(RunLogWriter, "_flush_periodically", lambda self: None)
    rng = np.random.default_rng(5)
    n = 1500
    columns = _random_columns(rng, n)
    columns["time_s"] = np.cumsum(rng.choice([0.01, 0.01, 0.01, 0.0, 0.4], n))  # 100 Hz, equal times, gaps
    columns["mode"][:] = 1  # mode, in-position and faults as a turn's: a few state changes, not one a row
    columns["faults"][:] = 0
    columns["in_position"] = np.arange(n) > 700
    path = tmp_path / "leg.mcap"
    with RunLogWriter(path, batch_span_s=span_s, max_batch_rows=max_rows, wall_clock_ns=lambda: 1) as log:
        start = 0
        while start < n:
            end = min(n, start + int(rng.integers(1, 150)))
            log.write_table_status(TableStatusColumns(*(columns[f][start:end] for f in TableStatusColumns.FIELDS)))
            start = end
    with open(path, "rb") as f:
        got = [(m.log_time, m.data) for _, c, m in make_reader(f, validate_crcs=True).iter_messages(
            topics=[TOPIC_TABLE_STATUS], log_time_order=False)]
    cuts = _expected_batches(columns["time_s"], span_s, max_rows)
    assert len(got) == len(cuts) > 10
    for (log_time_ns, data), (start, end) in zip(got, cuts):
        rows = {name: v[start:end] for name, v in columns.items()}
        assert data == _protobuf_bytes(rows)
        assert log_time_ns == round(columns["time_s"][start] * 1e9)
    statuses = list(RunLogReader(path).table_statuses())
    assert [s.ack_counter for s in statuses] == columns["ack_counter"].tolist()


def test_records_and_columns_of_the_same_rows_write_the_same_log(tmp_path, monkeypatch):
    """``write_table_status`` of TableStatus records (lists) and of TableStatusColumns: the same bytes."""
    monkeypatch.setattr(RunLogWriter, "_flush_periodically", lambda self: None)  # cuts by the rows alone
    rng = np.random.default_rng(8)
    columns = _random_columns(rng, 300)
    columns["time_s"] = np.arange(300) / 100
    columns["mode"] = rng.choice([0, 1, 2, 3, 4, 5], 300)  # TableMode's (the record path makes enums of them)
    parts = [TableStatusColumns(*(columns[f][k:k + 50] for f in TableStatusColumns.FIELDS)) for k in range(0, 300, 50)]
    logs = []
    for form in ("records", "columns"):
        path = tmp_path / f"{form}.mcap"
        with RunLogWriter(path, wall_clock_ns=lambda: 1) as log:
            for part in parts:
                log.write_table_status(list(part) if form == "records" else part)
        with open(path, "rb") as f:
            logs.append([(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()])
    assert logs[0] == logs[1] and sum(t == TOPIC_TABLE_STATUS for t, _, _ in logs[0]) == 3


def test_a_column_that_is_not_numbers_is_refused_naming_it(tmp_path):
    with RunLogWriter(tmp_path / "leg.mcap") as log:
        with pytest.raises(ValueError, match="^ack_counter: numbers expected"):
            log.write_table_status_columns(time_s=[0.0, 0.01], angle_rad=[0.0, 0.1], rate_rad_s=[1.0, 1.0],
                                           ack_counter=["a", "b"])


# --------------------------------------------------------------------------- GPS fixes
def _reference_location_fix(fix: GpsFix, frame_id: str) -> bytes:
    """The writer's LocationFix as it was built before (protobuf's message, then SerializeToString)."""
    message = LocationFix(frame_id=frame_id, latitude=math.degrees(fix.lat_rad), longitude=math.degrees(fix.lon_rad),
                          altitude=fix.height_m)
    message.timestamp.FromNanoseconds(seconds_to_ns(fix.time_s))
    message.velocity.x, message.velocity.y, message.velocity.z = fix.vel_enu_mps
    message.color.r, message.color.g, message.color.b, message.color.a = GPS_TRACK_RGBA
    if math.isfinite(fix.sigma_horizontal_m):
        variance_m2 = fix.sigma_horizontal_m ** 2
        message.position_covariance.extend([variance_m2, 0, 0, 0, variance_m2, 0, 0, 0, 0])
        message.position_covariance_type = LocationFix.APPROXIMATED
    extra = {"time_s": repr(float(fix.time_s)), "lat_rad": repr(float(fix.lat_rad)),
             "lon_rad": repr(float(fix.lon_rad)), "quality": FixQuality(fix.quality).name,
             "satellites": str(fix.satellites), "hdop": repr(float(fix.hdop)),
             "sigma_horizontal_m": repr(float(fix.sigma_horizontal_m)),
             "received_time_s": repr(float(fix.received_time_s))}
    if fix.heading_valid or any(v is not None for v in (fix.heading_rad, fix.heading_roll_rad, fix.heading_pitch_rad)):
        for key in ("heading_rad", "heading_roll_rad", "heading_pitch_rad"):
            if getattr(fix, key) is not None:
                extra[key] = repr(float(getattr(fix, key)))
        extra["heading_valid"] = str(bool(fix.heading_valid))
    for key, value in extra.items():
        message.metadata.add(key=key, value=value)
    return message.SerializeToString()


def _fixes() -> list[GpsFix]:
    """Every optional part present and absent: zeros (left out by proto3), -0.0 (written), a whole
    second (no nanos), time 0 (an empty timestamp), sigma NaN (no covariance), headings in part."""
    rng = np.random.default_rng(4)
    fixes = [GpsFix(0.0, 0.0, 0.0, 0.0),  # every number zero: only the submessages and metadata
             GpsFix(12.0, -0.0, 2.2, -0.0, (0.0, -0.0, 0.0), FixQuality.GPS, 0, 0.0, 0.0),  # sigma 0: covariance of zeros
             GpsFix(1.0, math.radians(45.123456789), math.radians(126.6), 31.25, (0.1, -0.2, 0.0),
                    FixQuality.RTK_FIXED, 11, 0.7, 0.02, 1.05),
             GpsFix(86399.999999999, 0.7, 2.2, -5.0, quality=FixQuality.INVALID),
             GpsFix(3.5, 0.7, 2.2, 10.0, heading_rad=1.25, heading_valid=True),
             GpsFix(3.5, 0.7, 2.2, 10.0, heading_roll_rad=0.01, heading_pitch_rad=-0.02),
             GpsFix(3.5, 0.7, 2.2, 10.0, heading_valid=True),
             GpsFix(7.25, 0.7, 2.2, 10.0, (math.nan, math.inf, -math.inf), FixQuality.RTK_FLOAT, 300, math.inf,
                    1e-300, math.nan, 0.0, 0.0, 0.0, False)]
    for k in range(40):
        fixes.append(GpsFix(float(rng.uniform(0, 1e6)), float(rng.uniform(-1.6, 1.6)), float(rng.uniform(-3.2, 3.2)),
                            float(rng.normal(0, 100)), tuple(rng.normal(0, 3, 3).tolist()),
                            FixQuality(int(rng.choice([0, 1, 2, 4, 5]))), int(rng.integers(0, 40)),
                            float(rng.uniform(0, 5)), float(rng.uniform(0, 3)) if k % 3 else math.nan,
                            float(rng.uniform(0, 1e6)), *([float(rng.uniform(0, 6.3))] * 3 if k % 4 == 0 else []),
                            heading_valid=bool(k % 8 == 0)))
    return fixes


def test_location_fix_bytes_are_what_the_protobuf_message_gave():
    frame = _string_field(b"\x3a", "gps")
    for fix in _fixes():
        assert location_fix_message_bytes(fix, seconds_to_ns(fix.time_s), frame) == _reference_location_fix(fix, "gps"), fix
    fix = _fixes()[2]
    assert location_fix_message_bytes(fix, seconds_to_ns(fix.time_s), _string_field(b"\x3a", "")) == (
        _reference_location_fix(fix, ""))


def test_gps_fixes_in_the_log_are_the_reference_messages(tmp_path):
    fixes = _fixes()
    path = tmp_path / "leg.mcap"
    with RunLogWriter(path, wall_clock_ns=lambda: 1) as log:
        log.write_gps_fixes(fixes[:3])
        for fix in fixes[3:]:
            log.write_gps_fixes(fix, frame_id="antenna")
    with open(path, "rb") as f:
        got = [m.data for _, _, m in make_reader(f, validate_crcs=True).iter_messages(topics=[TOPIC_GPS_FIX],
                                                                                      log_time_order=False)]
    assert got == ([_reference_location_fix(fix, "gps") for fix in fixes[:3]]
                   + [_reference_location_fix(fix, "antenna") for fix in fixes[3:]])


# --------------------------------------------------------------------------- nav solutions
NAV_FIELDS = [f.name for f in proto.NavSolutionBatch.DESCRIPTOR.fields]


def _nav_columns(rng, n: int, status_values=(0, 1, 2, 10, 64, 127, 128, 4095)) -> dict[str, list]:
    columns = {name: rng.choice(EDGE_DOUBLES + list(rng.normal(0.0, 1.0, 8)), n).tolist() for name in NAV_FIELDS}
    columns["time_s"] = np.sort(rng.uniform(0.0, 1e5, n)).tolist()
    columns["status"] = [int(v) for v in rng.choice(status_values, n)]
    return columns


def test_nav_solution_batch_bytes_are_protobufs():
    rng = np.random.default_rng(21)
    for n in (1, 10, 15, 16, 17, 300):
        for status_values in ((0, 1, 2, 10, 64, 127, 128, 4095), (2,), (0, 5000, 2**32 - 1)):
            columns = _nav_columns(rng, n, status_values)
            assert nav_solution_batch_bytes(columns) == proto.NavSolutionBatch(**columns).SerializeToString(), n
    columns = _nav_columns(rng, 3)
    columns["status"][1] = -1  # not a uint32: refused as protobuf refuses it
    with pytest.raises(ValueError):
        nav_solution_batch_bytes(columns)


def test_nav_solutions_in_the_log_are_protobufs_of_their_rows(tmp_path, monkeypatch):
    monkeypatch.setattr(RunLogWriter, "_flush_periodically", lambda self: None)  # cuts by the rows alone
    rng = np.random.default_rng(6)
    columns = _nav_columns(rng, 95, (2, 2, 2, 10))
    columns["time_s"] = (np.arange(95) / 10).tolist()
    columns["position_error_horizontal_m"] = np.hypot(columns["position_error_north_m"],
                                                      columns["position_error_east_m"]).tolist()
    path = tmp_path / "leg.mcap"
    with RunLogWriter(path, wall_clock_ns=lambda: 1) as log:
        for start in range(0, 95, 30):  # 3 s of rows a call, as the bench's IMU batches give them
            log.write_nav_solution_columns(**{name: values[start:start + 30] for name, values in columns.items()
                                              if name != "position_error_horizontal_m"})
    with open(path, "rb") as f:
        got = [m.data for _, _, m in make_reader(f, validate_crcs=True).iter_messages(topics=[TOPIC_NAV_SOLUTION],
                                                                                      log_time_order=False)]
    expected = [proto.NavSolutionBatch(**{name: values[k:k + 10] for name, values in columns.items()}
                                       ).SerializeToString() for k in range(0, 95, 10)]
    assert got == expected
