"""Hostile input (issue 8): fuzz every parser that faces the outside world.

Targets: the FOG IMU frame decoder, the NMEA reader (``NmeaGps.feed``), the
turntable driver's CAN receive path (``Turntable920E._handle`` and a python-can
virtual bus), the campaign and IMU-spec loaders (random dicts and random TOML
documents), and ``RunLogReader`` on corrupted and truncated MCAP files. Plus
the safety rules: configuration never executes code, the turntable driver
ignores frames outside its DBC, the emulator moves only while a heartbeat lives.

Properties, for every generated case: no uncaught exception; no hang (each
case runs under a SIGALRM watchdog of ``RSINS_FUZZ_CASE_TIMEOUT_S`` seconds,
default 20, besides hypothesis' own deadline); every rejection counted (byte
and frame accounting identities for the decoders) or reported as the module's
error type with a message that starts with the field path.

Length
------
CI length by default (the whole file well under 60 s). For the benchmark-length
run (issue 8: >= 1e5 cases per target)::

    RSINS_FUZZ_EXAMPLES=100000 .venv/bin/python -m pytest tests/reliability/test_fuzz.py -q -p no:cacheprovider

``RSINS_FUZZ_EXAMPLES`` sets hypothesis' ``max_examples`` of every fuzz target
(the MCAP target uses a tenth of it: each case writes and reads a file).
``benchmarks/fuzz_long.py`` (``make fuzz-long``) runs each target in its own process and
writes the cases each ran to ``benchmarks/FUZZ.md``.
``RSINS_FUZZ_DEADLINE_MS`` (default 2000) is hypothesis' per-case deadline;
``RSINS_FUZZ_SEED`` makes a run reproducible.

Bugs found here (garbled NMEA dates, TOML integers beyond float range, non-UTF-8
files, NUL in a path) are regression tests at the end of the file.
"""
from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import os
import re
import signal
import threading
import tokenize
import tomllib
import uuid
from functools import reduce
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, seed, settings
from hypothesis import strategies as st

from bench.run.campaign import CampaignError, campaign_from_dict, load_campaign
from bench.log import NotMcapError, RunLogReader, RunLogWriter
from drivers.fog_imu.codec import FRAME_SIZE, HEADER, FrameDecoder, encode_frames
from drivers.gps_nmea.driver import MAX_LINE_BYTES, NmeaGps
from drivers.interfaces import (
    IMU_SAMPLE_DTYPE,
    FixQuality,
    GpsFix,
    ImuBlock,
    TableFault,
    TableMode,
    TableStatus,
)
from nav.solution import NavSolution, NavStatus
from drivers.turntable_920e.codec import load_dbc
from drivers.turntable_920e.driver import Turntable920E
from nav.imu_spec import SpecError, imu_errors_from_dict
from nav.imu_spec import load_imu_spec
from sim_backends.turntable_emulator import TurntableEmulator

REPO = Path(__file__).resolve().parents[2]
CAMPAIGN_FILE = REPO / "bench" / "campaigns" / "paper-experiment.toml"

# --------------------------------------------------------------------------- length and bounds
EXAMPLES = int(os.environ.get("RSINS_FUZZ_EXAMPLES", "0") or 0)
BENCHMARK_LENGTH = EXAMPLES > 0
DEADLINE_MS = int(os.environ.get("RSINS_FUZZ_DEADLINE_MS", "2000"))
CASE_TIMEOUT_S = float(os.environ.get("RSINS_FUZZ_CASE_TIMEOUT_S", "20"))
_SEED = os.environ.get("RSINS_FUZZ_SEED")


def fuzz_settings(ci_examples: int, share: float = 1.0):
    """hypothesis settings: CI length, or RSINS_FUZZ_EXAMPLES (scaled by ``share``)."""
    n = max(1, int(EXAMPLES * share)) if BENCHMARK_LENGTH else ci_examples
    decorator = settings(
        max_examples=n,
        deadline=DEADLINE_MS,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                               HealthCheck.filter_too_much, HealthCheck.function_scoped_fixture],
        database=None if BENCHMARK_LENGTH else settings.default.database,
        print_blob=True,
    )
    if _SEED is None:
        return decorator
    return lambda f: seed(int(_SEED))(decorator(f))


@contextlib.contextmanager
def no_hang(seconds: float = CASE_TIMEOUT_S):
    """Fail a case that runs longer than ``seconds`` (a hang), on the main thread via SIGALRM."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def on_alarm(signum, frame):
        raise TimeoutError(f"fuzz case hung for more than {seconds} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# Field path at the start of a loader message: "legs[0].rate_dps: ...", "gyro.bias_dph: ...",
# "campaign: ..." (file-level), "spec: ..." (the document itself). An unknown key is written as
# TOML writes it: bare ("0name") or quoted ('"a b"').
_PATH_SEGMENT = r'(?:[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*")(?:\[\d+\])?'
FIELD_PATH = re.compile(rf"^{_PATH_SEGMENT}(?:\.{_PATH_SEGMENT})*: \S")



# =========================================================================== IMU frame decoder
# Warm the compiled kernels (numba CRC) up front: a first call that compiles must not count
# against hypothesis' per-case deadline.
FrameDecoder().feed(encode_frames([[0.0, 0.0, 0.0]] * 3, [[0.0, 0.0, 9.8]] * 3, [0, 1, 2], [0, 1000, 2000]))

def _frames(n: int, seed_: int) -> list[bytes]:
    rng = np.random.default_rng(seed_)
    data = encode_frames(rng.normal(0, 1e-5, (n, 3)), rng.normal(0, 0.05, (n, 3)),
                         np.arange(n) + int(rng.integers(0, 128)), 1000 * np.arange(n) + int(rng.integers(0, 2**32)),
                         status=0x77, temperature_c=float(rng.normal(25, 5)))
    return [data[i * FRAME_SIZE:(i + 1) * FRAME_SIZE] for i in range(n)]


def _flip_bits(frame: bytes, positions: list[int]) -> bytes:
    b = bytearray(frame)
    for p in positions:
        b[(p // 8) % FRAME_SIZE] ^= 1 << (p % 8)
    return bytes(b)


# A stream segment: ("good", i) an intact frame; ("bad", bytes) damage that must be discarded.
_segment = st.one_of(
    st.just(("good",)),
    st.tuples(st.just("flip"), st.lists(st.integers(0, FRAME_SIZE * 8 - 1), min_size=1, max_size=3, unique=True)),
    st.tuples(st.just("cut"), st.integers(1, FRAME_SIZE - 1)),
    st.tuples(st.just("garbage"), st.binary(min_size=1, max_size=300)),
    st.tuples(st.just("headers"), st.integers(1, 20)),  # runs of bare headers: worst case for the resync
)


def _crc32_mpeg2(data: bytes) -> int:
    """CRC-32/MPEG-2 bit by bit (poly 0x04C11DB7, init 0xFFFFFFFF, not reflected, no xor-out)."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte << 24
        for _ in range(8):
            crc = (((crc << 1) ^ 0x04C11DB7) if crc & 0x80000000 else (crc << 1)) & 0xFFFFFFFF
    return crc


def _reference_scan(data: bytes) -> list[int]:
    """Offsets of the frames a byte-stream reader can find, from the frame spec alone: at each
    offset, a header, reserved status bits 3 and 7 clear and a good CRC make a frame (skip it
    whole); anything else moves one byte on."""
    offsets, i = [], 0
    while i + FRAME_SIZE <= len(data):
        frame = data[i:i + FRAME_SIZE]
        if (frame[:4] == HEADER and not frame[28] & 0x88
                and _crc32_mpeg2(frame[:36]) == int.from_bytes(frame[36:], "big")):
            offsets.append(i)
            i += FRAME_SIZE
        else:
            i += 1
    return offsets


def _split(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


def _feed_all(decoder: FrameDecoder, chunks: list[bytes]) -> list[np.ndarray]:
    out = []
    for chunk in chunks:
        # _feed, not feed: feed() swallows any exception (defensively) and would hide a bug
        block = decoder._feed(chunk)
        assert block.samples.dtype == IMU_SAMPLE_DTYPE
        out.append(block.samples)
    return out


@fuzz_settings(300)
@given(segments=st.lists(_segment, min_size=1, max_size=40), cuts=st.lists(st.integers(0, 1 << 16), max_size=12),
       seed_=st.integers(0, 2**31))
# found by the 10^5-case run: frame 6's last CRC byte is 0xFE, so cut at 39 it is completed by the next header
@example(segments=[("good",)] * 6 + [("cut", 39), ("good",), ("good",), ("good",)], cuts=[], seed_=2**31)
@example(segments=[("good",)] * 6 + [("cut", 39), ("flip", [8]), ("good",), ("good",)], cuts=[], seed_=2**31)
def test_imu_decoder_recovers_every_intact_frame_and_counts_the_rest(segments, cuts, seed_):
    sent = _frames(len(segments) + 1, seed_)
    frames = iter(sent)
    parts, intact, damaged = [], [], 0
    for seg in segments:
        frame = next(frames)
        if seg[0] == "good":
            intact.append((sum(map(len, parts)), frame))
            parts.append(frame)
            continue
        if seg[0] == "flip":
            bad = _flip_bits(frame, seg[1])
        elif seg[0] == "cut":
            bad = frame[: seg[1]]
        elif seg[0] == "headers":
            bad = HEADER * seg[1]
        else:
            bad = seg[1]
        parts.append(bad)
        damaged += len(bad)
    data = b"".join(parts)
    decoder = FrameDecoder()
    with no_hang():
        blocks = _feed_all(decoder, _split(data, cuts))
    got = np.concatenate(blocks) if blocks else np.zeros(0, IMU_SAMPLE_DTYPE)
    c = decoder.counters
    # every byte is accounted for: in a good frame, discarded, or kept as a possible frame start
    assert c.frames * FRAME_SIZE + c.discarded_bytes + decoder.pending_bytes == len(data)
    assert c.frames == len(got)
    # The decoder finds exactly the frames the spec says are in the stream. Those are the intact ones,
    # plus a rare one the damage cannot hide: a frame cut short whose lost tail happens to equal the
    # bytes that follow it on the wire (e.g. a last CRC byte 0xFE before the next header) is whole
    # again, byte for byte, and the frame it borrowed from then lacks its start.
    offsets = _reference_scan(data)
    found = [data[i:i + FRAME_SIZE] for i in offsets]
    assert len(got) == len(found), (c, len(got), len(found))
    # no corrupt sample reaches nav: every frame found is one that was sent (a CRC-32 catches every
    # <= 3-bit flip) ...
    assert set(found) <= set(sent)
    # ... and no intact frame is lost unless an earlier whole frame covers its first bytes
    covered = [(i, i + FRAME_SIZE) for i in offsets]
    for start, frame in intact:
        assert start in offsets or any(a < start < b for a, b in covered), start
    if found:
        expected = np.frombuffer(b"".join(found), np.uint8).reshape(-1, FRAME_SIZE)
        want = expected.view(">f4")[:, 1:4].astype(np.float32)
        assert np.array_equal(got["dtheta_rad"].astype(np.float32), want)
        assert np.array_equal(got["sequence"], expected[:, 29])
    if damaged:
        assert c.discarded_bytes + decoder.pending_bytes == len(data) - FRAME_SIZE * len(found)
        assert c.resyncs >= 1 or decoder.pending_bytes == damaged


@fuzz_settings(300)
@given(data=st.binary(max_size=4000), cuts=st.lists(st.integers(0, 4000), max_size=10))
def test_imu_decoder_never_raises_on_random_bytes(data, cuts):
    decoder = FrameDecoder()
    with no_hang():
        blocks = _feed_all(decoder, _split(data, cuts))
    c = decoder.counters
    assert c.frames * FRAME_SIZE + c.discarded_bytes + decoder.pending_bytes == len(data)
    assert sum(len(b) for b in blocks) == c.frames
    assert decoder.pending_bytes < FRAME_SIZE or decoder.pending_bytes == 0 or \
        bytes(decoder._pending[:4]) == HEADER[: min(4, decoder.pending_bytes)]


# =========================================================================== NMEA
def _checksum(body: str) -> str:
    return "%02X" % reduce(lambda a, b: a ^ b, body.encode("latin-1"), 0)


_hhmmss = st.builds(lambda h, m, s, cs: f"{h:02d}{m:02d}{s:02d}.{cs:02d}",
                    st.integers(0, 23), st.integers(0, 59), st.integers(0, 59), st.integers(0, 99))
_num = st.one_of(st.just(""), st.floats(-1e6, 1e6, allow_nan=False).map(lambda x: f"{x:.4f}"),
                 st.integers(-999, 9999).map(str), st.text("0123456789.-+eE", max_size=8))
_field = st.one_of(_num, st.text(st.characters(min_codepoint=32, max_codepoint=126, exclude_characters="$*,\r\n"),
                                 max_size=6))


@st.composite
def _sentence_body(draw):
    talker = draw(st.sampled_from(["GP", "GN", "GL", "GA", "P", "XX"]))
    kind = draw(st.sampled_from(["GGA", "RMC", "VTG", "ZDA", "GST", "GSV", "GSA", "TXT", "ABC", "HDT", "THS",
                                 "ASHR"]))
    if kind == "ASHR":
        talker = draw(st.sampled_from(["P", "P", "P", "GP"]))  # PASHR, mostly
    t = draw(_hhmmss)
    if kind == "GGA":
        fields = [t, draw(_num), draw(st.sampled_from(["N", "S", ""])), draw(_num), draw(st.sampled_from(["E", "W", ""])),
                  draw(st.sampled_from(["0", "1", "2", "3", "4", "5", "6", "7", "8", "9", "", "x"])),
                  draw(_num), draw(_num), draw(_num), "M", draw(_num), "M", "", ""]
    elif kind == "RMC":
        fields = [t, draw(st.sampled_from(["A", "V", ""])), draw(_num), "N", draw(_num), "E", draw(_num), draw(_num),
                  draw(st.builds(lambda d, m, y: f"{d:02d}{m:02d}{y:02d}", st.integers(0, 40), st.integers(0, 14),
                                 st.integers(0, 99))), "", "", "A"]
    elif kind == "ZDA":
        fields = [t, draw(st.integers(0, 40).map(lambda d: f"{d:02d}")), draw(st.integers(0, 14).map(lambda m: f"{m:02d}")),
                  draw(st.integers(1, 9999).map(lambda y: f"{y:04d}")), "00", "00"]
    elif kind == "HDT":
        fields = [draw(_num), draw(st.sampled_from(["T", "", "M"]))]
    elif kind == "THS":
        fields = [draw(_num), draw(st.sampled_from(["A", "E", "M", "S", "V", "", "x"]))]
    elif kind == "ASHR":  # the published layout: time, heading, T, roll, pitch, heave, 3 accuracies, 2 flags
        fields = [draw(st.one_of(_hhmmss, _hhmmss.map(lambda x: x + "0"))), draw(_num), "T", draw(_num), draw(_num),
                  draw(_num), draw(_num), draw(_num), draw(_num),
                  draw(st.sampled_from(["0", "1", "2", "4", "", "x", "-1"])),
                  draw(st.sampled_from(["0", "1", "3", "", "y"]))]
        if draw(st.booleans()):  # short or long
            fields = fields[:draw(st.integers(0, len(fields)))] + draw(st.lists(_field, max_size=3))
    else:
        fields = draw(st.lists(_field, max_size=20))
        if kind in ("VTG", "GST"):
            fields = [t if kind == "GST" else draw(_num), *fields]
    if draw(st.booleans()):  # mangle one field
        i = draw(st.integers(0, max(0, len(fields) - 1)))
        if fields:
            fields[i] = draw(_field)
    return f"{talker}{kind}," + ",".join(fields)


@st.composite
def _nmea_line(draw):
    kind = draw(st.sampled_from(["valid", "valid", "valid", "bad_checksum", "no_checksum", "junk_prefix", "junk",
                                 "long", "blank"]))
    body = draw(_sentence_body())
    if kind == "valid":
        return f"${body}*{_checksum(body)}\r\n".encode("latin-1"), kind
    if kind == "bad_checksum":
        good = int(_checksum(body), 16)
        wrong = draw(st.integers(0, 255).filter(lambda x: x != good))
        return f"${body}*{wrong:02X}\r\n".encode("latin-1"), kind
    if kind == "no_checksum":
        return f"${body}\r\n".encode("latin-1"), kind
    if kind == "junk_prefix":
        junk = draw(st.binary(min_size=1, max_size=20).filter(lambda b: b"$" not in b and b"\n" not in b))
        return junk + f"${body}*{_checksum(body)}\r\n".encode("latin-1"), kind
    if kind == "long":
        return draw(st.binary(min_size=1, max_size=64)) * (MAX_LINE_BYTES // 8), kind  # no line end in sight
    if kind == "blank":
        return b"\r\n", kind
    return draw(st.binary(max_size=120)) + b"\n", kind


@fuzz_settings(200)
@given(lines=st.lists(_nmea_line(), min_size=1, max_size=30), cuts=st.lists(st.integers(0, 1 << 15), max_size=10))
def test_nmea_reader_never_raises_and_counts_every_line(lines, cuts):
    gps = NmeaGps("loop://")
    data = b"".join(line for line, _ in lines)
    fixes: list[GpsFix] = []
    with no_hang():
        for i, chunk in enumerate(_split(data, cuts)):
            fixes += gps.feed(chunk, received_time_s=float(i))
    c = gps.counters
    complete_lines = [ln.strip() for ln in data.split(b"\n")[:-1]]
    nonempty = sum(1 for ln in complete_lines if ln)
    # every complete non-blank line is counted at least once: a sentence, a bad checksum or unparsed
    assert c.sentences + c.bad_checksums + c.unparsed >= nonempty
    # nothing with a wrong checksum is accepted as a sentence
    valid = sum(1 for _, kind in lines if kind in ("valid", "junk_prefix"))
    randoms = sum(1 for _, kind in lines if kind in ("junk", "long"))
    assert c.sentences <= valid + randoms  # (random bytes may, rarely, hold a sentence)
    assert c.fixes == len(fixes)
    assert c.fixes >= 0 and c.invalid_fixes >= 0
    for fix in fixes:
        assert isinstance(fix.quality, FixQuality)
        assert math.isfinite(fix.time_s)
        assert fix.valid == (fix.quality != FixQuality.INVALID)
        if fix.valid:
            assert math.isfinite(fix.lat_rad) and math.isfinite(fix.lon_rad)
        # a heading is on the compass or absent; roll and pitch finite or absent
        assert fix.heading_rad is None or 0.0 <= fix.heading_rad < 2 * math.pi
        assert fix.heading_roll_rad is None or math.isfinite(fix.heading_roll_rad)
        assert fix.heading_pitch_rad is None or math.isfinite(fix.heading_pitch_rad)
        assert isinstance(fix.heading_valid, bool) and (not fix.heading_valid or fix.heading_rad is not None)


@fuzz_settings(200)
@given(data=st.binary(max_size=3000), cuts=st.lists(st.integers(0, 3000), max_size=10))
def test_nmea_reader_never_raises_on_random_bytes(data, cuts):
    gps = NmeaGps("loop://")
    with no_hang():
        for i, chunk in enumerate(_split(data, cuts)):
            gps.feed(chunk, received_time_s=float(i))
    assert len(gps._buffer) <= MAX_LINE_BYTES


# =========================================================================== CAN status decoding
DBC = load_dbc()
DBC_IDS = {m.frame_id for m in DBC.messages}
STATUS_ID = DBC.get_message_by_name("TT_Status").frame_id
STATE_ID = DBC.get_message_by_name("TT_State").frame_id


class _FixedClock:
    def __init__(self):
        self.t = 100.0

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += seconds


def _driver() -> tuple[Turntable920E, can.BusABC]:
    channel = f"fuzz-{uuid.uuid4().hex}"
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    driver = Turntable920E(interface="virtual", channel=channel, clock=_FixedClock(), heartbeat="off")
    return driver, peer


_can_id = st.one_of(st.sampled_from(sorted(DBC_IDS)), st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF))


@st.composite
def _can_message(draw):
    extended = draw(st.booleans()) if draw(st.integers(0, 4)) == 0 else False
    arbitration_id = draw(_can_id) if extended else draw(_can_id) & 0x7FF
    fd = draw(st.integers(0, 9)) == 0
    remote = not fd and draw(st.integers(0, 9)) == 0
    error = draw(st.integers(0, 19)) == 0
    length = draw(st.sampled_from([0, 1, 7, 8, 8, 8, 8, 9, 12, 64]) if fd else st.sampled_from([0, 1, 4, 7, 8, 8, 8, 8]))
    data = b"" if remote else draw(st.binary(min_size=length, max_size=length))
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, is_remote_frame=remote,
                       is_error_frame=error, is_fd=fd, data=data, dlc=length, check=False)


def _counted_once(c) -> int:
    return c.status_frames + c.state_frames + c.unknown_id + c.foreign_frames + c.bad_dlc + c.decode_errors + \
        c.out_of_range


@fuzz_settings(200)
@given(messages=st.lists(_can_message(), min_size=1, max_size=50))
def test_turntable_receive_path_counts_every_frame_once(messages):
    driver, peer = _driver()
    try:
        with no_hang():
            for msg in messages:
                driver._handle(msg)
            driver.poll()
        c = driver.counters
        assert c.frames == len(messages)
        assert _counted_once(c) == c.frames, c
        accepted = [m for m in messages if not (m.is_extended_id or m.is_remote_frame or m.is_error_frame or m.is_fd)
                    and m.arbitration_id in (STATUS_ID, STATE_ID) and len(m.data) == 8]
        assert c.status_frames + c.state_frames + c.out_of_range + c.decode_errors == len(accepted)
        status = driver.status()
        if status is not None:
            assert 0.0 <= status.angle_rad < 2 * math.pi
            assert isinstance(status.mode, TableMode)
            assert math.isfinite(status.rate_rad_s) and math.isfinite(status.time_s)
    finally:
        driver.close()
        peer.shutdown()


@fuzz_settings(60)
@given(messages=st.lists(_can_message().filter(lambda m: not m.is_fd), min_size=1, max_size=30))
def test_turntable_receive_path_through_a_virtual_bus(messages):
    driver, peer = _driver()
    try:
        with no_hang():
            for msg in messages:
                peer.send(msg)
            driver.poll()
            driver.poll()
        assert driver.counters.frames == len(messages)
        assert _counted_once(driver.counters) == len(messages)
    finally:
        driver.close()
        peer.shutdown()


@fuzz_settings(200)
@given(frames=st.lists(st.tuples(st.integers(0, 0x7FF).filter(lambda i: i not in DBC_IDS),
                                 st.binary(min_size=0, max_size=8)), min_size=1, max_size=40))
def test_turntable_driver_ignores_ids_outside_its_dbc(frames):
    driver, peer = _driver()
    try:
        for arbitration_id, data in frames:
            driver._handle(can.Message(arbitration_id=arbitration_id, is_extended_id=False, data=data))
        # the same payloads under extended ids equal to the DBC's ids are foreign too
        for arbitration_id, data in frames:
            driver._handle(can.Message(arbitration_id=STATE_ID, is_extended_id=True, data=b"\xff" * 8))
        c = driver.counters
        assert c.unknown_id == 2 * len(frames)
        assert c.status_frames == c.state_frames == 0
        assert driver.status() is None and driver._state is None
        assert driver.faults == TableFault.NONE and not driver.events
        assert not driver.poll()
    finally:
        driver.close()
        peer.shutdown()


def test_turntable_out_of_range_values_are_rejected_and_counted():
    driver, peer = _driver()
    try:
        status = DBC.get_message_by_name("TT_Status")
        bad_angle = (4_000_000).to_bytes(8, "little")  # raw 4e6 * 1e-4 = 400 deg
        driver._handle(can.Message(arbitration_id=STATUS_ID, is_extended_id=False, data=bad_angle))
        bad_mode = (7).to_bytes(8, "little")  # Mode 7: no such mode
        driver._handle(can.Message(arbitration_id=STATE_ID, is_extended_id=False, data=bad_mode))
        short = status.encode({"Angle_deg": 10.0, "Rate_dps": 1.0, "TimeStamp_ms": 5.0})[:7]
        driver._handle(can.Message(arbitration_id=STATUS_ID, is_extended_id=False, data=short))
        c = driver.counters
        assert (c.out_of_range, c.bad_dlc, c.status_frames, c.state_frames) == (2, 1, 0, 0)
        assert driver.status() is None
    finally:
        driver.close()
        peer.shutdown()


# =========================================================================== heartbeat gate (emulator)
class _EmuRig:
    def __init__(self):
        channel = f"hb-{uuid.uuid4().hex}"
        self.emu_bus = can.Bus(interface="virtual", channel=channel)
        self.host = can.Bus(interface="virtual", channel=channel)
        self.emulator = TurntableEmulator(self.emu_bus, seed=1)
        self.t = 0.0
        self.counter = 0
        self.hb = 0
        self.cmd = DBC.get_message_by_name("TT_Command")
        self.beat = DBC.get_message_by_name("TT_Heartbeat")

    def advance(self, dt: float) -> None:
        self.t += dt
        self.emulator.step(self.t)
        while self.host.recv(timeout=0) is not None:
            pass

    def heartbeat(self) -> None:
        self.host.send(can.Message(arbitration_id=self.beat.frame_id, is_extended_id=False,
                                   data=self.beat.encode({"Counter": self.hb & 0xFF})))
        self.hb += 1
        self.emulator.step(self.t)

    def command(self, mode: TableMode, rate_dps: float = 5.0, position_deg: float = 90.0, reset: bool = False) -> None:
        self.counter = (self.counter + 1) & 0xF
        if self.counter == self.emulator._ack_counter:  # that would be a retry (acked, not executed)
            self.counter = (self.counter + 1) & 0xF
        self.host.send(can.Message(arbitration_id=self.cmd.frame_id, is_extended_id=False, data=self.cmd.encode({
            "Mode": int(mode), "FaultReset": int(reset), "Counter": self.counter, "RateDemand_dps": rate_dps,
            "PositionDemand_deg": position_deg, "AccelLimit_dps2": 10.0})))
        self.emulator.step(self.t)

    def close(self):
        self.emu_bus.shutdown()
        self.host.shutdown()


MOTION = (TableMode.RATE, TableMode.POSITION, TableMode.RELATIVE)


def test_emulator_accepts_motion_only_while_a_heartbeat_is_alive():
    rig = _EmuRig()
    try:
        rig.command(TableMode.RATE)  # never a heartbeat: refused
        assert rig.emulator.counters.commands_accepted == 0 and rig.emulator.counters.commands_rejected == 1
        rig.advance(0.05)
        assert rig.emulator.angle_rate()[1] == 0.0
        for _ in range(5):
            rig.heartbeat()
            rig.advance(0.1)
        rig.command(TableMode.RATE)  # heartbeat alive: accepted
        assert rig.emulator.counters.commands_accepted == 1
        rig.advance(0.3)
        assert rig.emulator.angle_rate()[1] != 0.0
        rig.advance(0.6)  # heartbeat silent > 0.5 s: watchdog stops the table, motion refused
        rejected = rig.emulator.counters.commands_rejected
        rig.command(TableMode.POSITION)
        assert rig.emulator.counters.commands_accepted == 1
        assert rig.emulator.counters.commands_rejected == rejected + 1
        rig.advance(5.0)
        assert rig.emulator.angle_rate()[1] == 0.0
        assert rig.emulator.faults & TableFault.WATCHDOG
    finally:
        rig.close()


@fuzz_settings(150)
@given(events=st.lists(st.tuples(st.sampled_from(["beat", "beat", "move", "stop", "reset"]),
                                 st.floats(0.0, 0.9)), min_size=1, max_size=40))
def test_emulator_never_executes_a_motion_command_without_a_live_heartbeat(events):
    rig = _EmuRig()
    try:
        last_beat = -math.inf
        with no_hang():
            for kind, dt in events:
                rig.advance(dt)
                if kind == "beat":
                    rig.heartbeat()
                    last_beat = rig.t
                    continue
                before = rig.emulator.counters.commands_accepted
                if kind == "move":
                    rig.command(TableMode.RATE)
                elif kind == "stop":
                    rig.command(TableMode.STOP)
                else:
                    rig.command(TableMode.STOP, reset=True)
                executed = rig.emulator.counters.commands_accepted > before
                if kind == "move" and executed:
                    assert rig.t - last_beat < rig.emulator.watchdog_timeout_s + 1e-9
                if kind != "move":
                    assert executed  # stopping is always allowed
    finally:
        rig.close()


# =========================================================================== loaders
def _toml_str(text: str) -> str:
    """A TOML basic string (escapes for quote, backslash and the control characters TOML forbids)."""
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append("\\u%04X" % ord(ch))
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


_toml_key = _toml_str


def to_toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, list):
        return "[" + ", ".join(to_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {to_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(doc: dict) -> str:
    return "".join(f"{_toml_key(k)} = {to_toml_value(v)}\n" for k, v in doc.items())


_ident = st.from_regex(r"\A[a-z_][a-z0-9_]{0,12}\Z", fullmatch=True)
_toml_scalar = st.one_of(
    st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20), st.sampled_from(["72h", "10m", "90s", "1.5d", "0s", "-1h", "harbin-fog", "paper-group1",
                                           "ideal", "nope.toml", "../x.toml", "eight-sequence", "back-and-forth",
                                           "continuous", "abort", "retry", "skip-leg"]),
    st.sampled_from([0, 1, -1, 0.0, 0.005, 0.1, 7, 21.6, 90, 100, 200, 360, 1e308, -1e308, 5e-324]),
)
_toml_value = st.recursive(_toml_scalar, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                                  st.dictionaries(_ident, inner, max_size=5)),
                           max_leaves=12)

BASE_CAMPAIGN = tomllib.loads(CAMPAIGN_FILE.read_text())
_CAMPAIGN_PATHS = [
    (), ("name",), ("description",), ("on_fault",), ("retries",), ("site",), ("site", "lat_deg"), ("site", "lon_deg"),
    ("site", "height_m"), ("site", "heading_deg"), ("imu",), ("imu", "rate_hz"), ("imu", "spec"), ("alignment",),
    ("alignment", "duration"), ("logging",), ("logging", "raw_serial"), ("devices",), ("legs",), ("legs", 0),
    ("legs", 0, "rate_dps"), ("legs", 0, "accel_dps2"), ("legs", 0, "dwell_s"), ("legs", 0, "duration"),
    ("legs", 0, "scheme"), ("legs", 0, "positions_deg"), ("legs", 0, "imu_spec"), ("legs", 1, "rate_dps"),
]


def _mutate(doc, path, action, value, key):
    node = doc
    for p in path[:-1]:
        if isinstance(node, dict) and p in node:
            node = node[p]
        elif isinstance(node, list) and isinstance(p, int) and p < len(node):
            node = node[p]
        else:
            return
    last = path[-1] if path else None
    if not path:
        target = node
    # a TOML table's keys are strings: a list index into what a mutation turned into a table is void
    elif (isinstance(node, dict) and isinstance(last, str)) or (
            isinstance(node, list) and isinstance(last, int) and last < len(node)):
        target = node
    else:
        return
    if action == "add" and isinstance(target, dict):
        inner = target.get(last) if path else target
        if isinstance(inner, dict):
            inner[key] = value
        return
    if not path:
        return
    if action == "set":
        target[last] = value
    elif action == "delete" and isinstance(target, dict):
        target.pop(last, None)


_mutation = st.tuples(st.sampled_from(_CAMPAIGN_PATHS), st.sampled_from(["set", "set", "set", "delete", "add"]),
                      _toml_value, _ident)


def _check_campaign_outcome(load):
    try:
        campaign = load()
    except CampaignError as exc:
        message = str(exc)
        assert FIELD_PATH.match(message), f"message does not start with a field path: {message!r}"
        return None
    assert campaign.legs
    for leg in campaign.legs:
        assert math.isfinite(leg.rate_dps) and leg.duration_s > 0 and math.isfinite(leg.duration_s)
    return campaign


@fuzz_settings(150)
@given(mutations=st.lists(_mutation, min_size=1, max_size=6))
def test_campaign_from_dict_rejects_with_the_field_named(mutations, tmp_path):
    doc = copy.deepcopy(BASE_CAMPAIGN)
    doc["legs"].append(dict(doc["legs"][0]))
    for path, action, value, key in mutations:
        _mutate(doc, path, action, value, key)
    with no_hang():
        _check_campaign_outcome(lambda: campaign_from_dict(doc, "fuzz.toml", "", tmp_path))


@fuzz_settings(100)
@given(mutations=st.lists(_mutation, min_size=1, max_size=6))
@example(mutations=[(("legs",), "set", {}, "_"), (("legs", 0), "set", [], "_")])  # once made a key 0
def test_load_campaign_from_random_toml_documents(mutations, tmp_path_factory):
    doc = copy.deepcopy(BASE_CAMPAIGN)
    for path, action, value, key in mutations:
        _mutate(doc, path, action, value, key)
    text = to_toml(doc)
    assert tomllib.loads(text).keys() == doc.keys()  # the serialiser writes what we meant
    path = tmp_path_factory.mktemp("campaign") / "fuzz.toml"
    path.write_text(text, encoding="utf-8")
    with no_hang():
        _check_campaign_outcome(lambda: load_campaign(path))


@fuzz_settings(300)
@given(edits=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 40), st.text(max_size=10)), min_size=1,
                      max_size=5))
def test_load_campaign_from_mangled_text(edits, tmp_path_factory):
    text = CAMPAIGN_FILE.read_text()
    for pos, cut, insert in edits:
        pos %= len(text) + 1
        text = text[:pos] + insert + text[pos + cut:]
    path = tmp_path_factory.mktemp("campaign") / "mangled.toml"
    path.write_text(text, encoding="utf-8")
    with no_hang():
        _check_campaign_outcome(lambda: load_campaign(path))


_SPEC_KEYS = {
    "gyro": ["bias_dph", "scale_factor_ppm", "scale_factor_asym_ppm", "installation_arcsec", "arw_dpsh",
             "bias_instability_dph", "bias_instability_tau_s", "quantization_urad", "range_dps", "bias", "arw"],
    "accel": ["bias_ug", "scale_factor_ppm", "misalignment_arcsec", "vrw_ugpsqrthz", "bias_instability_ug",
              "bias_instability_tau_s", "quantization_umps", "range_g", "bias_mps2"],
}
_spec_value = st.one_of(_toml_value, st.lists(st.floats(allow_nan=True), min_size=3, max_size=3),
                        st.dictionaries(st.sampled_from(["xy", "xz", "yx", "yz", "zx", "zy", "xx"]), _toml_scalar,
                                        max_size=6))


@st.composite
def _spec_doc(draw):
    doc = {}
    for section, keys in _SPEC_KEYS.items():
        if draw(st.booleans()):
            doc[section] = draw(st.dictionaries(st.sampled_from(keys), _spec_value, max_size=6))
    if draw(st.integers(0, 5)) == 0:
        doc[draw(_ident)] = draw(_toml_value)
    if draw(st.integers(0, 5)) == 0:
        doc["name"] = draw(_toml_value)
    if draw(st.integers(0, 5)) == 0 and doc:
        doc[draw(st.sampled_from(sorted(doc)))] = draw(_toml_value)  # a section that is not a table
    return doc


def _check_spec_outcome(load):
    try:
        spec = load()
    except SpecError as exc:
        message = str(exc)
        assert FIELD_PATH.match(message), f"message does not start with a field path: {message!r}"
        return None
    for name in ("gyro_bias", "gyro_scale_factor", "accel_bias", "gyro_installation", "accel_misalignment"):
        assert np.all(np.isfinite(getattr(spec, name)))
    assert spec.gyro_range > 0 and spec.accel_range > 0
    return spec


@fuzz_settings(200)
@given(doc=_spec_doc())
def test_imu_spec_from_random_dicts(doc):
    with no_hang():
        _check_spec_outcome(lambda: imu_errors_from_dict(doc))


@fuzz_settings(100)
@given(doc=_spec_doc())
def test_load_imu_spec_from_random_toml_documents(doc, tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "fuzz.toml"
    path.write_text(to_toml(doc), encoding="utf-8")
    with no_hang():
        _check_spec_outcome(lambda: load_imu_spec(path))


# =========================================================================== MCAP run logs
def _imu_block(first: int, n: int) -> ImuBlock:
    s = np.zeros(n, IMU_SAMPLE_DTYPE)
    i = first + np.arange(n)
    s["device_time_s"] = i / 200.0
    s["dtheta_rad"] = 1e-6
    s["dv_mps"] = 0.049
    s["sequence"] = i % 128
    s["status"] = 0x77
    s["temperature_c"] = 25.0
    return ImuBlock(s)


class _LogBytes(bytes):
    def __repr__(self) -> str:  # hypothesis prints the arguments of a failing case
        return f"<run log, {len(self)} bytes>"


@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> bytes:
    """A small run log with several chunks and every channel kind, as bytes."""
    path = tmp_path_factory.mktemp("mcap") / "leg.mcap"
    with RunLogWriter(path, imu_spec={"gyro": {"bias_dph": 0.01}}, metadata={"leg": "1"},
                      chunk_size_bytes=2048) as log:
        for k in range(6):
            log.write_imu_block(_imu_block(200 * k, 200))
            log.write_table_status([TableStatus(k + j / 100, 0.1 * j, 0.1, TableMode.RATE) for j in range(100)])
            log.write_gps_fixes(GpsFix(float(k), 0.79, 2.2, 10.0, quality=FixQuality.GPS))
            log.write_nav_solutions([NavSolution(k + j / 10, 0.79, 2.2, 10.0, (0.0, 0.0, 0.0), 0.0, 0.0, 0.1,
                                                 status=NavStatus.NAVIGATING) for j in range(10)])
            log.write_event(k + 0.5, f"event {k}")
            log.write_serial_chunk("imu", bytes(range(40)), k + 0.2)
    return _LogBytes(path.read_bytes())


def _read_everything(path: Path) -> None:
    """Every reader pass the viewer and the report use; a bad file may only raise NotMcapError."""
    reader = RunLogReader(path)
    report = reader.scan()
    assert "\n" not in (report.stop_reason or "")
    reader.topics()
    reader.metadata()
    reader.attachments()
    for _ in reader.values():
        pass
    for _ in reader.read(["/imu/block", "/table/status", "/nav/solution", "/gps/fix", "/events"]):
        pass
    for _ in reader.columns(["/imu/block", "/table/status"]):
        pass
    for gen in (reader.imu_blocks, reader.table_statuses, reader.gps_fixes, reader.nav_solutions, reader.events,
                reader.serial_chunks):
        for _ in gen():
            pass


_mcap_damage = st.one_of(
    st.tuples(st.just("truncate"), st.integers(0, 1 << 20)),
    st.tuples(st.just("flip"), st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(0, 7)), min_size=1, max_size=8)),
    st.tuples(st.just("overwrite"), st.integers(0, 1 << 20), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("zero"), st.integers(0, 1 << 20), st.integers(1, 4096)),
    st.tuples(st.just("delete"), st.integers(0, 1 << 20), st.integers(1, 512)),
)


def _damage(data: bytes, damage) -> bytes:
    b = bytearray(data)
    kind = damage[0]
    if not b:
        return b""
    if kind == "truncate":
        return bytes(b[: damage[1] % (len(b) + 1)])
    if kind == "flip":
        for pos, bit in damage[1]:
            b[pos % len(b)] ^= 1 << bit
    elif kind == "overwrite":
        pos = damage[1] % len(b)
        b[pos:pos + len(damage[2])] = damage[2]
    elif kind == "zero":
        pos = damage[1] % len(b)
        b[pos:pos + damage[2]] = bytes(len(b[pos:pos + damage[2]]))
    else:
        pos = damage[1] % len(b)
        del b[pos:pos + damage[2]]
    return bytes(b)


@fuzz_settings(25, share=0.1)
@given(damages=st.lists(_mcap_damage, min_size=1, max_size=3))
def test_run_log_reader_recovers_or_says_one_line(small_log, damages, tmp_path_factory):
    data = bytes(small_log)
    for d in damages:
        data = _damage(data, d)
    path = tmp_path_factory.mktemp("bad") / "leg.mcap"
    path.write_bytes(data)
    with no_hang():
        try:
            _read_everything(path)
        except NotMcapError as exc:
            assert "\n" not in str(exc)


def test_run_log_reader_truncated_at_every_record_boundary(small_log, tmp_path):
    """Every prefix of the log (stepping through it) is readable up to where it was cut."""
    path = tmp_path / "cut.mcap"
    step = max(1, len(small_log) // 40)
    for n in [*range(0, len(small_log), step), len(small_log) - 1, len(small_log)]:
        path.write_bytes(small_log[:n])
        with no_hang():
            _read_everything(path)
            report = RunLogReader(path).scan()
        assert report.readable_bytes <= n
        assert report.complete == (n == len(small_log))


def test_run_log_reader_refuses_a_file_that_is_not_mcap_in_one_line(tmp_path):
    path = tmp_path / "not.mcap"
    path.write_bytes(b"PK\x03\x04 this is a zip file\n" * 10)
    with pytest.raises(NotMcapError) as info:
        _read_everything(path)
    assert "\n" not in str(info.value)


# =========================================================================== config never executes code
_CODE_NAMES = {"eval", "exec", "execfile", "compile", "__import__"}
_BANNED_MODULES = {"pickle", "cPickle", "dill", "shelve", "marshal", "yaml", "jsonpickle", "cloudpickle"}


def _source_files():
    for package in ("bench", "drivers", "nav", "sim_backends"):
        yield from sorted((REPO / package).rglob("*.py"))


def _code_execution_sites(path: Path, root: Path = REPO) -> list[str]:
    """Calls of eval/exec/compile/__import__ (not attribute calls such as re.compile) and uses of
    pickle-like or YAML modules, from the token stream (comments and strings do not count)."""
    found = []
    tokens = [t for t in tokenize.generate_tokens(io.StringIO(path.read_text(encoding="utf-8")).readline)
              if t.type not in (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT)]
    for i, tok in enumerate(tokens):
        if tok.type != tokenize.NAME:
            continue
        prev = tokens[i - 1].string if i else ""
        nxt = tokens[i + 1].string if i + 1 < len(tokens) else ""
        if tok.string in _CODE_NAMES and nxt == "(" and prev not in (".", "def"):
            found.append(f"{path.relative_to(root)}:{tok.start[0]}: {tok.string}(")
        if tok.string in _BANNED_MODULES and (prev in ("import", "from") or nxt == "."):
            found.append(f"{path.relative_to(root)}:{tok.start[0]}: {tok.string}")
        if tok.string == "load" and prev == "." and i >= 2 and tokens[i - 2].string == "yaml":
            found.append(f"{path.relative_to(root)}:{tok.start[0]}: yaml.load")
    return found


def test_no_eval_exec_pickle_or_yaml_in_the_product():
    sites = [s for f in _source_files() for s in _code_execution_sites(f)]
    assert not sites, "code execution or unsafe deserialisation in the product:\n" + "\n".join(sites)


def test_code_scanner_finds_what_it_looks_for(tmp_path):
    sample = tmp_path / "sample.py"
    sample.write_text("import pickle\nx = eval('1')\nimport re\nre.compile('x')\n# exec(1)\ny = 'exec(2)'\n"
                      "import yaml\nyaml.load(s)\n")
    sites = _code_execution_sites(sample, root=tmp_path)
    assert sites == ["sample.py:1: pickle", "sample.py:2: eval(", "sample.py:7: yaml", "sample.py:8: yaml",
                     "sample.py:8: yaml.load"]


def test_configuration_is_read_with_tomllib_only():
    # every TOML file (IMU spec, calibration, campaign, devices, faults) is read by nav.imu_spec.read_toml
    assert "tomllib.loads(text)" in (REPO / "nav" / "imu_spec.py").read_text()
    for loader in ("bench/run/campaign.py", "bench/rig/device_config.py", "bench/rig/faults.py", "nav/calibration.py"):
        assert "read_toml(path, " in (REPO / loader).read_text(), loader
    # a TOML document cannot hold code: a campaign with a Python expression is just a string or an error
    doc = copy.deepcopy(BASE_CAMPAIGN)
    doc["name"] = "__import__('os').system('touch /tmp/rsins-pwned')"
    doc["legs"][0]["rate_dps"] = "__import__('os').getpid()"
    with pytest.raises(CampaignError, match=r"^legs\[0\]\.rate_dps: expected a number, got a string"):
        campaign_from_dict(doc)
    assert not Path("/tmp/rsins-pwned").exists()


# =========================================================================== bugs found here, now fixed
def _gga(t: str) -> bytes:
    body = f"GPGGA,{t},4542.0000,N,12636.0000,E,1,08,0.9,10.0,M,0.0,M,,"
    return f"${body}*{_checksum(body)}\r\n".encode()


def _zda(t: str, year: int) -> bytes:
    body = f"GPZDA,{t},01,01,{year:04d},00,00"
    return f"${body}*{_checksum(body)}\r\n".encode()


def test_nmea_zda_year_one_after_midnight_does_not_raise():
    gps = NmeaGps("loop://")
    gps.feed(_gga("235959.00"), 1.0)
    gps.feed(_gga("000001.00"), 2.0)  # day offset 1, no date seen yet
    gps.feed(_zda("000002.00", 1), 3.0)  # hostile/garbled year 0001
    gps.feed(_gga("000002.00"), 3.0)  # completes the epoch -> OverflowError today
    assert gps.counters.sentences == 4


def test_nmea_implausible_dates_do_not_move_fix_time_by_millennia():
    gps = NmeaGps("loop://")
    times = []
    for i, year in enumerate((2024, 9999, 1, 2024)):
        t = f"00000{i}.00"
        gps.feed(_zda(t, year), float(i))
        times += [f.time_s for f in gps.feed(_gga(t), float(i))]
    assert times and all(abs(b - a) < 2 * 86400 for a, b in zip(times, times[1:])), times


@pytest.mark.parametrize("key, path", [("0name", "0name"), ("a b: c", '"a b: c"'), ("legs.x", '"legs.x"'),
                                       ('q"uote', '"q\\"uote"')])
def test_an_unknown_key_is_named_as_toml_writes_it(key, path):
    """Found at 1e5 cases: a key TOML allows but our path pattern did not ("0name", a quoted key
    with a colon) must still be named unambiguously: bare when TOML allows it, else quoted."""
    doc = copy.deepcopy(BASE_CAMPAIGN)
    doc[key] = 1
    with pytest.raises(CampaignError) as exc:
        campaign_from_dict(doc)
    assert str(exc.value).startswith(f"{path}: unknown key"), str(exc.value)
    assert FIELD_PATH.match(str(exc.value))
    with pytest.raises(SpecError) as exc:
        imu_errors_from_dict({"gyro": {key: 1.0}})
    assert str(exc.value).startswith(f"gyro.{path}: unknown key"), str(exc.value)


def test_campaign_huge_integer_is_a_campaign_error():
    doc = copy.deepcopy(BASE_CAMPAIGN)
    doc["legs"][0]["rate_dps"] = 10**400
    with pytest.raises(CampaignError, match=r"^legs\[0\]\.rate_dps: "):
        campaign_from_dict(doc)


def test_imu_spec_huge_integer_is_a_spec_error(tmp_path):
    path = tmp_path / "huge.toml"
    path.write_text("[gyro]\nbias_dph = " + "9" * 400 + "\n")
    with pytest.raises(SpecError, match=r"^gyro\.bias_dph: "):
        load_imu_spec(path)


def test_campaign_file_not_utf8_is_a_campaign_error(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(CAMPAIGN_FILE.read_bytes() + b"\n# rate 7\xb0/s\n")
    with pytest.raises(CampaignError, match=r"^campaign: "):
        load_campaign(path)


@pytest.mark.parametrize("case", ["latin1", "nul"])
def test_imu_spec_unreadable_file_is_a_spec_error(tmp_path, case):
    if case == "latin1":
        path = tmp_path / "latin1.toml"
        path.write_bytes(b"[gyro]\n# 0.01\xb0/h\nbias_dph = 0.01\n")
    else:
        path = tmp_path / "a\x00b.toml"
    with pytest.raises(SpecError, match=r"^imu: "):
        load_imu_spec(path)


def test_campaign_imu_spec_with_nul_is_a_campaign_error():
    doc = copy.deepcopy(BASE_CAMPAIGN)
    doc["imu"]["spec"] = "x\x00.toml"
    with pytest.raises(CampaignError, match=r"^imu\.spec: "):
        campaign_from_dict(doc)
