"""The NMEA codec's one field table, walked both ways: serialise == pynmeagps, serialise -> parse == values.

pynmeagps' own ``NMEAMessage(...).serialize()`` and ``NMEAReader.parse`` are the independent
references: the codec is a faster walk of their payload definitions and must give their bytes
and their values.
"""
from __future__ import annotations

import datetime
import math
import random

import pytest
from pynmeagps import GET, VALCKSUM, NMEAMessage, NMEAReader

from drivers.gps_nmea import codec

EPOCH = ("GGA", "RMC", "VTG", "ZDA", "GST")


def _random_fields(rnd: random.Random, msg_id: str) -> dict:
    """Typed values (as a receiver would report them) for every field of one sentence, some left empty."""
    t = datetime.time(rnd.randint(0, 23), rnd.randint(0, 59), rnd.randint(0, 59), rnd.randint(0, 99) * 10000)
    lat = rnd.choice([rnd.uniform(-89.9, 89.9), 0.0, -0.000001, 45.7])
    lon = rnd.choice([rnd.uniform(-179.9, 179.9), 126.6, -179.99999, 0.0])
    if msg_id == "GGA":
        fields = dict(time=t, lat=lat, lon=lon, quality=rnd.randint(0, 8), numSV=rnd.randint(0, 40),
                      HDOP=round(rnd.uniform(0.5, 9.0), 2), alt=round(rnd.uniform(-50, 3000), 3), altUnit="M",
                      sep=round(rnd.uniform(-100, 100), 3), sepUnit="M", diffAge=rnd.choice([1.0, 0.0]),
                      diffStation=rnd.choice([0, 123]))
    elif msg_id == "RMC":
        fields = dict(time=t, status=rnd.choice("AV"), lat=lat, lon=lon, spd=round(rnd.uniform(0, 40), 3),
                      cog=round(rnd.uniform(0, 359.99), 2),
                      date=datetime.date(rnd.randint(2000, 2068), rnd.randint(1, 12), rnd.randint(1, 28)),
                      mv=0.0, mvEW="", posMode=rnd.choice("ADN"), navStatus="V")
    elif msg_id == "VTG":
        fields = dict(cogt=round(rnd.uniform(0, 359.99), 2), cogtUnit="T", cogm=0.0, cogmUnit="M",
                      sogn=round(rnd.uniform(0, 40), 3), sognUnit="N", sogk=round(rnd.uniform(0, 70), 3),
                      sogkUnit="K", posMode=rnd.choice("ADN"))
    elif msg_id == "ZDA":
        fields = dict(time=t, day=rnd.randint(1, 28), month=rnd.randint(1, 12), year=rnd.randint(1980, 2100),
                      ltzh="00", ltzn="00")
    else:  # GST
        fields = dict(time=t, **{name: round(rnd.uniform(0.01, 30), 2)
                                 for name in ("rangeRms", "stdMajor", "stdMinor", "orient", "stdLat", "stdLong",
                                              "stdAlt")})
    # the N/S, E/W fields follow from the signs; leave out a few others (pynmeagps' nominal values fill them)
    return {k: v for k, v in fields.items() if k in ("time", "lat", "lon") or rnd.random() < 0.9}


def _values(message) -> dict:
    return {k: v for k, v in vars(message).items() if not k.startswith("_") and k not in ("talker", "msgID")}


def test_the_table_covers_the_epoch_sentences_with_pynmeagps_field_names():
    from pynmeagps.nmeatypes_get import NMEA_PAYLOADS_GET

    assert set(codec.FIELDS) == set(EPOCH) == set(codec.SENTENCE_TYPES)
    for msg_id, rows in codec.FIELDS.items():
        assert [(name, adef) for name, adef, _ in rows] == list(NMEA_PAYLOADS_GET[msg_id].items())


@pytest.mark.parametrize("msg_id", EPOCH)
def test_serialise_matches_pynmeagps_and_parses_back_to_the_values(msg_id):
    rnd = random.Random(msg_id)
    talkers = ["GP", "GN", "GL", "GA", "BD"]
    for _ in range(300):
        fields = _random_fields(rnd, msg_id)
        talker = rnd.choice(talkers)
        raw = codec.serialize_sentence(talker, msg_id, **fields)
        assert raw == NMEAMessage(talker, msg_id, GET, **fields).serialize()  # the independent reference

        parsed = codec.parse_sentence(raw.strip())
        assert isinstance(parsed, codec.ParsedSentence)  # the codec's own walk, not the fallback
        assert (parsed.talker, parsed.msgID) == (talker, msg_id)
        reference = NMEAReader.parse(raw, msgmode=GET, validate=VALCKSUM)
        assert {k: (type(v), v) for k, v in _values(parsed).items()} == \
            {k: (type(v), v) for k, v in _values(reference).items()}
        # and they are the values written, to the wire's resolution
        for name, value in fields.items():
            got = getattr(parsed, name)
            if name in ("lat", "lon"):
                assert got == pytest.approx(value, abs=1e-7)  # 5 decimals of arc minutes
                assert math.copysign(1.0, got) == math.copysign(1.0, value) or value == 0.0
            else:
                assert got == value, (name, raw)


def test_unknown_talker_and_sentences_go_to_pynmeagps():
    fields = dict(time=datetime.time(1, 2, 3), lat=1.5, lon=-2.5)
    # proprietary-looking and unknown talkers: pynmeagps' own decision either way
    for talker in ("P", "U1"):
        try:
            expected = NMEAMessage(talker, "GGA", GET, **fields).serialize()
        except Exception as exc:  # noqa: BLE001
            with pytest.raises(type(exc)):
                codec.serialize_sentence(talker, "GGA", **fields)
        else:
            assert codec.serialize_sentence(talker, "GGA", **fields) == expected
    gll = codec.serialize_sentence("GP", "GLL", **fields)
    assert gll == NMEAMessage("GP", "GLL", GET, **fields).serialize()
    assert not isinstance(codec.parse_sentence(gll.strip()), codec.ParsedSentence)
    assert codec.parse_sentence(gll.strip()).msgID == "GLL"
