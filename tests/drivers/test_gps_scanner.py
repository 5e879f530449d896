"""The GPS driver's compiled scanner (drivers/gps_nmea/scanner.py) against the codec's table walk.

The reference is ``codec.parse_sentence`` (pynmeagps' field table, itself held to ``NMEAReader.parse``
in test_gps_fast_parse.py and test_fast_paths.py): a driver with ``parser="table"`` gives it every
line. The compiled driver must return the same fixes (every field, compared by ``repr``, which tells
-0.0 from 0.0 and round-trips every float to the bit) and end with the same counters, on

* the emulator's output over a long run with every fault it injects (bad checksums, garbage bursts,
  loud and silent outages), lines dropped and cut across reads, a DGPS receiver and a GN talker,
  both hemispheres and both sides of the prime meridian, midnight and a year's rollover;
* hand-written receiver lines (u-blox and NovAtel style, lower-case hex checksums, empty fields,
  shapes the scanner leaves to the codec: ``1e2``, `` 0.9``, a time without decimals ...).

And the scanner's values themselves, field by field, against the codec's on every line it takes;
its ``round(x, 10)`` against Python's on exact ties and their neighbours.
"""
from __future__ import annotations

import math
import random
import re
from datetime import date, datetime, timezone

import numpy as np
import pytest

from drivers.gps_nmea import codec, scanner
from drivers.gps_nmea.codec import _checksum
from drivers.gps_nmea.driver import NmeaGps
from drivers.interfaces import FixQuality
from sim_backends.gps_emulator import HEADING_SENTENCE_TYPES, BytesCollector, GnssTruth, GpsEmulator, GpsFaults


def _crossing_truth(lat0_deg: float, lon0_deg: float, span_s: float):
    """A ship crossing (lat0, lon0) at the middle of the run, so the reported signs flip (noise ~2 m)."""
    def truth(t: float) -> GnssTruth:
        f = (t - span_s / 2) / span_s
        return GnssTruth(math.radians(lat0_deg + 4e-4 * f), math.radians(lon0_deg + 4e-4 * f), 12.0,
                         (3.0 * math.sin(t / 7), 2.0 * math.cos(t / 9), 0.0), (0.04 * t) % (2 * math.pi),
                         0.02 * math.sin(t), -0.01)
    return truth


def _emulator_stream() -> bytes:
    streams = []
    # across the equator and the prime meridian, over midnight and new year, loud outages
    sink = BytesCollector()
    GpsEmulator(_crossing_truth(0.0, 0.0, 240.0), sink, rate_hz=2.0, seed=3,
                start_utc=datetime(2024, 12, 31, 23, 59, 0, tzinfo=timezone.utc),
                faults=GpsFaults(outages=((40.0, 8.0), (150.0, 3.0)), bad_checksum_probability=0.05,
                                 garbage_probability=0.06),
                heading_sentences=HEADING_SENTENCE_TYPES).step(240.0)
    streams.append(bytes(sink.buffer))
    # south-west, near the antimeridian, a DGPS receiver with a GN talker, a silent outage
    sink = BytesCollector()
    GpsEmulator(_crossing_truth(-33.9, -179.9997, 120.0), sink, rate_hz=1.0, seed=4, talker="GN",
                fix_quality=FixQuality.DGPS, geoid_separation_m=-21.5,
                start_utc=datetime(2025, 1, 1, 0, 30, 0, tzinfo=timezone.utc),
                faults=GpsFaults(outages=((30.0, 10.0),), outage_silent=True, bad_checksum_probability=0.05,
                                 garbage_probability=0.05), heading_sentences=("HDT",)).step(120.0)
    streams.append(bytes(sink.buffer))
    rnd = random.Random(5)
    out = []
    for line in b"".join(streams).split(b"\r\n"):
        if rnd.random() < 0.06:
            continue  # a dropped line
        out.append(line)
    return b"\r\n".join(out)


def _read(stream: bytes, parser: str, seed: int) -> tuple[list[list[str]], dict, object, str]:
    gps = NmeaGps("loop://", parser=parser)
    rnd = random.Random(seed)
    got, i = [], 0
    while i < len(stream):
        n = rnd.randint(1, 600)  # reads cut lines anywhere
        got.append([repr(fix) for fix in gps.feed(stream[i:i + n], received_time_s=i / 1e4)])
        i += n
    return got, vars(gps.counters), gps.last_utc, repr(gps.last_valid_fix)


@pytest.fixture(scope="module")
def emulator_stream() -> bytes:
    return _emulator_stream()


def test_emulator_stream_same_fixes_and_counters(emulator_stream):
    compiled = _read(emulator_stream, "compiled", 1)
    reference = _read(emulator_stream, "table", 1)
    assert compiled == reference
    fixes = [f for chunk in reference[0] for f in chunk]
    counters = reference[1]
    # the stream did exercise what is compared
    assert len(fixes) > 400 and counters["invalid_fixes"] > 10
    assert counters["bad_checksums"] > 20 and counters["unparsed"] > 20
    for field in ("lat_rad", "lon_rad"):  # both hemispheres, both sides of the meridian
        assert any(re.search(field + r"=-\d", f) for f in fixes) and any(re.search(field + r"=\d", f) for f in fixes)
    assert any("quality=<FixQuality.DGPS" in f for f in fixes) and any("heading_rad=None" not in f for f in fixes)
    assert reference[2].year == 2025  # over new year's midnight
    status = scanner.scan(emulator_stream + b"\n")[0]
    assert np.mean(status == scanner.ACCEPTED) > 0.8  # the compiled path, not the fallback, did most lines


def _sentence(body: str, lower: bool = False) -> bytes:
    checksum = "%02x" % _checksum(body.encode()) if lower else "%02X" % _checksum(body.encode())
    return f"${body}*{checksum}".encode()


# lines as receivers write them: the scanner takes them
RECEIVER_LINES = [
    "GNRMC,083559.00,A,4717.11437,N,00833.91522,E,0.004,77.52,091202,,,A,V",  # u-blox NMEA 4.10
    "GNVTG,77.52,T,,M,0.004,N,0.008,K,A",
    "GNGGA,083559.00,4717.11399,N,00833.91590,E,1,08,1.01,499.6,M,48.0,M,,",
    "GNGST,083559.00,1.8,,,,1.7,1.3,2.2",
    "GNZDA,083559.00,09,12,2002,00,00",
    "GPGGA,083600.00,4717.11399,S,00833.91590,W,2,09,1.0,1048.47,M,-16.27,M,08,0123",  # NovAtel style
    "GPRMC,083600.00,A,4717.11399,S,00833.91590,W,0.080,323.3,091202,0.0,E,D,V",
    "GPHDT,75.5664,T",
    "GPTHS,77.52,E",
    "PASHR,083600.000,224.19,T,-01.26,+00.83,,0.101,0.113,0.267,1,0",
    "GPGGA,083601.00,0000.00000,S,00000.0000,W,1,04,9.9,0.0,M,0.0,M,,",  # zeros signed: -0.0
    "GPGGA,083602.00,,,,,0,00,99.99,,,,,,",  # no fix, empty fields
    "GPRMC,083602.00,V,,,,,,,091202,,,N,V",
    "GPVTG,,,,,,,,,N",
    "GPTHS,,V",
    "PASHR,083602.000,,T,,,,,,,0,0",
    "GPGGA,235959.999999,8959.99999,N,17959.99999,E,1,12,0.6,8848.86,M,-28.5,M,,",
    "GPZDA,235959.999999,31,12,1999,00,00",
    "GPGGA,000000.5,4807.038,N,01131.000,E,5,08,0.9,545.4,M,46.9,M,,",  # one decimal of a second
    "GPRMC,000000.5,A,4807.038,N,01131.000,E,022.4,084.4,290200,003.1,W,A,V",  # 29 Feb 2000
    "GPGGA,000001.00,4807.038,N,01131.000,E,1,08,.9,+545.4,M,-0,M,5.,",  # .9, +545.4, -0, 5.
    "GPRMC,000001.00,A,4807.038,N,01131.000,E,1.0,2.0,300200,,,A,V",  # 30 Feb: no date
    "GPTHS,12.5,M",
    "GPHDT,,T",
]
# shapes the scanner leaves to the codec (which may take them, fall back to pynmeagps or refuse them)
DELEGATED_LINES = [
    "GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # time without decimals
    "GPGGA,123520.00,4807.038,N,01131.000,E,1,08, 0.9,5.454e2,M,46.9,M,,",  # a space, an exponent
    "GPGGA,123521.00,-4807.038,N,01131.000,E,+1,08,0.9,545.4,M,46.9,M,,",  # a signed lat
    "GPGGA,123522.00,4807.038,N,01131.000,E,1,08,0.12345678901234567890,545.4,M,46.9,M,,",  # > 2**53
    "GPGGA,246000.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,",  # hour 24
    "GPGGA,123523.00,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,1.0,AAAA",  # station not an integer
    "GPRMC,144326.00,A,5107.0017737,N,11402.3291611,W,0.080,323.3,210307,0.0,E,A",  # NMEA 2.3: 12 fields
    "GPRMC,144327.00,A,5107.0017737,N,11402.3291611,W,0.080,323.3,000307,0.0,E,A,V",  # day 0
    "GPRMC,144328.00,A,5107.0017737,N,11402.3291611,W,0.080,323.3,21037,0.0,E,A,V",  # a short date
    "GPGSV,3,1,11,03,03,111,00,04,15,270,00,06,01,010,00,13,06,292,00",  # a sentence not scanned
    "PASHR,ATT,123.4,1.0",  # not the roll-and-pitch PASHR
    "GPZDA,144329.00,xx,03,2007,00,00",
    "GPTHS,inf,A",
]


def _lines(lower_every: int = 3) -> bytes:
    lines = [_sentence(body, lower=(k % lower_every == 0)) for k, body in enumerate(RECEIVER_LINES)]
    odd = [_sentence(body) for body in DELEGATED_LINES]
    # and damaged ones: a bad checksum, junk in front, a line without '$', CR CR, a tab
    damaged = [_sentence(RECEIVER_LINES[2])[:-2] + b"00", b"\x80\x81junk" + _sentence(RECEIVER_LINES[0]),
               b"GPGGA,no dollar*00", _sentence(RECEIVER_LINES[1]) + b"\r\r", b"\t" + _sentence(RECEIVER_LINES[7])]
    return b"\r\n".join(lines[:12] + odd + damaged + lines[12:]) + b"\r\n"


def test_receiver_lines_same_fixes_and_counters():
    stream = _lines()
    results = [_read(stream, parser, seed) for parser in ("compiled", "table") for seed in (1, 2)]
    assert results[0] == results[2] and results[1] == results[3]  # the reads' cuts do not matter either
    fixes = [f for chunk in results[2][0] for f in chunk]
    assert len(fixes) >= 6 and results[2][1]["bad_checksums"] == 1 and results[2][1]["unparsed"] >= 3
    assert any("lat_rad=-0.0," in f and "lon_rad=-0.0," in f for f in fixes)
    status = scanner.scan(stream)[0]
    n_good = len(RECEIVER_LINES)
    assert status[:12].tolist() == [scanner.ACCEPTED] * 12
    assert status[12:12 + len(DELEGATED_LINES)].tolist() == [scanner.DELEGATE] * len(DELEGATED_LINES)
    assert status[-(n_good - 12):].tolist() == [scanner.ACCEPTED] * (n_good - 12)


def _same(value: object, scanned: float, adef: str) -> bool:
    if adef in ("DE", "IN", "LA", "LN"):
        if value == "":
            return math.isnan(scanned)
        return repr(float(value)) == repr(scanned)  # to the bit, the sign of zero too
    if adef == "TM":
        if value == "":
            return math.isnan(scanned)
        return ((value.hour * 60 + value.minute) * 60 + value.second) * 1000000 + value.microsecond == scanned
    if adef == "DT":  # yymmdd as a number; the driver finds an impossible date (the codec's '')
        if math.isnan(scanned):
            return value == ""
        yy, mmdd = divmod(int(scanned), 10000)
        try:
            return value == date(yy + (2000 if yy < 69 else 1900), mmdd // 100, mmdd % 100)
        except ValueError:
            return value == ""
    return scanned == (ord(value) if len(value) == 1 else -1.0)


def _random_number(rnd: random.Random) -> str:
    digits = "".join(rnd.choice("0123456789") for _ in range(rnd.randint(1, 17)))
    point = rnd.randint(0, len(digits))
    text = digits[:point] + "." + digits[point:] if rnd.random() < 0.8 else digits
    return rnd.choice(["", "", "-", "+"]) + text


def test_scanned_values_are_the_codecs_field_by_field():
    rnd = random.Random(7)
    bodies = list(RECEIVER_LINES)
    for _ in range(600):  # decimals of every length and shape (GST is eight of them), lat/lon of all sizes
        bodies.append("GPGST,%02d%02d%02d.%d," % (rnd.randint(0, 23), rnd.randint(0, 59), rnd.randint(0, 59),
                                                  rnd.randint(0, 999)) + ",".join(_random_number(rnd)
                                                                                    for _ in range(7)))
        lat = "%02d%02d.%s" % (rnd.randint(0, 89), rnd.randint(0, 59), "".join(rnd.choice("0123456789")
                                                                                for _ in range(rnd.randint(1, 9))))
        lon = "%03d%02d.%s" % (rnd.randint(0, 179), rnd.randint(0, 59), "".join(rnd.choice("0123456789")
                                                                                 for _ in range(rnd.randint(1, 9))))
        bodies.append(f"GNGGA,101010.00,{lat},{rnd.choice('NS')},{lon},{rnd.choice('EW')},1,{rnd.randint(0, 40)},"
                      f"{_random_number(rnd)},{_random_number(rnd)},M,{_random_number(rnd)},M,,")
    lines = [_sentence(body, lower=rnd.random() < 0.5) for body in bodies]
    status, kinds, _, _, values = scanner.scan(b"\n".join(lines) + b"\n")
    assert np.mean(status == scanner.ACCEPTED) > 0.5
    for line, st, kind, row in zip(lines, status, kinds, values.tolist()):
        if st != scanner.ACCEPTED:
            continue
        reference = codec.parse_sentence(line)
        assert reference.msgID == scanner.KINDS[kind]
        for j, (name, adef, _) in enumerate(codec.FIELDS[reference.msgID]):
            assert _same(getattr(reference, name), row[j], adef), (line, name, getattr(reference, name), row[j])


def test_round10_is_pythons_round():
    rnd = np.random.default_rng(11)
    xs = np.concatenate([
        (2 * rnd.integers(0, 181 * 2048, 8000) + 1) / 2048.0,  # x * 1e10 ends in exactly .5: ties, to even
        rnd.uniform(0, 181, 8000), rnd.uniform(0, 1e-3, 1000),
        np.nextafter(np.arange(1, 4001) / 1e10 + 0.5e-10, 0), np.nextafter(np.arange(1, 4001) / 1e10 + 0.5e-10, 1),
        [0.0, 90.0, 180.0, 45.7, 126.6, 48.1173],
    ])
    bad = [x for x in xs.tolist() if scanner.round10(x) != round(x, 10)]
    assert bad == []


def test_fix_built_without_setattr_is_a_gps_fix():
    from drivers.gps_nmea.driver import _gps_fix
    from drivers.interfaces import GpsFix

    values = (1.5, -0.1, 0.2, 30.0, (1.0, 2.0, 0.0), FixQuality.DGPS, 9, 0.9, 1.4, 7.25, 0.5, -0.01, 0.02, True)
    fast, reference = _gps_fix(*values), GpsFix(*values)
    assert fast == reference and repr(fast) == repr(reference) and hash(fast) == hash(reference)
    assert vars(fast) == vars(reference) and list(vars(fast)) == list(vars(reference))
    with pytest.raises(AttributeError):
        fast.lat_rad = 0.0  # still frozen
