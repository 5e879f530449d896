"""Protobuf wire format -> numpy columns, without building protobuf objects."""
from __future__ import annotations

from typing import Any, Iterable, NamedTuple

import numpy as np
from google.protobuf import descriptor_pb2

from drivers.interfaces import FixQuality
from bench.log.schema import LogBatch

MAX_FLAT_FIELD_NUMBER = 1024  # a layout is an array indexed by field number


class FlatPlan(NamedTuple):
    """How ``kernels.decode_flat`` decodes one flat schema into numpy columns."""

    kind: np.ndarray  # per field number: KIND_*
    column: np.ndarray  # per field number: output column
    width: np.ndarray  # per column: bytes per element (0: varint or bytes)
    names: list[str]
    dtypes: list  # per column: numpy dtype, or "string"/"bytes"
    repeated: list[bool]


def flat_plan(layout: dict) -> FlatPlan | None:
    from bench.log import kernels as k

    if layout and max(layout) > MAX_FLAT_FIELD_NUMBER:
        return None
    size = max(layout, default=0) + 1
    kind, column = np.zeros(size, np.int64), np.zeros(size, np.int64)
    width, names, dtypes, repeated = [], [], [], []
    for c, (number, (name, wire_kind, dtype, is_repeated)) in enumerate(sorted(layout.items())):
        column[number] = c
        names.append(name)
        repeated.append(is_repeated)
        if wire_kind == "fixed":
            kind[number] = k.KIND_FIXED64 if dtype.itemsize == 8 else k.KIND_FIXED32
            width.append(dtype.itemsize)
            dtypes.append(dtype)
        elif wire_kind == "varint":
            kind[number] = k.KIND_VARINT
            width.append(0)
            dtypes.append(dtype)
        else:
            kind[number] = k.KIND_BYTES
            width.append(0)
            dtypes.append(wire_kind)
    return FlatPlan(kind, column, np.array(width, np.int64), names, dtypes, repeated)




# foxglove.LocationFix (nested: velocity, metadata) as columns, one value per message: the
# GPS fixes of a 72 h log are 259 k messages, too many to decode as protobuf objects.
# The heading columns come from the metadata RunLogWriter writes for a dual-antenna fix: the
# angles NaN and heading_valid False where a fix has none (an older log, a single antenna).
HEADING_COLUMNS = ("heading_rad", "heading_roll_rad", "heading_pitch_rad", "heading_valid")
# The exact numbers RunLogWriter keeps in a fix's metadata (radians, the GPS and arrival times, ...), NaN
# where a fix lacks one: what ``bench replay`` needs to rebuild each GpsFix bit for bit.
FIX_METADATA_COLUMNS = ("time_s", "lat_rad", "lon_rad", "received_time_s", "hdop", "sigma_horizontal_m",
                        "satellites")
LOCATION_FIX_COLUMNS = ("latitude", "longitude", "altitude", "velocity_x", "velocity_y", "velocity_z",
                        "quality_invalid", *HEADING_COLUMNS, *FIX_METADATA_COLUMNS)
_QUALITY_KEY = np.frombuffer(b"quality", np.uint8)
_INVALID_QUALITY = np.frombuffer(FixQuality.INVALID.name.encode(), np.uint8)
_VALUE_WIDTH = 32  # bytes of a metadata number: repr() of a float is at most 24
_NO_KEYS = (np.zeros((0, 1), np.uint8), np.zeros(0, np.int64))


def _metadata_keys(names: Iterable[str]) -> tuple[np.ndarray, np.ndarray]:
    """The metadata keys (padded rows, lengths) ``kernels.location_fixes`` looks up."""
    keys = [name.encode() for name in names]
    if not keys:
        return _NO_KEYS
    rows = np.zeros((len(keys), max(map(len, keys))), np.uint8)
    for j, key in enumerate(keys):
        rows[j, :len(key)] = np.frombuffer(key, np.uint8)
    return rows, np.array([len(key) for key in keys], np.int64)


def _metadata_strings(data: np.ndarray, at: np.ndarray, length: np.ndarray) -> np.ndarray:
    """The values found (``at`` >= 0) as fixed-width byte strings, b"" where absent or too long."""
    found = (at >= 0) & (length <= _VALUE_WIDTH)
    offsets = np.where(found, at, 0)[:, None] + np.arange(_VALUE_WIDTH)[None, :]
    inside = found[:, None] & (np.arange(_VALUE_WIDTH)[None, :] < length[:, None])
    gathered = np.where(inside, data[np.minimum(offsets, max(len(data) - 1, 0))] if len(data) else 0, 0)
    return np.ascontiguousarray(gathered, np.uint8).view(f"S{_VALUE_WIDTH}").ravel()


def _metadata_floats(strings: np.ndarray) -> np.ndarray:
    """Byte strings -> float64, NaN for b"" and for anything that is not a number (a corrupt log)."""
    strings = np.where(strings == b"", b"nan", strings)
    try:
        return strings.astype(np.float64)
    except ValueError:
        out = np.full(len(strings), np.nan)
        for i, text in enumerate(strings):
            try:
                out[i] = float(text)
            except ValueError:
                pass
        return out


def location_fix_numbers(schema) -> np.ndarray | None:
    """Field numbers ``kernels.location_fixes`` needs, from the schema stored in the
    file; None when it is not a foxglove.LocationFix with those fields."""
    if schema is None or schema.name != "foxglove.LocationFix" or schema.encoding != "protobuf":
        return None
    try:
        files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    except Exception:
        return None
    messages = {f"{file.package}.{m.name}": {field.name: field for field in m.field}
                for file in files.file for m in file.message_type}
    fix, vector, pair = (messages.get(name, {}) for name in
                         ("foxglove.LocationFix", "foxglove.Vector3", "foxglove.KeyValuePair"))
    wanted = [(fix, "latitude", _FD.TYPE_DOUBLE), (fix, "longitude", _FD.TYPE_DOUBLE),
              (fix, "altitude", _FD.TYPE_DOUBLE), (fix, "velocity", _FD.TYPE_MESSAGE),
              (fix, "metadata", _FD.TYPE_MESSAGE), (vector, "x", _FD.TYPE_DOUBLE), (vector, "y", _FD.TYPE_DOUBLE),
              (vector, "z", _FD.TYPE_DOUBLE), (pair, "key", _FD.TYPE_STRING), (pair, "value", _FD.TYPE_STRING)]
    if any(name not in fields or fields[name].type != kind for fields, name, kind in wanted):
        return None
    return np.array([fields[name].number for fields, name, _ in wanted], np.int64)


def decode_location_fixes(topic, numbers, names, data, starts, ends, log_time, publish_time, order) -> LogBatch:
    from bench.log import kernels as k

    wanted_keys = [name for name in (*HEADING_COLUMNS, *FIX_METADATA_COLUMNS) if name in names]  # keys = names
    keys = _metadata_keys(wanted_keys)
    status, values, invalid, at, length = k.location_fixes(data, starts, ends, numbers, _QUALITY_KEY,
                                                           _INVALID_QUALITY, *keys)
    if status != k.DECODE_OK:  # leave out only the messages that do not decode (a corrupt log)
        good = [m for m in range(len(starts)) if k.location_fixes(
            data, starts[m:m + 1], ends[m:m + 1], numbers, _QUALITY_KEY, _INVALID_QUALITY, *_NO_KEYS)[0]
            == k.DECODE_OK]
        starts, ends, log_time, publish_time, order = (a[good] for a in (starts, ends, log_time, publish_time, order))
        status, values, invalid, at, length = k.location_fixes(data, starts, ends, numbers, _QUALITY_KEY,
                                                               _INVALID_QUALITY, *keys)
    columns = dict(zip(LOCATION_FIX_COLUMNS, [*values, invalid]))
    for j, name in enumerate(wanted_keys):
        strings = _metadata_strings(data, at[j], length[j])
        columns[name] = strings == b"True" if name == "heading_valid" else _metadata_floats(strings)
    return LogBatch(topic, log_time, publish_time, order, np.ones(len(starts), np.int64),
                    {name: columns[name] for name in names}, scalars=frozenset(names))


def decode_flat_batch(topic, plan: FlatPlan, data, starts, ends, log_time, publish_time, order) -> LogBatch:
    from bench.log import kernels as k

    n_columns = len(plan.names)
    result = k.decode_flat(data, starts, ends, plan.kind, plan.column, n_columns, plan.width)
    if result[0] != k.DECODE_OK:
        if len(starts) == 1:
            return LogBatch(topic, log_time[:0], publish_time[:0], order[:0], np.zeros(0, np.int64))
        # Decode message by message to leave out only the bad ones (rare: a corrupt log).
        good = [m for m in range(len(starts))
                if k.decode_flat(data, starts[m:m + 1], ends[m:m + 1], plan.kind, plan.column, n_columns,
                                 plan.width)[0] == k.DECODE_OK]
        if not good:
            return LogBatch(topic, log_time[:0], publish_time[:0], order[:0], np.zeros(0, np.int64))
        starts, ends, log_time, publish_time, order = (a[good] for a in (starts, ends, log_time, publish_time, order))
        result = k.decode_flat(data, starts, ends, plan.kind, plan.column, n_columns, plan.width)
    _, counts, fixed, fixed_base, varints, varint_base, bytes_start, bytes_length = result
    repeated = [c for c in range(n_columns) if plan.repeated[c]]
    rows = counts[:, repeated[0]] if repeated else np.zeros(len(starts), np.int64)
    if repeated and not all(np.array_equal(counts[:, c], rows) for c in repeated[1:]):
        # Ragged columns (not from our writer): the messages whose fields disagree are left out.
        aligned = (counts[:, repeated] == rows[:, None]).all(axis=1)
        good = np.flatnonzero(aligned)
        if len(good) == 0:
            return LogBatch(topic, log_time[:0], publish_time[:0], order[:0], np.zeros(0, np.int64))
        starts, ends, log_time, publish_time, order = (a[good] for a in (starts, ends, log_time, publish_time, order))
        return decode_flat_batch(topic, plan, data, starts, ends, log_time, publish_time, order)
    columns, scalars = {}, set()
    for c, name in enumerate(plan.names):
        dtype = plan.dtypes[c]
        if isinstance(dtype, str):  # a bytes/string scalar
            values = [b"" if s < 0 else data[s:s + n].tobytes() for s, n in zip(bytes_start[:, c].tolist(),
                                                                                  bytes_length[:, c].tolist())]
            columns[name] = [v.decode(errors="replace") for v in values] if dtype == "string" else values
            scalars.add(name)
            continue
        if plan.width[c]:
            values = fixed[fixed_base[c]:fixed_base[c + 1]].view(dtype)
        else:
            values = varints[varint_base[c]:varint_base[c + 1]].astype(dtype)
        if not plan.repeated[c]:  # a scalar: the last value of each message, 0 when absent
            present = counts[:, c] > 0
            last = np.cumsum(counts[:, c]) - 1
            scalar = np.zeros(len(starts), dtype)
            scalar[present] = values[last[present]]
            values = scalar
            scalars.add(name)
        columns[name] = values
    return LogBatch(topic, log_time, publish_time, order, rows.astype(np.int64), columns, scalars=frozenset(scalars))



# =========================================================================== wire format -> numpy
# Our messages are flat: packed repeated scalars plus a few scalar fields. Reading
# the protobuf wire format directly gives numpy arrays without building protobuf
# objects or Python floats (~10x faster for a 200-sample IMU block).
_FD = descriptor_pb2.FieldDescriptorProto
_FIXED_DTYPES = {_FD.TYPE_DOUBLE: "<f8", _FD.TYPE_FLOAT: "<f4", _FD.TYPE_FIXED64: "<u8", _FD.TYPE_SFIXED64: "<i8",
                 _FD.TYPE_FIXED32: "<u4", _FD.TYPE_SFIXED32: "<i4"}
_VARINT_DTYPES = {_FD.TYPE_UINT32: np.uint32, _FD.TYPE_UINT64: np.uint64, _FD.TYPE_INT32: np.int32,
                  _FD.TYPE_INT64: np.int64, _FD.TYPE_ENUM: np.int32, _FD.TYPE_BOOL: np.bool_}


def wire_layout(schema, wanted: Iterable[str] | None = None) -> dict | None:
    """Field number -> (name, kind, dtype, repeated) of a flat protobuf schema, or None
    when the schema is not one this decoder handles (nested messages, zigzag ints).
    With ``wanted``, only those fields are in the layout (the rest are skipped)."""
    wanted = set(wanted) if wanted is not None else None
    if schema is None or schema.encoding != "protobuf":
        return None
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    package_name, _, message_name = schema.name.rpartition(".")
    for file in files.file:
        if file.package != package_name:
            continue
        for message in file.message_type:
            if message.name != message_name:
                continue
            layout = {}
            for f in message.field:
                if wanted is not None and f.name not in wanted:
                    continue
                repeated = f.label == _FD.LABEL_REPEATED
                if f.type in _FIXED_DTYPES:
                    layout[f.number] = (f.name, "fixed", np.dtype(_FIXED_DTYPES[f.type]), repeated)
                elif f.type in _VARINT_DTYPES:
                    layout[f.number] = (f.name, "varint", np.dtype(_VARINT_DTYPES[f.type]), repeated)
                elif f.type in (_FD.TYPE_BYTES, _FD.TYPE_STRING) and not repeated:
                    layout[f.number] = (f.name, "string" if f.type == _FD.TYPE_STRING else "bytes", None, False)
                else:
                    return None
            return layout
    return None


def _read_varint(data, offset: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[offset]
        offset += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, offset
        shift += 7


def _varints(payload) -> np.ndarray:
    """Decode a packed run of varints (vectorised; one byte each is the common case)."""
    b = np.frombuffer(payload, np.uint8)
    if b.size == 0 or (b < 0x80).all():
        return b.astype(np.uint64)
    ends = np.flatnonzero(b < 0x80)
    starts = np.concatenate(([0], ends[:-1] + 1))
    position = np.arange(b.size) - np.repeat(starts, ends - starts + 1)
    parts = (b & 0x7F).astype(np.uint64) << (7 * position).astype(np.uint64)
    return np.add.reduceat(parts, starts)


def decode_columns(data, layout: dict) -> dict[str, Any]:
    out: dict[str, Any] = {}
    pieces: dict[str, list] | None = None  # a packed field split over several records (rare)
    offset, size = 0, len(data)
    while offset < size:
        key = data[offset]  # field numbers < 16: a one-byte key (inlined: the hot loop)
        if key < 0x80:
            offset += 1
        else:
            key, offset = _read_varint(data, offset)
        number, wire_type = key >> 3, key & 7
        field_layout = layout.get(number)
        if wire_type == 2:
            length = data[offset]
            if length < 0x80:
                offset += 1
            else:
                length, offset = _read_varint(data, offset)
            payload, offset = data[offset:offset + length], offset + length
            if field_layout is None:
                continue
            name, kind, dtype, repeated = field_layout
            if kind == "fixed":
                # A copy: a view would pin the whole decompressed chunk (~MBs) for as long
                # as the caller keeps this small array (a 72 h report kept 5 GB that way).
                value = np.frombuffer(payload, dtype).copy()
            elif kind == "varint":
                value = _varints(payload).astype(dtype)
            else:
                out[name] = bytes(payload).decode() if kind == "string" else bytes(payload)
                continue
        elif wire_type == 0:
            value, offset = _read_varint(data, offset)
            if field_layout is None:
                continue
            name, _, dtype, repeated = field_layout
            value = np.array([value]).astype(dtype) if repeated else dtype.type(value)
        elif wire_type in (1, 5):
            width = 8 if wire_type == 1 else 4
            payload, offset = data[offset:offset + width], offset + width
            if field_layout is None:
                continue
            name, _, dtype, repeated = field_layout
            value = np.frombuffer(payload, dtype)
            if not repeated:
                value = value[0]
        else:
            raise ValueError(f"unsupported protobuf wire type {wire_type}")
        if name in out and repeated:
            pieces = pieces if pieces is not None else {}
            pieces.setdefault(name, [out[name]]).append(value)
        else:
            out[name] = value
    if pieces:
        for name, parts in pieces.items():
            out[name] = np.concatenate(parts)
    if len(out) < len(layout):  # proto3 leaves defaults out: fill them in
        for name, kind, dtype, repeated in layout.values():
            if name not in out:
                out[name] = (np.empty(0, dtype) if repeated else
                             (dtype.type(0) if dtype is not None else ("" if kind == "string" else b"")))
    return out
