"""The GPS emulator's template formatter against its reference, pynmeagps' field table.

``GpsEmulator(formatter="template")`` (the default, the virtual bench's) writes each sentence from
one format string and takes the epoch's checksums in one compiled call; ``formatter="pynmeagps"``
builds every sentence through ``serialize_sentence`` (pynmeagps' ``val2str`` per field, itself held
to ``NMEAMessage.serialize()`` in tests/drivers/test_fast_paths.py). Both must put the same bytes on
the wire, epoch after epoch, with every fault the emulator injects, and leave the same counters and
the same per-epoch records. Nothing here is compared with stored bytes: the reference is run beside.
"""
from __future__ import annotations

import math
from datetime import datetime, timezone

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
        faults=GpsFaults(outages=((20.0, 15.0), (100.0, 3.0)), bad_checksum_probability=0.2,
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


@pytest.mark.parametrize("case", list(CASES))
def test_template_formatter_writes_the_reference_bytes(case):
    seconds = 140.0
    fast, fast_em, fast_epochs = _run("template", seconds, **CASES[case])
    ref, ref_em, ref_epochs = _run("pynmeagps", seconds, **CASES[case])
    assert len(ref_epochs) >= 140 and len(ref) > 10_000
    assert fast == ref  # the stream, garbage and broken checksums included
    assert vars(fast_em.counters) == vars(ref_em.counters)
    assert fast_epochs == ref_epochs  # sentences sent, truth, reported values
    assert fast_em.last_epoch == ref_em.last_epoch == ref_epochs[-1]


def test_the_cases_reach_the_formatter_s_branches():
    """The comparison above could pass on streams that miss a branch: check they do not."""
    _, _, dual = _run("pynmeagps", 140.0, **CASES["dual antenna, DGPS, every fault"])
    _, em_sw, south_west = _run("pynmeagps", 140.0, **CASES["south-west, GN, RTK, 10 Hz, some sentences"])
    _, em_silent, silent = _run("pynmeagps", 140.0, **CASES["silent outage, no attitude, midnight"])
    sent = b"".join(s for e in dual for s in e.sentences)
    assert b",D*" in sent and b",N*" in sent and b"1.0,0000*" in sent  # DGPS and no-fix sentences
    assert any(_checksum(s[1:-5]) != int(s[-4:-2], 16) for e in dual for s in e.sentences)  # broken checksums
    sw = b"".join(s for e in south_west for s in e.sentences)
    assert b",S," in sw and b",W," in sw and b"$GNGGA" in sw and b",4," in sw and b"-28.125" in sw
    assert em_silent.counters.outage_epochs > 0 and any(not e.sentences for e in silent)
    no_attitude = [s for e in silent for s in e.sentences if s.startswith(b"$PASHR")]
    assert no_attitude and all(b",T,,,," in s for s in no_attitude)  # roll and pitch empty without a truth
    _, _, north = _run("pynmeagps", 5.0, **CASES["heading on north"])
    on_north = b"".join(north[0].sentences)
    assert b",0000.00000,N,00000.00000,E," in on_north
    assert b"$GPHDT,0.000,T*" in on_north and b"$GPTHS,0.000,A*" in on_north and b",0.00,T," in on_north
    days = {e.utc.date() for e in silent}
    assert len(days) == 2 and em_sw.counters.epochs == 1401


def test_batched_checksums_are_nmea_s_xor():
    bodies = [b"GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,", b"", b"PASHR,1,2", b"x" * 300]
    joined = b"\n".join(bodies)
    # the published GGA example's checksum (*47), and the XOR of each body by the definition
    assert checksums(joined)[0] == 0x47
    assert checksums(joined) == _checksums_python(joined) == [_checksum(b) for b in bodies]


def test_formatter_is_checked():
    with pytest.raises(ValueError, match="formatter"):
        GpsEmulator(_moving_truth(45.7, 126.6, 1.0), BytesCollector(), formatter="fast")
