"""The raw-CAN log's batches (#18): pending rows kept as segments (a frame, or a run or block of
frames sharing a log time) and serialised without protobuf objects.

* ``can_batch_message_bytes`` against protobuf's own ``CanFrameBatch.SerializeToString`` of
  the same rows (random frames, runs and blocks; ids of one, two and five varint bytes; empty
  payloads; with and without a bus name);
* the writer's cuts against the rule written out here: a batch ends before the first row one
  ``batch_span_s`` after its first row, or after ``max_batch_rows`` rows (a block cut inside),
  the rest at close; every row in order.
"""
from __future__ import annotations

import random

import can
import numpy as np
import pytest

from bench.log import proto
from bench.log.writer import RunLogWriter, can_batch_message_bytes
from drivers.interfaces import CanFrameBlock, CanFrameRun
from mcap.reader import make_reader

ID_CHOICES = (0x05, 0x7F, 0x80, 0x100, 0x181, 0x7FF, 0x3FFF, 0x4000, 0x1FFFFFFF, 0xFFFFFFFF)


def _random_segments(rnd: random.Random, count: int) -> list[tuple]:
    """Segments as the writer keeps them, and the rows they stand for (time, bus time, id, flags, payload)."""
    segments, rows, t = [], [], 0.0
    for _ in range(count):
        t += rnd.choice((0.0, 0.01, 0.1, 0.37))
        bus_t = rnd.choice((0.0, t + 1e-3, -2.5))
        kind = rnd.random()
        if kind < 0.5:  # one frame
            payload = bytes(rnd.randrange(256) for _ in range(rnd.choice((0, 1, 3, 8, 64))))
            row = (t, bus_t, rnd.choice(ID_CHOICES), rnd.choice((0, 1, 16, 31)), payload)
            segments.append(row)
            rows.append(row)
            continue
        n, dlc = rnd.randrange(1, 40), rnd.choice((1, 2, 8))
        data = bytes(rnd.randrange(256) for _ in range(n * dlc))
        flags = rnd.choice((0, 16))
        if kind < 0.7:  # a run: one id
            frame_id = rnd.choice(ID_CHOICES)
            segments.append((t, bus_t, frame_id, flags, data, n, dlc))
            ids = [frame_id] * n
        else:  # a block: an id each
            ids = [rnd.choice(ID_CHOICES) for _ in range(n)]
            segments.append((t, bus_t, np.array(ids, np.int64), flags, data, n, dlc))
        rows.extend((t, bus_t, ids[k], flags, data[k * dlc:(k + 1) * dlc]) for k in range(n))
    return segments, rows


def _protobuf_bytes(rows, bus: str) -> bytes:
    t, bus_t, ids, flags, payloads = zip(*rows)
    return proto.CanFrameBatch(time_s=t, bus_time_s=bus_t, id=ids, flags=flags,
                               length_bytes=[len(p) for p in payloads], data=b"".join(payloads),
                               bus=bus).SerializeToString()


@pytest.mark.parametrize("seed", range(6))
def test_batch_bytes_are_protobufs(seed):
    rnd = random.Random(seed)
    segments, rows = _random_segments(rnd, rnd.choice((1, 5, 30)))
    bus = ("", "turntable", "can0 é")[seed % 3]
    assert can_batch_message_bytes(segments, bus) == _protobuf_bytes(rows, bus)


def test_batch_bytes_of_frames_without_payload_and_a_block_alone():
    frames = [(0.5, 0.0, 0x181, 2, b""), (0.5, 0.0, 0x7FF, 2, b"")]  # remote frames: no data field
    assert can_batch_message_bytes(frames, "") == _protobuf_bytes(frames, "")
    ids = np.array([0x180, 0x181] * 50, np.int64)
    block = (3.0, 2.0, ids, 0, bytes(range(200)) * 4, 100, 8)
    rows = [(3.0, 2.0, int(ids[k]), 0, block[4][8 * k:8 * k + 8]) for k in range(100)]
    assert can_batch_message_bytes([block], "turntable") == _protobuf_bytes(rows, "turntable")


def test_an_id_that_is_not_a_uint32_is_refused():
    with pytest.raises(ValueError, match="id"):
        can_batch_message_bytes([(0.0, 0.0, np.array([0x181, -1], np.int64), 0, bytes(16), 2, 8)], "")
    with pytest.raises(ValueError, match="id"):
        can_batch_message_bytes([(0.0, 0.0, 1 << 32, 0, b"")], "")


def _expected_cuts(times: list[float], span_s: float, max_rows: int) -> list[int]:
    """Rows per batch by the rule (rows in time order; the last batch is what is left at close)."""
    cuts, start = [], 0
    while start < len(times):
        end = start
        while end < len(times) and times[end] < times[start] + span_s:
            end += 1
        end = min(end, start + max_rows)
        cuts.append(end - start)
        start = end
    return cuts


def test_writer_cuts_batches_by_span_and_rows_and_keeps_every_row(tmp_path):
    rnd = random.Random(3)
    span_s, max_rows = 0.5, 64
    path = tmp_path / "can.mcap"
    written = []  # (log time, id, flags, payload) of every row, in order
    with RunLogWriter(path, batch_span_s=span_s, max_batch_rows=max_rows, wall_clock_ns=lambda: 0) as log:
        with log._lock:  # the flusher thread's forced writes wait: the cuts are the rule's alone
            t = 0.0
            for _ in range(300):
                t += rnd.choice((0.0, 0.02, 0.1, 0.3))
                kind = rnd.random()
                if kind < 0.5:
                    msg = can.Message(arbitration_id=rnd.choice((0x101, 0x100, 0x7F)), is_extended_id=False,
                                      data=bytes([rnd.randrange(256)]), is_rx=False)
                    log.write_can_frame(msg, time_s=t, bus="turntable")
                    written.append((t, msg.arbitration_id, 16, bytes(msg.data)))
                elif kind < 0.8:
                    ids = [rnd.choice((0x180, 0x181)) for _ in range(rnd.randrange(1, 90))]
                    data = bytes(rnd.randrange(256) for _ in range(8 * len(ids)))
                    log.write_can_frame(CanFrameBlock(ids, 8, data), time_s=t, bus="turntable", tx=False)
                    written.extend((t, i, 0, data[8 * k:8 * k + 8]) for k, i in enumerate(ids))
                else:
                    n = rnd.randrange(1, 5)
                    log.write_can_frame(CanFrameRun(0x180, 2, bytes(2 * n)), time_s=t, bus="turntable", tx=True)
                    written.extend((t, 0x180, 16, bytes(2)) for _ in range(n))
    batches = []
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/raw/can"]):
            batch = proto.CanFrameBatch()
            batch.ParseFromString(message.data)
            assert message.log_time == round(batch.time_s[0] * 1e9) and batch.bus == "turntable"
            batches.append(batch)
    rows = [(t, i, f, p) for b in batches for t, i, f, p in
            zip(b.time_s, b.id, b.flags, [b.data[sum(b.length_bytes[:k]):sum(b.length_bytes[:k + 1])]
                                          for k in range(len(b.id))])]
    assert rows == written
    assert [len(b.id) for b in batches] == _expected_cuts([r[0] for r in written], span_s, max_rows)
    assert max(len(b.id) for b in batches) == max_rows  # a block was cut inside
