"""Messages for a log written from another one (``bench replay``): nav solution batches encoded in one
numba pass (protobuf's wire format, byte for byte what ``NavSolutionBatch.SerializeToString`` gives:
tests/bench/test_replay.py), cut into the writer's batches (``batch_span_s`` of log time, at most
``max_batch_rows`` rows). Through protobuf a 1 s batch of 10 rows cost ~15 µs to build and serialize
(here ~2.5 µs): 1.3 s of a 24 h replay."""
from __future__ import annotations

import numba as nb
import numpy as np

from bench.log import proto

# NavSolutionBatch's fields in number order: (number, name, varint?) — the status is packed uint32 varints,
# the rest packed doubles (proto3: a repeated field is written whenever it has a value)
_NAV_FIELDS = tuple((f.number, f.name, f.type == f.TYPE_UINT32)
                    for f in sorted(proto.NavSolutionBatch.DESCRIPTOR.fields, key=lambda f: f.number))
NAV_BATCH_COLUMNS = tuple(name for _, name, _ in _NAV_FIELDS)


@nb.njit(cache=True, nogil=True)
def _put_varint(out, at, value):
    while value >= 0x80:
        out[at] = (value & 0x7F) | 0x80
        value >>= 7
        at += 1
    out[at] = value
    return at + 1


@nb.njit(cache=True, nogil=True)
def _varint_size(value):
    size = 1
    while value >= 0x80:
        value >>= 7
        size += 1
    return size


@nb.njit(cache=True, nogil=True)
def _encode_batches(raw, status, numbers, is_varint, column, starts, ends):
    """Packed-repeated messages, one per batch [starts[b], ends[b]): ``raw`` (doubles' bytes, one row per
    double column), ``status`` (the varint column). Returns (bytes, offsets)."""
    n_fields = numbers.shape[0]
    bound = 0
    for b in range(starts.shape[0]):
        bound += n_fields * 12 + (ends[b] - starts[b]) * (8 * n_fields + 5)
    out = np.empty(bound, np.uint8)
    offsets = np.empty(starts.shape[0] + 1, np.int64)
    at = 0
    for b in range(starts.shape[0]):
        offsets[b] = at
        s, e = starts[b], ends[b]
        if e <= s:
            continue
        for j in range(n_fields):
            at = _put_varint(out, at, (numbers[j] << 3) | 2)  # wire type 2: length-delimited (packed)
            if is_varint[j]:
                length = 0
                for k in range(s, e):
                    length += _varint_size(status[k])
                at = _put_varint(out, at, length)
                for k in range(s, e):
                    at = _put_varint(out, at, status[k])
            else:
                at = _put_varint(out, at, 8 * (e - s))
                c = column[j]
                out[at:at + 8 * (e - s)] = raw[c, 8 * s:8 * e]
                at += 8 * (e - s)
    offsets[starts.shape[0]] = at
    return out[:at], offsets


@nb.njit(cache=True, nogil=True)
def _cuts(times, span, max_rows, final):
    """The writer's batches of rows in time order (RunLogWriter._write_full_batches): each ends at the
    first row one span after its first, or at ``max_rows``; the last, not full, only when ``final``.
    Returns (starts, ends)."""
    n = times.shape[0]
    starts = np.empty(n, np.int64)
    ends = np.empty(n, np.int64)
    count, i = 0, 0
    while i < n:
        limit = times[i] + span
        j = i + 1
        while j < n and times[j] < limit and j - i < max_rows:
            j += 1
        if j == n and j - i < max_rows and not final:
            break  # the span is not full yet: the rows wait for more
        starts[count], ends[count] = i, j
        count += 1
        i = j
    return starts[:count], ends[:count]


def nav_batch_cuts(time_s: np.ndarray, span_s: float, max_rows: int, final: bool) -> tuple[np.ndarray, np.ndarray]:
    return _cuts(np.ascontiguousarray(time_s, dtype=float), float(span_s), int(max_rows), bool(final))


def encode_nav_batches(columns: dict, starts: np.ndarray, ends: np.ndarray) -> list[bytes]:
    """``NavSolutionBatch`` messages (bytes) of rows [starts[b], ends[b]) of ``columns`` (every name of
    NAV_BATCH_COLUMNS: arrays or lists of equal length)."""
    doubles = [name for _, name, varint in _NAV_FIELDS if not varint]
    raw = np.ascontiguousarray(np.array([np.asarray(columns[name], dtype=float) for name in doubles]))
    status_name = next(name for _, name, varint in _NAV_FIELDS if varint)
    status = np.ascontiguousarray(np.asarray(columns[status_name]), dtype=np.uint64)
    numbers = np.array([number for number, _, _ in _NAV_FIELDS], np.int64)
    is_varint = np.array([varint for _, _, varint in _NAV_FIELDS], np.bool_)
    column = np.array([doubles.index(name) if not varint else -1 for _, name, varint in _NAV_FIELDS], np.int64)
    data, offsets = _encode_batches(raw.view(np.uint8).reshape(len(doubles), -1), status, numbers, is_varint, column,
                                    np.asarray(starts, np.int64), np.asarray(ends, np.int64))
    view = memoryview(data)
    bounds = offsets.tolist()
    return [bytes(view[bounds[b]:bounds[b + 1]]) for b in range(len(bounds) - 1)]
