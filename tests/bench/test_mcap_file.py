"""bench/log/mcap_file.py: our MCAP writer writes the bytes mcap-python 1.6.0's Writer writes.

The reference is mcap-python's ``mcap.writer.Writer`` itself, fed the same calls with the same
options: the calls RunLogWriter makes on a leg with every channel (recorded from our writer), and
a random mix of calls for the options RunLogWriter does not use. Byte identity covers every field,
CRC, offset and index of the spec's records; mcap-python's reader with ``validate_crcs=True`` then
checks our file against the spec's invariants on its own.
"""
from __future__ import annotations

import io
import random

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from bench.log import RunLogReader, RunLogWriter
from bench.log import writer as log_writer
from bench.log.mcap_file import McapFileWriter
from bench.log.schema import REVIEW_TOPICS
from drivers.interfaces import IMU_SAMPLE_DTYPE, GpsFix, ImuBlock, TableFault, TableMode, TableStatus
from nav.solution import NavSolution

IMU_RATE_HZ = 200


class _Recording(McapFileWriter):
    """McapFileWriter that notes each call as the mcap-python Writer call it stands for."""

    def __init__(self, stream, **options):
        super().__init__(stream, **options)
        self.options = options
        self.calls: list[tuple[str, tuple]] = []
        _Recording.last = self

    def start(self, profile="", library=""):
        self.calls.append(("start", (profile, library)))
        super().start(profile, library)

    def register_schema(self, name, encoding, data):
        self.calls.append(("register_schema", (name, encoding, bytes(data))))
        return super().register_schema(name, encoding, data)

    def register_channel(self, topic, message_encoding, schema_id, metadata=None):
        self.calls.append(("register_channel", (topic, message_encoding, schema_id, dict(metadata or {}))))
        return super().register_channel(topic, message_encoding, schema_id, metadata)

    def add_message(self, channel_id, log_time, data, publish_time, sequence=0):
        self.calls.append(("add_message", (channel_id, log_time, bytes(data), publish_time, sequence)))
        super().add_message(channel_id, log_time, data, publish_time, sequence)

    def add_messages(self, records, channel_ids, sequences):
        records = list(records)
        next_sequence = {}
        for key, log_time, publish_time, data in records:
            sequence = next_sequence.get(key, sequences[key])
            next_sequence[key] = sequence + 1
            self.calls.append(("add_message", (channel_ids[key], log_time, bytes(data), publish_time, sequence)))
        super().add_messages(records, channel_ids, sequences)

    def add_attachment(self, create_time, log_time, name, media_type, data):
        self.calls.append(("add_attachment", (create_time, log_time, name, media_type, bytes(data))))
        super().add_attachment(create_time, log_time, name, media_type, data)

    def add_metadata(self, name, data):
        self.calls.append(("add_metadata", (name, dict(data))))
        super().add_metadata(name, data)

    def flush(self):
        self.calls.append(("flush", ()))
        super().flush()

    def finish(self):
        self.calls.append(("finish", ()))
        super().finish()


def _mcap_python_options(options: dict) -> dict:
    """Our writer's options as mcap-python Writer's."""
    flags = {"message_indexes": IndexType.MESSAGE, "chunk_indexes": IndexType.CHUNK,
             "attachment_indexes": IndexType.ATTACHMENT, "metadata_indexes": IndexType.METADATA}
    index_types = IndexType.ALL
    for name, flag in flags.items():
        if not options.get(name, True):
            index_types &= ~flag
    out = {k: v for k, v in options.items() if k not in flags and k not in ("compression", "compression_level")}
    out["compression"] = CompressionType.ZSTD if options.get("compression", "zstd") == "zstd" else CompressionType.NONE
    out["index_types"] = index_types
    return out


def _reference_file(calls, options: dict) -> bytes:
    stream = io.BytesIO()
    writer = Writer(stream, **_mcap_python_options(options))
    for name, args in calls:
        getattr(writer, name)(*args)
    return stream.getvalue()


def _block(first: int, n: int, rng) -> ImuBlock:
    samples = np.zeros(n, dtype=IMU_SAMPLE_DTYPE)
    samples["device_time_s"] = (first + np.arange(n)) / IMU_RATE_HZ
    samples["dtheta_rad"] = rng.normal(0, 1e-6, (n, 3))
    samples["dv_mps"] = rng.normal(0, 1e-3, (n, 3))
    samples["sequence"] = (first + np.arange(n)) % 256
    samples["temperature_c"] = 25.0
    return ImuBlock(samples)


def _leg(path, seconds: int, **writer_options) -> None:
    """What a leg writes each second (IMU, table status, CAN, raw serial, nav, GPS, events, a table
    state change), the self-description first, a flush a second as the flusher would."""
    rng = np.random.default_rng(3)
    campaign = path.with_suffix(".toml")
    campaign.write_text('[leg]\nrate_dps = 7.0\nduration = "20s"\n')
    with RunLogWriter(path, campaign_file=campaign, imu_spec={"gyro": {"bias_dph": 0.01}},
                      metadata={"leg": "2"}, wall_clock_ns=iter(range(10**18, 10**19, 997)).__next__,
                      **writer_options) as log:
        for second in range(seconds):
            log.write_imu_block(_block(second * IMU_RATE_HZ, IMU_RATE_HZ, rng))
            log.write_table_status([TableStatus(second + j / 100, 0.07 * j, 0.122, TableMode.RATE, False,
                                                TableFault.NONE, second) for j in range(100)])
            log.write_can_frame_columns(time_s=[second + j / 50 for j in range(50)], id=[0x181] * 50,
                                        data=[bytes([j] * 8) for j in range(50)], bus="can0")
            log.write_serial_chunk("imu", rng.bytes(600), second + 0.5)
            log.write_nav_solutions([NavSolution(second + j / 10, 0.7876, 2.2096, 30.0, (0.0, 0.01, 0.0),
                                                 0.0, 0.0, 0.5) for j in range(10)])
            log.write_gps_fixes(GpsFix(second + 0.5, 0.7876, 2.2096, 30.0))
            log.write_event(second + 0.25, f"second {second}")
            if second == seconds // 2:
                log.write_table_state(second + 0.3, TableMode.POSITION, True, TableFault.NONE, reason="command")
                log.add_attachment("notes.txt", "mid-leg note", log_time_s=second)
            if second % 3 != 2:  # some seconds go unflushed: their chunks end by size or later
                log.flush()
        log.add_metadata("rsins.summary", {"seconds": str(seconds)})


@pytest.fixture
def recording(monkeypatch):
    monkeypatch.setattr(log_writer, "McapFileWriter", _Recording)
    monkeypatch.setattr(log_writer, "ZSTD_LEVEL", 3)  # mcap-python's level: the files compare byte for byte


def _chunks(data: bytes) -> list:
    """The file's chunk records (mcap-python's stream reader, CRCs checked)."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    return [r for r in StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True).records
            if isinstance(r, Chunk)]


def test_the_run_log_writes_zstd_level_1_chunks_holding_what_level_3_ones_hold(tmp_path, monkeypatch):
    """RunLogWriter's own level (1): the same records as the byte-identical level-3 file, only the
    chunks' zstd frames differ; it reads back whole (CRCs checked) with mcap-python and RunLogReader."""
    import zstandard
    monkeypatch.setattr(log_writer, "McapFileWriter", _Recording)
    path = tmp_path / "leg.mcap"
    _leg(path, 6)
    recorder = _Recording.last
    assert recorder.options["compression_level"] == 1
    ours, reference = path.read_bytes(), _reference_file(recorder.calls, recorder.options)
    assert ours != reference
    our_chunks, reference_chunks = _chunks(ours), _chunks(reference)
    assert len(our_chunks) == len(reference_chunks) > 3
    decompress = zstandard.ZstdDecompressor().decompress
    level_1 = zstandard.ZstdCompressor(level=1).compress
    for chunk, expected in zip(our_chunks, reference_chunks):
        assert chunk.compression == "zstd"
        raw = decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        assert raw == decompress(expected.data, max_output_size=expected.uncompressed_size)
        assert chunk.data == level_1(raw) != expected.data
        assert (chunk.message_start_time, chunk.message_end_time, chunk.uncompressed_crc) == (
            expected.message_start_time, expected.message_end_time, expected.uncompressed_crc)

    def messages(data):
        return [(c.topic, m.sequence, m.log_time, m.publish_time, m.data)
                for _, c, m in make_reader(io.BytesIO(data), validate_crcs=True).iter_messages(log_time_order=False)]
    assert messages(ours) == messages(reference)
    n_added = sum(name == "add_message" for name, _ in recorder.calls)
    assert _check_with_mcap_python(ours) == n_added
    reader = RunLogReader(path)
    assert sum(1 for _ in reader.values()) == n_added and reader.report.complete


def _check_with_mcap_python(data: bytes) -> int:
    """mcap-python's reader, CRCs checked, over the whole file; returns the messages read."""
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    messages = sum(1 for _ in reader.iter_messages())
    summary = reader.get_summary()
    assert summary.statistics.message_count == messages > 0
    assert sum(summary.statistics.channel_message_counts.values()) == messages
    return messages


@pytest.mark.parametrize("options", [dict(chunk_size_bytes=16 * 1024), dict(message_indexes=False)],
                         ids=["small_chunks", "no_message_indexes"])
def test_a_leg_is_byte_identical_to_mcap_python(tmp_path, recording, options):
    path = tmp_path / "leg.mcap"
    _leg(path, 12, **options)
    recorder = _Recording.last
    ours = path.read_bytes()
    assert ours == _reference_file(recorder.calls, recorder.options)
    n_added = sum(name == "add_message" for name, _ in recorder.calls)
    assert _check_with_mcap_python(ours) == n_added
    summary = make_reader(io.BytesIO(ours)).get_summary()
    assert len(summary.chunk_indexes) >= 16  # chunks ended at flushes, by size, and review chunks
    reader = RunLogReader(path)  # our own reader, to the file's end
    assert sum(1 for _ in reader.values()) == n_added and reader.report.complete


def test_write_encoded_copy_is_byte_identical_and_reads_back_the_same(tmp_path, recording):
    """``bench replay``'s path: messages copied verbatim with their schemas, review topics and bulky
    ones mixed in one call, through ``add_messages``."""
    source = tmp_path / "leg.mcap"
    _leg(source, 6)
    with open(source, "rb") as f:
        reader = make_reader(f)
        items = [(channel.topic, message.log_time, message.publish_time, message.data,
                  (schema.name, schema.encoding, schema.data, channel.message_encoding))
                 for schema, channel, message in reader.iter_messages(log_time_order=False)]
    schemas = {topic: schema for topic, _, _, _, schema in items}
    records = [item[:4] for item in items]
    copy = tmp_path / "copy.mcap"
    with RunLogWriter(copy, wall_clock_ns=lambda: 5) as log:
        half = len(records) // 2
        log.write_encoded([r for r in records[:half] if r[0] not in REVIEW_TOPICS], schemas)
        log.write_encoded(records[half:], schemas)  # both kinds in one call
    recorder = _Recording.last
    ours = copy.read_bytes()
    assert ours == _reference_file(recorder.calls, recorder.options)
    assert any(name == "add_message" and args[4] > 0 for name, args in recorder.calls)  # sequences advanced
    with open(copy, "rb") as f:
        got = sorted((c.topic, m.log_time, m.data) for _, c, m in make_reader(f, validate_crcs=True).iter_messages())
    expected = sorted([(t, lt, d) for t, lt, _, d in records[:half] if t not in REVIEW_TOPICS]
                      + [(t, lt, d) for t, lt, _, d in records[half:]])
    assert got == expected


def _random_calls(writer, rnd: random.Random, batched: bool) -> None:
    """Every kind of call in an odd order: a channel registered and flushed before any message (its
    record waits for the next chunk), attachments and metadata while a chunk is open, batches that
    cross the chunk size, empty payloads."""
    writer.start(profile="rsins", library="test")
    writer.add_metadata("m", {"a": "b", "é": "ü"})
    s1 = writer.register_schema("S1", "protobuf", b"xyz" * 10)
    c1 = writer.register_channel("/a", "protobuf", s1)
    writer.flush()
    writer.add_attachment(5, 6, "att.bin", "application/octet-stream", b"hello")
    c2 = writer.register_channel("/b", "json", 0, {"k": "v"})
    sequence = {c1: 0, c2: 7}
    for i in range(600):
        channel = rnd.choice([c1, c2])
        log_time = rnd.randrange(0, 2**40)
        data = rnd.randbytes(rnd.choice([0, 1, rnd.randrange(0, 400)]))
        if batched and i % 2:
            writer.add_messages([(channel, log_time, log_time + 1, data)], {c1: c1, c2: c2}, sequence)
        else:
            writer.add_message(channel, log_time, data, log_time + 1, sequence[channel])
            sequence[channel] += 1
        if i % 150 == 149:
            writer.flush()
            writer.add_metadata("m2", {"i": str(i)})
    if batched:  # one batch over several chunks
        writer.add_messages([(c2, 10**9 + k, k, bytes(300)) for k in range(60)], {c2: c2}, sequence)
    else:
        for k in range(60):
            writer.add_message(c2, 10**9 + k, bytes(300), k, sequence[c2])
            sequence[c2] += 1
    writer.finish()


@pytest.mark.parametrize("options", [
    dict(),
    dict(chunk_size=4000, compression=""),
    dict(chunk_size=6000, message_indexes=False, use_statistics=False),
    dict(chunk_indexes=False, attachment_indexes=False, metadata_indexes=False, repeat_schemas=False,
         repeat_channels=False, use_summary_offsets=False),
    dict(chunk_size=5000, enable_crcs=False, enable_data_crcs=True),
], ids=["defaults", "uncompressed", "no_message_index_no_stats", "no_summary_groups", "data_crc"])
def test_every_option_is_byte_identical_to_mcap_python(options):
    reference = io.BytesIO()
    _random_calls(Writer(reference, **_mcap_python_options(options)), random.Random(11), batched=False)
    ours = io.BytesIO()
    _random_calls(McapFileWriter(ours, **options), random.Random(11), batched=True)
    assert ours.getvalue() == reference.getvalue()
    if options.get("use_statistics", True) and options.get("enable_crcs", True):
        assert _check_with_mcap_python(ours.getvalue()) == 660


@pytest.mark.parametrize("options, field", [(dict(compression="lz4"), "compression"),
                                            (dict(chunk_size=-1), "chunk_size"),
                                            (dict(compression_level=0), "compression_level"),
                                            (dict(compression_level=23), "compression_level"),
                                            (dict(compression_level=1.5), "compression_level")])
def test_bad_options_are_refused_naming_the_field(options, field):
    with pytest.raises(ValueError, match=f"^{field}: "):
        McapFileWriter(io.BytesIO(), **options)
