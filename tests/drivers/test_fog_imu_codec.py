"""FOG IMU frame codec: layout, CRC, round trip, and a decoder that survives anything."""
from __future__ import annotations

import struct
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.fog_imu.codec import (
    FRAME_SIZE,
    HEADER,
    FrameDecoder,
    crc32_mpeg2,
    crc32_mpeg2_rows,
    decode_frames,
    encode_frames,
)
from drivers.interfaces import IMU_SAMPLE_DTYPE

FRAME_STRUCT = struct.Struct(">4s3f3fBBhII")  # independent of the codec's numpy dtype


def reference_crc32_mpeg2(data: bytes) -> int:
    """Bit-by-bit CRC-32/MPEG-2, written from the definition (no table)."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte << 24
        for _ in range(8):
            crc = ((crc << 1) ^ 0x04C11DB7) if crc & 0x80000000 else (crc << 1)
            crc &= 0xFFFFFFFF
    return crc


def reference_frame_ok(frame: bytes) -> bool:
    return (
        len(frame) == FRAME_SIZE
        and frame[:4] == HEADER
        and reference_crc32_mpeg2(frame[:36]) == struct.unpack(">I", frame[36:])[0]
        and frame[28] & 0x88 == 0
        and frame[29] < 128
    )


def make_frames(n: int, seed: int = 0, t0_us: int = 1000, period_us: int = 1000, seq0: int = 0):
    rng = np.random.default_rng(seed)
    dtheta = rng.normal(0, 1e-4, (n, 3))
    dv = rng.normal(0, 1e-2, (n, 3))
    seq = (seq0 + np.arange(n)) % 128
    t_us = t0_us + period_us * np.arange(n, dtype=np.int64)
    status = np.full(n, 0x77)
    temp = 20.0 + 0.01 * np.arange(n)
    data = encode_frames(dtheta, dv, seq, t_us, status, temp)
    return data, dtheta, dv, seq, t_us


def frame_key(sample) -> tuple:
    """Identity of a decoded sample (values at float32 precision, as on the wire)."""
    return (
        tuple(np.float32(sample["dtheta_rad"]).tolist()),
        tuple(np.float32(sample["dv_mps"]).tolist()),
        int(sample["sequence"]),
        int(sample["status"]),
        round(float(sample["device_time_s"]) * 1e6),
    )


def wire_key(frame: bytes) -> tuple:
    f = FRAME_STRUCT.unpack(frame)
    return (tuple(np.float32(f[1:4]).tolist()), tuple(np.float32(f[4:7]).tolist()), f[8], f[7], f[10])


# --------------------------------------------------------------------------- CRC
def test_crc_check_value():
    assert reference_crc32_mpeg2(b"123456789") == 0x0376E6E7
    assert crc32_mpeg2(b"123456789") == 0x0376E6E7


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=64), min_size=1, max_size=8))
def test_crc_matches_bitwise_reference(chunks):
    width = max(len(c) for c in chunks)
    same_length = [c.ljust(width, b"\x00") for c in chunks]
    rows = np.frombuffer(b"".join(same_length), np.uint8).reshape(len(chunks), width)
    assert crc32_mpeg2_rows(rows).tolist() == [reference_crc32_mpeg2(c) for c in same_length]
    for c in chunks:
        assert crc32_mpeg2(c) == reference_crc32_mpeg2(c)


# --------------------------------------------------------------------------- layout + round trip
def test_frame_layout_matches_the_spec_byte_for_byte():
    data = encode_frames([[0.5, -0.25, 1e-6]], [[9.81, -1.0, 0.0]], [5], [123456789], 0x73, 36.57)
    assert len(data) == FRAME_SIZE
    assert data[:4] == bytes.fromhex("FE81FF56")
    header, gx, gy, gz, ax, ay, az, status, seq, temp, t_us, crc = FRAME_STRUCT.unpack(data)
    assert (gx, gy, gz) == (0.5, -0.25, float(np.float32(1e-6)))
    assert (ax, ay, az) == (float(np.float32(9.81)), -1.0, 0.0)
    assert (status, seq, temp, t_us) == (0x73, 5, 3657, 123456789)
    assert crc == reference_crc32_mpeg2(data[:36])


def test_round_trip_at_float32_precision():
    n = 500
    data, dtheta, dv, seq, t_us = make_frames(n, seed=3)
    block, counters = decode_frames(data)
    assert len(block) == n and block.samples.dtype == IMU_SAMPLE_DTYPE
    np.testing.assert_array_equal(block.dtheta_rad, dtheta.astype(np.float32))
    np.testing.assert_array_equal(block.dv_mps, dv.astype(np.float32))
    np.testing.assert_array_equal(block.samples["sequence"], seq)
    np.testing.assert_allclose(block.device_time_s, t_us * 1e-6, rtol=0, atol=1e-12)
    np.testing.assert_allclose(block.samples["temperature_c"], 20.0 + 0.01 * np.arange(n), atol=1e-4)
    assert counters.frames == n
    assert (counters.crc_errors, counters.resyncs, counters.discarded_bytes) == (0, 0, 0)
    assert (counters.sequence_gaps, counters.missing_frames, counters.invalid_samples) == (0, 0, 0)


def test_encode_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="dv_mps"):
        encode_frames(np.zeros((3, 3)), np.zeros((2, 3)), 0, 0)


def test_byte_at_a_time_feeding_gives_the_same_samples():
    data, *_ = make_frames(20, seed=4)
    whole, _ = decode_frames(data)
    decoder = FrameDecoder()
    parts = [decoder.feed(data[i : i + 1]) for i in range(len(data))]
    samples = np.concatenate([p.samples for p in parts])
    assert samples.tobytes() == whole.samples.tobytes()
    assert decoder.pending_bytes == 0 and decoder.counters.discarded_bytes == 0


def test_invalid_status_is_counted_but_sample_returned():
    status = [0x77, 0x76, 0x77, 0x07, 0x70]
    data = encode_frames(np.zeros((5, 3)), np.zeros((5, 3)), np.arange(5), np.arange(5) * 1000, status)
    block, counters = decode_frames(data)
    assert block.samples["status"].tolist() == status
    assert counters.invalid_samples == 3


def test_reserved_status_bits_make_a_frame_bad():
    data = bytearray(encode_frames(np.zeros((3, 3)), np.zeros((3, 3)), np.arange(3), np.arange(3) * 1000))
    bad = 40 + 28
    data[bad] |= 0x08
    crc = reference_crc32_mpeg2(bytes(data[40:76]))
    data[76:80] = struct.pack(">I", crc)  # CRC right, reserved bit wrong
    block, counters = decode_frames(bytes(data))
    assert block.samples["sequence"].tolist() == [0, 2]
    assert counters.crc_errors == 1 and counters.missing_frames == 1


# --------------------------------------------------------------------------- resync
@pytest.mark.parametrize("mid_frame", [False, True])
def test_resync_after_10k_garbage_burst_within_two_frames(mid_frame):
    data, *_ = make_frames(100, seed=5)
    garbage = np.random.default_rng(6).integers(0, 256, 10_000, dtype=np.uint8).tobytes()
    cut = 50 * FRAME_SIZE + (17 if mid_frame else 0)
    stream = data[:cut] + garbage + data[cut:]
    decoder = FrameDecoder()
    samples = np.concatenate(
        [decoder.feed(stream[i : i + 4096]).samples for i in range(0, len(stream), 4096)]
    )
    seqs = samples["sequence"].tolist()
    first_after = next(s for s in seqs if s > 49)
    assert first_after <= 51  # back in sync within 2 frames of the burst
    expected_lost = 1 if mid_frame else 0
    assert len(samples) == 100 - expected_lost
    c = decoder.counters
    assert c.resyncs == 1
    assert c.discarded_bytes == 10_000 + (FRAME_SIZE if mid_frame else 0)
    assert c.missing_frames == expected_lost and c.sequence_gaps == expected_lost


def test_burst_of_fake_headers_is_rejected_and_fast():
    data, *_ = make_frames(10, seed=7)
    fake = HEADER * 250_000  # 1 MB of headers, none with a valid CRC
    stream = data[:200] + fake + data[200:]
    t0 = time.perf_counter()
    block, c = decode_frames(stream)
    assert time.perf_counter() - t0 < 5.0  # linear, not quadratic, in the garbage
    assert block.samples["sequence"].tolist() == list(range(10))
    assert c.crc_errors >= 249_990 and c.discarded_bytes == len(fake) and c.resyncs == 1


def test_bad_crc_drops_one_byte_and_finds_a_frame_inside():
    """A damaged frame hiding a good one: the decoder must not skip 40 bytes blindly."""
    data, *_ = make_frames(3, seed=8)
    damaged = bytearray(data[:FRAME_SIZE])
    damaged[10] ^= 0x01
    stream = bytes(damaged[:12]) + data[FRAME_SIZE:]  # good frames start 12 bytes in
    block, c = decode_frames(stream)
    assert block.samples["sequence"].tolist() == [1, 2]
    assert c.crc_errors == 1 and c.discarded_bytes == 12


# --------------------------------------------------------------------------- sequence and time
def test_sequence_gap_counting_short_and_aliased_gaps():
    data, *_ = make_frames(1000, seed=9)
    frames = [data[i * FRAME_SIZE : (i + 1) * FRAME_SIZE] for i in range(1000)]
    keep = [f for i, f in enumerate(frames) if not (10 <= i < 15) and not (400 <= i < 700)]
    decoder = FrameDecoder()
    # split so a gap also falls between feeds
    stream = b"".join(keep)
    decoder.feed(stream[: 200 * FRAME_SIZE + 7])
    decoder.feed(stream[200 * FRAME_SIZE + 7 :])
    c = decoder.counters
    assert c.sequence_gaps == 2
    assert c.missing_frames == 5 + 300  # 300 > 128: resolved with the device time
    assert c.frames == 1000 - 305


def test_device_time_unwraps_over_the_uint32_wrap():
    start_us = (1 << 32) - 400_000
    data, *_ = make_frames(1000, seed=10, t0_us=start_us, period_us=1000)
    decoder = FrameDecoder()
    times = np.concatenate(
        [decoder.feed(data[i : i + 999]).device_time_s for i in range(0, len(data), 999)]
    )
    expected = (start_us + 1000 * np.arange(1000)) * 1e-6
    np.testing.assert_allclose(times, expected, rtol=0, atol=1e-9)
    assert times[-1] > (1 << 32) * 1e-6


def test_device_time_unwraps_over_several_wraps():
    period_us = 10_000_000  # 10 s per frame: 1000 frames span ~2.3 wraps
    data, *_ = make_frames(1000, seed=11, t0_us=0, period_us=period_us)
    block, c = decode_frames(data)
    np.testing.assert_allclose(block.device_time_s, np.arange(1000) * 10.0, rtol=0, atol=1e-9)
    assert c.missing_frames == 0


# --------------------------------------------------------------------------- properties
ACTIONS = st.sampled_from(["keep", "keep", "keep", "flip", "delete", "garbage_before"])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    actions=st.lists(ACTIONS, min_size=1, max_size=30),
    seed=st.integers(0, 2**32 - 1),
    data=st.data(),
)
def test_corruption_property(actions, seed, data):
    """Random flips, deletions, garbage, truncation and splits: every intact frame comes
    back exactly, nothing else does, counters add up, no exception."""
    n = len(actions)
    stream_frames, *_ = make_frames(n, seed=seed % 1000, seq0=seed % 128)
    frames = [stream_frames[i * FRAME_SIZE : (i + 1) * FRAME_SIZE] for i in range(n)]
    rng = np.random.default_rng(seed)
    pieces, spans, flipped = [], [], []  # spans: (frame index, end offset) of intact frames
    length = 0
    for i, (action, frame) in enumerate(zip(actions, frames)):
        if action == "flip":
            offset = int(rng.integers(4, FRAME_SIZE))  # header intact: a CRC-checked candidate
            f = bytearray(frame)
            f[offset] ^= int(rng.integers(1, 256))
            frame = bytes(f)
        elif action == "delete":
            offset = int(rng.integers(0, FRAME_SIZE))
            cut = int(rng.integers(1, FRAME_SIZE - offset + 1))
            frame = frame[:offset] + frame[offset + cut :]
        elif action == "garbage_before":
            junk = rng.integers(0, 256, int(rng.integers(1, 120)), dtype=np.uint8).tobytes()
            pieces.append(junk)
            length += len(junk)
        pieces.append(frame)
        length += len(frame)
        if action in ("keep", "garbage_before"):
            spans.append((i, length))
        elif action == "flip":
            flipped.append(length)
    stream = b"".join(pieces)
    truncate = data.draw(st.integers(0, 39), label="truncate_tail")
    stream = stream[: len(stream) - truncate]
    intact = [i for i, end in spans if end <= len(stream)]
    flipped_whole = sum(end <= len(stream) for end in flipped)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=12), label="cuts"))

    decoder = FrameDecoder()
    out = []
    for a, b in zip([0] + cuts, cuts + [len(stream)]):
        out.append(decoder.feed(stream[a:b]).samples)
    samples = np.concatenate(out)
    c = decoder.counters

    # nothing corrupt comes back: each sample is one that was encoded, in order
    assert [frame_key(s) for s in samples] == [wire_key(frames[i]) for i in intact]
    assert c.frames == len(samples)
    # every byte is accounted for
    assert c.discarded_bytes + FRAME_SIZE * c.frames + decoder.pending_bytes == len(stream)
    assert decoder.pending_bytes < FRAME_SIZE
    assert (c.resyncs == 0) == (c.discarded_bytes == 0)
    assert c.crc_errors >= flipped_whole
    gaps = [b - a - 1 for a, b in zip(intact, intact[1:]) if b - a > 1]
    assert c.sequence_gaps == len(gaps) and c.missing_frames == sum(gaps)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=10))
def test_arbitrary_bytes_never_raise_and_never_yield_a_bad_frame(chunks):
    decoder = FrameDecoder()
    total = 0
    for chunk in chunks:
        block = decoder.feed(chunk)
        total += len(chunk)
        assert block.samples.dtype == IMU_SAMPLE_DTYPE
        assert len(block) == 0  # random bytes essentially never hold a valid frame
    c = decoder.counters
    assert c.discarded_bytes + decoder.pending_bytes == total
    assert decoder.pending_bytes < FRAME_SIZE


@settings(max_examples=100, deadline=None)
@given(
    prefix=st.binary(max_size=200),
    middle=st.binary(max_size=200),
    n=st.integers(1, 5),
    split=st.integers(0, 10_000),
)
def test_good_frames_are_found_between_arbitrary_bytes(prefix, middle, n, split):
    data, *_ = make_frames(2 * n, seed=n)
    stream = prefix + data[: n * FRAME_SIZE] + middle + data[n * FRAME_SIZE :]
    split %= len(stream) + 1
    decoder = FrameDecoder()
    samples = np.concatenate([decoder.feed(stream[:split]).samples, decoder.feed(stream[split:]).samples])
    frames = [data[i * FRAME_SIZE : (i + 1) * FRAME_SIZE] for i in range(2 * n)]
    assert all(reference_frame_ok(f) for f in frames)
    # junk around good frames never hides one (a bad candidate costs one byte) nor invents one
    assert [frame_key(s) for s in samples] == [wire_key(f) for f in frames]
    assert decoder.counters.frames == 2 * n
    assert decoder.counters.discarded_bytes + decoder.pending_bytes == len(prefix) + len(middle)
