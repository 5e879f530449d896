"""Run log (bench/log/): round trip, crash recovery, refusal of non-MCAP files."""
from __future__ import annotations

import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from bench.log import proto
from bench.log import (
    TOPIC_EVENTS,
    TOPIC_GPS_FIX,
    TOPIC_IMU_BLOCK,
    TOPIC_NAV_SOLUTION,
    TOPIC_RAW_CAN,
    TOPIC_TABLE_STATE,
    TOPIC_TABLE_STATUS,
    LogTimeError,
    NotMcapError,
    RunLogReader,
    RunLogWriter,
)
from drivers.interfaces import (
    IMU_SAMPLE_DTYPE,
    CanFrameRun,
    FixQuality,
    GpsFix,
    ImuBlock,
    TableFault,
    TableMode,
    TableStatus,
)
from nav.solution import NavSolution, NavStatus
from nav.loop import NavEvent

REPO = Path(__file__).resolve().parents[2]
IMU_RATE_HZ = 200


def make_block(first_index: int, n: int, rng: np.random.Generator) -> ImuBlock:
    samples = np.zeros(n, IMU_SAMPLE_DTYPE)
    index = first_index + np.arange(n)
    samples["device_time_s"] = index / IMU_RATE_HZ
    samples["dtheta_rad"] = rng.normal(0.0, 1e-6, (n, 3))  # full float64 mantissas: bit-exactness test
    samples["dv_mps"] = rng.normal(0.049, 1e-4, (n, 3))
    samples["sequence"] = index % 128
    samples["status"] = 0x77
    samples["temperature_c"] = rng.normal(25.0, 0.1, n).astype(np.float32)
    return ImuBlock(samples)


class CanMessage:  # python-can Message attributes
    def __init__(self, arbitration_id, data, timestamp, is_extended_id=False, is_rx=True, channel="can0"):
        self.arbitration_id, self.data, self.timestamp = arbitration_id, data, timestamp
        self.is_extended_id, self.is_rx, self.channel = is_extended_id, is_rx, channel
        self.is_remote_frame = self.is_error_frame = self.is_fd = False


def same_float(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def assert_dataclass_equal(a, b):
    """Field by field (a dataclass or a NamedTuple), NaN equal to NaN."""
    assert type(a) is type(b)
    fields = a._asdict() if hasattr(a, "_asdict") else vars(a)
    for name, value in fields.items():
        other = getattr(b, name)
        if isinstance(value, float):
            assert same_float(value, other), (name, value, other)
        else:
            assert value == other, (name, value, other)


@pytest.fixture
def full_log(tmp_path):
    """A log with every channel; returns (path, what was written)."""
    rng = np.random.default_rng(7)
    campaign = tmp_path / "campaign.toml"
    campaign.write_text('[leg]\nrate_dps = 21.6\nduration = "72h"\n')
    blocks = [make_block(k * IMU_RATE_HZ, IMU_RATE_HZ, rng) for k in range(3)]
    statuses = [TableStatus(1.0, 0.1, 0.377, TableMode.RATE, False, TableFault.NONE, 3),
                TableStatus(1.01, 0.104, 0.377, TableMode.RATE, False, TableFault.OVERSPEED | TableFault.ENCODER, 3),
                TableStatus(1.02, 0.108, 0.0, TableMode.POSITION, True, TableFault.NONE, 4)]
    fixes = [GpsFix(1.0, math.radians(45.123456789), math.radians(126.6), 31.25, (0.1, -0.2, 0.0),
                    FixQuality.RTK_FIXED, 11, 0.7, 0.02, 1.05),
             GpsFix(2.0, 0.7, 2.2, -5.0, quality=FixQuality.INVALID)]  # outage: NaN sigma and received time
    solutions = [NavSolution(1.0 + k / 10, 0.7876 + 1e-9 * k, 2.2096, 30.5, (0.01, -0.02, 0.003), 1e-5, -2e-5,
                             1.2345, 12.5, -3.25, NavStatus.NAVIGATING | NavStatus.TABLE_EXTRAPOLATED, 0.5)
                 for k in range(5)] + [NavSolution(1.5, 0.7, 2.2, 0.0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.0)]
    nav_event = NavEvent(1.25, "imu_gap", "IMU gap of 3 samples bridged", {"samples": 3, "gap_s": 0.015})
    can_frames = [CanMessage(0x181, b"\x01\x02\x03\x04", 1.001),
                  CanMessage(0x1ABCDEF, b"", 1.002, is_extended_id=True, is_rx=False, channel="vcan0")]
    with RunLogWriter(tmp_path / "leg.mcap", campaign_file=campaign, imu_spec={"gyro": {"bias_dph": 0.01}},
                      metadata={"leg": "3"}) as log:
        for block in blocks:
            log.write_imu_block(block)
        log.write_table_status(statuses)
        log.write_table_state(1.03, TableMode.STOP, False, TableFault.NONE, reason="command")
        log.write_gps_fixes(fixes)
        log.write_nav_solutions(solutions)
        log.write_nav_event(nav_event)
        log.write_event(2.5, "operator: door opened", level="warning", name="operator")
        for frame in can_frames:
            log.write_can_frame(frame)
        log.write_serial_chunk("imu", b"\xfe\x81\xff\x56" + bytes(range(36)), 1.004)
        log.write_serial_chunk("imu", b"\x00\x01", 1.009)
        log.write_serial_chunk("gps", b"$GPGGA,...*47\r\n", 1.05)
    written = dict(blocks=blocks, statuses=statuses, fixes=fixes, solutions=solutions, nav_event=nav_event,
                   can_frames=can_frames)
    return tmp_path / "leg.mcap", written


# --------------------------------------------------------------------------- round trip
def test_every_channel_round_trips(full_log):
    path, w = full_log
    log = RunLogReader(path)

    blocks = list(log.imu_blocks())
    assert len(blocks) == len(w["blocks"])
    for got, sent in zip(blocks, w["blocks"]):
        assert got.samples.dtype == IMU_SAMPLE_DTYPE
        assert got.samples.tobytes() == sent.samples.tobytes()  # bit-exact float64 (and every other field)

    for got, sent in zip(log.table_statuses(), w["statuses"], strict=True):
        assert_dataclass_equal(got, sent)

    states = list(log.table_states())
    assert [(s.time_s, s.mode, s.faults, s.reason) for s in states] == [
        (1.0, TableMode.RATE, TableFault.NONE, "first"),
        (1.01, TableMode.RATE, TableFault.OVERSPEED | TableFault.ENCODER, "changed"),
        (1.02, TableMode.POSITION, TableFault.NONE, "changed"),
        (1.03, TableMode.STOP, TableFault.NONE, "command"),
    ]
    assert states[1].fault_names == ("OVERSPEED", "ENCODER")
    assert states[2].in_position

    for got, sent in zip(log.gps_fixes(), w["fixes"], strict=True):
        assert_dataclass_equal(got, sent)

    for got, sent in zip(log.nav_solutions(), w["solutions"], strict=True):
        assert_dataclass_equal(got, sent)

    events = list(log.events())
    assert events[0].nav_kind == "imu_gap" and events[0].level == "warning"
    assert events[0].time_s == w["nav_event"].time_s
    assert events[0].message == w["nav_event"].message and events[0].data == w["nav_event"].data
    assert (events[1].name, events[1].level, events[1].message) == ("operator", "warning", "operator: door opened")

    frames = list(log.can_frames())
    assert [(f.arbitration_id, f.data, f.bus_time_s, f.is_extended_id, f.is_tx, f.bus) for f in frames] == [
        (0x181, b"\x01\x02\x03\x04", 1.001, False, False, "can0"),
        (0x1ABCDEF, b"", 1.002, True, True, "vcan0")]

    imu_bytes = list(log.serial_chunks("imu"))
    assert [c.offset_bytes for c in imu_bytes] == [0, 40]
    assert b"".join(c.data for c in imu_bytes) == b"\xfe\x81\xff\x56" + bytes(range(36)) + b"\x00\x01"
    assert {c.port for c in log.serial_chunks()} == {"imu", "gps"}
    assert log.report.complete


def test_a_can_frame_run_is_logged_as_its_frames_one_by_one(tmp_path):
    """A bus's bulk receive (CanFrameRun) gives the same log rows as its frames sent one at a time."""
    payloads = [bytes([k, 0x10 + k, 0, 0, 0, 0, 0xAA, k ^ 0xFF]) for k in range(7)]
    frames = [CanMessage(0x181, data, 0.0, channel="turntable") for data in payloads]
    for name, write in (("runs", lambda log: log.write_can_frame(CanFrameRun(0x181, 8, b"".join(payloads)),
                                                                 time_s=4.25, bus="turntable", tx=False)),
                        ("frames", lambda log: [log.write_can_frame(f, time_s=4.25, bus="turntable", tx=False)
                                                for f in frames])):
        with RunLogWriter(tmp_path / f"{name}.mcap") as log:
            write(log)
            log.write_can_frame(CanFrameRun(0x100, 2, b"\x01\x02\x03\x04"), time_s=4.5, bus="turntable", tx=True)
    rows = {name: [(f.time_s, f.bus_time_s, f.arbitration_id, f.data, f.flags, f.bus)
                   for f in RunLogReader(tmp_path / f"{name}.mcap").can_frames()] for name in ("runs", "frames")}
    assert rows["runs"] == rows["frames"]
    assert [r[3] for r in rows["runs"]] == payloads + [b"\x01\x02", b"\x03\x04"]
    tx = [f.is_tx for f in RunLogReader(tmp_path / "runs.mcap").can_frames()]
    assert tx == [False] * 7 + [True, True]


def test_log_time_is_device_time_in_ns_and_publish_time_is_wall_time(full_log):
    path, w = full_log
    before_ns = time.time_ns()
    by_topic: dict[str, list] = {}
    for item in RunLogReader(path).messages():
        by_topic.setdefault(item.topic, []).append(item)
        assert isinstance(item.log_time_ns, int)
        assert 0 < before_ns - item.publish_time_ns < 60e9  # written moments ago, wall clock
    assert [m.log_time_ns for m in by_topic[TOPIC_IMU_BLOCK]] == [0, 1_000_000_000, 2_000_000_000]
    # Batched channels: one message per batch, log time = its first row.
    assert [m.log_time_ns for m in by_topic[TOPIC_TABLE_STATUS]] == [1_000_000_000]
    assert list(by_topic[TOPIC_TABLE_STATUS][0].message.time_s) == [1.0, 1.01, 1.02]
    assert [m.log_time_ns for m in by_topic[TOPIC_NAV_SOLUTION]] == [1_000_000_000]
    assert len(by_topic[TOPIC_NAV_SOLUTION][0].message.time_s) == 6
    assert [m.log_time_ns for m in by_topic[TOPIC_GPS_FIX]] == [1_000_000_000, 2_000_000_000]
    assert by_topic[TOPIC_EVENTS][0].log_time_ns == 1_250_000_000
    # CAN: a batch per bus (the two frames are on can0 and vcan0).
    assert [(m.log_time_ns, m.message.bus) for m in by_topic[TOPIC_RAW_CAN]] == [
        (1_001_000_000, "can0"), (1_002_000_000, "vcan0")]
    assert [m.sequence for m in by_topic[TOPIC_TABLE_STATE]] == [0, 1, 2, 3]  # per-channel counter
    # One message per IMU block, packed arrays (not one message per sample).
    assert len(by_topic[TOPIC_IMU_BLOCK][0].message.dtheta_x_rad) == IMU_RATE_HZ


def test_schemas_are_self_describing_for_other_mcap_readers(full_log):
    path, _ = full_log
    assert RunLogReader(path).topics() == {
        "/imu/block": "rsins.ImuBlock", "/table/status": "rsins.TableStatusBatch",
        "/table/state": "rsins.TableState", "/gps/fix": "foxglove.LocationFix",
        "/nav/solution": "rsins.NavSolutionBatch", "/events": "foxglove.Log",
        "/raw/can": "rsins.CanFrameBatch", "/raw/serial/imu": "rsins.SerialChunk", "/raw/serial/gps": "rsins.SerialChunk"}
    # The stock mcap reader decodes every channel from the schemas in the file alone, by index.
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary.statistics.message_count == sum(summary.statistics.channel_message_counts.values())
        fixes = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/gps/fix"])]
    assert fixes[0].latitude == pytest.approx(45.123456789, abs=1e-12)
    assert fixes[0].position_covariance_type == fixes[0].APPROXIMATED


def test_metadata_and_attachments_describe_the_run(full_log):
    path, _ = full_log
    log = RunLogReader(path)
    run = log.metadata()["rsins.run"]
    assert run["software"] == "rsins-bench" and run["software_version"]
    assert run["host"] and run["python"] and run["leg"] == "3"
    assert run["raw_serial"] == "true"
    attachments = {a.name: a for a in log.attachments()}
    assert attachments["campaign/campaign.toml"].data.startswith(b"[leg]")
    assert attachments["campaign/campaign.toml"].media_type == "application/toml"
    assert json.loads(attachments["imu_spec.json"].data) == {"gyro": {"bias_dph": 0.01}}


def test_raw_serial_can_be_switched_off(tmp_path):
    with RunLogWriter(tmp_path / "quiet.mcap", raw_serial=False) as log:
        log.write_serial_chunk("imu", b"\x01" * 40, 0.5)
        log.write_imu_block(make_block(0, 10, np.random.default_rng(0)))
    reader = RunLogReader(tmp_path / "quiet.mcap")
    assert set(reader.topics()) == {TOPIC_IMU_BLOCK}
    assert reader.metadata()["rsins.run"]["raw_serial"] == "false"


def test_times_mcap_cannot_hold_are_refused(tmp_path):
    with RunLogWriter(tmp_path / "t.mcap") as log:
        with pytest.raises(LogTimeError, match=">= 0"):
            log.write_table_status(TableStatus(-0.01, 0.0, 0.0))
        with pytest.raises(LogTimeError):
            log.write_event(float("nan"), "no time")


# --------------------------------------------------------------------------- crash recovery
CHILD = textwrap.dedent("""
    import os, sys, time
    import numpy as np
    sys.path.insert(0, {repo!r})
    from bench.log import RunLogWriter
    from drivers.interfaces import IMU_SAMPLE_DTYPE, ImuBlock
    progress = os.open({progress!r}, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    log = RunLogWriter({path!r})                         # default flush interval
    deadline = time.monotonic() + 20.0                   # bounded even if nobody kills us
    k = 0
    while time.monotonic() < deadline:
        s = np.zeros(20, IMU_SAMPLE_DTYPE)
        s["device_time_s"] = (k * 20 + np.arange(20)) / 200.0
        s["dtheta_rad"] = k
        log.write_imu_block(ImuBlock(s))
        os.write(progress, f"{{k}} {{time.time()!r}}\\n".encode())  # after the write returned
        k += 1
        time.sleep(0.01)
""")


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    path, progress = tmp_path / "killed.mcap", tmp_path / "progress.txt"
    child = subprocess.Popen([sys.executable, "-c", CHILD.format(repo=str(REPO), path=str(path),
                                                               progress=str(progress))])
    try:
        deadline = time.monotonic() + 30.0
        # Let it write for ~2.5 s after its first block (imports take a moment).
        while time.monotonic() < deadline and (not progress.exists() or progress.stat().st_size == 0):
            time.sleep(0.05)
        assert progress.exists(), "writer child never started"
        time.sleep(2.5)
        assert child.poll() is None, "writer child died on its own"
        kill_wall_s = time.time()
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)

    written = {int(k): float(t) for k, t in (line.split() for line in progress.read_text().splitlines())}
    reader = RunLogReader(path)
    recovered = [int(round(b.samples["dtheta_rad"][0, 0])) for b in reader.imu_blocks()]
    report = reader.report
    assert not report.complete and report.readable_bytes <= report.file_bytes
    assert recovered == list(range(len(recovered)))  # a clean prefix, in order
    must_have = [k for k, t in written.items() if t <= kill_wall_s - 1.0]
    assert must_have and max(must_have) < len(recovered), (
        f"lost blocks written more than 1 s before the kill: {report.describe()}")
    assert report.messages == len(recovered)
    assert report.time_span_s == pytest.approx((len(recovered) - 1) * 0.1)
    assert "truncated" in report.describe() and str(report.readable_bytes) in report.describe()


def test_truncated_at_random_offsets_recovers_a_prefix(tmp_path):
    rng = np.random.default_rng(3)
    full = tmp_path / "full.mcap"
    # Small chunks so cuts land in, between and after many chunks.
    with RunLogWriter(full, chunk_size_bytes=8 * 1024, campaign_file=None, imu_spec="[gyro]\n") as log:
        for k in range(20):
            log.write_imu_block(make_block(k * 50, 50, rng))
            log.write_table_status([TableStatus(k * 0.25 + j * 0.01, 0.1 * j, 0.3) for j in range(25)])
            log.write_event(k * 0.25, f"block {k}")
    reference = [(v.topic, v.log_time_ns) for v in RunLogReader(full).values()]
    data = full.read_bytes()
    offsets = sorted({0, 1, 7, 8, 9, 20, len(data) - 1, len(data) - 8, *random.Random(5).sample(range(len(data)), 60)})
    cut = tmp_path / "cut.mcap"
    previous = -1
    for offset in offsets:
        cut.write_bytes(data[:offset])
        reader = RunLogReader(cut)
        got = [(v.topic, v.log_time_ns) for v in reader.values()]
        assert got == reference[: len(got)], offset
        report = reader.report
        assert not report.complete and report.readable_bytes <= offset
        assert report.messages == len(got) >= previous  # more bytes never recover less
        previous = len(got)
        assert reader.scan().messages == len(got)
        reader.metadata(), reader.attachments()  # must not raise either
    assert previous > 0.8 * len(reference)


def test_corrupt_bytes_stop_reading_without_exception(tmp_path):
    path = tmp_path / "corrupt.mcap"
    with RunLogWriter(path, chunk_size_bytes=4 * 1024) as log:
        for k in range(10):
            log.write_imu_block(make_block(k * 50, 50, np.random.default_rng(k)))
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside a chunk: the chunk CRC catches it
    path.write_bytes(bytes(data))
    reader = RunLogReader(path)
    blocks = list(reader.imu_blocks())
    assert 0 < len(blocks) < 10 and not reader.report.complete
    assert "CRC" in reader.report.stop_reason or "corrupt" in reader.report.stop_reason


def test_a_file_that_is_not_mcap_is_refused_in_one_line(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("this is a text file\nwith two lines\n")
    with pytest.raises(NotMcapError) as excinfo:
        RunLogReader(text)
    message = str(excinfo.value)
    assert "\n" not in message and "not an MCAP file" in message and "notes.mcap" in message
    # An empty file or a cut inside the magic is a crashed log, not a foreign file.
    for head in (b"", b"\x89MC"):
        text.write_bytes(head)
        assert RunLogReader(text).scan().messages == 0


# --------------------------------------------------------------------------- proto generation
def test_proto_subset_reader_builds_packed_fields_and_refuses_the_rest():
    fdp = proto.file_descriptor_proto()
    assert fdp.package == "rsins" and fdp.syntax == "proto3"
    field = proto.ImuBlock.DESCRIPTOR.fields_by_name["dtheta_x_rad"]
    assert field.is_repeated and field.is_packed
    mode_field = proto.TableStatusBatch.DESCRIPTOR.fields_by_name["mode"]
    assert mode_field.enum_type.name == "TableMode" and mode_field.is_packed
    # Enum numbers in the schema agree with the Python enums they encode.
    assert {v.name: v.number for v in mode_field.enum_type.values} == {
        f"TABLE_MODE_{m.name}": int(m) for m in TableMode}
    assert {v.name: v.number for v in proto.FILE_DESCRIPTOR.enum_types_by_name["NavStatusFlag"].values} == {
        f"NAV_STATUS_{name}": int(s) for name, s in NavStatus.__members__.items()}
    with pytest.raises(proto.ProtoSubsetError, match="t.proto:2"):
        proto.parse_proto('syntax = "proto3";\nimport "other.proto";\n', "t.proto")
    with pytest.raises(proto.ProtoSubsetError, match="unknown type"):
        proto.parse_proto("message A { Foo a = 1; }", "t.proto")


def test_writer_is_bounded_in_time_for_a_minute_of_200_hz(tmp_path):
    rng = np.random.default_rng(1)
    started = time.perf_counter()
    with RunLogWriter(tmp_path / "speed.mcap") as log:
        for k in range(60):
            log.write_imu_block(make_block(k * IMU_RATE_HZ, IMU_RATE_HZ, rng))
            log.write_table_status([TableStatus(k + j / 100, 0.0, 0.0) for j in range(100)])
            log.write_nav_solutions([NavSolution(k + j / 10, 0.7, 2.2, 0.0, (0, 0, 0), 0, 0, 0) for j in range(10)])
    assert time.perf_counter() - started < 5.0  # >= 12x real time even on a slow machine
    # Batched: per second one IMU block, one table-status batch, one nav batch (+ the first table state).
    assert RunLogReader(tmp_path / "speed.mcap").scan().messages == 60 + 60 + 60 + 1


# --------------------------------------------------------------------------- batching
def test_batches_hold_about_one_second_and_columns_match_the_records(tmp_path):
    path = tmp_path / "batches.mcap"
    with RunLogWriter(path) as log:
        for k in range(350):  # 3.5 s of 100 Hz, one status per call as a driver's poll might give
            t_s = k / 100
            log.write_table_status(TableStatus(t_s, 0.01 * k, 0.377, TableMode.RATE, k >= 200,
                                               TableFault.ENCODER if k == 300 else TableFault.NONE, k % 7))
            log.write_can_frame(CanMessage(0x181, bytes([k % 256] * (8 if k % 2 else 3)), t_s))
        log.write_nav_solution_columns(
            time_s=np.arange(35) / 10, lat_rad=np.full(35, 0.7), lon_rad=np.full(35, 2.2), height_m=np.zeros(35),
            vel_east_mps=np.zeros(35), vel_north_mps=np.zeros(35), vel_up_mps=np.zeros(35), roll_rad=np.zeros(35),
            pitch_rad=np.zeros(35), heading_rad=np.zeros(35), position_error_north_m=np.arange(35.0),
            position_error_east_m=np.zeros(35))
    reader = RunLogReader(path)
    batches = list(reader.columns([TOPIC_TABLE_STATUS]))
    assert [len(b) for b in batches] == [100, 100, 100, 50]  # 1 s each, the rest on close
    assert [b.log_time_ns for b in batches] == [0, 1_000_000_000, 2_000_000_000, 3_000_000_000]
    statuses = list(reader.table_statuses())
    assert len(statuses) == 350 and statuses[299].ack_counter == 299 % 7 and statuses[300].faults == TableFault.ENCODER
    table_time_s = np.concatenate([b["time_s"] for b in batches])
    assert table_time_s.tolist() == [s.time_s for s in statuses]
    assert np.concatenate([b["in_position"] for b in batches]).tolist() == [s.in_position for s in statuses]
    assert np.concatenate([b["mode"] for b in batches]).tolist() == [int(s.mode) for s in statuses]
    # State changes only: first, in-position at row 200, fault on at 300 and off at 301.
    assert [s.time_s for s in reader.table_states()] == [0.0, 2.0, 3.0, 3.01]

    frames = list(reader.can_frames())
    assert len(frames) == 350 and all(f.bus == "can0" for f in frames)
    assert [f.data for f in frames[:3]] == [b"\x00" * 3, b"\x01" * 8, b"\x02" * 3]
    can_batch = next(reader.columns([TOPIC_RAW_CAN]))
    assert can_batch["length_bytes"].sum() == len(can_batch["data"]) and can_batch["bus"] == "can0"

    nav = list(reader.columns([TOPIC_NAV_SOLUTION]))
    assert [len(b) for b in nav] == [10, 10, 10, 5]
    assert np.concatenate([b["position_error_horizontal_m"] for b in nav]).tolist() == list(np.arange(35.0))
    assert [n.position_error_north_m for n in reader.nav_solutions()] == list(np.arange(35.0))
    # The fast decoder gives what protobuf gives, IMU blocks included.
    block = next(reader.columns([TOPIC_IMU_BLOCK]), None)
    assert block is None  # none written here


def test_columns_decoder_agrees_with_protobuf(full_log):
    path, w = full_log
    reader = RunLogReader(path)
    for fast, slow in zip(reader.columns([TOPIC_IMU_BLOCK, TOPIC_NAV_SOLUTION, TOPIC_RAW_CAN]),
                          reader.messages([TOPIC_IMU_BLOCK, TOPIC_NAV_SOLUTION, TOPIC_RAW_CAN]), strict=True):
        assert fast.topic == slow.topic and fast.log_time_ns == slow.log_time_ns
        for descriptor, value in slow.message.ListFields():
            got = fast[descriptor.name]
            if descriptor.is_repeated:
                np.testing.assert_array_equal(got, np.array(list(value), dtype=got.dtype))
            else:
                assert got == value, descriptor.name


def test_pending_rows_reach_the_file_by_the_flush_deadline(tmp_path):
    """Crash safety with batching: rows waiting for a full batch are written by the
    periodic flusher, so an open (or killed) writer's file has them within ~1 s."""
    path = tmp_path / "open.mcap"
    log = RunLogWriter(path, flush_interval_s=0.2)
    try:
        log.write_table_status([TableStatus(j / 100, 0.0, 0.0) for j in range(30)])  # 0.3 s: batch not full
        log.write_can_frame(CanMessage(0x181, b"\x01" * 8, 0.0))
        deadline = time.monotonic() + 1.0
        rows = 0
        while time.monotonic() < deadline and rows < 30:
            time.sleep(0.1)
            rows = sum(1 for _ in RunLogReader(path).table_statuses())
        assert rows == 30, "pending table rows were not flushed within 1 s"
        assert len(list(RunLogReader(path).can_frames())) == 1
    finally:
        log.close()


# --------------------------------------------------------------------------- chunk-at-a-time pass
ALL_TOPICS = [TOPIC_IMU_BLOCK, TOPIC_TABLE_STATUS, TOPIC_TABLE_STATE, TOPIC_GPS_FIX, TOPIC_NAV_SOLUTION, TOPIC_EVENTS,
              TOPIC_RAW_CAN, "/raw/serial/imu", "/raw/serial/gps"]


def _per_message(reader, topics, fields=None):
    """read_chunks flattened back to one (topic, log time, columns or protobuf) per message, in file order."""
    out = []
    for batches in reader.read_chunks(topics, fields):
        for batch in batches:
            for k in range(len(batch)):
                item = batch.message_columns(k) if batch.rows is not None else batch.messages[k]
                out.append((int(batch.order[k]), batch.topic, int(batch.log_time_ns[k]), item))
    return [item[1:] for item in sorted(out, key=lambda item: item[0])]


def test_read_chunks_gives_what_protobuf_gives_message_by_message(full_log):
    path, _ = full_log
    reader = RunLogReader(path)
    fast = _per_message(reader, ALL_TOPICS)
    fast_report = reader.report
    slow = list(reader.messages(ALL_TOPICS))
    assert [(topic, t) for topic, t, _ in fast] == [(m.topic, m.log_time_ns) for m in slow]
    for (_, _, got), message in zip(fast, slow):
        if not isinstance(got, dict):  # not a flat schema: the protobuf message itself
            assert got.SerializeToString() == message.message.SerializeToString()
            continue
        for descriptor in message.message.DESCRIPTOR.fields:
            value = getattr(message.message, descriptor.name)
            if descriptor.is_repeated:
                np.testing.assert_array_equal(got[descriptor.name], np.array(list(value), got[descriptor.name].dtype))
            else:
                assert got[descriptor.name] == value, descriptor.name
    assert fast_report.complete and fast_report.malformed_messages == 0
    assert (fast_report.messages, fast_report.messages_by_topic) == (reader.report.messages,
                                                                     reader.report.messages_by_topic)
    # Only the fields asked for are decoded.
    nav = _per_message(RunLogReader(path), [TOPIC_NAV_SOLUTION], {TOPIC_NAV_SOLUTION: ["time_s", "status"]})
    assert {tuple(columns) for _, _, columns in nav} == {("time_s", "status")}


def test_read_chunks_recovers_the_same_prefix_as_the_record_walk(tmp_path):
    rng = np.random.default_rng(4)
    full = tmp_path / "full.mcap"
    with RunLogWriter(full, chunk_size_bytes=8 * 1024) as log:
        for k in range(20):
            log.write_imu_block(make_block(k * 50, 50, rng))
            log.write_table_status([TableStatus(k * 0.25 + j * 0.01, 0.1 * j, 0.3) for j in range(25)])
            log.write_event(k * 0.25, f"block {k}")
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    for offset in sorted({0, 9, len(data) - 1, *random.Random(6).sample(range(len(data)), 25)}):
        cut.write_bytes(data[:offset])
        reference = RunLogReader(cut)
        walked = [(v.topic, v.log_time_ns) for v in reference.values([TOPIC_IMU_BLOCK, TOPIC_EVENTS])]
        reader = RunLogReader(cut)
        got = [(topic, t) for topic, t, _ in _per_message(reader, [TOPIC_IMU_BLOCK, TOPIC_EVENTS])]
        assert got == walked, offset
        assert (reader.report.messages, reader.report.readable_bytes, reader.report.complete,
                reader.report.stop_reason) == (reference.report.messages, reference.report.readable_bytes,
                                               reference.report.complete, reference.report.stop_reason), offset


def test_read_chunks_counts_and_skips_messages_that_do_not_decode(tmp_path):
    from mcap.writer import Writer
    from mcap_protobuf.schema import register_schema

    path = tmp_path / "odd.mcap"
    good = proto.NavSolutionBatch(time_s=[1.0, 1.1], lat_rad=[0.7, 0.7])
    payloads = [good.SerializeToString(),
                b"\x0a\xff\x01\x00",  # packed time_s claiming 255 bytes: cut
                proto.NavSolutionBatch(time_s=[2.0, 2.1, 2.2], lat_rad=[0.7]).SerializeToString(),  # ragged rows
                b"\x0b",  # wire type 3 (groups): not ours
                proto.NavSolutionBatch(time_s=[3.0], lat_rad=[0.8]).SerializeToString()]
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        channel = writer.register_channel(TOPIC_NAV_SOLUTION, "protobuf", register_schema(writer, proto.NavSolutionBatch))
        for k, payload in enumerate(payloads):
            writer.add_message(channel, log_time=k, data=payload, publish_time=k)
        writer.finish()
    reader = RunLogReader(path)
    batches = [b for chunk in reader.read_chunks([TOPIC_NAV_SOLUTION], {TOPIC_NAV_SOLUTION: ["time_s", "lat_rad"]})
               for b in chunk]
    assert reader.report.messages == 5 and reader.report.malformed_messages == 3 and reader.report.complete
    assert [t for b in batches for t in b.log_time_ns.tolist()] == [0, 4]
    assert np.concatenate([b["time_s"] for b in batches]).tolist() == [1.0, 1.1, 3.0]
    assert np.concatenate([b["lat_rad"] for b in batches]).tolist() == [0.7, 0.7, 0.8]
    assert [r for b in batches for r in b.rows.tolist()] == [2, 1]


def test_read_chunks_gives_gps_fixes_as_columns_equal_to_the_protobuf_fields(full_log):
    from bench.log import LOCATION_FIX_COLUMNS

    path, w = full_log
    reader = RunLogReader(path)
    fixes = [columns for _, _, columns in _per_message(reader, [TOPIC_GPS_FIX], {TOPIC_GPS_FIX: LOCATION_FIX_COLUMNS})]
    messages = [m.message for m in reader.messages([TOPIC_GPS_FIX])]
    assert len(fixes) == len(messages) == len(w["fixes"]) == 2
    for columns, message, written in zip(fixes, messages, w["fixes"]):
        assert (columns["latitude"], columns["longitude"], columns["altitude"]) == (
            message.latitude, message.longitude, message.altitude)
        assert (columns["velocity_x"], columns["velocity_y"], columns["velocity_z"]) == (
            message.velocity.x, message.velocity.y, message.velocity.z)
        assert columns["quality_invalid"] == (written.quality == FixQuality.INVALID)
    assert [bool(c["quality_invalid"]) for c in fixes] == [False, True]


def _heading_fixes() -> list[GpsFix]:
    """Dual-antenna fixes (issue 15): every heading field, some absent, one flagged invalid, one without."""
    return [GpsFix(1.0, 0.79, 2.2, 10.0, (0.5, 1.0, 0.0), FixQuality.RTK_FIXED, 12, 0.7, 0.02, 1.01,
                   heading_rad=math.radians(359.987654321), heading_roll_rad=math.radians(-2.5),
                   heading_pitch_rad=1e-17, heading_valid=True),
            GpsFix(2.0, 0.79, 2.2, 10.0, quality=FixQuality.GPS, heading_rad=0.0, heading_valid=True),  # HDT/THS
            GpsFix(3.0, 0.79, 2.2, 10.0, quality=FixQuality.GPS, heading_rad=1.5, heading_valid=False),  # THS V
            GpsFix(4.0, 0.79, 2.2, 10.0, quality=FixQuality.INVALID),  # outage: no heading at all
            GpsFix(5.0, 0.79, 2.2, 10.0, quality=FixQuality.GPS, heading_roll_rad=0.01)]  # PASHR, empty heading


def test_gps_headings_round_trip_through_the_log_and_its_columns(tmp_path):
    fixes = _heading_fixes()
    with RunLogWriter(tmp_path / "heading.mcap") as log:
        log.write_gps_fixes(fixes)
    reader = RunLogReader(tmp_path / "heading.mcap")
    got = list(reader.gps_fixes())
    assert len(got) == len(fixes)
    for back, sent in zip(got, fixes):
        assert_dataclass_equal(back, sent)
    heading = lambda f: (f.heading_rad, f.heading_roll_rad, f.heading_pitch_rad, f.heading_valid)  # noqa: E731
    assert heading(got[3]) == (None, None, None, False)  # no heading: None, not NaN, as the driver gives it
    assert heading(got[4]) == (None, 0.01, None, False)

    columns = [c for _, _, c in _per_message(reader, [TOPIC_GPS_FIX], {TOPIC_GPS_FIX: [
        "latitude", "quality_invalid", "heading_rad", "heading_roll_rad", "heading_pitch_rad", "heading_valid"]})]
    nan = float("nan")
    expected = [(f.heading_rad if f.heading_rad is not None else nan,
                 f.heading_roll_rad if f.heading_roll_rad is not None else nan,
                 f.heading_pitch_rad if f.heading_pitch_rad is not None else nan, f.heading_valid) for f in fixes]
    for c, (heading, roll, pitch, valid), fix in zip(columns, expected, fixes, strict=True):
        assert same_float(float(c["heading_rad"]), heading) and same_float(float(c["heading_roll_rad"]), roll)
        assert same_float(float(c["heading_pitch_rad"]), pitch) and bool(c["heading_valid"]) == valid
        assert bool(c["quality_invalid"]) == (fix.quality == FixQuality.INVALID)
        assert c["latitude"] == math.degrees(0.79)


def test_a_fix_without_heading_writes_no_heading_metadata(tmp_path):
    """So logs of single-antenna runs keep the bytes they had before the heading fields."""
    with RunLogWriter(tmp_path / "plain.mcap") as log:
        log.write_gps_fixes(_heading_fixes()[3:5])
    keys = [[kv.key for kv in m.message.metadata] for m in RunLogReader(tmp_path / "plain.mcap").messages(
        [TOPIC_GPS_FIX])]
    assert not any(k.startswith("heading") for k in keys[0])
    assert "heading_roll_rad" in keys[1] and "heading_rad" not in keys[1] and "heading_valid" in keys[1]


def test_heading_columns_of_an_older_log_are_nan_and_false(full_log):
    path, w = full_log
    columns = [c for _, _, c in _per_message(RunLogReader(path), [TOPIC_GPS_FIX], {TOPIC_GPS_FIX: [
        "heading_rad", "heading_valid"]})]
    assert len(columns) == len(w["fixes"])
    assert all(math.isnan(c["heading_rad"]) and not c["heading_valid"] for c in columns)


def test_read_chunks_survives_flipped_bytes_anywhere(tmp_path):
    """Corrupt bytes (in chunk headers, records, payloads, the summary): the pass ends or
    skips, counted, and never raises."""
    path = tmp_path / "good.mcap"
    rng = np.random.default_rng(8)
    with RunLogWriter(path, chunk_size_bytes=16 * 1024, message_indexes=False) as log:
        for k in range(12):
            log.write_imu_block(make_block(k * 50, 50, rng))
            log.write_nav_solution_columns(
                time_s=k + np.arange(10) / 10, lat_rad=np.full(10, 0.7), lon_rad=np.full(10, 2.2),
                height_m=np.zeros(10), vel_east_mps=np.zeros(10), vel_north_mps=np.zeros(10),
                vel_up_mps=np.zeros(10), roll_rad=np.zeros(10), pitch_rad=np.zeros(10), heading_rad=np.zeros(10))
            log.write_gps_fixes(GpsFix(float(k), 0.7, 2.2, 0.0, heading_rad=0.1 * k, heading_valid=k % 2 == 0))
    data = path.read_bytes()
    bad = tmp_path / "bad.mcap"
    topics = [TOPIC_IMU_BLOCK, TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX]
    fields = {TOPIC_GPS_FIX: ["velocity_x", "quality_invalid", "heading_rad", "heading_valid"]}
    for trial in range(40):
        corrupt = bytearray(data)
        for at in random.Random(trial).sample(range(len(data)), 1 + trial % 3):
            corrupt[at] ^= 1 << random.Random(at).randrange(8)
        bad.write_bytes(bytes(corrupt))
        reader = RunLogReader(bad)
        rows = sum(int(b.rows.sum()) for chunk in reader.read_chunks(topics, fields) for b in chunk)
        assert reader.report is not None and rows >= 0
        assert reader.report.messages <= 12 * 3 + 1


def test_read_chunks_takes_small_chunks_together_and_stops_at_a_corrupt_one_as_the_walk(tmp_path):
    """A real-time log ends a chunk every flush; read_chunks unpacks many at once. A chunk
    whose CRC fails in the middle of such a group ends the pass right there: the chunks
    before it are read, as by the record walk."""
    path = tmp_path / "small_chunks.mcap"
    rng = np.random.default_rng(9)
    with RunLogWriter(path) as log:
        for k in range(30):
            log.write_imu_block(make_block(k * 20, 20, rng))
            log.flush()  # one chunk per block
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) == 30
    data = bytearray(path.read_bytes())
    middle = chunks[17]
    data[middle.chunk_start_offset + middle.chunk_length - 5] ^= 0x40  # inside its compressed records
    path.write_bytes(bytes(data))
    walk = RunLogReader(path)
    walked = [v.log_time_ns for v in walk.values([TOPIC_IMU_BLOCK])]
    reader = RunLogReader(path)
    got = [t for _, t, _ in _per_message(reader, [TOPIC_IMU_BLOCK])]
    assert len(walked) == 17 and got == walked
    assert (reader.report.readable_bytes, reader.report.stop_reason) == (walk.report.readable_bytes,
                                                                        walk.report.stop_reason)
    assert str(middle.chunk_start_offset) in reader.report.stop_reason


# --------------------------------------------------------------------------- review chunks
# Written out here, not taken from the writer: what `bench report` needs.
REVIEW = {TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX, TOPIC_EVENTS, TOPIC_TABLE_STATE}


def _leg_with_flushes(path, seconds: int, rng, **writer_options):
    """IMU, table status, CAN, nav, GPS and an event per second, one explicit flush a second
    (as the wall-clock flusher in a real-time run). Returns the nav and GPS times written."""
    nav_times, fix_times = [], []
    with RunLogWriter(path, **writer_options) as log:
        for second in range(seconds):
            log.write_imu_block(make_block(second * IMU_RATE_HZ, IMU_RATE_HZ, rng))
            log.write_table_status([TableStatus(second + j / 100, 0.01 * j, 0.377, TableMode.RATE) for j in range(100)])
            for j in range(20):
                log.write_can_frame(CanMessage(0x181, bytes(8), second + j / 20), bus="can0")
            times = [second + j / 10 for j in range(10)]
            log.write_nav_solutions([NavSolution(t, 0.7876, 2.2096, 30.0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.5)
                                     for t in times])
            log.write_gps_fixes(GpsFix(second + 0.5, 0.7876, 2.2096, 30.0))
            log.write_event(second + 0.25, f"second {second}")
            nav_times += times
            fix_times.append(second + 0.5)
            log.flush()
    return np.array(nav_times), np.array(fix_times)


def _chunk_topics(path) -> list[set[str]]:
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return [{summary.channels[c].topic for c in index.message_index_offsets} for index in summary.chunk_indexes]


def _log_times(reader, topics, **options) -> dict[str, np.ndarray]:
    got: dict[str, list] = {}
    for batches in reader.read_chunks(topics, **options):
        for batch in batches:
            got.setdefault(batch.topic, []).append(batch.log_time_ns)
    return {topic: np.concatenate(parts) for topic, parts in got.items()}


def test_review_topics_get_chunks_of_their_own_at_most_two_chunks_a_flush(tmp_path):
    path = tmp_path / "leg.mcap"
    _leg_with_flushes(path, 12, np.random.default_rng(3), chunk_size_bytes=64 * 1024 * 1024)
    chunks = _chunk_topics(path)
    assert all(topics <= REVIEW or not topics & REVIEW for topics in chunks), chunks
    review = [topics for topics in chunks if topics <= REVIEW]
    assert len(review) == 12 and len(chunks) == 24  # one bulky, one review chunk per flush


def test_read_chunks_reads_only_the_review_chunks_and_gives_what_a_full_scan_gives(tmp_path):
    path = tmp_path / "leg.mcap"
    nav_times, fix_times = _leg_with_flushes(path, 10, np.random.default_rng(5))
    bulky_chunks = sum(1 for topics in _chunk_topics(path) if not topics & REVIEW)
    reader = RunLogReader(path)
    indexed = _log_times(reader, [TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX, TOPIC_EVENTS])
    report = reader.report
    scanned = _log_times(reader, [TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX, TOPIC_EVENTS], use_index=False)
    assert bulky_chunks > 0 and report.chunks_skipped == bulky_chunks and reader.report.chunks_skipped == 0
    assert indexed.keys() == scanned.keys() == {TOPIC_NAV_SOLUTION, TOPIC_GPS_FIX, TOPIC_EVENTS}
    for topic in indexed:
        np.testing.assert_array_equal(indexed[topic], scanned[topic])
    np.testing.assert_array_equal(indexed[TOPIC_GPS_FIX], np.round(fix_times * 1e9).astype(np.int64))
    # The counts describe the whole file, not just the chunks read.
    assert report.complete and report.messages == reader.report.messages
    assert report.messages_by_topic == reader.report.messages_by_topic
    assert (report.first_log_time_ns, report.last_log_time_ns) == (reader.report.first_log_time_ns,
                                                                   reader.report.last_log_time_ns)
    # An IMU pass reads the bulky chunks and skips the review ones.
    imu_reader = RunLogReader(path)
    imu = _log_times(imu_reader, [TOPIC_IMU_BLOCK])[TOPIC_IMU_BLOCK]
    np.testing.assert_array_equal(imu, np.arange(10) * 1_000_000_000)
    assert imu_reader.report.chunks_skipped == len(_chunk_topics(path)) - bulky_chunks


def test_per_topic_order_is_time_order_although_chunk_time_ranges_overlap(tmp_path):
    """Nav rows wait in their batch while IMU blocks of the same second are written: the
    review chunk and the bulky chunk of a flush cover overlapping log times (MCAP allows
    it). Each topic must still come out in time order, in either way of reading."""
    path = tmp_path / "leg.mcap"
    nav_times, _ = _leg_with_flushes(path, 8, np.random.default_rng(8))
    with open(path, "rb") as f:
        indexes = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    overlapping = sum(1 for a, b in zip(indexes, indexes[1:]) if b.message_start_time <= a.message_end_time)
    assert overlapping > 0
    for use_index in (True, False):
        reader = RunLogReader(path)
        times = _log_times(reader, sorted(ALL_TOPICS), use_index=use_index)
        for topic, t in times.items():
            assert (np.diff(t) >= 0).all(), (topic, use_index)
        got = np.concatenate([b["time_s"] for batches in reader.read_chunks(
            [TOPIC_NAV_SOLUTION], {TOPIC_NAV_SOLUTION: ["time_s"]}, use_index=use_index) for b in batches])
        np.testing.assert_array_equal(got, nav_times)


def test_read_chunks_scans_every_chunk_without_a_usable_summary(tmp_path):
    """A crashed run has no summary, a log written without message indexes has chunks of
    unknown channels: both are read chunk by chunk, as before, and give the same."""
    path = tmp_path / "leg.mcap"
    nav_times, _ = _leg_with_flushes(path, 6, np.random.default_rng(2))
    reference = _log_times(RunLogReader(path), [TOPIC_NAV_SOLUTION])[TOPIC_NAV_SOLUTION]
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) - 100])  # footer and part of the summary lost
    reader = RunLogReader(cut)
    got = _log_times(reader, [TOPIC_NAV_SOLUTION])[TOPIC_NAV_SOLUTION]
    assert not reader.report.complete and reader.report.chunks_skipped == 0
    np.testing.assert_array_equal(got, reference)
    no_index = tmp_path / "no_index.mcap"
    _leg_with_flushes(no_index, 6, np.random.default_rng(2), message_indexes=False)
    reader = RunLogReader(no_index)
    got = _log_times(reader, [TOPIC_NAV_SOLUTION])[TOPIC_NAV_SOLUTION]
    assert reader.report.complete and reader.report.chunks_skipped == 0
    np.testing.assert_array_equal(got, reference)
    assert len(reference) == 6  # one nav batch a second
    np.testing.assert_array_equal(reference, np.arange(6) * 1_000_000_000)


def test_a_chunk_ending_inside_a_record_stops_a_group_there_although_its_crc_holds(tmp_path):
    """Chunks of a group are walked as one records area: a chunk whose last record claims
    to run on exactly over the next chunk's records (CRC recomputed, so only the walk can
    tell) must stop the pass there, as the per-record walk does, not swallow that chunk."""
    import struct
    import zlib

    import zstandard

    path = tmp_path / "small_chunks.mcap"
    rng = np.random.default_rng(11)
    with RunLogWriter(path) as log:
        for k in range(12):
            log.write_imu_block(make_block(k * 20, 20, rng))
            log.flush()
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    bad = chunks[5]
    data = path.read_bytes()
    body = data[bad.chunk_start_offset + 9:bad.chunk_start_offset + bad.chunk_length]
    start_ns, end_ns, _, _, name_length = struct.unpack_from("<QQQII", body)
    head = 8 + 8 + 8 + 4 + 4 + name_length
    records = bytearray(zstandard.ZstdDecompressor().decompress(body[head + 8:], max_output_size=1 << 24))
    offset = last = 0
    while offset < len(records):
        last, offset = offset, offset + 9 + struct.unpack_from("<Q", records, offset + 1)[0]
    struct.pack_into("<Q", records, last + 1, struct.unpack_from("<Q", records, last + 1)[0]
                     + chunks[6].uncompressed_size)
    records = bytes(records)
    compressed = zstandard.ZstdCompressor().compress(records)
    new_body = (struct.pack("<QQQI", start_ns, end_ns, len(records), zlib.crc32(records))
                + body[24 + 4:head] + struct.pack("<Q", len(compressed)) + compressed)
    path.write_bytes(data[:bad.chunk_start_offset] + struct.pack("<BQ", 0x06, len(new_body)) + new_body
                     + data[bad.chunk_start_offset + bad.chunk_length:])
    walk = RunLogReader(path)
    walked = [v.log_time_ns for v in walk.values([TOPIC_IMU_BLOCK])]
    reader = RunLogReader(path)
    got = [t for _, t, _ in _per_message(reader, [TOPIC_IMU_BLOCK])]
    assert len(walked) == 5 and got == walked
    assert "record cut" in reader.report.stop_reason and str(bad.chunk_start_offset) in reader.report.stop_reason
