"""The run log's batched messages serialised from arrays (bench/log/writer.py): the bytes protobuf's
``SerializeToString`` gives for the same rows, and the batch cuts (a batch ends at its first row one
``batch_span_s`` after its first, or at ``max_batch_rows``; the rest on the flush)."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from mcap.reader import make_reader

from bench.log import TOPIC_TABLE_STATUS, RunLogReader, RunLogWriter, proto
from bench.log.writer import table_status_batch_bytes
from drivers.interfaces import TableStatusColumns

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
