"""RunLogReader: streaming, truncation-tolerant; chunks picked from the index, decoded in groups."""
from __future__ import annotations

import io
import os
import struct
import zlib
from collections import Counter, deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, NamedTuple

import numpy as np
from mcap import records as mcap_records
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap_protobuf.decoder import DecoderFactory

from drivers.interfaces import GpsFix, ImuBlock, TableStatus
from nav.solution import NavSolution
from bench.log.columns import (
    LOCATION_FIX_COLUMNS,
    decode_columns,
    decode_flat_batch,
    decode_location_fixes,
    flat_plan,
    location_fix_numbers,
    wire_layout,
)
from bench.log.container import (
    GROUP_BYTES,
    PARSED_OPCODES,
    chunk_data,
    chunk_record,
    IndexedChunks,
    open_chunk,
    RawMessage,
    record_from,
    spans,
    Stop,
    Truncated,
)
from bench.log.convert import CONVERTERS
from bench.log.schema import (
    MCAP_MAGIC,
    TOPIC_EVENTS,
    TOPIC_GPS_FIX,
    TOPIC_IMU_BLOCK,
    TOPIC_NAV_SOLUTION,
    TOPIC_RAW_CAN,
    TOPIC_RAW_SERIAL_PREFIX,
    TOPIC_TABLE_STATE,
    TOPIC_TABLE_STATUS,
    CanFrameRecord,
    LogAttachment,
    LogBatch,
    LogColumns,
    LogEvent,
    LogMessage,
    LogValue,
    NotMcapError,
    RecoveryReport,
    SerialChunkRecord,
    TableStateRecord,
)

class _ChunkResult(NamedTuple):
    messages: int
    by_topic: dict[str, int]
    first_log_time_ns: int | None
    last_log_time_ns: int | None
    malformed: int
    batches: list[LogBatch]


_NO_MESSAGES = _ChunkResult(0, {}, None, None, 0, [])


class _ChunkDecoder:
    """One pass of ``RunLogReader.read_chunks``: the schemas and channels seen so far
    and, per chunk, its wanted messages decoded into ``LogBatch``es. Runs on the
    reader's worker thread, one chunk after the other in file order."""

    def __init__(self, topics: Iterable[str], fields: Mapping[str, Iterable[str]] | None,
                 encoded: Iterable[str] = ()):
        self.wanted = set(topics)
        self.fields = dict(fields or {})
        self.encoded = set(encoded)  # topics whose batches also carry each message's encoded bytes
        self.schemas: dict[int, mcap_records.Schema] = {}
        self.channels: dict[int, mcap_records.Channel] = {}
        self.plans: dict[int, tuple] = {}  # channel id -> ("flat", plan) | ("value", decode) | ("skip",)
        self.decoder_factory = DecoderFactory()
        self.records_seen = 0  # file-order position of the next record

    def _register(self, record) -> None:
        if isinstance(record, mcap_records.Schema):
            self.schemas[record.id] = record
        elif isinstance(record, mcap_records.Channel):
            self.channels[record.id] = record
            self.plans.pop(record.id, None)

    def _plan(self, channel_id: int) -> tuple:
        plan = self.plans.get(channel_id)
        if plan is None:
            channel = self.channels[channel_id]
            schema = self.schemas.get(channel.schema_id)
            plan = ("skip",)
            if channel.topic in self.wanted and channel.topic in self.encoded and self.fields.get(channel.topic) == ():
                plan = ("bytes",)  # only the encoded payloads: nothing decoded
            elif channel.topic in self.wanted:
                layout = wire_layout(schema, self.fields.get(channel.topic))
                flat = flat_plan(layout) if layout is not None else None
                fix_numbers = location_fix_numbers(schema) if channel.topic in self.fields else None
                if fix_numbers is not None and set(self.fields[channel.topic]) <= set(LOCATION_FIX_COLUMNS):
                    plan = ("location_fix", fix_numbers, list(self.fields[channel.topic]))
                elif flat is not None:
                    plan = ("flat", flat)
                else:
                    decode = self.decoder_factory.decoder_for(channel.message_encoding, schema)
                    plan = ("value", decode) if decode is not None else ("skip",)
            self.plans[channel_id] = plan
        return plan

    @staticmethod
    def unpack(body: bytes) -> tuple:
        """A chunk's records, decompressed, CRC-checked and walked (no pass state: chunks
        can be unpacked in parallel). Raises ``Truncated`` for a bad chunk."""
        from bench.log import kernels as k

        data = np.frombuffer(chunk_data(chunk_record(body)), np.uint8)
        walk = k.walk_records(data)
        if walk[0] != k.WALK_OK:
            raise Truncated(k.WALK_ERRORS[walk[0]])  # as the per-record walk: the chunk is not used
        return data, walk

    @staticmethod
    def unpack_group(bodies: list) -> tuple:
        """Several consecutive chunks unpacked into one records area (records never span
        chunks, so they can be walked as one): (data, walk, chunks unpacked, the
        exception that stopped at the next one or None). A real-time log ends a chunk
        every flush (~0.5 s): per-chunk overhead would dominate, so chunks go in groups,
        decompressed one by one and walked as one (one kernel call a group)."""
        from bench.log import kernels as k

        datas, error = [], None
        for body in bodies:
            try:
                datas.append(chunk_data(chunk_record(body)))
            except Exception as exc:
                error = exc
                break
        if not datas:
            return None, None, 0, error
        data = np.frombuffer(datas[0] if len(datas) == 1 else b"".join(datas), np.uint8)
        walk = k.walk_records(data)
        # Every chunk must end on a record end, or a record cut at a chunk's end would
        # have been read on into the next chunk: then walk chunk by chunk to say which.
        if walk[0] == k.WALK_OK and np.isin(np.cumsum([len(d) for d in datas]), walk[3]).all():
            return data, walk, len(datas), error
        return _ChunkDecoder._unpack_each(bodies)

    @staticmethod
    def _unpack_each(bodies: list) -> tuple:
        """``unpack_group`` one chunk at a time (stops at the first bad one)."""
        datas, walks, error = [], [], None
        for body in bodies:
            try:
                data, walk = _ChunkDecoder.unpack(body)
            except Exception as exc:
                error = exc
                break
            datas.append(data)
            walks.append(walk)
        if len(datas) <= 1:
            return (datas[0], walks[0], 1, error) if datas else (None, None, 0, error)
        base = np.cumsum([0] + [len(d) for d in datas[:-1]])
        walk = (0, *(np.concatenate([w[k] + (b if k in (2, 3) else 0) for w, b in zip(walks, base)])
                     for k in range(1, 8)))
        return np.concatenate(datas), walk, len(datas), error

    def chunk(self, unpacked: Future) -> tuple[_ChunkResult, int, Exception | None]:
        """The messages of unpacked chunks (in file order: this one holds the pass's state)."""
        data, walk, good, error = unpacked.result()
        return (self._records(data, walk) if good else _NO_MESSAGES), good, error

    def top_level(self, record) -> _ChunkResult:
        """A record outside any chunk (schemas, channels; messages of an unchunked file)."""
        self.records_seen += 1
        if isinstance(record, mcap_records.Message):
            if record.channel_id not in self.channels:
                return _NO_MESSAGES
            data = np.frombuffer(bytes(record.data), np.uint8)
            topic = self.channels[record.channel_id].topic
            batch = self._decode(record.channel_id, data, np.zeros(1, np.int64), np.array([len(data)], np.int64),
                                 np.array([record.log_time], np.int64), np.array([record.publish_time], np.int64),
                                 np.array([self.records_seen - 1], np.int64))
            malformed = 1 if batch is not None and len(batch) == 0 else 0
            return _ChunkResult(1, {topic: 1}, record.log_time, record.log_time, malformed,
                                [batch] if batch is not None and len(batch) else [])
        self._register(record)
        return _NO_MESSAGES

    def _records(self, data: np.ndarray, walk: tuple) -> _ChunkResult:
        from bench.log import kernels as k

        _, opcode, start, end, channel_id, _, log_time, publish_time = walk
        order = self.records_seen + np.arange(len(opcode), dtype=np.int64)
        self.records_seen += len(opcode)
        is_message = opcode == k.OPCODE_MESSAGE
        # A message counts only after its channel (as the per-record walk): where a
        # chunk defines a channel, its messages before that record are dropped.
        known = set(self.channels)
        defined_at: dict[int, int] = {}
        for index in np.flatnonzero((opcode == k.OPCODE_SCHEMA) | (opcode == k.OPCODE_CHANNEL)).tolist():
            record = record_from(int(opcode[index]), bytes(data[start[index]:end[index]]))
            self._register(record)
            if isinstance(record, mcap_records.Channel) and record.id not in known:
                defined_at.setdefault(record.id, index)
        message_index = np.flatnonzero(is_message)
        ids = channel_id[message_index]
        valid = np.ones(len(message_index), bool)
        present = np.unique(ids).tolist()
        for cid in present:
            if cid in known:
                continue
            if cid not in defined_at:
                valid &= ids != cid
            else:
                valid &= ~((ids == cid) & (message_index < defined_at[cid]))
        if not valid.all():
            message_index, ids = message_index[valid], ids[valid]
            present = np.unique(ids).tolist()
        if len(message_index) == 0:
            return _NO_MESSAGES
        times = log_time[message_index]
        by_topic: Counter[str] = Counter()
        batches, malformed = [], 0
        for cid in present:
            of_channel = message_index[ids == cid] if len(present) > 1 else message_index
            by_topic[self.channels[cid].topic] += len(of_channel)
            batch = self._decode(cid, data, start[of_channel], end[of_channel], log_time[of_channel],
                                 publish_time[of_channel], order[of_channel])
            if batch is not None:
                malformed += len(of_channel) - len(batch)
                if len(batch):
                    batches.append(batch)
        return _ChunkResult(len(message_index), dict(by_topic), int(times.min()), int(times.max()), malformed,
                            batches)

    def _decode(self, cid, data, starts, ends, log_time, publish_time, order) -> LogBatch | None:
        """The wanted messages of one channel; None when the topic is not wanted.
        Messages that do not decode are left out (the caller counts them)."""
        batch = self._decode_plan(cid, data, starts, ends, log_time, publish_time, order)
        if batch is not None and self.channels[cid].topic in self.encoded:
            # the payloads as they are in the file (copied verbatim by `bench replay`), of the kept messages
            kept = range(len(starts)) if len(batch) == len(starts) else np.flatnonzero(np.isin(order, batch.order))
            s, e = starts.tolist(), ends.tolist()
            batch = replace(batch, messages=[data[s[k]:e[k]].tobytes() for k in kept])
        return batch

    def _decode_plan(self, cid, data, starts, ends, log_time, publish_time, order) -> LogBatch | None:
        plan = self._plan(cid)
        topic = self.channels[cid].topic
        if plan[0] == "skip":
            return None
        if plan[0] == "bytes":
            return LogBatch(topic, log_time, publish_time, order)
        if plan[0] == "location_fix":
            return decode_location_fixes(topic, plan[1], plan[2], data, starts, ends, log_time, publish_time, order)
        if plan[0] == "value":
            decode, messages, keep = plan[1], [], []
            for k, (s, e) in enumerate(zip(starts.tolist(), ends.tolist())):
                try:
                    messages.append(decode(data[s:e].tobytes()))
                    keep.append(k)
                except Exception:  # protobuf's DecodeError and friends: counted, skipped
                    continue
            if len(keep) < len(starts):
                log_time, publish_time, order = log_time[keep], publish_time[keep], order[keep]
            return LogBatch(topic, log_time, publish_time, order, messages=messages)
        return decode_flat_batch(topic, plan[1], data, starts, ends, log_time, publish_time, order)

class _ChunkPipeline:
    """``read_chunks``' machinery. Chunks are taken in groups of ~1 MB compressed, unpacked and
    CRC-checked on two threads (zstd and crc32 release the GIL), walked and decoded on a third, and
    handed out in file order, at most ``readahead`` groups behind the reading. Each pending entry
    is (items, future | None); items are the (offset, end, is_chunk) of the top-level records it
    covers, so a failure can be placed at the byte where readable data ends."""

    def __init__(self, decoder: "_ChunkDecoder", report: RecoveryReport, by_index: bool, readahead: int):
        self.decoder, self.report, self.by_index, self.readahead = decoder, report, by_index, readahead
        self.by_topic: Counter[str] = Counter()
        self.unpack_pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mcap-unpack")
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-decode")
        self.pending: deque = deque()
        self._new_group()

    def _new_group(self) -> None:
        self.group: list = []  # records not submitted yet
        self.group_bodies: list[bytes] = []
        self.group_bytes = 0

    def add_chunk(self, offset: int, end: int, body: bytes) -> None:
        self.group.append((offset, end, True))
        self.group_bodies.append(body)
        self.group_bytes += len(body)
        if self.group_bytes >= GROUP_BYTES:
            self.submit_group()

    def add_other(self, offset: int, end: int) -> None:
        self.group.append((offset, end, False))

    def add_top_level(self, offset: int, end: int, record) -> None:
        self.submit_group()  # after the chunks before it, in order
        self.pending.append(([(offset, end, False)], self.pool.submit(self.decoder.top_level, record)))

    def submit_group(self) -> None:
        if self.group:
            future = (self.pool.submit(self.decoder.chunk, self.unpack_pool.submit(self.decoder.unpack_group,
                                                                                   self.group_bodies))
                      if self.group_bodies else None)
            self.pending.append((self.group, future))
        self._new_group()

    def drain(self, limit: int | None = None):
        """Yield the decoded batches beyond ``limit`` pending entries (default: the readahead);
        returns True when reading stopped at a bad record."""
        limit = self.readahead if limit is None else limit
        while len(self.pending) > limit:
            result = self._resolve(self.pending.popleft())
            if result.batches:
                yield result.batches
            if isinstance(result, Stop):
                return True
        return False

    def finish(self):
        """Submit what is left and yield everything; True when reading stopped at a bad record."""
        self.submit_group()
        return (yield from self.drain(0))

    def _resolve(self, entry) -> "_ChunkResult | Stop":
        items, future = entry
        result, good, error = _NO_MESSAGES, None, None
        if future is not None:
            try:
                result = future.result()
                if not isinstance(result, _ChunkResult):  # a group of chunks: how many unpacked, why not more
                    result, good, error = result
            except Exception as exc:
                error, good = exc, 0
        report = self.report
        if error is not None:
            chunks_seen, stop_at = 0, len(items)
            for k, (_, _, is_chunk) in enumerate(items):
                if is_chunk:
                    if chunks_seen == good:
                        stop_at = k
                        break
                    chunks_seen += 1
            offset = items[stop_at][0] if stop_at < len(items) else items[-1][1]
            report.stop_reason = (f"{error} at byte {offset}" if isinstance(error, Truncated) else
                                  f"corrupt record at byte {offset} ({type(error).__name__})")
            items = items[:stop_at]
            if self.by_index:
                # Read by the index: what precedes the bad chunk in the file is whole (the
                # summary vouches for it), as a scan would have found it.
                report.readable_bytes, items = offset, []
        if items:
            report.readable_bytes = items[-1][1]
        if result.messages:
            report.messages += result.messages
            report.malformed_messages += result.malformed
            self.by_topic.update(result.by_topic)
            if report.first_log_time_ns is None or result.first_log_time_ns < report.first_log_time_ns:
                report.first_log_time_ns = result.first_log_time_ns
            if report.last_log_time_ns is None or result.last_log_time_ns > report.last_log_time_ns:
                report.last_log_time_ns = result.last_log_time_ns
        return result if error is None else Stop(result.batches)

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.unpack_pool.shutdown(wait=True, cancel_futures=True)
        self.pool.shutdown(wait=True)
        self.report.messages_by_topic = dict(self.by_topic)


class RunLogReader:
    """Streaming reader of a run log, tolerant of a truncated (crashed) file.

    Every pass walks the records from the start, one at a time (at most one chunk
    in memory) and stops at the first incomplete or corrupt record; only
    ``read_chunks`` on a complete file goes by the chunk index instead. After a pass,
    ``report`` says how much was read. A file that is not MCAP is refused in the
    constructor with ``NotMcapError`` (one line).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        with open(self.path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
        # A prefix of the magic (including an empty file) is a log cut before its first record.
        is_log_cut_in_magic = len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head)
        if head != MCAP_MAGIC and not is_log_cut_in_magic:
            raise NotMcapError(f"{self.path}: not an MCAP file (it does not start with the MCAP magic bytes)")
        self.report: RecoveryReport | None = None

    # ----------------------------------------------------------------- record walk
    def _records(self, report: RecoveryReport, open_chunks: bool) -> Iterator[Any]:
        """Top-level records (chunks opened into their records when ``open_chunks``).

        Chunks are decompressed and CRC-checked on a worker thread, a couple ahead of
        the consumer (zstd and crc32 release the GIL): on a 72 h log that work then
        overlaps the decoding instead of adding to it. Records are still handed out,
        and ``report`` advanced, strictly in file order; the first bad record ends it."""
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mcap-chunk") if open_chunks else None
        pending: deque = deque()  # (offset, end, future | record | None), in file order

        def resolve(item) -> list | None:
            offset, end, value = item
            if isinstance(value, Future):
                try:
                    value = value.result()
                except Truncated as exc:
                    report.stop_reason = f"{exc} at byte {offset}"
                    return None
                except Exception as exc:  # a corrupt chunk: mcap/zstd raise struct/zstd errors
                    report.stop_reason = f"corrupt record at byte {offset} ({type(exc).__name__})"
                    return None
            else:
                value = [] if value is None else [value]
            report.readable_bytes = end
            return value

        try:
            with open(self.path, "rb", buffering=1024 * 1024) as f:
                for kind, offset, end, value in self._top_level(f, report, open_chunks):
                    if kind == "stop":
                        while pending:
                            records = resolve(pending.popleft())
                            if records is None:
                                return
                            yield from records
                        report.stop_reason, complete = value
                        if complete:
                            report.readable_bytes, report.complete = report.file_bytes, True
                        return
                    pending.append((offset, end, pool.submit(open_chunk, value) if kind == "chunk" else value))
                    while len(pending) > 2:
                        records = resolve(pending.popleft())
                        if records is None:
                            return
                        yield from records
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)

    def _top_level(self, f, report: RecoveryReport, open_chunks: bool) -> Iterator[tuple]:
        """(kind, offset, end, value) per top-level record: kind "chunk" (value: its body),
        "record" (value: the parsed record or None) and last "stop" (value: (reason, complete))."""
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            yield "stop", 0, 0, ("cut inside the magic", False)
            return
        report.readable_bytes = offset = len(MCAP_MAGIC)
        while True:
            head = f.read(9)
            if len(head) < 9:
                yield "stop", offset, offset, (
                    "no footer (cut between records)" if not head else "record header cut", False)
                return
            opcode, length = struct.unpack("<BQ", head)
            end = offset + 9 + length
            if end > report.file_bytes:
                yield "stop", offset, offset, (f"record at byte {offset} cut", False)
                return
            if (opcode == Opcode.CHUNK and not open_chunks) or opcode not in PARSED_OPCODES:
                # Skip the body unread: metadata/attachment scans stay cheap, and the message
                # indexes after each chunk (7 records a chunk) are not needed to stream.
                f.seek(length, io.SEEK_CUR)
                yield "record", offset, end, None
            elif opcode == Opcode.CHUNK:
                yield "chunk", offset, end, f.read(length)
            else:
                body = f.read(length)
                try:
                    if opcode == Opcode.FOOTER:
                        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                            raise Truncated("closing magic missing")
                        yield "stop", offset, end, ("", True)
                        return
                    record = record_from(opcode, body)
                except Truncated as exc:
                    yield "stop", offset, offset, (f"{exc} at byte {offset}", False)
                    return
                except Exception as exc:  # a corrupt record: mcap raises struct/Unicode errors
                    yield "stop", offset, offset, (f"corrupt record at byte {offset} ({type(exc).__name__})", False)
                    return
                yield "record", offset, end, record
            offset = end

    def _new_report(self) -> RecoveryReport:
        return RecoveryReport(path=str(self.path), file_bytes=self.path.stat().st_size)

    def _raw_messages(self, topics: Iterable[str] | None, topic_prefixes: Iterable[str] = ()):
        wanted = set(topics) if topics is not None else None
        prefixes = tuple(topic_prefixes)
        report = self._new_report()
        schemas: dict[int, mcap_records.Schema] = {}
        channels: dict[int, mcap_records.Channel] = {}
        by_topic: Counter[str] = Counter()
        try:
            for record in self._records(report, open_chunks=True):
                if isinstance(record, (RawMessage, mcap_records.Message)):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        continue  # a message before its channel: not from a valid writer
                    report.messages += 1
                    by_topic[channel.topic] += 1
                    if report.first_log_time_ns is None or record.log_time < report.first_log_time_ns:
                        report.first_log_time_ns = record.log_time
                    if report.last_log_time_ns is None or record.log_time > report.last_log_time_ns:
                        report.last_log_time_ns = record.log_time
                    if (wanted is None and not prefixes) or channel.topic in (wanted or ()) \
                            or (prefixes and channel.topic.startswith(prefixes)):
                        yield channel, schemas.get(channel.schema_id), record
                elif isinstance(record, mcap_records.Schema):
                    schemas[record.id] = record
                elif isinstance(record, mcap_records.Channel):
                    channels[record.id] = record
        finally:
            report.messages_by_topic = dict(by_topic)
            self.report = report

    # ----------------------------------------------------------------- public passes
    def scan(self) -> RecoveryReport:
        """One pass without decoding: how much of the file is readable."""
        for _ in self._raw_messages(topics=()):
            pass
        return self.report

    def summary_topics(self) -> dict[str, str]:
        """``topics()`` from the summary section of a complete file (its channel records: no chunk is
        read); a file without a usable summary (a crashed run) falls back to ``topics()``."""
        indexed = self._indexed_chunks(set())
        if indexed is None:
            return self.topics()
        schemas = {r.id: r.name for r in indexed.records if isinstance(r, mcap_records.Schema)}
        return {r.topic: schemas.get(r.schema_id, "") for r in indexed.records if isinstance(r, mcap_records.Channel)}

    def topics(self) -> dict[str, str]:
        """Topic -> schema name, from the readable part."""
        out: dict[str, str] = {}
        schemas: dict[int, str] = {}
        report = self._new_report()
        for record in self._records(report, open_chunks=True):
            if isinstance(record, mcap_records.Schema):
                schemas[record.id] = record.name
            elif isinstance(record, mcap_records.Channel):
                out[record.topic] = schemas.get(record.schema_id, "")
        self.report = report
        return out

    def messages(self, topics: Iterable[str] | None = None, *,
                 topic_prefixes: Iterable[str] = ()) -> Iterator[LogMessage]:
        """Decoded protobuf messages in file order (all topics when none are named).
        Decoding uses the schemas stored in the file."""
        decoder_factory = DecoderFactory()
        decoders: dict[int, Callable[[bytes], Any]] = {}
        for channel, schema, record in self._raw_messages(topics, topic_prefixes):
            decode = decoders.get(channel.id)
            if decode is None:
                decode = decoder_factory.decoder_for(channel.message_encoding, schema)
                if decode is None:
                    continue  # not protobuf: nothing of ours
                decoders[channel.id] = decode
            yield LogMessage(channel.topic, schema.name if schema else "", record.log_time,
                             record.publish_time, record.sequence, decode(bytes(record.data)))

    def values(self, topics: Iterable[str] | None = None, *,
               topic_prefixes: Iterable[str] = ()) -> Iterator[LogValue]:
        """Messages converted to the bench's types (unknown schemas yield the protobuf object)."""
        for item in self.messages(topics, topic_prefixes=topic_prefixes):
            convert = CONVERTERS.get(item.schema_name)
            value = convert(item.message) if convert else item.message
            yield LogValue(item.topic, item.log_time_ns, item.publish_time_ns, value)

    def columns(self, topics: Iterable[str]) -> Iterator[LogColumns]:
        """Messages of the named topics decoded straight from the wire format into numpy
        arrays (one per repeated field; zero-copy for float fields): the fast path for
        batches and IMU blocks. Messages of a topic whose schema is not ours are skipped."""
        layouts: dict[int, dict | None] = {}
        for channel, schema, record in self._raw_messages(topics):
            layout = layouts.get(channel.id, False)
            if layout is False:
                layout = layouts[channel.id] = wire_layout(schema)
            if layout is None:
                continue
            yield LogColumns(channel.topic, record.log_time, decode_columns(record.data, layout))

    def read(self, topics: Iterable[str], fields: Mapping[str, Iterable[str]] | None = None, *,
             convert: bool = True) -> Iterator[LogColumns | LogValue]:
        """One pass over several topics: flat messages (IMU blocks, batches) as
        ``LogColumns``, the rest (GPS fixes, events, ...) as ``LogValue``.
        ``fields``: topic -> the field names wanted (others are skipped undecoded).
        ``convert=False``: LogValue holds the protobuf message, not the bench type
        (several times cheaper for 1 Hz GPS fixes over 72 h)."""
        decoder_factory = DecoderFactory()
        kinds: dict[int, tuple] = {}
        for channel, schema, record in self._raw_messages(topics):
            kind = kinds.get(channel.id)
            if kind is None:
                layout = wire_layout(schema, (fields or {}).get(channel.topic))
                if layout is not None:
                    kind = kinds[channel.id] = ("columns", layout)
                else:
                    decode = decoder_factory.decoder_for(channel.message_encoding, schema)
                    converter = CONVERTERS.get(schema.name if schema else "") if convert else None
                    kind = kinds[channel.id] = ("value", decode, converter)
            if kind[0] == "columns":
                yield LogColumns(channel.topic, record.log_time, decode_columns(record.data, kind[1]))
            elif kind[1] is not None:
                message = kind[1](bytes(record.data))
                yield LogValue(channel.topic, record.log_time, record.publish_time,
                               kind[2](message) if kind[2] else message)

    def _indexed_chunks(self, topics: set[str]) -> "IndexedChunks | None":
        """The chunks holding any of ``topics``, from the summary of a complete file (its
        chunk index lists the channels of each chunk), or None when that cannot be
        trusted: no footer or summary (a crashed run), a summary CRC mismatch, no message
        indexes (a chunk's channels unknown), anything malformed. None means: scan every
        chunk, which is always correct."""
        from bench.log import kernels as k

        size = self.path.stat().st_size
        footer_bytes = 9 + 20  # opcode, length, summary start, summary offset start, CRC
        footer_offset = size - len(MCAP_MAGIC) - footer_bytes
        if footer_offset < len(MCAP_MAGIC):
            return None
        try:
            with open(self.path, "rb") as f:
                f.seek(footer_offset)
                tail = f.read(footer_bytes + len(MCAP_MAGIC))
                if tail[-len(MCAP_MAGIC):] != MCAP_MAGIC or struct.unpack_from("<BQ", tail) != (Opcode.FOOTER, 20):
                    return None
                summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", tail, 9)
                if not len(MCAP_MAGIC) < summary_start <= footer_offset:
                    return None
                f.seek(summary_start)
                blob = f.read(footer_offset + 9 + 16 - summary_start)  # the CRC covers up to the footer's CRC
                if summary_crc and zlib.crc32(blob) != summary_crc:
                    return None
                summary_end = summary_offset_start if summary_start <= summary_offset_start <= footer_offset \
                    else footer_offset
                data = np.frombuffer(blob, np.uint8)[:summary_end - summary_start]
                walk = k.walk_records(data)
                if walk[0] != k.WALK_OK:
                    return None
                _, opcode, start, end = walk[:4]
                records, statistics = [], None
                for index in np.flatnonzero((opcode == Opcode.SCHEMA) | (opcode == Opcode.CHANNEL)
                                            | (opcode == Opcode.STATISTICS)).tolist():
                    body = blob[start[index]:end[index]]
                    if opcode[index] == Opcode.STATISTICS:
                        statistics = mcap_records.Statistics.read(ReadDataStream(io.BytesIO(body)))
                    else:
                        records.append(record_from(int(opcode[index]), body))
                is_index = opcode == Opcode.CHUNK_INDEX
                if not is_index.any():
                    return None
                wanted = np.zeros(1 << 16, np.bool_)
                for record in records:
                    if isinstance(record, mcap_records.Channel) and record.topic in topics:
                        wanted[record.id] = True
                status, offsets, lengths, channels, has_wanted = k.chunk_indexes(
                    data, start[is_index], end[is_index], wanted)
                if status != k.INDEX_OK or (channels == 0).any() or \
                        ((offsets < len(MCAP_MAGIC)) | (offsets + lengths > summary_start)).any():
                    return None
        except Exception:  # a malformed summary: the full scan will say what is wrong
            return None
        order = np.argsort(offsets[has_wanted], kind="stable")  # file order, as a scan reads them
        return IndexedChunks(records, offsets[has_wanted][order].tolist(), lengths[has_wanted][order].tolist(),
                              statistics, int((~has_wanted).sum()))

    def read_chunks(self, topics: Iterable[str], fields: Mapping[str, Iterable[str]] | None = None, *,
                    readahead: int = 4, use_index: bool = True,
                    encoded: Iterable[str] = ()) -> Iterator[list[LogBatch]]:
        """One pass over several topics, a chunk at a time: per chunk, a ``LogBatch`` per
        wanted topic in it (flat messages as concatenated numpy columns, the rest as
        protobuf messages). The fast path of ``bench view`` and ``bench report``: chunks
        are decompressed and CRC-checked on two threads (zstd and crc32 release the GIL),
        then walked and decoded in whole-chunk kernels on a third, in file order,
        ``readahead`` groups ahead of the consumer. Small chunks (a real-time log ends
        one per flush) are taken together, ~1 MB compressed a group, so a "chunk" here
        may be several of the file's. ``fields`` as in ``read``; for
        foxglove.LocationFix (GPS) fields among ``LOCATION_FIX_COLUMNS`` give those as
        columns, one value per fix, instead of protobuf messages.
        Same recovery as every pass: stops at the first incomplete or corrupt record;
        messages that do not decode are counted (``report.malformed_messages``) and skipped.
        A complete file is read by its chunk index: only the chunks that hold a wanted
        channel are read (the writer keeps the review topics in chunks of their own, so
        ``bench report`` skips the IMU and raw-frame chunks; ``report.chunks_skipped``);
        the report's message counts then come from the file's statistics. A file without
        a usable summary (a crashed run), or ``use_index=False``, is scanned chunk by chunk.
        ``encoded``: topics (among ``topics``) whose batches also hold, in ``messages``, each message's
        payload as it is in the file (bytes; decoded columns as usual), to copy it verbatim into another
        log; ``channel(topic)`` then gives its channel and schema. An encoded topic whose ``fields`` are
        ``()`` is not decoded at all (only the payloads)."""
        report = self._new_report()
        decoder = self._pass = _ChunkDecoder(topics, fields, encoded)
        self._passes = [*getattr(self, "_passes", []), decoder]  # passes under way (channel() looks in each)
        indexed = self._indexed_chunks(decoder.wanted) if use_index else None
        pipeline = _ChunkPipeline(decoder, report, by_index=indexed is not None, readahead=readahead)
        try:
            if indexed is not None:
                yield from self._read_by_index(pipeline, indexed)
            else:
                yield from self._read_by_scan(pipeline)
        finally:
            pipeline.close()
            self.report = report
            self._passes = [d for d in self._passes if d is not decoder]

    def channel(self, topic: str) -> tuple | None:
        """(mcap Channel, Schema or None) of ``topic`` as a ``read_chunks`` pass under way (or the last)
        has seen it (the first channel of that topic); None before one has."""
        for decoder in [*reversed(getattr(self, "_passes", [])), getattr(self, "_pass", None)]:
            for channel in list(decoder.channels.values()) if decoder is not None else ():
                if channel.topic == topic:
                    return channel, decoder.schemas.get(channel.schema_id)
        return None

    def _read_by_index(self, pipeline: "_ChunkPipeline", indexed: IndexedChunks) -> Iterator[list[LogBatch]]:
        """The chunks the index names, in file order; the report's counts from the file's statistics."""
        report = pipeline.report
        for record in indexed.records:  # the summary's schemas and channels
            pipeline.decoder._register(record)
        for offset, length, span, span_start in spans(self.path, indexed.offsets, indexed.lengths):
            at = offset - span_start
            if len(span) < at + length or struct.unpack_from("<BQ", span, at) != (Opcode.CHUNK, length - 9):
                if not (yield from pipeline.finish()):
                    report.stop_reason = f"the chunk index points at no chunk at byte {offset}"
                return
            pipeline.add_chunk(offset, offset + length, span[at + 9:at + length])
            if (yield from pipeline.drain()):
                return
        if (yield from pipeline.finish()):
            return
        report.readable_bytes, report.complete = report.file_bytes, True
        report.chunks_skipped = indexed.skipped
        stats = indexed.statistics
        if stats is not None and stats.message_count:  # the whole file's, not just the chunks read
            topic_of = {r.id: r.topic for r in indexed.records if isinstance(r, mcap_records.Channel)}
            pipeline.by_topic.clear()
            for channel_id, count in stats.channel_message_counts.items():
                pipeline.by_topic[topic_of.get(channel_id, str(channel_id))] += count
            report.messages = stats.message_count
            report.first_log_time_ns = stats.message_start_time
            report.last_log_time_ns = stats.message_end_time

    def _read_by_scan(self, pipeline: "_ChunkPipeline") -> Iterator[list[LogBatch]]:
        """Every top-level record from the start, to the first incomplete or corrupt one."""
        report = pipeline.report
        with open(self.path, "rb", buffering=1024 * 1024) as f:
            for kind, offset, end, value in self._top_level(f, report, open_chunks=True):
                if kind == "stop":
                    if (yield from pipeline.finish()):
                        return
                    report.stop_reason, complete = value
                    if complete:
                        report.readable_bytes, report.complete = report.file_bytes, True
                    return
                if kind == "chunk":
                    pipeline.add_chunk(offset, end, value)
                elif isinstance(value, (mcap_records.Schema, mcap_records.Channel, mcap_records.Message)):
                    pipeline.add_top_level(offset, end, value)
                else:
                    pipeline.add_other(offset, end)
                if (yield from pipeline.drain()):
                    return

    def imu_blocks(self) -> Iterator[ImuBlock]:
        return (v.value for v in self.values([TOPIC_IMU_BLOCK]))

    def table_statuses(self) -> Iterator[TableStatus]:
        """One TableStatus per row of the batches."""
        return (row for v in self.values([TOPIC_TABLE_STATUS]) for row in v.value)

    def table_states(self) -> Iterator[TableStateRecord]:
        return (v.value for v in self.values([TOPIC_TABLE_STATE]))

    def gps_fixes(self) -> Iterator[GpsFix]:
        return (v.value for v in self.values([TOPIC_GPS_FIX]))

    def nav_solutions(self) -> Iterator[NavSolution]:
        """One NavSolution per row of the batches."""
        return (row for v in self.values([TOPIC_NAV_SOLUTION]) for row in v.value)

    def events(self) -> Iterator[LogEvent]:
        return (v.value for v in self.values([TOPIC_EVENTS]))

    def can_frames(self) -> Iterator[CanFrameRecord]:
        """One record per frame of the batches."""
        return (row for v in self.values([TOPIC_RAW_CAN]) for row in v.value)

    def serial_chunks(self, port: str | None = None) -> Iterator[SerialChunkRecord]:
        if port is None:
            return (v.value for v in self.values(topic_prefixes=[TOPIC_RAW_SERIAL_PREFIX]))
        return (v.value for v in self.values([TOPIC_RAW_SERIAL_PREFIX + port]))

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (chunks are skipped, not decompressed)."""
        report = self._new_report()
        out = {r.name: dict(r.metadata) for r in self._records(report, open_chunks=False)
               if isinstance(r, mcap_records.Metadata)}
        return out

    def attachments(self) -> list[LogAttachment]:
        report = self._new_report()
        return [LogAttachment(r.name, r.media_type, bytes(r.data), r.log_time, r.create_time)
                for r in self._records(report, open_chunks=False) if isinstance(r, mcap_records.Attachment)]
