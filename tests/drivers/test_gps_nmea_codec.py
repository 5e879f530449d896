"""The NMEA codec's one field table, walked both ways: serialise == pynmeagps, serialise -> parse == values.

pynmeagps' own ``NMEAMessage(...).serialize()`` and ``NMEAReader.parse`` are the independent
references: the codec is a faster walk of their payload definitions and must give their bytes
and their values.
"""
from __future__ import annotations

import datetime
import math
import random
from functools import reduce

import pytest
from pynmeagps import GET, VALCKSUM, NMEAMessage, NMEAReader

from drivers.gps_nmea import codec

EPOCH = ("GGA", "RMC", "VTG", "ZDA", "GST")
HEADING = ("HDT", "THS", "ASHR")  # pynmeagps' msgIDs; ASHR is talker P (PASHR)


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
    elif msg_id == "HDT":
        fields = dict(headingT=round(rnd.uniform(0, 359.999), 3), headingTu="T")
    elif msg_id == "THS":
        fields = dict(headt=round(rnd.uniform(0, 359.999), 3), mi=rnd.choice("AEMSV"))
    elif msg_id == "ASHR":
        fields = dict(utctime=t, trueHdg=round(rnd.uniform(0, 359.99), 2), trueHdgInd="T",
                      roll=round(rnd.uniform(-40, 40), 2), pitch=round(rnd.uniform(-20, 20), 2),
                      reserved=rnd.choice(["", "+0.01", "-1.25"]), rollAcc=round(rnd.uniform(0, 2), 3),
                      pitchAcc=round(rnd.uniform(0, 2), 3), hdgAcc=round(rnd.uniform(0, 2), 3),
                      gnssQual=rnd.randint(0, 6), imuAlign=rnd.randint(0, 4))
    else:  # GST
        fields = dict(time=t, **{name: round(rnd.uniform(0.01, 30), 2)
                                 for name in ("rangeRms", "stdMajor", "stdMinor", "orient", "stdLat", "stdLong",
                                              "stdAlt")})
    # the N/S, E/W fields follow from the signs; leave out a few others (pynmeagps' nominal values fill them)
    if msg_id in codec.PROPRIETARY:
        return fields  # all of them: the published layout, not pynmeagps' nominal values, is the reference
    return {k: v for k, v in fields.items() if k in ("time", "lat", "lon") or rnd.random() < 0.9}


def _values(message) -> dict:
    return {k: v for k, v in vars(message).items() if not k.startswith("_") and k not in ("talker", "msgID")}


def test_the_table_covers_the_epoch_and_heading_sentences_with_pynmeagps_field_names():
    from pynmeagps.nmeatypes_get import NMEA_PAYLOADS_GET
    from pynmeagps.nmeatypes_get_prop import NMEA_PAYLOADS_GET_PROP

    assert set(EPOCH) == set(codec.SENTENCE_TYPES)
    assert set(codec.FIELDS) == set(EPOCH) | set(HEADING)
    for msg_id, rows in codec.FIELDS.items():
        payloads = NMEA_PAYLOADS_GET_PROP if msg_id in codec.PROPRIETARY else NMEA_PAYLOADS_GET
        assert [(name, adef) for name, adef, _ in rows] == list(payloads[msg_id].items())
    # PASHR as published (Trimble, NovAtel): time, heading, T, roll, pitch, heave/reserved,
    # roll/pitch/heading accuracy, GNSS quality, IMU alignment status
    assert [name for name, _, _ in codec.FIELDS["ASHR"]] == [
        "utctime", "trueHdg", "trueHdgInd", "roll", "pitch", "reserved", "rollAcc", "pitchAcc", "hdgAcc",
        "gnssQual", "imuAlign"]


def _published_pashr(fields: dict) -> bytes:
    """PASHR built by hand from the published layout (nominal '' for fields left out)."""
    order = [name for name, _, _ in codec.FIELDS["ASHR"]]
    texts = []
    for name in order:
        value = fields.get(name, "")
        if isinstance(value, datetime.time):
            value = f"{value:%H%M%S}.{value.microsecond // 10000:02d}"
        texts.append(str(value))
    body = "PASHR," + ",".join(texts)
    return f"${body}*{reduce(lambda a, b: a ^ b, body.encode(), 0):02X}\r\n".encode()


@pytest.mark.parametrize("msg_id", EPOCH + HEADING)
def test_serialise_matches_pynmeagps_and_parses_back_to_the_values(msg_id):
    rnd = random.Random(msg_id)
    talkers = ["P"] if msg_id in codec.PROPRIETARY else ["GP", "GN", "GL", "GA", "BD"]
    for _ in range(300):
        fields = _random_fields(rnd, msg_id)
        talker = rnd.choice(talkers)
        raw = codec.serialize_sentence(talker, msg_id, **fields)
        if msg_id in codec.PROPRIETARY:  # pynmeagps cannot build PASHR from keywords: the published layout
            assert raw == _published_pashr(fields)
        else:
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


# a published example (NovAtel OEM7 PASHR log): the checksum is theirs
NOVATEL_PASHR = b"$PASHR,163029.000,158.09,T,-0.30,+0.31,+0.01,0.029,0.029,0.059,1,1*3B"


def test_the_published_pashr_example_parses_on_the_fast_path_and_serialises_back_byte_for_byte():
    parsed = codec.parse_sentence(NOVATEL_PASHR)
    assert isinstance(parsed, codec.ParsedSentence) and (parsed.talker, parsed.msgID) == ("P", "ASHR")
    reference = NMEAReader.parse(NOVATEL_PASHR, msgmode=GET, validate=VALCKSUM)
    assert _values(parsed) == _values(reference)
    assert (parsed.utctime, parsed.trueHdg, parsed.trueHdgInd, parsed.roll, parsed.pitch, parsed.reserved) == (
        datetime.time(16, 30, 29), 158.09, "T", -0.30, 0.31, "+0.01")
    assert (parsed.rollAcc, parsed.pitchAcc, parsed.hdgAcc, parsed.gnssQual, parsed.imuAlign) == (
        0.029, 0.029, 0.059, 1, 1)
    texts = NOVATEL_PASHR[7:-3].decode().split(",")
    names = [name for name, _, _ in codec.FIELDS["ASHR"]]
    assert codec.serialize_sentence("P", "ASHR", **dict(zip(names, texts))) == NOVATEL_PASHR + b"\r\n"
    with pytest.raises(Exception):  # a wrong checksum: pynmeagps' NMEAParseError, as for every sentence
        codec.parse_sentence(NOVATEL_PASHR[:-2] + b"3C")


@pytest.mark.parametrize("msg_id", ["HDT", "ASHR"])
def test_heading_sentences_parse_the_same_with_pynmea2(msg_id):
    """pynmea2, the independent parser, knows HDT and PASHR (its ASHRATT); it has no THS."""
    pynmea2 = pytest.importorskip("pynmea2")
    rnd = random.Random(f"pynmea2-{msg_id}")
    for _ in range(200):
        fields = _random_fields(rnd, msg_id)
        if msg_id == "HDT":
            fields.update(headingT=round(rnd.uniform(0, 359.999), 3), headingTu="T")  # never left out
        else:
            fields["reserved"] = rnd.choice(["+0.00", "-0.25"])  # NovAtel's heave: pynmea2 reads it as a float
        raw = codec.serialize_sentence("P" if msg_id == "ASHR" else "GP", msg_id, **fields)
        other = pynmea2.parse(raw.decode().strip(), check=True)
        ours = codec.parse_sentence(raw.strip())
        if msg_id == "HDT":
            assert float(other.heading) == ours.headingT and other.hdg_true == "T"
        else:
            assert type(other).__name__ == "ASHRATT"
            assert (other.true_heading, other.roll, other.pitch) == (ours.trueHdg, ours.roll, ours.pitch)
            assert other.heave == float(ours.reserved) and other.is_true_heading == ours.trueHdgInd == "T"
            assert (other.roll_accuracy, other.pitch_accuracy, other.heading_accuracy) == (
                ours.rollAcc, ours.pitchAcc, ours.hdgAcc)
            assert (int(other.aiding_status), int(other.imu_status)) == (ours.gnssQual, ours.imuAlign)
            assert other.timestamp.replace(tzinfo=None) == ours.utctime


def test_a_pashr_with_another_message_id_or_talker_is_pynmeagps_own():
    """PASHR,ATT / PASHR,HPR ... carry a message id first: not the table's sentence."""
    body = "PASHR,HPR,163029.00,158.09,1.0,2.0,0.01,0.02,0,0,2.1,1.5"
    line = f"${body}*{reduce(lambda a, b: a ^ b, body.encode(), 0):02X}".encode()
    parsed = codec.parse_sentence(line)
    assert not isinstance(parsed, codec.ParsedSentence)
    assert parsed.msgID == "ASHR" and getattr(parsed, "msgId", None) == "HPR"
    with pytest.raises(Exception):  # PASHR needs talker P: pynmeagps decides (and refuses)
        codec.serialize_sentence("GP", "ASHR", trueHdg=1.0)
