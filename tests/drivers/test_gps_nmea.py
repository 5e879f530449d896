"""GPS: NMEA emulator (sim_backends/gps_emulator.py) and driver (drivers/gps_nmea/driver.py).

The emulator's output is checked with pynmea2, a parser independent of the
pynmeagps that generated it. Statistical tolerances are derived from the
configured sigma, correlation time and sample size (first-order Gauss-Markov
= AR(1) sampled at the epoch rate), not tuned to a seed.
"""
from __future__ import annotations

import math
import socket
import threading
import time
from datetime import datetime, timezone

import numpy as np
import pynmea2
import pytest

from nav import earth
from drivers.gps_nmea.driver import GpsLinkError, NmeaGps
from drivers.interfaces import FixQuality, GnssReceiver
from sim_backends.gps_emulator import (
    BytesCollector,
    GpsEmulator,
    GpsEpoch,
    GpsFaults,
    stationary_truth,
)
from sim_backends.pty_link import open_pty

HARBIN_LAT_DEG, HARBIN_LON_DEG, HARBIN_HEIGHT_M = 45.7, 126.6, 150.0
HARBIN = stationary_truth(HARBIN_LAT_DEG, HARBIN_LON_DEG, HARBIN_HEIGHT_M)
EPOCH_ORDER = ["RMC", "VTG", "GGA", "GST", "ZDA"]

# 5 decimals of arc-minute: half a step in metres, plus float slack
LAT_QUANTUM_M = 0.5e-5 / 60 * math.pi / 180 * 6.4e6 + 1e-4
HEIGHT_QUANTUM_M = 0.5e-3 + 1e-6


class FakeClock:
    def __init__(self, start_s: float = 1000.0) -> None:
        self.t = start_s

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)


def _recording_emulator(sink, **kwargs) -> tuple[GpsEmulator, list[GpsEpoch]]:
    epochs: list[GpsEpoch] = []
    emulator = GpsEmulator(kwargs.pop("truth", HARBIN), sink, on_epoch=epochs.append, **kwargs)
    return emulator, epochs


def _seconds_of_day(utc: datetime) -> float:
    return utc.hour * 3600 + utc.minute * 60 + utc.second + utc.microsecond * 1e-6


def _enu_error_m(lat_deg: np.ndarray, lon_deg: np.ndarray, height_m: float = HARBIN_HEIGHT_M):
    lat0 = math.radians(HARBIN_LAT_DEG)
    radius_m, radius_n = earth.radii(lat0)
    north = np.radians(lat_deg - HARBIN_LAT_DEG) * (radius_m + height_m)
    east = np.radians(lon_deg - HARBIN_LON_DEG) * (radius_n + height_m) * math.cos(lat0)
    return east, north


def _ar1_mean_sd(sigma: float, phi: float, n: int) -> float:
    """Standard deviation of the sample mean of n samples of a stationary AR(1)."""
    ratio = (1 + phi) / (1 - phi) - 2 * phi * (1 - phi**n) / (n * (1 - phi) ** 2)
    return sigma * math.sqrt(ratio / n)


def _assert_fix_matches_epoch(fix, epoch: GpsEpoch, velocity_may_be_missing: bool = False) -> None:
    assert fix.time_s % 86400 == pytest.approx(_seconds_of_day(epoch.utc), abs=1e-6)
    assert fix.quality == epoch.quality
    assert fix.satellites == epoch.satellites
    if not epoch.quality:
        assert math.isnan(fix.lat_rad) and math.isnan(fix.lon_rad)
        return
    radius_m, radius_n = earth.radii(epoch.lat_rad)
    assert abs(fix.lat_rad - epoch.lat_rad) * radius_m < LAT_QUANTUM_M
    assert abs(fix.lon_rad - epoch.lon_rad) * radius_n * math.cos(epoch.lat_rad) < LAT_QUANTUM_M
    assert fix.height_m == pytest.approx(epoch.height_m, abs=HEIGHT_QUANTUM_M)
    if velocity_may_be_missing and math.isnan(fix.vel_enu_mps[0]):
        return  # both RMC and VTG of this epoch were lost
    assert fix.vel_enu_mps[0] == pytest.approx(epoch.vel_enu_mps[0], abs=1e-3)
    assert fix.vel_enu_mps[1] == pytest.approx(epoch.vel_enu_mps[1], abs=1e-3)
    assert fix.hdop == pytest.approx(epoch.hdop)


# --------------------------------------------------------------------------- emulator on the wire
@pytest.mark.parametrize("talker,rate_hz", [("GP", 1.0), ("GN", 10.0)])
def test_emulator_output_parses_with_pynmea2(talker: str, rate_hz: float) -> None:
    sink = BytesCollector()
    emulator = GpsEmulator(HARBIN, sink, rate_hz=rate_hz, talker=talker, seed=1)
    duration_s = 20.0
    emulator.step(duration_s)
    n_epochs = int(duration_s * rate_hz) + 1

    lines = sink.buffer.decode("ascii").split("\r\n")
    assert lines[-1] == ""  # every sentence ends with CRLF
    sentences = [pynmea2.parse(line, check=True) for line in lines[:-1]]  # raises on a bad checksum

    assert all(s.talker == talker for s in sentences)
    assert [s.sentence_type for s in sentences] == EPOCH_ORDER * n_epochs

    gga_times = [_seconds_of_day(datetime.combine(datetime(2024, 6, 1), s.timestamp)) for s in sentences[2::5]]
    assert np.allclose(np.diff(gga_times), 1.0 / rate_hz, atol=0.006)  # NMEA time has 0.01 s resolution
    for k in range(n_epochs):  # one time tag per epoch (VTG has none)
        epoch = sentences[5 * k : 5 * k + 5]
        assert len({s.timestamp for s in epoch if s.sentence_type != "VTG"}) == 1
    ggas = [s for s in sentences if s.sentence_type == "GGA"]
    assert {g.gps_qual for g in ggas} == {1}
    assert all(int(g.num_sats) >= 4 for g in ggas)
    assert all(abs(g.latitude - HARBIN_LAT_DEG) < 1e-3 and abs(g.longitude - HARBIN_LON_DEG) < 1e-3 for g in ggas)
    zda = sentences[4]
    assert (zda.year, zda.month, zda.day) == (2024, 6, 1)


def test_emulator_position_error_statistics_match_configured_sigma() -> None:
    sigma_h_m, sigma_v_m, tau_s, n = 2.0, 3.5, 5.0, 3000
    sink = BytesCollector()
    emulator = GpsEmulator(
        HARBIN,
        sink,
        rate_hz=1.0,
        seed=7,
        sentences=("GGA",),
        sigma_horizontal_m=sigma_h_m,
        sigma_vertical_m=sigma_v_m,
        correlation_time_s=tau_s,
        geoid_separation_m=-6.0,
    )
    emulator.step(n - 1)
    ggas = [pynmea2.parse(line, check=True) for line in sink.buffer.decode().split("\r\n")[:-1]]
    assert len(ggas) == n
    east, north = _enu_error_m(np.array([g.latitude for g in ggas]), np.array([g.longitude for g in ggas]))
    up = np.array([g.altitude + float(g.geo_sep) for g in ggas]) - HARBIN_HEIGHT_M

    phi = math.exp(-1.0 / tau_s)
    # var(sample variance) of an AR(1), large n: 2 sigma^4 / n * (1 + phi^2) / (1 - phi^2)
    rel_var_sd = math.sqrt(2.0 / n * (1 + phi**2) / (1 - phi**2))
    for error_m, sigma in ((east, sigma_h_m), (north, sigma_h_m), (up, sigma_v_m)):
        assert abs(error_m.mean()) < 4.5 * _ar1_mean_sd(sigma, phi, n)
        assert abs(error_m.var() / sigma**2 - 1.0) < 4.5 * rel_var_sd


def test_emulator_default_noise_is_near_truth() -> None:
    """Default config (2 m, tau 60 s) over 10 minutes: the mean error bound follows from sigma, tau, n."""
    sink = BytesCollector()
    emulator = GpsEmulator(HARBIN, sink, rate_hz=1.0, seed=3, sentences=("GGA",))
    n = 600
    emulator.step(n - 1)
    ggas = [pynmea2.parse(line, check=True) for line in sink.buffer.decode().split("\r\n")[:-1]]
    east, north = _enu_error_m(np.array([g.latitude for g in ggas]), np.array([g.longitude for g in ggas]))
    bound_m = 4.5 * _ar1_mean_sd(2.0, math.exp(-1.0 / 60.0), n)
    assert abs(east.mean()) < bound_m and abs(north.mean()) < bound_m


def test_emulator_noise_correlation_time_is_as_configured() -> None:
    tau_s, n, dt_s = 10.0, 4000, 1.0
    sink = BytesCollector()
    emulator = GpsEmulator(HARBIN, sink, rate_hz=1.0 / dt_s, seed=11, sentences=("GGA",), correlation_time_s=tau_s)
    emulator.step((n - 1) * dt_s)
    ggas = [pynmea2.parse(line, check=True) for line in sink.buffer.decode().split("\r\n")[:-1]]
    east, north = _enu_error_m(np.array([g.latitude for g in ggas]), np.array([g.longitude for g in ggas]))

    # pooled lag-1 autocorrelation of the two independent horizontal axes
    num = sum(float(np.dot(x[1:] - x.mean(), x[:-1] - x.mean())) for x in (east, north))
    den = sum(float(np.dot(x - x.mean(), x - x.mean())) for x in (east, north))
    phi_hat = num / den
    phi = math.exp(-dt_s / tau_s)
    phi_sd = math.sqrt((1 - phi**2) / (2 * n))  # asymptotic sd of the AR(1) estimate, 2 axes
    tau_low = -dt_s / math.log(phi - 5 * phi_sd)
    tau_high = -dt_s / math.log(phi + 5 * phi_sd)
    tau_hat = -dt_s / math.log(phi_hat)
    assert tau_low < tau_hat < tau_high


def test_emulator_is_deterministic_and_faults_do_not_change_noise() -> None:
    def run(faults):
        epochs: list[GpsEpoch] = []
        sink = BytesCollector()
        GpsEmulator(HARBIN, sink, rate_hz=5, seed=42, faults=faults, on_epoch=epochs.append).step(30)
        return bytes(sink.buffer), [e.noise_enu_m for e in epochs]

    bytes_a, noise_a = run(None)
    bytes_b, noise_b = run(None)
    faulty = GpsFaults(bad_checksum_probability=0.2, garbage_probability=0.2)
    bytes_c, noise_c = run(faulty)
    bytes_d, _ = run(faulty)
    assert bytes_a == bytes_b and bytes_c == bytes_d and bytes_a != bytes_c
    assert noise_a == noise_b == noise_c


def test_realtime_run_stops_after_duration_and_on_event() -> None:
    sink = BytesCollector()
    emulator = GpsEmulator(HARBIN, sink, rate_hz=10)
    worker = threading.Thread(target=emulator.run_realtime, args=(threading.Event(), 0.3))
    started = time.monotonic()
    worker.start()
    worker.join(timeout=5)
    assert not worker.is_alive() and time.monotonic() - started < 3
    assert emulator.counters.epochs == 4  # t = 0, 0.1, 0.2, 0.3

    stop = threading.Event()
    worker = threading.Thread(target=emulator.run_realtime, args=(stop,))
    worker.start()
    time.sleep(0.25)
    stop.set()
    worker.join(timeout=5)
    assert not worker.is_alive()
    assert 5 <= emulator.counters.epochs <= 4 + 10  # kept emitting from where it was


# --------------------------------------------------------------------------- driver <-> emulator
def _poll_until(gps: NmeaGps, want: int, got: list, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len(got) < want and time.monotonic() < deadline:
        got.extend(gps.read_fixes())
        if len(got) < want:
            time.sleep(0.002)


def test_driver_over_pty_pair() -> None:
    link = open_pty()
    clock = FakeClock()
    gps = NmeaGps(link.slave_path, 115200, clock=clock)
    try:
        assert isinstance(gps, GnssReceiver)
        gps.open()
        emulator, epochs = _recording_emulator(link, rate_hz=10, seed=5, geoid_separation_m=-8.5)
        fixes: list = []
        n_epochs = 50
        for k in range(n_epochs):
            emulator.step(k * 0.1)
            clock.t += 0.1
            # the first epoch completes when the second begins; after that, with its own last sentence
            _poll_until(gps, k if k < 2 else k + 1, fixes)
        assert len(fixes) == n_epochs
        for fix, epoch in zip(fixes, epochs):
            _assert_fix_matches_epoch(fix, epoch)
            assert fix.sigma_horizontal_m == pytest.approx(2.0)
        assert gps.counters.bad_checksums == gps.counters.unparsed == 0
        assert gps.counters.fixes == n_epochs and gps.counters.invalid_fixes == 0
        assert gps.last_quality == FixQuality.GPS
        assert gps.age_s(clock.now()) == pytest.approx(0.0, abs=1e-9)
        clock.t += 2.5
        assert gps.age_s() == pytest.approx(2.5)
    finally:
        gps.close()
        link.close()


def test_driver_over_loop_url() -> None:
    gps = NmeaGps("loop://", 9600, clock=FakeClock(), epoch_sentences={"RMC", "VTG", "GGA", "GST", "ZDA"})
    gps.open()
    try:
        emulator, epochs = _recording_emulator(gps.serial, rate_hz=2)
        fixes = []
        for k in range(10):
            emulator.step(k * 0.5)
            fixes += gps.read_fixes()
            assert len(fixes) == k + 1  # explicit epoch set: each fix is out with its epoch's last sentence
        for fix, epoch in zip(fixes, epochs):
            _assert_fix_matches_epoch(fix, epoch)
    finally:
        gps.close()


class _SocketSink:
    def __init__(self) -> None:
        self.conn: socket.socket | None = None

    def write(self, data: bytes) -> None:
        if self.conn is not None:
            self.conn.sendall(data)


def test_driver_over_socket_url_reconnects_when_the_link_drops() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(5)
    port = server.getsockname()[1]
    clock = FakeClock()
    gps = NmeaGps(f"socket://127.0.0.1:{port}", 38400, clock=clock, reconnect_attempts=3, reconnect_interval_s=1.0)
    sink = _SocketSink()
    try:
        gps.open()
        sink.conn, _ = server.accept()
        emulator, epochs = _recording_emulator(sink, rate_hz=1)
        fixes: list = []
        for k in range(5):
            emulator.step(k)
            clock.t += 1
            _poll_until(gps, k if k < 2 else k + 1, fixes)
        assert len(fixes) == 5

        sink.conn.close()  # the far end goes away
        sink.conn = None
        deadline = time.monotonic() + 2
        while gps.is_open and time.monotonic() < deadline:
            gps.read_fixes()
            time.sleep(0.002)
        assert not gps.is_open
        gps.read_fixes()  # reopens
        assert gps.is_open and gps.counters.reconnects == 1
        sink.conn, _ = server.accept()
        for k in range(5, 10):
            emulator.step(k)
            clock.t += 1
            _poll_until(gps, k + 1, fixes)  # the link dropped between epochs: nothing lost
        times = [f.time_s for f in fixes]
        assert times == sorted(times) and len(fixes) == 10
        by_time = {round(_seconds_of_day(e.utc), 2): e for e in epochs}
        for fix in fixes:
            _assert_fix_matches_epoch(fix, by_time[round(fix.time_s, 2)])

        # now the server is gone for good: bounded retries, then a clear error
        sink.conn.close()
        server.close()
        with pytest.raises(GpsLinkError, match="reconnect"):
            for _ in range(50):
                gps.read_fixes()
                clock.t += 1.0
                time.sleep(0.002)
    finally:
        gps.close()
        server.close()


# --------------------------------------------------------------------------- junk, faults, time
def _feed_in_random_chunks(gps: NmeaGps, data: bytes, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    fixes, i = [], 0
    while i < len(data):
        j = i + int(rng.integers(1, 200))  # splits sentences anywhere
        fixes += gps.feed(data[i:j], received_time_s=float(i))
        i = j
    return fixes


def _checksum_ok(raw: bytes) -> bool:
    try:
        pynmea2.parse(raw.decode("ascii").strip(), check=True)
        return True
    except pynmea2.ParseError:
        return False


def test_bad_checksums_and_garbage_are_counted_and_skipped() -> None:
    sink = BytesCollector()
    faults = GpsFaults(bad_checksum_probability=0.05, garbage_probability=0.1, garbage_max_bytes=40)
    emulator, epochs = _recording_emulator(sink, rate_hz=5, seed=9, faults=faults)
    emulator.step(120.0)
    gps = NmeaGps("loop://")
    fixes = _feed_in_random_chunks(gps, bytes(sink.buffer))

    assert emulator.counters.bad_checksums > 10 and emulator.counters.garbage_bursts > 10
    assert gps.counters.bad_checksums == emulator.counters.bad_checksums
    assert gps.counters.sentences == emulator.counters.sentences - emulator.counters.bad_checksums
    assert gps.counters.unparsed >= 1
    # every epoch whose GGA survived gives a fix (the last may still be assembling), and each is right
    good = [e for e in epochs if _checksum_ok(e.sentences[EPOCH_ORDER.index("GGA")])]
    by_time = {round(_seconds_of_day(e.utc), 2): e for e in good}
    assert len(good) - 1 <= len(fixes) <= len(good)
    for fix in fixes:
        epoch = by_time[round(fix.time_s, 2)]
        _assert_fix_matches_epoch(fix, epoch, velocity_may_be_missing=True)
        if math.isnan(fix.vel_enu_mps[0]):  # RMC lost, and VTG lost or ambiguous (see driver)
            assert not _checksum_ok(epoch.sentences[EPOCH_ORDER.index("RMC")])


def test_random_bytes_and_bit_flips_never_raise_nor_yield_a_corrupt_fix() -> None:
    rng = np.random.default_rng(123)
    gps = NmeaGps("loop://")
    assert gps.feed(rng.integers(0, 256, 200_000, dtype=np.uint8).tobytes(), 0.0) == []
    assert gps.feed(b"$" * 5000 + b"\n" + b"$GPGGA,,,*\r\n$GPGGA,1,2*ZZ\r\n\xff\xfe$\r\n", 0.0) == []
    assert gps.counters.unparsed > 0

    sink = BytesCollector()
    emulator, epochs = _recording_emulator(sink, rate_hz=10, seed=4)
    emulator.step(30.0)
    # one flipped bit in each of 150 sentences: an XOR checksum always catches a single-bit error
    # (two flips in one sentence can cancel, so at most one per sentence)
    lines = bytes(sink.buffer).split(b"\r\n")[:-1]
    hit = rng.choice(len(lines), size=150, replace=False)
    corrupted = []
    for i, line in enumerate(lines):
        if i in hit:
            line = bytearray(line)
            line[int(rng.integers(0, len(line)))] ^= 1 << int(rng.integers(0, 7))
            line = bytes(line)
        corrupted.append(line + b"\r\n")
    stream = np.frombuffer(b"".join(corrupted), dtype=np.uint8)
    gps = NmeaGps("loop://")
    fixes = _feed_in_random_chunks(gps, stream.tobytes(), seed=1)
    by_time = {round(_seconds_of_day(e.utc), 2): e for e in epochs}
    assert len(fixes) > len(epochs) // 2
    for fix in fixes:  # nothing corrupt gets through
        epoch = by_time.get(round(fix.time_s, 2))
        assert epoch is not None
        _assert_fix_matches_epoch(fix, epoch, velocity_may_be_missing=True)


@pytest.mark.parametrize("silent", [False, True])
def test_outage_gives_no_valid_fix(silent: bool) -> None:
    clock = FakeClock(0.0)
    gps = NmeaGps("loop://", clock=clock)
    gps.open()
    try:
        faults = GpsFaults(outages=((10.0, 10.0),), outage_silent=silent)
        emulator, epochs = _recording_emulator(gps.serial, rate_hz=1, faults=faults)
        fixes, ages = [], {}
        for k in range(31):
            emulator.step(float(k))
            clock.t = float(k)
            fixes += gps.read_fixes()
            ages[k] = gps.age_s()
        clock.t = 32.0
        fixes += gps.read_fixes()  # the stream is quiet: the last epoch is flushed by the timeout
    finally:
        gps.close()
    assert emulator.counters.outage_epochs == 10
    in_outage = [f for f in fixes if 10 <= f.time_s % 86400 < 20]
    assert all(not f.valid for f in in_outage)
    assert all(f.valid for f in fixes if not 10 <= f.time_s % 86400 < 20)
    if silent:
        assert in_outage == [] and gps.counters.invalid_fixes == 0 and len(fixes) == 21
    else:
        assert len(in_outage) == 10 and gps.counters.invalid_fixes == 10 and len(fixes) == 31
        assert all(math.isnan(f.lat_rad) and f.quality == FixQuality.INVALID for f in in_outage)
    assert gps.counters.fixes == len(fixes)
    # fix age: the last valid fix (t = 9) ages through the outage, and resets once fixes return
    assert ages[19] >= 9.0 and ages[25] <= 1.0


@pytest.mark.parametrize("sentences", [("RMC", "VTG", "GGA", "GST", "ZDA"), ("GGA",)])
def test_time_of_fix_is_unwrapped_across_midnight(sentences) -> None:
    """With ZDA/RMC the date carries the day change; with GGA only, the jump back does."""
    sink = BytesCollector()
    start = datetime(2024, 12, 31, 23, 59, 55, 500000, tzinfo=timezone.utc)
    emulator = GpsEmulator(HARBIN, sink, rate_hz=2, start_utc=start, sentences=sentences)
    emulator.step(10.0)
    gps = NmeaGps("loop://", epoch_sentences=sentences)
    fixes = _feed_in_random_chunks(gps, bytes(sink.buffer))
    times = np.array([f.time_s for f in fixes])
    assert len(times) == 21
    assert times[0] == pytest.approx(86395.5)
    assert np.allclose(np.diff(times), 0.5)
    assert times[-1] == pytest.approx(86405.5)
    if "ZDA" in sentences:
        assert gps.last_utc == datetime(2025, 1, 1, 0, 0, 5, 500000, tzinfo=timezone.utc)


# --------------------------------------------------------------------------- validation
@pytest.mark.parametrize("baud", [4800, 230400, 921600, 12345])
def test_driver_rejects_baud_outside_9600_to_115200(baud: int) -> None:
    with pytest.raises(ValueError, match="baud"):
        NmeaGps("loop://", baud)


@pytest.mark.parametrize("rate_hz", [0.5, 0.0, 10.5, 20.0])
def test_emulator_rejects_rate_outside_1_to_10_hz(rate_hz: float) -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        GpsEmulator(HARBIN, BytesCollector(), rate_hz=rate_hz)


def test_emulator_and_faults_validation_name_the_field() -> None:
    with pytest.raises(ValueError, match="talker"):
        GpsEmulator(HARBIN, BytesCollector(), talker="GL")
    with pytest.raises(ValueError, match="bad_checksum_probability"):
        GpsFaults(bad_checksum_probability=1.5)
    with pytest.raises(ValueError, match="sentences"):
        GpsEmulator(HARBIN, BytesCollector(), sentences=("GSV",))


def test_driver_open_failure_and_read_before_open_are_clear() -> None:
    with pytest.raises(GpsLinkError, match="/dev/does-not-exist"):
        NmeaGps("/dev/does-not-exist").open()
    with pytest.raises(GpsLinkError, match="open"):
        NmeaGps("loop://").read_fixes()
