"""The FOG IMU driver's direct descriptor read (``drivers.serial_fd``, used by ``FogImu``) against pyserial's ``read``.

On a POSIX port the driver reads the descriptor itself (pyserial's ``read`` costs a ``select`` and
its bookkeeping per ~4 kB a pty hands out). What must hold: the same bytes, so the same samples and
counters, whichever path reads them; a port gone is seen the same way; other ports (URL handlers)
keep pyserial's read. And ``concat_samples``, which joins the decoded blocks, is ``np.concatenate``.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.fog_imu.codec import concat_samples, encode_frames
from drivers.fog_imu.driver import FogImu
from drivers.interfaces import IMU_SAMPLE_DTYPE
from sim_backends.pty_link import open_pty

N_FRAMES = 600  # 24 kB: several of a pty's ~4 kB reads, and a concatenated backlog


def _frames(n: int) -> bytes:
    k = np.arange(1, n + 1)
    dtheta = np.column_stack([k * 1e-9, np.full(n, 6.3e-8), np.full(n, 3.6e-8)])
    dv = np.tile([0.0, 0.0, 9.79e-3], (n, 1))
    return encode_frames(dtheta, dv, k % 128, k * 5000)


def _read_everything(driver: FogImu, n_frames: int, link=None, data: bytes = b"", deadline_s: float = 5.0):
    """Reads until ``n_frames`` samples came, writing ``data`` to ``link`` as the pty takes it (it
    holds only so much, and hands bytes over through a kernel worker); bounded in time."""
    parts, got, written = [], 0, 0
    end = time.monotonic() + deadline_s
    while got < n_frames and time.monotonic() < end:
        if written < len(data):
            written += link.write(data[written:])
        block = driver.read_block()
        if len(block):
            parts.append(block.samples)
            got += len(block)
        else:
            time.sleep(0.001)
    return concat_samples(parts) if parts else np.zeros(0, IMU_SAMPLE_DTYPE)


def _opened_driver(link, pyserial: bool, monkeypatch) -> FogImu:
    """The driver on ``link``, reading through pyserial's ``read`` when ``pyserial`` (else the descriptor)."""
    driver = FogImu(link.slave_path, read_timeout_s=0.0, reconnect=False)
    if pyserial:
        monkeypatch.setattr(FogImu, "_fd", property(lambda self: None))
    driver.open()
    return driver


def _read_through(data: bytes, pyserial: bool, monkeypatch) -> tuple[np.ndarray, dict]:
    link = open_pty()
    driver = _opened_driver(link, pyserial, monkeypatch)
    try:
        assert (driver._fd is None) == pyserial
        return _read_everything(driver, len(data) // 40, link, data), dict(vars(driver.counters))
    finally:
        driver.close()
        link.close()
        monkeypatch.undo()


def test_descriptor_read_gives_what_pyserial_read_gives(monkeypatch):
    data = _frames(N_FRAMES)
    (fast, fast_counters), (ref, ref_counters) = [_read_through(data, pyserial, monkeypatch) for pyserial in (False, True)]
    assert len(fast) == len(ref) == N_FRAMES
    assert fast.tobytes() == ref.tobytes()
    assert fast_counters == ref_counters
    assert fast_counters["frames"] == N_FRAMES and fast_counters["crc_errors"] == 0
    # and the samples are the frames written, not merely equal to each other
    np.testing.assert_array_equal(fast["device_time_s"], np.arange(1, N_FRAMES + 1) * 5000 * 1e-6)
    np.testing.assert_array_equal(fast["dtheta_rad"][:, 0], np.float32(np.arange(1, N_FRAMES + 1) * 1e-9))


@pytest.mark.parametrize("pyserial", [False, True])
def test_a_port_gone_is_seen_the_same_way(pyserial, monkeypatch):
    """Closing the pty's master (the device unplugged): the next read fails, the driver drops the
    port and says why, with pyserial's words on either path."""
    link = open_pty()
    driver = _opened_driver(link, pyserial, monkeypatch)
    try:
        link.write(_frames(10))
        assert len(_read_everything(driver, 10)) == 10
        link.close()
        end = time.monotonic() + 5.0
        while driver.connected and time.monotonic() < end:
            assert len(driver.read_block()) == 0
        assert not driver.connected
        assert driver.last_error is not None
        assert driver.last_error.startswith("SerialException: ")
        assert "read failed: " in driver.last_error or "returned no data" in driver.last_error
    finally:
        driver.close()


def test_url_ports_keep_pyserial_read():
    driver = FogImu("loop://", read_timeout_s=0.0, reconnect=False)
    driver.open()
    try:
        assert driver._fd is None
        driver.port.write(_frames(50))
        assert len(_read_everything(driver, 50)) == 50
    finally:
        driver.close()


def test_concat_samples_is_numpy_concatenate():
    rng = np.random.default_rng(3)
    parts = [np.zeros(n, IMU_SAMPLE_DTYPE) for n in (7, 0, 130, 1)]
    for p in parts:
        p["device_time_s"] = rng.random(len(p))
        p["dtheta_rad"] = rng.random((len(p), 3))
        p["sequence"] = rng.integers(0, 128, len(p))
        p["temperature_c"] = rng.random(len(p))
    for case in (parts, parts[:1], [parts[2][::2], parts[0]]):  # the last: a strided view, numpy's own path
        got, ref = concat_samples(case), np.concatenate(case)
        assert got.dtype == ref.dtype and got.shape == ref.shape
        assert got.tobytes() == ref.tobytes()
    joined = concat_samples(parts)
    assert joined.flags.writeable and not any(np.shares_memory(joined, p) for p in parts)  # a new array
