"""The log's batches (table status, raw CAN, nav solutions) are serialized straight from their columns
(bench.log.writer.batch_message_bytes): the bytes must be what protobuf's own SerializeToString makes of the
message built from the same columns, and a log written that way must hold the same messages, byte for byte,
as one written through protobuf (the reference: the writer with the fast serializer switched off)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from mcap.reader import make_reader

import bench.log.writer as writer_module
from bench.log import proto
from bench.log.writer import RunLogWriter, batch_message_bytes
from drivers.interfaces import TableStatusColumns

RNG = np.random.default_rng(18)


def _table_columns(n: int) -> dict:
    return {"time_s": (100.0 + np.arange(n) * 0.01).tolist(), "angle_rad": RNG.uniform(0, 2 * math.pi, n).tolist(),
            "rate_rad_s": [-0.0] + RNG.normal(0, 1, n - 1).tolist(), "mode": RNG.integers(0, 5, n).tolist(),
            "in_position": (RNG.random(n) < 0.5).tolist(), "faults": RNG.integers(0, 1 << 12, n).tolist(),
            # every varint width of a uint32, 1 to 5 bytes, and both edges of each
            "ack_counter": ([0, 127, 128, 16383, 16384, (1 << 21) - 1, 1 << 21, (1 << 28) - 1, 1 << 28,
                             (1 << 32) - 1] * n)[:n]}


def _can_columns(n: int, bus: str) -> dict:
    payloads = [bytes(RNG.integers(0, 256, int(k)).astype(np.uint8)) for k in RNG.integers(0, 9, n)]
    return {"time_s": (5.0 + np.arange(n) * 0.002).tolist(), "bus_time_s": (5.0 + np.arange(n) * 0.002).tolist(),
            "id": RNG.integers(0, 1 << 29, n).tolist(), "flags": RNG.integers(0, 32, n).tolist(),
            "length_bytes": [len(p) for p in payloads], "data": b"".join(payloads), "bus": bus}


def _nav_columns(n: int) -> dict:
    names = [f.name for f in proto.NavSolutionBatch.DESCRIPTOR.fields]
    columns = {name: RNG.normal(0, 1, n).tolist() for name in names}
    columns["status"] = RNG.integers(0, 128, n).tolist()
    columns["ship_heading_error_rad"] = [math.nan] * n
    # the writer's dict order is not field-number order: protobuf's is
    columns["position_error_horizontal_m"] = columns.pop("position_error_horizontal_m")
    return columns


@pytest.mark.parametrize("n", [1, 3, 100, 1000])
def test_table_status_batch_bytes_are_protobufs(n):
    columns = _table_columns(n)
    assert batch_message_bytes(proto.TableStatusBatch, columns) == proto.TableStatusBatch(**columns).SerializeToString()


@pytest.mark.parametrize("n", [1, 110, 1000])
@pytest.mark.parametrize("bus", ["", "virtual", "can\u00e9"])
def test_can_frame_batch_bytes_are_protobufs(n, bus):
    columns = _can_columns(n, bus)
    data = batch_message_bytes(proto.CanFrameBatch, columns)
    assert data == proto.CanFrameBatch(**columns).SerializeToString()
    assert proto.CanFrameBatch.FromString(data).data == columns["data"]


def test_can_frame_batch_of_empty_payloads_is_protobufs():
    columns = {"time_s": [1.0, 2.0], "bus_time_s": [1.0, 2.0], "id": [0x7FF, 0], "flags": [0, 0],
               "length_bytes": [0, 0], "data": b"", "bus": "can0"}
    assert batch_message_bytes(proto.CanFrameBatch, columns) == proto.CanFrameBatch(**columns).SerializeToString()


@pytest.mark.parametrize("n", [1, 10])
def test_nav_solution_batch_bytes_are_protobufs(n):
    columns = _nav_columns(n)
    assert batch_message_bytes(proto.NavSolutionBatch, columns) == proto.NavSolutionBatch(**columns).SerializeToString()


@pytest.mark.parametrize("name, value", [("faults", True), ("faults", 1.5), ("ack_counter", -1),
                                         ("ack_counter", 1 << 32), ("mode", -1), ("in_position", 1),
                                         ("time_s", "1.0"), ("angle_rad", None), ("rate_rad_s", True)])
def test_values_protobuf_must_judge_are_left_to_it(name, value):
    """None (the writer then builds the message, and protobuf accepts or raises as it always did)."""
    columns = _table_columns(3)
    columns[name] = [value] * 3
    assert batch_message_bytes(proto.TableStatusBatch, columns) is None


def test_a_string_protobuf_cannot_encode_is_left_to_it():
    assert batch_message_bytes(proto.CanFrameBatch, {**_can_columns(2, ""), "bus": "\ud800"}) is None
    assert batch_message_bytes(proto.CanFrameBatch, {**_can_columns(2, ""), "data": bytearray(b"x")}) is None


class _Frame:  # the attributes write_can_frame reads off a python-can Message
    def __init__(self, k):
        self.arbitration_id = (0x18FF0000 + k) if k % 3 else 0x123
        self.is_extended_id = bool(k % 3)
        self.is_rx = bool(k % 2)
        self.data = bytes([k % 256]) * (k % 9)
        self.timestamp = 10.0 + k * 0.01
        self.channel = "virtual"


def _write_leg(path, monkeypatch, fast: bool) -> list:
    if not fast:
        monkeypatch.setattr(writer_module, "batch_message_bytes", lambda message_class, columns: None)
    clock = iter(range(10**9, 2 * 10**9, 1000))  # wall time: the same sequence for both logs
    with RunLogWriter(path, wall_clock_ns=lambda: next(clock), flush_interval_s=1.0) as log:
        for second in range(3):
            n = 100
            t = 10.0 + second + np.arange(n) * 0.01
            mode = np.full(n, 2 if second else 1, np.int64)
            log.write_table_status(TableStatusColumns(
                t, (t * 0.1) % (2 * math.pi), np.full(n, 0.1), mode, np.arange(n) % 7 == 0,
                np.zeros(n, np.int64), np.full(n, 300 + second, np.int64)))
            log.write_table_status_columns(time_s=(t + 0.005).tolist(), angle_rad=t.tolist(), rate_rad_s=t.tolist())
            for k in range(110):
                log.write_can_frame(_Frame(second * 110 + k))
            log.write_can_frame_columns(time_s=[t[0]], id=[0x10], data=[b"\x01\x02"], bus="other")
            log.write_nav_solution_columns(
                time_s=t[::10].tolist(), lat_rad=[0.5] * 10, lon_rad=[0.1] * 10, height_m=[3.0] * 10,
                vel_east_mps=[0.0] * 10, vel_north_mps=[0.0] * 10, vel_up_mps=[0.0] * 10, roll_rad=[0.0] * 10,
                pitch_rad=[0.0] * 10, heading_rad=[1.0] * 10, status=[2] * 10)
    monkeypatch.undo()
    with open(path, "rb") as f:
        return [(channel.topic, schema.name, message.log_time, message.publish_time, message.sequence, message.data)
                for schema, channel, message in make_reader(f).iter_messages(log_time_order=False)]


def test_a_log_holds_the_messages_protobuf_would_have_written(tmp_path, monkeypatch):
    fast = _write_leg(tmp_path / "fast.mcap", monkeypatch, fast=True)
    reference = _write_leg(tmp_path / "reference.mcap", monkeypatch, fast=False)
    assert {topic for topic, *_ in reference} >= {"/table/status", "/raw/can", "/nav/solution"}
    assert len(fast) == len(reference) and fast == reference
