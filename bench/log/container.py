"""The MCAP container read by hand, record by record, so a truncated (crashed) file gives up
all it holds: record and chunk parsing, zstd, and the byte spans a reader fetches."""
from __future__ import annotations

import io
import struct
import threading
import zlib
from pathlib import Path
from typing import Any, Iterator, NamedTuple

import zstandard
from mcap import records as mcap_records
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode


class Truncated(Exception):
    """Internal: reading stopped at an incomplete or corrupt record."""


def record_from(opcode: int, body: bytes):
    stream = ReadDataStream(io.BytesIO(body))
    reader = {
        Opcode.HEADER: mcap_records.Header.read, Opcode.FOOTER: mcap_records.Footer.read,
        Opcode.SCHEMA: mcap_records.Schema.read, Opcode.CHANNEL: mcap_records.Channel.read,
        Opcode.CHUNK: mcap_records.Chunk.read, Opcode.METADATA: mcap_records.Metadata.read,
        Opcode.ATTACHMENT: mcap_records.Attachment.read, Opcode.DATA_END: mcap_records.DataEnd.read,
    }.get(opcode)
    if opcode == Opcode.MESSAGE:
        return mcap_records.Message.read(stream, len(body))
    return reader(stream) if reader else None  # indexes and statistics: not needed to stream


# Top-level records a pass parses; the rest (indexes, statistics) record_from ignores.
PARSED_OPCODES = frozenset({Opcode.HEADER, Opcode.FOOTER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE,
                             Opcode.CHUNK, Opcode.METADATA, Opcode.ATTACHMENT, Opcode.DATA_END})


def open_chunk(body: bytes) -> list:
    return _chunk_records(chunk_record(body))


_CHUNK_HEAD = struct.Struct("<QQQII")  # start/end time, uncompressed size and CRC, compression name length


def chunk_record(body: bytes) -> mcap_records.Chunk:
    """The Chunk record of ``body``, its compressed records as a view (mcap's reader
    copies them: ~3 GB of memcpy on a 72 h log)."""
    view = memoryview(body)
    if len(view) < _CHUNK_HEAD.size:
        raise ValueError("chunk header cut")
    start_ns, end_ns, uncompressed_size, crc, name_length = _CHUNK_HEAD.unpack_from(view)
    at = _CHUNK_HEAD.size + name_length
    if at + 8 > len(view):
        raise ValueError("chunk header cut")
    (data_length,) = struct.unpack_from("<Q", view, at)
    if at + 8 + data_length > len(view):
        raise ValueError("chunk records cut")
    return mcap_records.Chunk(compression=str(view[_CHUNK_HEAD.size:at], "utf-8"),
                              data=view[at + 8:at + 8 + data_length], message_end_time=end_ns,
                              message_start_time=start_ns, uncompressed_crc=crc, uncompressed_size=uncompressed_size)


_ZSTD = threading.local()


def chunk_data(chunk: mcap_records.Chunk) -> bytes:
    """The chunk's records area, decompressed, after its CRC checks out."""
    if chunk.compression == "zstd":
        decompressor = getattr(_ZSTD, "decompressor", None)
        if decompressor is None:  # one per thread (not thread-safe): a new one per chunk costs ~15 µs
            decompressor = _ZSTD.decompressor = zstandard.ZstdDecompressor()
        data = decompressor.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise Truncated(f"unsupported chunk compression {chunk.compression!r}")
    if len(data) != chunk.uncompressed_size or (chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc):
        raise Truncated("chunk CRC mismatch")
    return data


def _chunk_records(chunk: mcap_records.Chunk) -> list:
    """Schema, Channel and Message records of a chunk, after its CRC checks out."""
    data = chunk_data(chunk)
    out, offset, view = [], 0, memoryview(data)
    while offset < len(data):
        if offset + 9 > len(data):
            raise Truncated("chunk record header cut")
        opcode, length = struct.unpack_from("<BQ", data, offset)
        end = offset + 9 + length
        if end > len(data):
            raise Truncated("chunk record cut")
        if opcode == Opcode.MESSAGE:
            # The hot path (every message of a 72 h log): unpack the fixed header only,
            # keep the payload as a view; decoding happens only for wanted topics.
            if length < 22:
                raise Truncated("message record too short")
            channel_id, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", data, offset + 9)
            out.append(RawMessage(channel_id, sequence, log_time, publish_time, view[offset + 31:end]))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            out.append(record_from(opcode, data[offset + 9:end]))
        offset = end
    return out


class RawMessage(NamedTuple):
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: memoryview


GROUP_BYTES = 1 << 20  # compressed bytes of chunks unpacked and decoded together


class Stop(NamedTuple):
    """resolve(): the last batches of a pass that stops at a bad record."""

    batches: list


_SPAN_GAP_BYTES = 4096  # chunks closer than this are read in one go, the bytes between unused
_SPAN_BYTES = 8 * 1024 * 1024


def spans(path: Path, offsets: list[int], lengths: list[int]) -> Iterator[tuple]:
    """(offset, length, span, span start) per chunk record, read unbuffered: exactly
    the chunks' bytes (adjacent ones in one read). A real-time log has a review chunk
    every ~13 kB between bulky ones; through a buffered file every read refilled the
    buffer, reading the whole file again (9 s of a 72 h report)."""
    with open(path, "rb", buffering=0) as f:
        yield from _spans_of(f, offsets, lengths)


def _spans_of(f, offsets: list[int], lengths: list[int]) -> Iterator[tuple]:
    k, n = 0, len(offsets)
    while k < n:
        start, end, last = offsets[k], offsets[k] + lengths[k], k + 1
        while last < n and offsets[last] - end <= _SPAN_GAP_BYTES and offsets[last] + lengths[last] - start \
                <= _SPAN_BYTES:
            end = offsets[last] + lengths[last]
            last += 1
        f.seek(start)
        span = memoryview(f.read(end - start))
        for j in range(k, last):
            yield offsets[j], lengths[j], span, start
        k = last


class IndexedChunks(NamedTuple):
    """``RunLogReader._indexed_chunks``: what the summary says a pass must read."""

    records: list  # schemas and channels
    offsets: list[int]  # of the chunk records to read, in file order
    lengths: list[int]  # whole records (opcode and length included)
    statistics: Any  # mcap Statistics or None
    skipped: int  # chunks not holding a wanted channel
