"""The GPS driver on its fast table walk against the same driver on pynmeagps' own parser.

``drivers.gps_nmea.codec.parse_sentence`` converts the epoch and heading sentences through a table
of pynmeagps' field definitions and hands everything else to ``NMEAReader.parse``. Run beside a
driver whose every line goes to ``NMEAReader.parse`` (the reference), on the same damaged stream
(broken checksums, garbage bursts, outages, mutated fields with a right checksum, cut and glued
lines, fed in random chunks), it must return the same fixes chunk by chunk and end with the same
counters: a malformed line is counted and skipped as pynmeagps' parse decides. The driver's default,
the compiled scanner in front of the table walk, must give them too (tests/drivers/test_gps_scanner.py
holds it to the table walk on more).
"""
from __future__ import annotations

import math
import random

import pytest
from pynmeagps import GET, VALCKSUM, NMEAReader

from drivers.gps_nmea import codec, driver as driver_module
from drivers.gps_nmea.codec import _checksum
from drivers.gps_nmea.driver import NmeaGps
from sim_backends.gps_emulator import HEADING_SENTENCE_TYPES, BytesCollector, GnssTruth, GpsEmulator, GpsFaults


def _truth(t: float) -> GnssTruth:
    return GnssTruth(math.radians(-33.9) + 1e-6 * t, math.radians(151.2), 30.0, (2.0 * math.sin(t / 5), 1.0, 0.0),
                     (0.05 * t) % (2 * math.pi), 0.01, -0.02)


def _stream(seed: int) -> bytes:
    sink = BytesCollector()
    faults = GpsFaults(outages=((15.0, 6.0),), bad_checksum_probability=0.05, garbage_probability=0.08)
    GpsEmulator(_truth, sink, rate_hz=2.0, seed=seed, faults=faults, heading_sentences=HEADING_SENTENCE_TYPES).step(60.0)
    rnd = random.Random(seed)
    out = []
    alphabet = b"0123456789.,-+ENSWAVMKTD*$eZ\x80 "
    for line in bytes(sink.buffer).split(b"\r\n"):
        r = rnd.random()
        if line.startswith(b"$") and b"*" in line and r < 0.25:  # a damaged field, its checksum made right again
            b = bytearray(line[: line.index(b"*")])
            i = rnd.randrange(7, len(b))
            b[i : i + rnd.randint(0, 2)] = bytes([rnd.choice(alphabet)])
            if rnd.random() < 0.8:
                b += b"*%02X" % _checksum(bytes(b[1:])) if b.count(b"*") == 0 else b"*00"
            line = bytes(b)
        elif r < 0.28:
            line = line[: rnd.randrange(0, len(line) + 1)]  # cut short
        out.append(line)
    text = b"\r\n".join(out)
    return text + b"$GPGSV,3,1,11,03,03,111,00*74\r\n$PASHR,HPR,1,2*00\r\n"  # a type pynmeagps alone knows


def _pynmeagps_parse(line: bytes):
    return NMEAReader.parse(line, msgmode=GET, validate=VALCKSUM)


def _read(parse, stream: bytes, seed: int, monkeypatch, parser: str = "table") -> tuple[list[list[str]], dict, int]:
    monkeypatch.setattr(driver_module, "parse_sentence", parse)
    gps = NmeaGps("loop://", parser=parser)
    rnd = random.Random(seed)
    got, i = [], 0
    while i < len(stream):
        n = rnd.randint(1, 400)
        got.append([repr(fix) for fix in gps.feed(stream[i : i + n], received_time_s=i / 1e4)])  # repr: NaN == NaN
        i += n
    return got, vars(gps.counters), gps.last_utc


@pytest.mark.parametrize("seed", [1, 2])
def test_fast_parse_gives_the_fixes_and_counters_of_pynmeagps(seed, monkeypatch):
    stream = _stream(seed)
    fast_hits = []

    def fast_parse(line: bytes):
        sentence = codec.parse_sentence(line)
        fast_hits.append(isinstance(sentence, codec.ParsedSentence))
        return sentence

    fast = _read(fast_parse, stream, seed, monkeypatch)
    reference = _read(_pynmeagps_parse, stream, seed, monkeypatch)
    assert fast == reference
    assert _read(codec.parse_sentence, stream, seed, monkeypatch, parser="compiled") == reference
    fixes, counters = sum(len(chunk) for chunk in fast[0]), fast[1]
    # the stream did exercise what is compared: fixes, invalid ones, and every kind of bad line
    assert sum(fast_hits) > 0.6 * len(fast_hits)  # most lines took the table walk, not the fallback
    assert fixes > 60 and counters["invalid_fixes"] > 5
    assert counters["bad_checksums"] > 10 and counters["unparsed"] > 10 
