"""The GPS emulator's compiled and template formatters against their reference, pynmeagps' field table.

``GpsEmulator(formatter="compiled")`` (the default, the virtual bench's) writes an epoch's sentences
in one compiled call; ``formatter="template"`` (where the compiled call gives up) writes each
sentence from one format string and takes the epoch's checksums in one compiled call; ``formatter="pynmeagps"``
builds every sentence through ``serialize_sentence`` (pynmeagps' ``val2str`` per field, itself held
to ``NMEAMessage.serialize()`` in tests/drivers/test_fast_paths.py). Both must put the same bytes on
the wire, epoch after epoch, with every fault the emulator injects, and leave the same counters and
the same per-epoch records. Nothing here is compared with stored bytes: the reference is run beside.
"""
from __future__ import annotations

import functools
import math
from datetime import datetime, timezone

import numpy as np
import pytest

from drivers.gps_nmea.codec import _checksum, checksums, _checksums_python
from drivers.interfaces import FixQuality
from sim_backends.gps_emulator import BytesCollector, GnssTruth, GpsEmulator, GpsFaults


def _moving_truth(lat_deg: float, lon_deg: float, heading0_rad: float, attitude: bool = True):
    """A ship on a wavy track: speed, course and the heading sweep (the heading passes north)."""
    lat0, lon0 = math.radians(lat_deg), math.radians(lon_deg)

    def truth(t: float) -> GnssTruth:
        ve, vn = 3.0 * math.sin(t / 7.0), -2.0 * math.cos(t / 11.0)
        heading = (heading0_rad + 0.013 * t) % (2.0 * math.pi)
        return GnssTruth(lat0 + 1e-6 * t, lon0 - 2e-6 * t, 40.0 + math.sin(t), (ve, vn, 0.1), heading,
                         0.02 * math.sin(t) if attitude else None, -0.01 * math.cos(t) if attitude else None)

    return truth


CASES = {
    "single antenna, fix": dict(truth=_moving_truth(45.7, 126.6, 1.0)),
    "dual antenna, DGPS, every fault": dict(
        truth=_moving_truth(45.7, 126.6, 2 * math.pi - 0.05), heading_sentences=("HDT", "THS", "PASHR"),
        fix_quality=FixQuality.DGPS,
        faults=GpsFaults(outages=((20.0, 15.0), (60.0, 3.0)), bad_checksum_probability=0.2,
                         garbage_probability=0.15, garbage_max_bytes=50)),
    "south-west, GN, RTK, 10 Hz, some sentences": dict(
        truth=_moving_truth(-33.9, -70.6, 3.0), talker="GN", rate_hz=10.0, sentences=("GGA", "RMC", "ZDA"),
        heading_sentences=("PASHR", "THS"), fix_quality=FixQuality.RTK_FIXED, geoid_separation_m=-28.125,
        sigma_heading_deg=0.2, sigma_attitude_deg=0.03),
    # on the equator and the meridian, a heading a hair west of north, without noise: a zero
    # latitude is N, a zero longitude E, and "%.3f" of the heading would give 360.000
    "heading on north": dict(truth=lambda t: GnssTruth(0.0, 0.0, 150.0, (0.0, 0.0, 0.0), 2 * math.pi - 1e-7, 0.0, 0.0),
                             heading_sentences=("HDT", "THS", "PASHR"), sigma_heading_deg=0.0,
                             sigma_horizontal_m=0.0),
    "silent outage, no attitude, midnight": dict(
        truth=_moving_truth(0.0, 179.99999, 6.2, attitude=False), heading_sentences=("HDT", "PASHR"),
        start_utc=datetime(2024, 12, 31, 23, 59, 0, 370000, tzinfo=timezone.utc), rate_hz=5.0,
        faults=GpsFaults(outages=((10.0, 20.0),), outage_silent=True, bad_checksum_probability=0.05)),
}


def _run(formatter: str, seconds: float, **kwargs):
    sink, epochs = BytesCollector(), []
    emulator = GpsEmulator(kwargs.pop("truth"), sink, seed=17, formatter=formatter, on_epoch=epochs.append, **kwargs)
    # steps of uneven length: several epochs in one step, and steps with none
    t = 0.0
    while t < seconds:
        t = min(seconds, t + 0.37 + 2.9 * (len(epochs) % 3 == 0))
        emulator.step(t)
    return bytes(sink.buffer), emulator, epochs


SECONDS = 80.0


@functools.lru_cache(maxsize=None)
def _reference(case: str):
    return _run("pynmeagps", SECONDS, **CASES[case])


@pytest.mark.parametrize("formatter", ["compiled", "template"])
@pytest.mark.parametrize("case", list(CASES))
def test_template_formatter_writes_the_reference_bytes(case, formatter):
    fast, fast_em, fast_epochs = _run(formatter, SECONDS, **CASES[case])
    ref, ref_em, ref_epochs = _reference(case)
    assert len(ref_epochs) >= SECONDS and len(ref) > 5_000
    assert fast == ref  # the stream, garbage and broken checksums included
    assert vars(fast_em.counters) == vars(ref_em.counters)
    assert fast_epochs == ref_epochs  # sentences sent, truth, reported values
    assert fast_em.last_epoch == ref_em.last_epoch == ref_epochs[-1]


def test_the_cases_reach_the_formatter_s_branches():
    """The comparison above could pass on streams that miss a branch: check they do not."""
    _, _, dual = _reference("dual antenna, DGPS, every fault")
    _, em_sw, south_west = _reference("south-west, GN, RTK, 10 Hz, some sentences")
    _, em_silent, silent = _reference("silent outage, no attitude, midnight")
    sent = b"".join(s for e in dual for s in e.sentences)
    assert b",D*" in sent and b",N*" in sent and b"1.0,0000*" in sent  # DGPS and no-fix sentences
    assert any(_checksum(s[1:-5]) != int(s[-4:-2], 16) for e in dual for s in e.sentences)  # broken checksums
    sw = b"".join(s for e in south_west for s in e.sentences)
    assert b",S," in sw and b",W," in sw and b"$GNGGA" in sw and b",4," in sw and b"-28.125" in sw
    assert em_silent.counters.outage_epochs > 0 and any(not e.sentences for e in silent)
    no_attitude = [s for e in silent for s in e.sentences if s.startswith(b"$PASHR")]
    assert no_attitude and all(b",T,,,," in s for s in no_attitude)  # roll and pitch empty without a truth
    _, _, north = _reference("heading on north")
    on_north = b"".join(north[0].sentences)
    assert b",0000.00000,N,00000.00000,E," in on_north
    assert b"$GPHDT,0.000,T*" in on_north and b"$GPTHS,0.000,A*" in on_north and b",0.00,T," in on_north
    days = {e.utc.date() for e in silent}
    assert len(days) == 2 and em_sw.counters.epochs == 801


def test_batched_checksums_are_nmea_s_xor():
    bodies = [b"GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,", b"", b"PASHR,1,2", b"x" * 300]
    joined = b"\n".join(bodies)
    # the published GGA example's checksum (*47), and the XOR of each body by the definition
    assert checksums(joined)[0] == 0x47
    assert checksums(joined) == _checksums_python(joined) == [_checksum(b) for b in bodies]


def test_formatter_is_checked():
    with pytest.raises(ValueError, match="formatter"):
        GpsEmulator(_moving_truth(45.7, 126.6, 1.0), BytesCollector(), formatter="fast")


def test_block_drawn_noise_is_the_documented_gauss_markov_stream():
    """The position and velocity noise are drawn in blocks; each epoch must still get the normals of
    its own draws: x[0] = sigma w, x[k+1] = phi x[k] + sigma sqrt(1 - phi^2) w (exact discretisation of
    a first-order Gauss-Markov process, phi = exp(-dt / tau)), then the velocity's sigma_v w, all from
    the first child of the seed's SeedSequence (the emulator's documented stream order)."""
    seed, rate_hz, tau_s, sigma_h, sigma_v, sigma_vel = 23, 5.0, 7.0, 1.5, 2.5, 0.2
    epochs = []
    truth = lambda t: GnssTruth(0.8, 2.2, 150.0, (0.0, 0.0, 0.0))  # noqa: E731 - at rest: velocity = noise
    emulator = GpsEmulator(truth, BytesCollector(), seed=seed, rate_hz=rate_hz, correlation_time_s=tau_s,
                           sigma_horizontal_m=sigma_h, sigma_vertical_m=sigma_v, sigma_velocity_mps=sigma_vel,
                           on_epoch=epochs.append)
    emulator.step(400.0)  # 2001 epochs: several blocks of normals
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(5)[0])
    sigma = np.array([sigma_h, sigma_h, sigma_v])
    phi = math.exp(-1.0 / rate_hz / tau_s)
    x = sigma * rng.standard_normal(3)
    expected_noise, expected_vel = [], []
    for k in range(len(epochs)):
        if k:
            x = phi * x + sigma * math.sqrt(1.0 - phi**2) * rng.standard_normal(3)
        expected_noise.append(x)
        expected_vel.append(sigma_vel * rng.standard_normal(2))
    assert len(epochs) == 2001
    assert np.array_equal(np.array([e.noise_enu_m for e in epochs]), np.array(expected_noise))
    assert np.array_equal(np.array([e.vel_enu_mps[:2] for e in epochs]), np.array(expected_vel))


def test_compiled_fixed_point_is_pythons_percent_f():
    """The compiled formatter's "%.kf" (and "%+.kf", zfill) against Python's, on exact ties
    (j / 2**m: x * 10**k ends in .5 exactly, rounded to even) and ordinary values."""
    from sim_backends.gps_emulator import _put_fixed

    rnd = np.random.default_rng(3)
    ties = [(2 * j + 1) / 2.0 ** m for m in range(1, 12) for j in rnd.integers(0, 400_000, 60).tolist()]
    values = ties + rnd.uniform(-400, 400, 3000).tolist() + [0.0, -0.0, -0.001, 359.9995, 1e-9, 0.125, 2.675]
    out = np.zeros(64, np.uint8)
    for x in values:
        for decimals, plus, width in ((2, False, 0), (3, False, 0), (5, False, 11), (2, True, 0)):
            end = _put_fixed(out, 0, x, decimals, plus, width)
            expected = (("%+.*f" if plus else "%.*f") % (decimals, x)).zfill(width)
            assert out[:end].tobytes().decode() == expected, (x, decimals, plus, width)
