"""The GPS driver's direct descriptor read (``NmeaGps._read_fd``) against pyserial's ``read``.

On a POSIX port the driver reads the descriptor itself (pyserial's ``read`` costs a ``select`` and
its bookkeeping per chunk, two of them a poll). What must hold: the same bytes, so the same fixes
and counters, whichever path reads them; an empty line is not a port gone; a port gone (the pty's
master closed, as a device unplugged) is seen the same way; URL ports (``loop://``) keep pyserial.
"""
from __future__ import annotations

import time

import pytest

from drivers.gps_nmea.driver import NmeaGps
from sim_backends.gps_emulator import BytesCollector, GpsEmulator, stationary_truth
from sim_backends.pty_link import open_pty

N_EPOCHS = 40  # ~17 kB of NMEA: several of a pty's ~4 kB reads


class _FixedClock:
    """The driver's clock held still, so the fixes' receive times do not depend on when a read ran."""

    def now(self) -> float:
        return 100.0

    def sleep(self, dt: float) -> None:
        pass


@pytest.fixture(scope="module")
def nmea() -> bytes:
    sink = BytesCollector()
    emulator = GpsEmulator(stationary_truth(45.7, 126.6, 150.0), sink, rate_hz=1.0, seed=5,
                          formatter="template")  # the driver is under test, not the formatter: no compile
    emulator.step(N_EPOCHS - 0.5)  # epochs at 0, 1, ..., N_EPOCHS - 1 s
    assert emulator.counters.epochs == N_EPOCHS
    return bytes(sink.buffer)


def _driver(port: str, pyserial: bool, monkeypatch) -> NmeaGps:
    if pyserial:
        monkeypatch.setattr(NmeaGps, "_fd", property(lambda self: None))
    driver = NmeaGps(port, clock=_FixedClock(), reconnect_attempts=0)
    driver.open()
    return driver


def _read_through(data: bytes, pyserial: bool, monkeypatch):
    link = open_pty()
    driver = _driver(link.slave_path, pyserial, monkeypatch)
    seen = bytearray()
    driver.on_bytes.append(lambda chunk, t: seen.extend(chunk))
    fixes, written, end = [], 0, time.monotonic() + 5.0
    try:
        assert (driver._fd is None) == pyserial
        while len(seen) < len(data) and time.monotonic() < end:  # bounded: the pty takes ~4 kB at a time
            if written < len(data):
                written += link.write(data[written:])
            fixes += driver.read_fixes()
            time.sleep(0.0005)
        for _ in range(3):  # nothing waiting: an empty line, not a port gone
            assert driver.read_fixes() == [] and driver.connected
        return bytes(seen), fixes, dict(vars(driver.counters))
    finally:
        driver.close()
        link.close()
        monkeypatch.undo()


def test_descriptor_read_gives_what_pyserial_read_gives(nmea, monkeypatch):
    (fast_bytes, fast, fast_counters), (ref_bytes, ref, ref_counters) = [
        _read_through(nmea, pyserial, monkeypatch) for pyserial in (False, True)]
    assert fast_bytes == ref_bytes == nmea  # every byte written, in order, on both paths
    assert fast == ref and fast_counters == ref_counters
    # one fix an epoch (its last sentence, ZDA, ends it), at the emulator's epoch times
    assert [fix.time_s for fix in fast] == [float(k) for k in range(N_EPOCHS)]
    assert fast_counters["sentences"] == nmea.count(b"\n")
    assert fast_counters["bad_checksums"] == fast_counters["unparsed"] == 0


@pytest.mark.parametrize("pyserial", [False, True])
def test_a_port_gone_is_seen_the_same_way(nmea, pyserial, monkeypatch):
    link = open_pty()
    driver = _driver(link.slave_path, pyserial, monkeypatch)
    try:
        # two epochs: the first ends when the second begins, the second at its ZDA (the first says what an epoch holds)
        link.write(nmea[: nmea.index(b"\n", nmea.index(b"ZDA", nmea.index(b"ZDA") + 1)) + 1])
        end = time.monotonic() + 5.0
        got = []
        while not got and time.monotonic() < end:
            got = driver.read_fixes()
            time.sleep(0.0005)
        assert [fix.time_s for fix in got] == [0.0, 1.0] and driver.connected
        link.close()  # the device unplugged: the slave's next read fails (EIO)
        driver.read_fixes()
        assert not driver.connected
    finally:
        driver.close()
        link.close()


def test_url_ports_keep_pyserial_read(nmea):
    driver = NmeaGps("loop://", clock=_FixedClock())
    driver.open()
    try:
        assert driver._fd is None
        driver.serial.write(nmea[:4000])
        seen = bytearray()
        driver.on_bytes.append(lambda chunk, t: seen.extend(chunk))
        driver.read_fixes()
        assert bytes(seen) == nmea[:4000]
    finally:
        driver.close()
