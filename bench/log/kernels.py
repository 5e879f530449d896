"""Numba kernels of the log reader and viewer: the record walk of a decompressed MCAP
chunk and the decoding of flat protobuf messages (packed repeated scalars, as ours
are) of a whole chunk at once (``RunLogReader.read_chunks``), and the min/max
envelope of ``bench view``.

A 72 h leg log holds ~1.3 M messages; walking and decoding them one Python call per
record or field cost most of ``bench view`` / ``bench report``. Here each is one
pass over the chunk's bytes, with the GIL released, so it also overlaps the
consumer on a second core. Both kernels check every length against the buffer and
return an error code instead of reading past it (a corrupt chunk must not crash).
"""
from __future__ import annotations

import numba as nb
import numpy as np

OPCODE_SCHEMA, OPCODE_CHANNEL, OPCODE_MESSAGE = 0x03, 0x04, 0x05
MESSAGE_HEADER_BYTES = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time

# walk_records status
WALK_OK, WALK_HEADER_CUT, WALK_RECORD_CUT, WALK_MESSAGE_SHORT = 0, 1, 2, 3
WALK_ERRORS = {WALK_HEADER_CUT: "chunk record header cut", WALK_RECORD_CUT: "chunk record cut",
               WALK_MESSAGE_SHORT: "message record too short"}

# Field kinds of a decode layout (index = protobuf field number).
KIND_SKIP, KIND_FIXED64, KIND_FIXED32, KIND_VARINT, KIND_BYTES = 0, 1, 2, 3, 4
# decode_flat status
DECODE_OK, DECODE_TRUNCATED, DECODE_BAD_WIRE_TYPE, DECODE_BAD_LENGTH = 0, 1, 2, 3


@nb.njit(cache=True, nogil=True)
def _u64(data, offset):
    value = np.uint64(0)
    for k in range(8):
        value |= np.uint64(data[offset + k]) << np.uint64(8 * k)
    return value


@nb.njit(cache=True, nogil=True)
def walk_records(data):
    """Records of a chunk's record area: (status, opcode, start, end, channel_id,
    sequence, log_time, publish_time), one entry per complete record in order.
    ``start``: where the record's body begins (for a message, its payload); ``end``:
    where the record ends. ``status``: WALK_OK or why the walk stopped early."""
    size = data.shape[0]
    count, offset, status = 0, 0, WALK_OK
    while offset < size:  # pass 1: how many records, and whether they all fit
        if offset + 9 > size:
            status = WALK_HEADER_CUT
            break
        length = _u64(data, offset + 1)
        if length > np.uint64(size - offset - 9):
            status = WALK_RECORD_CUT
            break
        if data[offset] == OPCODE_MESSAGE and length < MESSAGE_HEADER_BYTES:
            status = WALK_MESSAGE_SHORT
            break
        offset += 9 + np.int64(length)
        count += 1
    opcode = np.empty(count, np.uint8)
    start = np.empty(count, np.int64)
    end = np.empty(count, np.int64)
    channel_id = np.zeros(count, np.int32)
    sequence = np.zeros(count, np.int64)
    log_time = np.zeros(count, np.int64)
    publish_time = np.zeros(count, np.int64)
    offset = 0
    for k in range(count):
        op = data[offset]
        body_end = offset + 9 + np.int64(_u64(data, offset + 1))
        opcode[k] = op
        end[k] = body_end
        if op == OPCODE_MESSAGE:
            b = offset + 9
            channel_id[k] = np.int32(data[b]) | (np.int32(data[b + 1]) << 8)
            sequence[k] = (np.int64(data[b + 2]) | (np.int64(data[b + 3]) << 8) | (np.int64(data[b + 4]) << 16)
                           | (np.int64(data[b + 5]) << 24))
            log_time[k] = np.int64(_u64(data, b + 6))
            publish_time[k] = np.int64(_u64(data, b + 14))
            start[k] = b + MESSAGE_HEADER_BYTES
        else:
            start[k] = offset + 9
        offset = body_end
    return status, opcode, start, end, channel_id, sequence, log_time, publish_time


# chunk_indexes status
INDEX_OK, INDEX_CUT = 0, 1


@nb.njit(cache=True, nogil=True)
def chunk_indexes(data, starts, ends, wanted_channel):
    """The ChunkIndex records of a summary section (bodies ``data[starts[k]:ends[k]]``):
    (status, chunk_start_offset, chunk_length, channel count, holds a wanted channel),
    one entry per record. ``wanted_channel``: bool per channel id. The channels of a
    chunk are the keys of its message-index offsets (0 of them: the file was written
    without message indexes, so the chunk's channels are unknown). A real-time 72 h
    log has ~1 M chunk indexes: one Python call each would cost seconds."""
    n = starts.shape[0]
    offset_out = np.zeros(n, np.int64)
    length_out = np.zeros(n, np.int64)
    channels_out = np.zeros(n, np.int64)
    wanted_out = np.zeros(n, np.bool_)
    for k in range(n):
        b, e = starts[k], ends[k]
        if b + 36 > e:  # start/end time, offset, length, map byte length
            return INDEX_CUT, offset_out, length_out, channels_out, wanted_out
        offset_out[k] = np.int64(_u64(data, b + 16))
        length_out[k] = np.int64(_u64(data, b + 24))
        map_bytes = np.int64(data[b + 32]) | (np.int64(data[b + 33]) << 8) | (np.int64(data[b + 34]) << 16) \
            | (np.int64(data[b + 35]) << 24)
        if map_bytes % 10 != 0 or b + 36 + map_bytes > e:  # entries: u16 channel id, u64 offset
            return INDEX_CUT, offset_out, length_out, channels_out, wanted_out
        channels_out[k] = map_bytes // 10
        for entry in range(map_bytes // 10):
            at = b + 36 + 10 * entry
            channel = np.int64(data[at]) | (np.int64(data[at + 1]) << 8)
            if channel < wanted_channel.shape[0] and wanted_channel[channel]:
                wanted_out[k] = True
    return INDEX_OK, offset_out, length_out, channels_out, wanted_out


@nb.njit(cache=True, nogil=True)
def _varint(data, offset, limit):
    """(value, next offset); next offset -1 when the varint runs past ``limit``."""
    value = np.uint64(0)
    shift = np.uint64(0)
    while offset < limit:
        byte = data[offset]
        offset += 1
        if shift < 64:
            value |= np.uint64(byte & 0x7F) << shift
        if byte < 0x80:
            return value, offset
        shift += np.uint64(7)
    return value, -1


@nb.njit(cache=True, nogil=True)
def _scan_flat(data, starts, ends, kind, column, n_columns, fill, counts, fixed_out, fixed_base, varint_out,
               varint_base, bytes_start, bytes_length):
    """Pass over every message; counts elements per (message, column) when ``fill`` is
    False, writes them when True (outputs sized from the counts). Returns a status."""
    n_messages = starts.shape[0]
    position = np.zeros(n_columns, np.int64)  # elements (bytes, for fixed) written per column
    for m in range(n_messages):
        offset, limit = starts[m], ends[m]
        while offset < limit:
            key, offset = _varint(data, offset, limit)
            if offset < 0:
                return DECODE_TRUNCATED
            number = np.int64(key >> np.uint64(3))
            wire = np.int64(key & np.uint64(7))
            k = kind[number] if number < kind.shape[0] else KIND_SKIP
            c = column[number] if number < kind.shape[0] else 0
            if wire == 2:
                length, offset = _varint(data, offset, limit)
                if offset < 0 or length > np.uint64(limit - offset):
                    return DECODE_TRUNCATED
                n = np.int64(length)
                if k == KIND_FIXED64 or k == KIND_FIXED32:
                    width = 8 if k == KIND_FIXED64 else 4
                    if n % width:
                        return DECODE_BAD_LENGTH
                    if fill:
                        base = fixed_base[c] + position[c]
                        fixed_out[base:base + n] = data[offset:offset + n]
                    position[c] += n
                    counts[m, c] += n // width
                elif k == KIND_VARINT:
                    p, stop = offset, offset + n
                    while p < stop:
                        value, p = _varint(data, p, stop)
                        if p < 0:
                            return DECODE_TRUNCATED
                        if fill:
                            varint_out[varint_base[c] + position[c]] = value
                        position[c] += 1
                        counts[m, c] += 1
                elif k == KIND_BYTES:  # a scalar: the last occurrence wins, as in protobuf
                    bytes_start[m, c] = offset
                    bytes_length[m, c] = n
                    counts[m, c] = 1
                offset += n
            elif wire == 0:
                value, offset = _varint(data, offset, limit)
                if offset < 0:
                    return DECODE_TRUNCATED
                if k == KIND_VARINT:
                    if fill:
                        varint_out[varint_base[c] + position[c]] = value
                    position[c] += 1
                    counts[m, c] += 1
            elif wire == 1 or wire == 5:
                width = 8 if wire == 1 else 4
                if width > limit - offset:
                    return DECODE_TRUNCATED
                if (k == KIND_FIXED64 and width == 8) or (k == KIND_FIXED32 and width == 4):
                    if fill:
                        base = fixed_base[c] + position[c]
                        fixed_out[base:base + width] = data[offset:offset + width]
                    position[c] += width
                    counts[m, c] += 1
                offset += width
            else:
                return DECODE_BAD_WIRE_TYPE
    return DECODE_OK


@nb.njit(cache=True, nogil=True)
def decode_flat(data, starts, ends, kind, column, n_columns, width):
    """Decode messages ``data[starts[m]:ends[m]]`` of one flat schema.

    ``kind[number]`` / ``column[number]``: per protobuf field number, its KIND_* and
    output column; ``width[column]``: bytes per element of a fixed column.
    Returns (status, counts (messages, columns), fixed bytes (per column, concatenated
    over messages, little-endian), fixed column offsets in them, varint values, varint
    column offsets, bytes start / length (messages, columns), -1 where absent)."""
    n_messages = starts.shape[0]
    counts = np.zeros((n_messages, n_columns), np.int64)
    bytes_start = np.full((n_messages, n_columns), -1, np.int64)
    bytes_length = np.zeros((n_messages, n_columns), np.int64)
    empty_u8 = np.empty(0, np.uint8)
    empty_u64 = np.empty(0, np.uint64)
    base = np.zeros(n_columns, np.int64)
    status = _scan_flat(data, starts, ends, kind, column, n_columns, False, counts, empty_u8, base, empty_u64,
                        base, bytes_start, bytes_length)
    fixed_base = np.zeros(n_columns + 1, np.int64)
    varint_base = np.zeros(n_columns + 1, np.int64)
    if status != DECODE_OK:
        return status, counts, empty_u8, fixed_base, empty_u64, varint_base, bytes_start, bytes_length
    for c in range(n_columns):
        total = 0
        for m in range(n_messages):
            total += counts[m, c]
        fixed_base[c + 1] = fixed_base[c] + total * width[c]
        varint_base[c + 1] = varint_base[c] + (total if width[c] == 0 else 0)
    fixed_out = np.empty(fixed_base[n_columns], np.uint8)
    varint_out = np.empty(varint_base[n_columns], np.uint64)
    counts[:, :] = 0
    status = _scan_flat(data, starts, ends, kind, column, n_columns, True, counts, fixed_out, fixed_base,
                        varint_out, varint_base, bytes_start, bytes_length)
    return status, counts, fixed_out, fixed_base, varint_out, varint_base, bytes_start, bytes_length


@nb.njit(cache=True, nogil=True)
def envelope(index, first_t, low, high):
    """Min/max per run of equal ``index`` (sorted), NaN ignored as by fmin/fmax.
    ``low``/``high``: (columns, n). Returns (index, first_t, low, high) per run."""
    n = index.shape[0]
    runs = 0
    for k in range(n):
        if k == 0 or index[k] != index[k - 1]:
            runs += 1
    columns = low.shape[0]
    out_index = np.empty(runs, index.dtype)
    out_t = np.empty(runs, first_t.dtype)
    out_low = np.empty((columns, runs), low.dtype)
    out_high = np.empty((columns, runs), high.dtype)
    run_start = np.empty(runs + 1, np.int64)
    r = 0
    for k in range(n):
        if k == 0 or index[k] != index[k - 1]:
            run_start[r] = k
            out_index[r] = index[k]
            out_t[r] = first_t[k]
            r += 1
    run_start[runs] = n
    for c in range(columns):  # column by column: each inner loop runs over contiguous memory
        for r in range(runs):
            s, e = run_start[r], run_start[r + 1]
            lo, hi = low[c, s], high[c, s]
            for k in range(s + 1, e):
                a, b = low[c, k], high[c, k]
                if a < lo or lo != lo:  # a new min, or NaN so far (never taken for a NaN a)
                    lo = a
                if b > hi or hi != hi:
                    hi = b
            out_low[c, r] = lo
            out_high[c, r] = hi
    return out_index, out_t, out_low, out_high


@nb.njit(cache=True, nogil=True)
def _f64(data, offset):
    return data[offset:offset + 8].view(np.float64)[0]


@nb.njit(cache=True, nogil=True)
def _equals(data, offset, length, text):
    if length != text.shape[0]:
        return False
    for k in range(length):
        if data[offset + k] != text[k]:
            return False
    return True


@nb.njit(cache=True, nogil=True)
def location_fixes(data, starts, ends, numbers, quality_key, invalid_value, value_keys, value_key_lengths):
    """foxglove.LocationFix messages -> (status, latitude, longitude, altitude, velocity
    x, y, z, invalid, values_at, values_length), one per message, 0 where absent (as protobuf).
    ``numbers``: the field numbers of latitude, longitude, altitude, velocity, metadata, and
    of the Vector3's x, y, z and the KeyValuePair's key, value. ``invalid``: a metadata entry
    ``quality_key`` = ``invalid_value`` (how RunLogWriter marks an invalid fix).
    ``value_keys`` (rows, padded) / ``value_key_lengths``: metadata keys whose values to find;
    ``values_at[j, m]`` / ``values_length[j, m]``: where the value of key j of message m is in
    ``data`` (the first entry of that key; -1 when there is none)."""
    n = starts.shape[0]
    n_keys = value_key_lengths.shape[0]
    values = np.zeros((6, n), np.float64)
    invalid = np.zeros(n, np.bool_)
    values_at = np.full((n_keys, n), -1, np.int64)
    values_length = np.zeros((n_keys, n), np.int64)
    for m in range(n):
        offset, limit = starts[m], ends[m]
        quality_seen = False
        while offset < limit:
            key, offset = _varint(data, offset, limit)
            if offset < 0:
                return DECODE_TRUNCATED, values, invalid, values_at, values_length
            number = np.int64(key >> np.uint64(3))
            wire = np.int64(key & np.uint64(7))
            if wire == 0:
                _, offset = _varint(data, offset, limit)
                if offset < 0:
                    return DECODE_TRUNCATED, values, invalid, values_at, values_length
            elif wire == 1 or wire == 5:
                width = 8 if wire == 1 else 4
                if width > limit - offset:
                    return DECODE_TRUNCATED, values, invalid, values_at, values_length
                if wire == 1:
                    for c in range(3):
                        if number == numbers[c]:
                            values[c, m] = _f64(data, offset)
                offset += width
            elif wire == 2:
                length, offset = _varint(data, offset, limit)
                if offset < 0 or length > np.uint64(limit - offset):
                    return DECODE_TRUNCATED, values, invalid, values_at, values_length
                stop = offset + np.int64(length)
                if number == numbers[3] or number == numbers[4]:  # velocity / a metadata entry
                    p = offset
                    key_at, key_length, value_at, value_length = -1, 0, -1, 0
                    while p < stop:
                        inner, p = _varint(data, p, stop)
                        if p < 0:
                            return DECODE_TRUNCATED, values, invalid, values_at, values_length
                        inner_number = np.int64(inner >> np.uint64(3))
                        inner_wire = np.int64(inner & np.uint64(7))
                        if inner_wire == 0:
                            _, p = _varint(data, p, stop)
                            if p < 0:
                                return DECODE_TRUNCATED, values, invalid, values_at, values_length
                        elif inner_wire == 1 or inner_wire == 5:
                            width = 8 if inner_wire == 1 else 4
                            if width > stop - p:
                                return DECODE_TRUNCATED, values, invalid, values_at, values_length
                            if inner_wire == 1 and number == numbers[3]:
                                for c in range(3):
                                    if inner_number == numbers[5 + c]:
                                        values[3 + c, m] = _f64(data, p)
                            p += width
                        elif inner_wire == 2:
                            inner_length, p = _varint(data, p, stop)
                            if p < 0 or inner_length > np.uint64(stop - p):
                                return DECODE_TRUNCATED, values, invalid, values_at, values_length
                            if inner_number == numbers[8]:
                                key_at, key_length = p, np.int64(inner_length)
                            elif inner_number == numbers[9]:
                                value_at, value_length = p, np.int64(inner_length)
                            p += np.int64(inner_length)
                        else:
                            return DECODE_BAD_WIRE_TYPE, values, invalid, values_at, values_length
                    if number == numbers[4] and not quality_seen and key_at >= 0 and _equals(
                            data, key_at, key_length, quality_key):
                        quality_seen = True  # the first quality entry decides
                        invalid[m] = value_at >= 0 and _equals(data, value_at, value_length, invalid_value)
                    elif number == numbers[4] and key_at >= 0 and value_at >= 0:
                        for j in range(n_keys):
                            if values_at[j, m] < 0 and _equals(data, key_at, key_length,
                                                               value_keys[j, :value_key_lengths[j]]):
                                values_at[j, m], values_length[j, m] = value_at, value_length
                                break
                offset = stop
            else:
                return DECODE_BAD_WIRE_TYPE, values, invalid, values_at, values_length
    return DECODE_OK, values, invalid, values_at, values_length


@nb.njit(cache=True, nogil=True)
def table_status_changes(time_s, mode, in_position, faults, has_last, last_mode, last_in_position, last_faults):
    """The writer's checks of a table-status batch in one pass (a dozen numpy calls on ~100 rows cost
    more than the work): (index of the first log time not finite and >= 0, or -1; the rows whose
    (mode, in_position, faults) differs from the row before, row 0 compared with the last state
    logged, or always a change when ``has_last`` is False)."""
    n = time_s.shape[0]
    for k in range(n):
        if not (time_s[k] >= 0.0 and time_s[k] < np.inf):  # NaN fails both comparisons
            return k, np.empty(0, np.int64)
    changed = np.empty(n, np.int64)
    count = 0
    for k in range(n):
        if k == 0:
            differs = (not has_last or mode[0] != last_mode or in_position[0] != last_in_position
                       or faults[0] != last_faults)
        else:
            differs = (mode[k] != mode[k - 1] or in_position[k] != in_position[k - 1]
                       or faults[k] != faults[k - 1])
        if differs:
            changed[count] = k
            count += 1
    return -1, changed[:count]
