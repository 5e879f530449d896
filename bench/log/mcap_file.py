"""McapFileWriter: the subset of MCAP (https://mcap.dev/spec) the run log writes, a message in ~2 us.

The run log used mcap-python's ``mcap.writer.Writer``, which builds a record object, a BytesIO
write per field and an index entry object per message (~9 us each, ``benchmarks/mcap_writer.py``;
~3.7 s of a 24 h ``bench replay``'s CPU with its chunks' zstd). This writer keeps the open chunk as
one bytearray: a message is one precompiled ``struct`` pack of its 31-byte header, the payload
appended, and its (log time, offset) appended to its channel's list; chunk times, statistics and
message indexes are worked out once per chunk from those lists.

It writes the same bytes as mcap-python 1.6.0's Writer for the same calls and options (chunked,
zstd at zstandard's default level or no compression, records in the same order with the same CRCs
and offsets): ``tests/bench/test_mcap_file.py`` compares the two files byte for byte. Written
records: header, schema, channel, message, chunk, message index, chunk index, attachment (+ index),
metadata (+ index), data end, statistics, summary offsets, footer. Not: unchunked files, lz4.

Not thread-safe (RunLogWriter holds its lock around every call).
"""
from __future__ import annotations

import struct
import zlib
from array import array
from typing import IO, Iterable, Mapping, MutableMapping

import zstandard

MAGIC = b"\x89MCAP0\r\n"

# opcodes (spec: "Opcodes")
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = 1, 2, 3, 4, 5, 6, 7, 8
ATTACHMENT, ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = (
    9, 10, 11, 12, 13, 14, 15)

_record_head = struct.Struct("<BQ").pack  # opcode, length of the record's body
_message_head = struct.Struct("<BQHIQQ").pack  # + channel id, sequence, log time, publish time
_MESSAGE_HEAD_BYTES = 31
_u16, _u32, _u64 = struct.Struct("<H").pack, struct.Struct("<I").pack, struct.Struct("<Q").pack
_chunk_times = struct.Struct("<QQQI").pack  # start, end, uncompressed size, uncompressed crc
_summary_offset = struct.Struct("<BQBQQ").pack
_footer_prefix = struct.Struct("<BQQQ").pack


def _string(value: str) -> bytes:
    raw = value.encode()
    return _u32(len(raw)) + raw


def _string_map(values: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in values.items())
    return _u32(len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return _record_head(opcode, len(body)) + body


class McapFileWriter:
    """Writes an MCAP file to ``stream`` (a binary file object; offsets count from its position at
    construction, as mcap-python's ``tell()`` does; nothing else may write to it meanwhile).

    The calls are those of ``mcap.writer.Writer`` that the run log uses (``start``, ``register_schema``,
    ``register_channel``, ``add_message``, ``add_metadata``, ``add_attachment``, ``flush``: end the open
    chunk and flush the stream, ``finish``), plus ``add_messages`` for a batch. Options as Writer's:
    ``compression`` "zstd" or "" (none); ``message_indexes`` etc. the IndexType flags;
    ``compression_level``: zstd's level (3, the default, is what mcap-python writes).
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 1024 * 1024, compression: str = "zstd",
                 message_indexes: bool = True, chunk_indexes: bool = True, attachment_indexes: bool = True,
                 metadata_indexes: bool = True, repeat_schemas: bool = True, repeat_channels: bool = True,
                 use_statistics: bool = True, use_summary_offsets: bool = True, enable_crcs: bool = True,
                 enable_data_crcs: bool = False, compression_level: int = 3):
        if compression not in ("zstd", ""):
            raise ValueError(f"compression: 'zstd' or '' (none), got {compression!r}")
        if type(compression_level) is not int or not 1 <= compression_level <= 22:
            raise ValueError(f"compression_level: a zstd level 1..22, got {compression_level!r}")
        if chunk_size < 0:
            raise ValueError(f"chunk_size: must be >= 0 bytes, got {chunk_size!r}")
        self._stream = stream
        self._position = stream.tell()
        self._chunk_size = int(chunk_size)
        self._compression = compression
        # zstandard.compress(data) (what mcap-python calls) is ZstdCompressor(level=3).compress(data);
        # one compressor, reset by each compress(), writes the same frames without its set-up per chunk.
        # compression_level 3 is mcap-python's; other levels write other (equally valid) zstd frames.
        self._compress = (zstandard.ZstdCompressor(level=compression_level).compress if compression == "zstd"
                          else bytes)
        self._message_indexes = message_indexes
        self._chunk_indexes = chunk_indexes
        self._attachment_indexes = attachment_indexes
        self._metadata_indexes = metadata_indexes
        self._repeat_schemas = repeat_schemas
        self._repeat_channels = repeat_channels
        self._use_statistics = use_statistics
        self._use_summary_offsets = use_summary_offsets
        self._enable_crcs = enable_crcs
        self._enable_data_crcs = enable_data_crcs
        self._data_crc = 0
        self._chunk = bytearray()  # the open chunk's records, uncompressed
        self._index: dict[int, list[int]] = {}  # channel id -> [log time, offset, ...] in the open chunk
        self._schema_records: list[bytes] = []
        self._channel_records: list[bytes] = []
        self._chunk_index_records: list[bytes] = []
        self._attachment_index_records: list[bytes] = []
        self._metadata_index_records: list[bytes] = []
        self._message_counts: dict[int, int] = {}  # channel id -> messages, in first-message order
        self._message_count = 0
        self._message_start_time = 0
        self._message_end_time = 0
        self._chunk_count = 0
        self._attachment_count = 0
        self._metadata_count = 0

    # ----------------------------------------------------------------- output
    def _write(self, data) -> None:
        if self._enable_data_crcs:
            self._data_crc = zlib.crc32(data, self._data_crc)
        self._stream.write(data)
        self._position += len(data)

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MAGIC)
        self._write(_record(HEADER, _string(profile) + _string(library)))

    # ----------------------------------------------------------------- chunk contents
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A new schema record (in the open chunk, and the summary); returns its id (1, 2, ...)."""
        schema_id = len(self._schema_records) + 1
        data = bytes(data)
        record = _record(SCHEMA, _u16(schema_id) + _string(name) + _string(encoding) + _u32(len(data)) + data)
        self._schema_records.append(record)
        self._chunk += record
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str] | None = None) -> int:
        """A new channel record (in the open chunk, and the summary); returns its id (1, 2, ...)."""
        channel_id = len(self._channel_records) + 1
        record = _record(CHANNEL, _u16(channel_id) + _u16(schema_id) + _string(topic) + _string(message_encoding)
                         + _string_map(metadata or {}))
        self._channel_records.append(record)
        self._chunk += record
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()
        return channel_id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        chunk = self._chunk
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        index.append(log_time)
        index.append(len(chunk))
        chunk += _message_head(MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
        chunk += data
        if len(chunk) > self._chunk_size:
            self._finish_chunk()

    def add_messages(self, records: Iterable[tuple], channel_ids: Mapping, sequences: MutableMapping) -> None:
        """``add_message`` for each of ``records`` (key, log time, publish time, data), in order:
        ``channel_ids[key]`` its channel, ``sequences[key]`` its sequence number (then advanced by one)."""
        chunk, indexes, limit, head = self._chunk, self._index, self._chunk_size, _message_head
        for key, log_time, publish_time, data in records:
            channel_id = channel_ids[key]
            sequence = sequences[key]
            sequences[key] = sequence + 1
            index = indexes.get(channel_id)
            if index is None:
                index = indexes[channel_id] = []
            index.append(log_time)
            index.append(len(chunk))
            chunk += head(MESSAGE, 22 + len(data), channel_id, sequence, log_time, publish_time)
            chunk += data
            if len(chunk) > limit:
                self._finish_chunk()  # empties chunk and indexes in place

    def _finish_chunk(self) -> None:
        """Compress and write the open chunk and its message indexes (nothing if it has no message:
        its schema and channel records, if any, stay for the next one, as in mcap-python)."""
        indexes = self._index
        if not indexes:
            return
        chunk = self._chunk
        start = min(min(index[0::2]) for index in indexes.values())
        end = max(max(index[0::2]) for index in indexes.values())
        n_messages = 0
        counts = self._message_counts
        for channel_id, index in indexes.items():
            n = len(index) // 2
            counts[channel_id] = counts.get(channel_id, 0) + n
            n_messages += n
        if self._message_count == 0:
            self._message_start_time = start
        else:
            self._message_start_time = min(start, self._message_start_time)
        self._message_end_time = max(end, self._message_end_time)
        self._message_count += n_messages
        self._chunk_count += 1

        compressed = self._compress(chunk)
        crc = zlib.crc32(chunk) if self._enable_crcs else 0
        compression = _string(self._compression)
        body_head = _chunk_times(start, end, len(chunk), crc) + compression + _u64(len(compressed))
        chunk_start = self._position
        chunk_length = 9 + len(body_head) + len(compressed)
        self._write(_record_head(CHUNK, chunk_length - 9) + body_head)
        self._write(compressed)

        offsets = b""
        index_length = 0
        if self._message_indexes:
            parts = []
            index_start = self._position
            for channel_id, index in indexes.items():
                offsets += _u16(channel_id) + _u64(index_start + index_length)
                pairs = array("Q", index).tobytes()
                part = _record_head(MESSAGE_INDEX, 6 + len(pairs)) + _u16(channel_id) + _u32(len(pairs)) + pairs
                parts.append(part)
                index_length += len(part)
            self._write(b"".join(parts))
        if self._chunk_indexes:
            self._chunk_index_records.append(_record(
                CHUNK_INDEX, struct.pack("<QQQQ", start, end, chunk_start, chunk_length) + _u32(len(offsets))
                + offsets + _u64(index_length) + compression + _u64(len(compressed)) + _u64(len(chunk))))
        chunk.clear()  # in place: add_messages holds both
        indexes.clear()

    def flush(self) -> None:
        """End the open chunk (if it holds a message) and flush the stream (no fsync)."""
        self._finish_chunk()
        self._stream.flush()

    # ----------------------------------------------------------------- outside chunks
    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        """An attachment record, written at once (before the open chunk, as mcap-python does)."""
        data = bytes(data)
        body = _u64(log_time) + _u64(create_time) + _string(name) + _string(media_type) + _u64(len(data)) + data
        crc = zlib.crc32(body)  # mcap-python's: the fields before it, opcode and length excluded
        offset = self._position
        record = _record_head(ATTACHMENT, len(body) + 4) + body + _u32(crc)
        self._attachment_count += 1
        self._write(record)
        if self._attachment_indexes:
            self._attachment_index_records.append(_record(
                ATTACHMENT_INDEX, struct.pack("<QQQQQ", offset, len(record), log_time, create_time, len(data))
                + _string(name) + _string(media_type)))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record, written at once (before the open chunk, as mcap-python does)."""
        offset = self._position
        record = _record(METADATA, _string(name) + _string_map(data))
        self._metadata_count += 1
        self._write(record)
        if self._metadata_indexes:
            self._metadata_index_records.append(_record(METADATA_INDEX, _u64(offset) + _u64(len(record)) + _string(name)))

    def finish(self) -> None:
        """End the open chunk; write data end, the summary (schemas, channels, statistics, the
        indexes, summary offsets), the footer and the closing magic. Does not close the stream."""
        self._finish_chunk()
        self._write(_record(DATA_END, _u32(self._data_crc)))
        summary_start = self._position
        groups = []  # (opcode, records)
        if self._repeat_schemas:
            groups.append((SCHEMA, self._schema_records))
        if self._repeat_channels:
            groups.append((CHANNEL, self._channel_records))
        if self._use_statistics:
            counts = b"".join(_u16(k) + _u64(v) for k, v in self._message_counts.items())
            groups.append((STATISTICS, [_record(STATISTICS, struct.pack(
                "<QHIIIIQQ", self._message_count, len(self._schema_records), len(self._channel_records),
                self._attachment_count, self._metadata_count, self._chunk_count, self._message_start_time,
                self._message_end_time) + _u32(len(counts)) + counts)]))
        if self._chunk_indexes:
            groups.append((CHUNK_INDEX, self._chunk_index_records))
        if self._attachment_indexes:
            groups.append((ATTACHMENT_INDEX, self._attachment_index_records))
        if self._metadata_indexes:
            groups.append((METADATA_INDEX, self._metadata_index_records))
        summary = bytearray()
        offsets = []
        for opcode, records in groups:
            group = b"".join(records)
            offsets.append(_summary_offset(SUMMARY_OFFSET, 17, opcode, summary_start + len(summary), len(group)))
            summary += group
        summary_offset_start = 0
        if self._use_summary_offsets:
            summary_offset_start = summary_start + len(summary)
            summary += b"".join(offsets)
        if not summary:
            summary_start = 0
        summary_crc = 0
        if self._enable_crcs:
            summary_crc = zlib.crc32(_footer_prefix(FOOTER, 20, summary_start, summary_offset_start),
                                     zlib.crc32(summary))
        self._stream.write(summary)
        self._stream.write(_record(FOOTER, _u64(summary_start) + _u64(summary_offset_start) + _u32(summary_crc)))
        self._stream.write(MAGIC)
        self._position += len(summary) + 29 + len(MAGIC)
