"""The virtual bench's fast paths against the reference implementations they replace.

* the turntable's DBC-derived fast codec against cantools' encode/decode (random values);
* the compiled CRC-32/MPEG-2 against the column-wise numpy one;
* the GPS emulator's sentence serializer against pynmeagps' NMEAMessage;
* the in-process lockstep CAN bus (order, no loss, python-can filters).
"""
from __future__ import annotations

import datetime
import math
import random
import subprocess
import sys
import textwrap
from pathlib import Path

import can
import numpy as np
import pytest
from pynmeagps import GET, NMEAMessage

from drivers.fog_imu import codec
from drivers.gps_nmea import codec as nmea_codec
from drivers.interfaces import CanFrameBlock, CanFrameRun
from drivers.turntable_920e.codec import fast_codec, load_dbc
from sim_backends import gps_emulator as ge
from sim_backends.world import lockstep_can_pair


@pytest.mark.parametrize("name", [m.name for m in load_dbc().messages])
def test_fast_can_codec_matches_cantools(name):
    msg = load_dbc().get_message_by_name(name)
    fast = fast_codec(name)
    assert fast.fast
    rnd = random.Random(name)
    for _ in range(3000):
        values = {}
        for sig in msg.signals:
            r = rnd.random()
            if r < 0.4:
                values[sig.name] = rnd.uniform(sig.minimum, sig.maximum)
            elif r < 0.5:  # out of range: cantools' own behaviour (error) must come out
                values[sig.name] = rnd.uniform(2 * sig.minimum - 1, 2 * sig.maximum + 1)
            elif sig.scale != 1:
                values[sig.name] = round(rnd.uniform(sig.minimum, sig.maximum) / sig.scale) * sig.scale
            else:
                values[sig.name] = rnd.randint(int(sig.minimum), int(sig.maximum))
        try:
            expected = msg.encode(values, scaling=True, strict=False)
        except Exception as exc:  # noqa: BLE001
            expected = type(exc)
        try:
            got = fast.encode(values)
        except Exception as exc:  # noqa: BLE001
            got = type(exc)
        assert got == expected, values
        try:  # the positional form (signals in DBC order, no dict per frame)
            got = fast.encode_values(tuple(values[name] for name in fast.signal_names))
        except Exception as exc:  # noqa: BLE001
            got = type(exc)
        assert got == expected, values
        data = bytes(rnd.getrandbits(8) for _ in range(msg.length))
        ref = msg.decode(data, decode_choices=False)
        out = fast.decode(data)
        assert list(out.items()) == list(ref.items())
        assert all(type(out[k]) is type(ref[k]) for k in ref)
        positional = fast.decode_values(data)
        assert positional == tuple(ref[name] for name in fast.signal_names)
        assert all(type(v) is type(ref[name]) for v, name in zip(positional, fast.signal_names))


@pytest.mark.parametrize("name", [m.name for m in load_dbc().messages])
def test_fast_can_codec_hands_odd_values_to_cantools(name):
    msg = load_dbc().get_message_by_name(name)
    fast = fast_codec(name)
    names = fast.signal_names
    good = {sig.name: sig.minimum for sig in msg.signals}
    for odd in (float("nan"), float("inf"), -float("inf"), "1", None, 10**30):
        values = dict(good, **{names[-1]: odd})
        try:
            expected = msg.encode(values, scaling=True, strict=False)
        except Exception as exc:  # noqa: BLE001
            expected = type(exc)
        for encode in (lambda: fast.encode(values), lambda: fast.encode_values(tuple(values[n] for n in names))):
            try:
                got = encode()
            except Exception as exc:  # noqa: BLE001
                got = type(exc)
            assert got == expected, odd
    short = bytes(msg.length - 1)
    with pytest.raises(Exception) as expected_error:
        msg.decode(short, decode_choices=False)
    with pytest.raises(expected_error.type):
        fast.decode_values(short)


def test_compiled_crc_matches_numpy():
    rng = np.random.default_rng(7)
    for n in (0, 1, 5, 200, 3000):
        rows = rng.integers(0, 256, (n, 40), dtype=np.uint8)
        crc = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
        for cols in (rows, rows[:, 4:36], rows[::3]):
            c = crc[: cols.shape[0]]
            assert np.array_equal(codec._crc_update_rows(c, cols), codec._crc_update_rows_numpy(c, cols))
    assert codec.crc32_mpeg2(b"123456789") == 0x0376E6E7


def test_nmea_serializer_matches_pynmeagps():
    rnd = random.Random(11)
    for _ in range(2000):
        fields = dict(
            time=f"{rnd.randint(0, 23):02d}{rnd.randint(0, 59):02d}{rnd.randint(0, 59):02d}.{rnd.randint(0, 99):02d}",
            lat=rnd.choice([rnd.uniform(-90, 90), "", 0.0, 45.7]), lon=rnd.choice([rnd.uniform(-180, 180), "", -179.99999]),
            quality=rnd.randint(0, 8), numSV=f"{rnd.randint(0, 40):02d}", HDOP=f"{rnd.uniform(0, 9):.2f}", alt="",
            altUnit="M", status=rnd.choice("AV"), spd=f"{rnd.uniform(0, 50):.3f}", cog="", mv="", mvEW="",
            posMode=rnd.choice("ADN"), navStatus="V", cogt="1.00", cogtUnit="T", sogk="2.000", rangeRms="0.5",
            stdLat="2.00", day="01", month="06", year="2024", ltzh="00", ltzn="00",
            date=datetime.date(2024, rnd.randint(1, 12), rnd.randint(1, 28)),
        )
        for msg_id in ge.SENTENCE_TYPES:
            for talker in ge.TALKERS:
                names = {name for name, _, _ in nmea_codec.FIELDS[msg_id]}
                f = {k: v for k, v in fields.items() if k in names and (k == "time" or rnd.random() < 0.9)}
                expected = NMEAMessage(talker, msg_id, GET, **f).serialize()
                assert nmea_codec.serialize_sentence(talker, msg_id, **f) == expected


def test_lockstep_can_bus_delivers_in_order_and_honours_filters():
    a, b = lockstep_can_pair()
    try:
        for i in range(100):
            a.send(can.Message(arbitration_id=0x100 + (i % 3), data=bytes([i]), is_extended_id=False))
        got = [b.recv(timeout=0) for _ in range(100)]
        assert [m.data[0] for m in got] == list(range(100))
        assert b.recv(timeout=0) is None and a.recv(timeout=0) is None  # no echo of own frames
        b.set_filters([{"can_id": 0x101, "can_mask": 0x7FF}])
        for i in range(6):
            a.send(can.Message(arbitration_id=0x100 + (i % 3), data=bytes([i]), is_extended_id=False))
        ids = []
        while (m := b.recv(timeout=0)) is not None:
            ids.append(m.arbitration_id)
        assert ids == [0x101, 0x101]
    finally:
        a.shutdown()
        b.shutdown()


def test_lockstep_can_bus_passes_a_run_whole_or_frame_by_frame():
    a, b = lockstep_can_pair()
    try:
        payloads = [bytes([k] * 8) for k in range(5)]
        run = CanFrameRun(0x181, 8, b"".join(payloads))
        for _ in range(2):
            a.send(can.Message(arbitration_id=0x182, data=b"\x09", is_extended_id=False))
            a.send_run(run)
        assert b.pending == 12
        # bulk receive: the run as it was sent, in order with the other frames
        assert b.recv_frames(timeout=0).arbitration_id == 0x182
        assert b.recv_frames(timeout=0) is run
        # python-can's recv: the run's frames one by one, with their own bytes
        got = [b.recv(timeout=0) for _ in range(6)]
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x182, b"\x09")] + [(0x181, p) for p in payloads]
        assert b.recv(timeout=0) is None and b.pending == 0
        # a filter applies to every frame of a run (bulk receive falls back to frames)
        b.set_filters([{"can_id": 0x182, "can_mask": 0x7FF}])
        a.send_run(run)
        a.send(can.Message(arbitration_id=0x182, data=b"\x07", is_extended_id=False))
        assert bytes(b.recv_frames(timeout=0).data) == b"\x07" and b.recv_frames(timeout=0) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_a_can_frame_run_must_hold_whole_frames():
    with pytest.raises(ValueError, match="whole frames"):
        CanFrameRun(0x181, 8, bytes(12))


def test_turntable_driver_decodes_a_run_as_its_frames_one_by_one():
    """The same table traffic, delivered in blocks (bulk receive: a step's status and state frames
    mixed, the statuses decoded in one call) or frame by frame: the same statuses."""
    from drivers.turntable_920e.driver import Turntable920E
    from sim_backends.turntable_emulator import TurntableEmulator

    def statuses(bulk: bool):
        controller, table_bus = lockstep_can_pair()
        if not bulk:
            controller.recv_frames = controller.recv  # hide the bulk receive: frames one by one
        emulator = TurntableEmulator(table_bus, seed=2)
        t = [0.0]

        class Clock:
            def now(self):
                return t[0]

            def sleep(self, seconds):
                t[0] += seconds
                emulator.step(t[0])

        driver = Turntable920E(bus=controller, clock=Clock(), heartbeat="poll", poll_interval_s=0.02)
        emulator.inject_encoder_glitch(0.5, 0.0)  # a fault raised and (after enable) cleared on the way
        out, runs = [], []
        driver.on_frame.append(lambda frame, _t, _sent: runs.append(type(frame) in (CanFrameRun, CanFrameBlock)))
        try:
            driver.enable()
            driver.move_relative(math.radians(90.0), math.radians(20.0), math.radians(5.6))
            for _ in range(60):
                Clock().sleep(0.137)
                out.extend(driver.poll())
            return out, vars(driver.counters).copy(), any(runs)
        finally:
            driver.close()
            emulator.bus.shutdown()

    bulk, bulk_counters, saw_runs = statuses(True)
    single, single_counters, saw_runs_single = statuses(False)
    assert saw_runs and not saw_runs_single
    assert len(bulk) > 700 and bulk == single
    assert bulk_counters == single_counters
    assert any(s.rate_rad_s != 0.0 for s in bulk) and bulk[-1].in_position


def _table_frames(force_per_frame_path: bool) -> list[tuple]:
    """Every frame a table emulator sends through a few moves, stepped in uneven steps."""
    from drivers.interfaces import TableMode
    from drivers.turntable_920e.codec import fast_codec
    from sim_backends.turntable_emulator import TurntableEmulator

    controller, table_bus = lockstep_can_pair()
    table = TurntableEmulator(table_bus, seed=5)
    if force_per_frame_path:
        # a delay armed for a frame the table never sends: every status goes the per-frame way
        table.tx_faults.delay["TT_Heartbeat"] = [0.1, 1]
    command, heartbeat = fast_codec("TT_Command"), fast_codec("TT_Heartbeat")
    frames, t, counter = [], 0.0, 0
    rnd = random.Random(3)
    for i in range(3000):
        if i % 7 == 0:
            controller.send(can.Message(arbitration_id=heartbeat.frame_id, is_extended_id=False,
                                        data=heartbeat.encode({"Counter": i & 0xFF})))
        if i % 400 == 50:
            counter = (counter + 1) & 0xF
            signals = {"Mode": int(TableMode.RELATIVE), "FaultReset": 1, "Counter": counter, "RateDemand_dps": 20.0,
                       "PositionDemand_deg": 90.0, "AccelLimit_dps2": 5.6}
            controller.send(can.Message(arbitration_id=command.frame_id, is_extended_id=False,
                                        data=command.encode(signals)))
        if i == 2000:
            table.inject_encoder_glitch(0.5, 0.05)
        t += rnd.choice((0.001, 0.013, 0.02, 0.1, 0.137))
        table.step(t)
        while (msg := controller.recv(timeout=0)) is not None:
            frames.append((msg.arbitration_id, bytes(msg.data)))
    controller.shutdown()
    table_bus.shutdown()
    return frames


def test_table_status_runs_send_the_frames_of_the_per_frame_path():
    fast, reference = _table_frames(False), _table_frames(True)
    assert len(reference) > 10_000
    assert fast == reference


def test_table_status_frames_are_the_bytes_cantools_encodes_from_the_dbc():
    """The reference is the DBC (drivers/turntable_920e/turntable_920e.dbc) through cantools: the
    emulator's compiled status loop (its batch encoder, layout from the codec) and the fast codec
    write exactly cantools' TT_Status bytes, over random truth angles and rates: negative, beyond
    a turn, at the 360° wrap, at and beyond the rate signal's limits; time stamps across their
    wrap. The decoded frame is the truth, to the signals' resolution."""
    from sim_backends import turntable_emulator as te

    msg = load_dbc().get_message_by_name("TT_Status")
    angle_sig, rate_sig, stamp_sig = (msg.get_signal_by_name(n) for n in ("Angle_deg", "Rate_dps", "TimeStamp_ms"))
    codec = fast_codec("TT_Status")
    layout, conversion = te._status_layout(codec)
    wire, modulus = te._status_wire(codec)
    deg = math.pi / 180.0
    rnd = random.Random(14)
    n, k0, period = 6000, 2600, 0.01  # t from 26 s to 86 s: the time stamp wraps at 26.2144 s, 52.4288 s, 78.6432 s
    res = angle_sig.scale  # an encoder as fine as the wire
    angles_deg = [rnd.choice([rnd.uniform(-1000.0, 1000.0), rnd.uniform(0.0, 360.0), rnd.uniform(-2 * res, 2 * res),
                              360.0 * rnd.randint(-3, 3) + rnd.uniform(-2 * res, 2 * res), 0.0, -0.0,
                              angle_sig.maximum, 360.0 - res / 2, -res / 2]) for _ in range(n)]
    rates_dps = [rnd.choice([rnd.uniform(-900.0, 900.0), rnd.uniform(-1.0, 1.0), rate_sig.minimum, rate_sig.maximum,
                             rate_sig.minimum - rate_sig.scale, rate_sig.maximum + rate_sig.scale, -1e4, 1e4, 0.0,
                             -200.0, -0.00005]) for _ in range(n)]
    t = (k0 + np.arange(n)) * period
    # one motion piece per frame, starting at the frame's time: the frame reports exactly its angle and rate
    seg = np.column_stack([t, np.array(angles_deg) * deg, np.array(rates_dps) * deg, np.zeros(n)])
    out = np.zeros((n, codec.length), np.uint8)
    frames, _, _, stopped = te._status_frames(k0, period, float(t[-1]), math.inf, 0.0, t.copy(), seg, res, -math.inf,
                                              0.0, modulus, wire, layout, conversion, out)
    assert (frames, stopped) == (n, te._RUN_COMPLETE)
    for i in range(n):
        # the frame's content: angle quantised and wrapped into the signal's range, rate saturated at the
        # signal's limits, time stamp in its ticks modulo its wrap
        angle_rad, rate_rad_s = seg[i, 1], seg[i, 2]
        angle = (round(angle_rad / deg / res) * res) % 360.0
        angle = 0.0 if angle > angle_sig.maximum else angle
        rate = max(rate_sig.minimum, min(rate_sig.maximum, rate_rad_s / deg))
        stamp = (round(t[i] * (1000.0 / stamp_sig.scale)) % 2**stamp_sig.length) * stamp_sig.scale
        signals = {"Angle_deg": angle, "Rate_dps": rate, "TimeStamp_ms": stamp}
        expected = msg.encode(signals, scaling=True, strict=True)
        assert bytes(out[i]) == expected, (i, signals)
        assert codec.encode(signals) == expected and codec.encode_values((angle, rate, stamp)) == expected
        decoded = msg.decode(expected, decode_choices=False)
        assert abs(math.remainder(decoded["Angle_deg"] - angles_deg[i], 360.0)) <= res / 2 + 1e-9
        assert decoded["Rate_dps"] == pytest.approx(min(max(rates_dps[i], rate_sig.minimum), rate_sig.maximum),
                                                    abs=rate_sig.scale / 2 + 1e-9)
        assert abs(math.remainder(decoded["TimeStamp_ms"] - t[i] * 1000.0, 2**stamp_sig.length * stamp_sig.scale)) \
            <= stamp_sig.scale / 2 + 1e-6
    assert len({bytes(row[5:8]) for row in out}) > 1000 and min(rates_dps) < rate_sig.minimum  # the cases were there


def test_the_status_loop_warm_up_compiles_what_the_emulator_then_calls():
    """Servers warm the compiled status loop before they publish a link: compiling it (or loading
    it from numba's cache) in the middle of the heartbeat exchange tripped the table's watchdog.
    That helps only if the emulator's own calls use the signature the warm-up compiled, whatever
    types a configuration gives (ints here)."""
    from sim_backends import turntable_emulator

    turntable_emulator.warm_up_status_kernel()
    compiled = set(turntable_emulator._status_frames.signatures)
    controller, table_bus = lockstep_can_pair()
    table = turntable_emulator.TurntableEmulator(table_bus, seed=1, encoder_resolution_deg=1, status_rate_hz=100)
    for k in range(1, 40):
        table.step(k * 0.05)
    assert table.counters.tx_frames > 150
    assert set(turntable_emulator._status_frames.signatures) == compiled
    controller.shutdown()
    table_bus.shutdown()


def test_the_imu_encoder_compiles_one_signature_whatever_it_is_given():
    """Scalars, arrays, read-only and strided views all reach the kernel as one array type: a
    second signature compiled mid-stream (seconds on a fresh clone) froze a real-time emulator
    long enough for the table's watchdog to trip."""
    codec.warm_up()
    compiled = set(codec._encode_kernel.signatures)
    n = 8
    readonly = np.zeros((n, 3))
    readonly.flags.writeable = False
    frames = [codec.encode_frames(np.zeros((n, 3)), np.ones((n, 3)), np.arange(n), 1000 * np.arange(n)),
              codec.encode_frames(readonly, np.ones((2 * n, 3))[::2], np.arange(n, dtype=np.int32), 5,
                                  status=np.full(n, 0x77), temperature_c=np.linspace(20, 30, n))]
    assert all(len(f) == n * codec.FRAME_SIZE for f in frames)
    assert set(codec._encode_kernel.signatures) == compiled


def test_the_imu_decoder_compiles_nothing_after_warm_up_on_a_live_stream():
    """A port opened mid-stream (a cut frame, a corrupt one, garbage, then clean frames) used to
    compile two more kernel signatures in the first read: two seconds on a fresh clone, in which
    `bench devices check` missed its GPS epochs (the CI flake of test_devices_cli). In a fresh
    process, so kernels other tests compiled here do not hide a missing warm-up."""
    script = textwrap.dedent("""
        import numpy as np
        from drivers.fog_imu import codec
        codec.warm_up()
        compiled = (set(codec._crc_rows_kernel.signatures), set(codec._samples_kernel.signatures))
        n = 50
        frames = codec.encode_frames(np.zeros((n, 3)), np.zeros((n, 3)), np.arange(n) % 128, 2500 * np.arange(n))
        damaged = bytearray(frames)
        damaged[7 * codec.FRAME_SIZE + 5] ^= 0xFF
        decoder = codec.FrameDecoder()
        blocks = [decoder.feed(chunk) for chunk in (bytes(damaged[17:]), b"\\x00" * 33 + bytes(frames[:120]))]
        assert sum(len(b) for b in blocks) == n - 2 + 3 and decoder.counters.crc_errors >= 1
        after = (set(codec._crc_rows_kernel.signatures), set(codec._samples_kernel.signatures))
        print("new signatures:", [sorted(map(str, a - c)) for a, c in zip(after, compiled)])
        assert after == compiled
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                          cwd=Path(__file__).resolve().parents[2])
    assert proc.returncode == 0, proc.stdout + proc.stderr[-2000:]


def _imu_stream(seed: int) -> list[bytes]:
    """Frames with lost runs, stalls, a device-time wrap, odd status bits and corrupted bytes, in random chunks."""
    rng = np.random.default_rng(seed)
    n = 6000
    keep = np.ones(n, bool)
    for start in rng.integers(0, n, 12):  # lost runs, some longer than the 128-frame counter
        keep[start : start + int(rng.choice([1, 3, 127, 128, 129, 300]))] = False
    index = np.flatnonzero(keep)
    period_us = int(rng.choice([1000, 2500, 5000]))
    time_us = (2**32 - 3_000_000) + index.astype(np.int64) * period_us  # wraps inside the stream
    time_us[len(time_us) // 2 :] += period_us // 3  # one uneven step: the period's median must shrug it off
    status = np.where(rng.random(index.size) < 0.02, 0x07, codec.STATUS_ALL_VALID)
    data = bytearray(codec.encode_frames(rng.normal(size=(index.size, 3)) * 1e-3, rng.normal(size=(index.size, 3)),
                                         index, time_us, status, rng.uniform(-20, 60, index.size)))
    for pos in rng.integers(0, len(data), 25):  # bit flips and garbage: resync, CRC errors
        data[pos] ^= 1 << int(rng.integers(0, 8))
    data[1000:1000] = rng.integers(0, 256, 77, dtype=np.uint8).tobytes()
    cuts = np.sort(rng.integers(0, len(data), 60))
    return [bytes(data[a:b]) for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(data)])]


@pytest.mark.parametrize("seed", range(6))
def test_compiled_imu_decoder_matches_numpy_reference(seed, monkeypatch):
    chunks = _imu_stream(seed)
    fast = codec.FrameDecoder()
    got = [fast.feed(c).samples for c in chunks]
    monkeypatch.setattr(codec, "_HAVE_KERNELS", False)
    reference = codec.FrameDecoder()
    expected = [reference.feed(c).samples for c in chunks]
    assert sum(len(s) for s in expected) > 4000
    assert vars(fast.counters) == vars(reference.counters)
    assert reference.counters.missing_frames > 0 and reference.counters.crc_errors > 0
    assert reference.counters.invalid_samples > 0
    for a, b in zip(got, expected):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    assert fast.period_s == reference.period_s


def _nmea_lines(seed: int) -> list[bytes]:
    """Emulator sentences (fixes, outages, both hemispheres) and mutations of them, checksums fixed or not."""
    from sim_backends.gps_emulator import BytesCollector, GpsEmulator, GpsFaults

    rnd = random.Random(seed)
    lines: list[bytes] = []
    for lat, lon in ((45.7, 126.6), (-33.9, -70.6), (0.0, 0.0)):
        sink = BytesCollector()
        truth = (lambda t, lat=lat, lon=lon: ge.GnssTruth(np.radians(lat), np.radians(lon), 150.0, (3.0, -1.0, 0.0),
                                                         (0.3 * t) % (2 * np.pi), -0.02, 0.01 * np.sin(t)))
        emulator = GpsEmulator(truth, sink, rate_hz=5.0, seed=seed, faults=GpsFaults(outages=((2.0, 2.0),)),
                               talker=rnd.choice(ge.TALKERS), heading_sentences=ge.HEADING_SENTENCE_TYPES)
        emulator.step(8.0)
        lines += [line.strip() for line in bytes(sink.buffer).split(b"\n") if line.strip()]
    mutated = []
    alphabet = b"0123456789.,-+ENSWAVMKTD*$eZ\x80 "
    for line in lines:
        for _ in range(3):
            b = bytearray(line)
            for _ in range(rnd.randint(1, 3)):
                i = rnd.randrange(1, len(b))
                op = rnd.random()
                if op < 0.5:
                    b[i] = rnd.choice(alphabet)
                elif op < 0.75:
                    del b[i]
                else:
                    b.insert(i, rnd.choice(alphabet))
            if rnd.random() < 0.7 and b.count(b"*") == 1:  # a right checksum for the damaged content
                body = bytes(b[1 : b.index(b"*")])
                x = 0
                for c in body:
                    x ^= c
                b = bytearray(b[: b.index(b"*") + 1] + f"{x:02X}".encode())
            mutated.append(bytes(b))
    return lines + mutated


def _outcome(parse, line: bytes):
    try:
        msg = parse(line)
    except Exception as exc:  # noqa: BLE001
        return ("raises", type(exc))
    if msg is None:
        return None
    # the payload's fields (pynmeagps keeps talker and msgID as properties, ParsedSentence as attributes)
    fields = {k: v for k, v in vars(msg).items() if not k.startswith("_") and k not in ("talker", "msgID")}
    return (msg.msgID, {k: (type(v), v) for k, v in fields.items()})


@pytest.mark.parametrize("seed", range(3))
def test_nmea_fast_parse_matches_pynmeagps(seed):
    from pynmeagps import NMEAReader, VALCKSUM

    from drivers.gps_nmea.codec import ParsedSentence, parse_sentence

    lines = _nmea_lines(seed)
    fast_hits = 0
    for line in lines:
        got, expected = _outcome(parse_sentence, line), _outcome(
            lambda b: NMEAReader.parse(b, msgmode=GET, validate=VALCKSUM), line)
        try:
            fast_hits += isinstance(parse_sentence(line), ParsedSentence)
        except Exception:  # noqa: BLE001 - pynmeagps' own errors (the fallback)
            pass
        assert got == expected, line
    assert fast_hits > len(lines) // 4  # the fast path did take the well-formed ones


@pytest.mark.parametrize("n", [1, 7, 200, 1000])
def test_compiled_imu_encoder_matches_numpy_reference(n):
    rng = np.random.default_rng(n)
    dtheta = rng.normal(size=(n, 3)) * rng.choice([1e-6, 1e-3, 1.0, 1e39], size=(n, 3))  # 1e39: beyond float32
    dv = rng.normal(size=(n, 3))
    dv[0, 0] = np.nan
    sequence = rng.integers(-1000, 1000, n)
    time_us = rng.integers(-(2**40), 2**40, n)
    for status, temperature in ((codec.STATUS_ALL_VALID, 25.0), (rng.integers(0, 512, n), rng.uniform(-400, 400, n))):
        expected = codec._encode_frames_numpy(dtheta, dv, n, sequence, time_us, status, temperature)
        assert codec.encode_frames(dtheta, dv, sequence, time_us, status, temperature) == expected
