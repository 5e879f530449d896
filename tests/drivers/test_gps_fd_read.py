"""The GPS driver's direct descriptor read (``drivers.serial_fd``, used by ``NmeaGps``) against pyserial's ``read``.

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


def _read_through(data: bytes, pyserial: bool, monkeypatch):
    link = open_pty()
    if pyserial:
        monkeypatch.setattr(NmeaGps, "_fd", property(lambda self: None))
    driver = NmeaGps(link.slave_path, clock=_FixedClock(), reconnect_attempts=0)
    driver.open()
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


def _poll_fixes(driver: NmeaGps, deadline_s: float = 5.0) -> list:
    end, got = time.monotonic() + deadline_s, []
    while not got and time.monotonic() < end:
        got = driver.read_fixes()
        time.sleep(0.0005)
    return got


@pytest.mark.parametrize("pyserial", [False, True])
def test_a_port_gone_is_seen_the_same_way_and_reconnected(nmea, pyserial, monkeypatch, tmp_path):
    """The pty's master closed (a device unplugged): the next read fails and the port is dropped,
    on either path; a new pty behind the same path is opened again, and read the same way."""
    port = str(tmp_path / "gps")
    two_epochs = nmea[: nmea.index(b"\n", nmea.index(b"ZDA", nmea.index(b"ZDA") + 1)) + 1]
    link = open_pty(port)
    if pyserial:
        monkeypatch.setattr(NmeaGps, "_fd", property(lambda self: None))
    driver = NmeaGps(port, clock=_FixedClock(), reconnect_interval_s=0.0)
    driver.open()
    try:
        # two epochs: the first ends when the second begins, the second at its ZDA
        link.write(two_epochs)
        assert [fix.time_s for fix in _poll_fixes(driver)] == [0.0, 1.0] and driver.connected
        link.close()  # the slave's next read fails (EIO)
        assert driver.read_fixes() == []
        assert not driver.connected and driver.counters.reconnects == 0
        link = open_pty(port)  # the device back, another pty behind the same path
        later = nmea[nmea.index(b"$GPRMC,000002"): nmea.index(b"\n", nmea.index(b"$GPZDA,000003")) + 1]
        assert driver.read_fixes() == []  # reopened (pyserial's open flushes what the line held)
        assert driver.connected and driver.counters.reconnects == 1
        link.write(later)  # epochs 2 and 3
        got = _poll_fixes(driver)
        assert (driver._fd is None) == pyserial
        assert [fix.time_s for fix in got] == [2.0, 3.0]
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
