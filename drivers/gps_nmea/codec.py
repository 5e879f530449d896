"""NMEA 0183 codec of the epoch sentences (GGA, RMC, VTG, ZDA, GST) and the heading sentences
(HDT, THS, PASHR): one field table, two walks.

pynmeagps is the reference for the sentences (its GET payload definitions, its field
conversions ``NMEAMessage.str2val`` / ``val2str`` / ``nomval``). Building a full
``NMEAMessage`` costs ~0.1 ms a sentence, which a virtual bench pays five times per
simulated second on each side of the wire, so this module takes pynmeagps' payload
definitions of the sentences once into :data:`FIELDS` and walks that one table
both ways:

* :func:`serialize_sentence` (the emulator): ``NMEAMessage(talker, msg_id, GET, **fields).serialize()``,
  byte for byte;
* :func:`parse_sentence` (the driver): ``NMEAReader.parse(line, msgmode=GET, validate=VALCKSUM)``,
  the same values under the same attribute names.

Anything the table does not cover (another sentence, a talker pynmeagps does not know,
a sentence that is not well formed, a field that does not convert) goes to pynmeagps
itself, so every odd case is pynmeagps' own decision. Tests compare both walks with
pynmeagps over random and damaged sentences (tests/drivers/test_fast_paths.py,
tests/drivers/test_gps_nmea.py).

The heading sentences of a dual-antenna receiver, under pynmeagps' names:

* ``HDT`` (heading, true): ``headingT`` (degrees), ``headingTu`` ('T'); empty heading = none.
* ``THS`` (true heading and status): ``headt`` (degrees), ``mi`` (mode: A autonomous,
  E estimated, M manual, S simulator, V invalid).
* ``PASHR`` (Ashtech/Trimble/NovAtel proprietary, no message id in the payload: pynmeagps'
  ``NMEA_PAYLOADS_GET_PROP["ASHR"]``, talker ``P``, msgID ``ASHR``): ``utctime``, ``trueHdg``
  (degrees), ``trueHdgInd`` ('T'), ``roll``, ``pitch`` (degrees, sign always written),
  ``reserved`` (heave in m on NovAtel, unsupported on Trimble), ``rollAcc``, ``pitchAcc``,
  ``hdgAcc`` (1-sigma degrees), ``gnssQual`` (GGA's quality codes, 0 no fix), ``imuAlign``
  (0 GPS only, 1 coarse levelling, 2 degraded, 3 aligned, 4 full navigation). pynmeagps
  parses it but cannot build it from keywords (its PASHR key needs a payload), so the table
  walk here is the only serialiser; the tests hold it to the published layout
  (``$PASHR,hhmmss.sss,hhh.hh,T,rrr.rr,ppp.pp,xxx.xx,a.aaa,b.bbb,c.ccc,d,e*hh``) and to
  pynmeagps' and pynmea2's parse of it.
"""
from __future__ import annotations

import re
from datetime import date, time as dtime
from types import SimpleNamespace

from pynmeagps import GET, VALCKSUM, NMEAMessage, NMEAReader

SENTENCE_TYPES = ("RMC", "VTG", "GGA", "GST", "ZDA")  # the epoch sentences, in u-blox order within an epoch
# the heading sentences as they are named on the wire (after the talker; PASHR is its whole address)
HEADING_SENTENCE_TYPES = ("HDT", "THS", "PASHR")
# wire name -> (talker or None for any, pynmeagps msgID): how each is serialised and parsed
HEADING_MSG_IDS = {"HDT": (None, "HDT"), "THS": (None, "THS"), "PASHR": ("P", "ASHR")}
PROPRIETARY = frozenset({"ASHR"})  # msgIDs of talker P in the table (no message id in their payload)
# the wire's speed units: RMC/VTG knots (an international nautical mile, 1852 m, an hour; the same
# mile as nav.earth.NMI_M, which a driver may not import) and VTG km/h
KNOT_MPS = 1852.0 / 3600.0
KMPH_MPS = 1000.0 / 3600.0

# field kinds that need more than str2val/val2str: the time and date of the fast parse, and
# the hemisphere fields (N/S, E/W) that carry the sign of lat/lon
_KIND_TIME, _KIND_DATE, _KIND_LAT, _KIND_LON = "time", "date", "lat", "lon"


def _field_table() -> tuple[dict[str, tuple[tuple[str, str, str], ...]], frozenset[str]]:
    """pynmeagps' GET payload definitions of the epoch and heading sentences as ``(name, type, kind)`` rows.

    Only flat definitions (no repeating groups) of field types this module handles are taken;
    a sentence missing here is left to pynmeagps. Also returns the talkers pynmeagps knows.
    """
    try:
        from pynmeagps import nmeatypes_core as nmt
        from pynmeagps.nmeatypes_get import NMEA_PAYLOADS_GET
        from pynmeagps.nmeatypes_get_prop import NMEA_PAYLOADS_GET_PROP
    except ImportError:  # pragma: no cover - another pynmeagps layout: pynmeagps does it all
        return {}, frozenset()
    simple = {nmt.CH, nmt.ST, nmt.LAD, nmt.LND, nmt.QS, nmt.HX, nmt.DE, nmt.IN, nmt.LA, nmt.LN, nmt.TM, nmt.DT}
    kinds = {nmt.TM: _KIND_TIME, nmt.DT: _KIND_DATE, nmt.LAD: _KIND_LAT, nmt.LND: _KIND_LON}
    table = {}
    for msg_id in (*SENTENCE_TYPES, "HDT", "THS", *PROPRIETARY):
        payloads, known = ((NMEA_PAYLOADS_GET_PROP, nmt.NMEA_MSGIDS_PROP) if msg_id in PROPRIETARY
                           else (NMEA_PAYLOADS_GET, nmt.NMEA_MSGIDS))
        pdict = payloads.get(msg_id)
        if (isinstance(pdict, dict) and msg_id in known
                and all(isinstance(adef, str) and adef in simple and not name.endswith(nmt.GROUP)
                        for name, adef in pdict.items())):
            table[msg_id] = tuple((name, adef, kinds.get(adef, "")) for name, adef in pdict.items())
    return table, frozenset(nmt.NMEA_TALKERS)


FIELDS, _KNOWN_TALKERS = _field_table()


def _checksum(body: bytes) -> int:
    """NMEA's XOR of the bytes between ``$`` and ``*``."""
    checksum = 0
    for byte in body:
        checksum ^= byte
    return checksum


def _checksums_python(bodies: bytes) -> list[int]:
    return [_checksum(body) for body in bodies.split(b"\n")]


try:  # the XOR of a whole epoch's sentences in one compiled call (~2 us for eight, against ~2 us each)
    import numba
    import numpy as np

    @numba.njit(cache=True, nogil=True)
    def _checksums_kernel(bodies):  # pragma: no cover - compiled
        out = np.empty(len(bodies) + 1, np.int64)
        k = 0
        checksum = 0
        for byte in bodies:
            if byte == 10:
                out[k] = checksum
                k += 1
                checksum = 0
            else:
                checksum ^= byte
        out[k] = checksum
        return out[:k + 1]

    @numba.njit(cache=True, nogil=True)
    def _checksum_one(body):  # pragma: no cover - compiled
        checksum = 0
        for byte in body:
            checksum ^= byte
        return checksum

    def checksums(bodies: bytes) -> list[int]:
        """NMEA checksums of sentence bodies joined by ``\\n`` (one per piece, empty pieces included)."""
        return _checksums_kernel(bodies).tolist()

except ImportError:  # pragma: no cover - numba is a project dependency; Python still works
    checksums, _checksum_one = _checksums_python, _checksum


def warm_up() -> None:
    """Load (or compile, on a cold cache) the checksum kernels now, not at a live port's first sentence."""
    checksums(b"GP\nGP")
    _checksum_one(b"GP")


# ----------------------------------------------------------------------------- serialise
def serialize_sentence(talker: str, msg_id: str, **fields) -> bytes:
    """``NMEAMessage(talker, msg_id, GET, **fields).serialize()``, without building the message object.

    The same field formatting (``val2str``, its nominal values for absent fields, N/S and
    E/W from the sign of lat/lon) and checksum, in one pass over :data:`FIELDS`.
    """
    table = FIELDS.get(msg_id)
    if table is None or not (talker == "P" if msg_id in PROPRIETARY else talker in _SERIALIZE_TALKERS):
        return NMEAMessage(talker, msg_id, GET, **fields).serialize()
    val2str, nomval = NMEAMessage.val2str, NMEAMessage.nomval
    payload = []
    seen: dict = {}
    for name, adef, kind in table:
        if kind == _KIND_LON and "lon" in seen:
            lon = seen["lon"]
            val = ("W" if lon < 0 else "E") if isinstance(lon, (int, float)) else "E"
        elif kind == _KIND_LAT and "lat" in seen:
            lat = seen["lat"]
            val = ("S" if lat < 0 else "N") if isinstance(lat, (int, float)) else "N"
        else:
            val = fields[name] if name in fields else nomval(adef, GET)
        seen[name] = val
        payload.append(val2str(val, adef, False))
    body = (talker + msg_id + "," + ",".join(payload) if payload else talker + msg_id).encode("utf-8")
    return b"$" + body + b"*%02X\r\n" % _checksum(body)


# ----------------------------------------------------------------------------- parse
# the sentences the fast parse takes: a talker (not P: proprietary), a sentence of the table, printable
# fields without the reserved $ * ! \ ^ ~ ... (as NMEAReader accepts them), a hex checksum; or PASHR
# whose first field starts with two digits (a time: how pynmeagps tells it from PASHR,ATT ...)
_WELL_FORMED = re.compile(rb"\$(?:([A-OQ-Z][A-Z])(GGA|RMC|VTG|GST|ZDA|HDT|THS)|(P)(ASHR)(?=,\d\d)),"
                          rb"([ -#%-)+-~]*)\*([0-9A-Fa-f]{2})")
_TIME_FIELD = re.compile(r"\d{6}\.\d{1,6}")
_DATE_FIELD = re.compile(r"\d{6}")
# the talkers serialize_sentence writes itself: those pynmeagps knows that the fast parse reads back
_SERIALIZE_TALKERS = frozenset(t for t in _KNOWN_TALKERS if len(t) == 2 and re.fullmatch(r"[A-OQ-Z][A-Z]", t))


class ParsedSentence(SimpleNamespace):
    """A sentence's fields under pynmeagps' attribute names (``msgID``, ``talker``, ``lat`` ...)."""


def _time_field(text: str):
    hh, mm, ss = int(text[0:2]), int(text[2:4]), int(text[4:6])
    if hh > 23 or mm > 59 or ss > 59:
        return NMEAMessage.str2val(text, "TM")
    return dtime(hh, mm, ss, int(text[7:].ljust(6, "0")))  # strptime's %f: 1 to 6 digits of a second


def _date_field(text: str):
    day, month, year = int(text[0:2]), int(text[2:4]), int(text[4:6])
    if not (1 <= day <= 31 and 1 <= month <= 12):
        return NMEAMessage.str2val(text, "DT")
    try:
        return date(year + (2000 if year < 69 else 1900), month, day)  # strptime's %y pivot
    except ValueError:
        return ""  # pynmeagps' value for an impossible date


def _text(text: str):
    return text  # CH, ST, LAD, LND, QS, HX: str2val keeps the text


def _decimal(text: str):
    return float(text) if text != "" else text  # str2val's DE


def _integer(text: str):
    return int(text) if text != "" else text  # str2val's IN


class _CachedConverter:
    """``str2val(text, adef)`` of a time (TM) or date (DT) field, remembering the latest (text, value).

    An epoch's timed sentences carry the same time text, so its value is converted once. The fast
    conversion is taken when the text has the plain shape (``shape``), else pynmeagps' ``str2val``.
    datetime.time and .date are immutable, so the value can be shared; the pair is one tuple, read
    and replaced whole, so a parse on another thread never sees one text with another's value.
    """

    __slots__ = ("shape", "fast", "adef", "last")

    def __init__(self, shape: re.Pattern, fast, adef: str) -> None:
        self.shape, self.fast, self.adef, self.last = shape, fast, adef, ("", "")

    def __call__(self, text: str):
        last = self.last
        if text == last[0]:
            return last[1]
        value = self.fast(text) if self.shape.fullmatch(text) else NMEAMessage.str2val(text, self.adef)
        self.last = (text, value)
        return value


_time_value = _CachedConverter(_TIME_FIELD, _time_field, "TM")
_date_value = _CachedConverter(_DATE_FIELD, _date_field, "DT")


def _converter(adef: str, kind: str):
    """The conversion ``NMEAMessage.str2val(text, adef)`` makes, chosen once per field of the table
    (str2val walks its chain of type tests for every field of every sentence)."""
    if kind == _KIND_TIME:
        return _time_value
    if kind == _KIND_DATE:
        return _date_value
    if adef == "DE":
        return _decimal
    if adef == "IN":
        return _integer
    if adef in ("LA", "LN"):
        return _dmm2ddd
    if adef in ("CH", "ST", "LAD", "LND", "QS", "HX"):
        return _text
    return lambda text: NMEAMessage.str2val(text, adef)  # pragma: no cover - a type _field_table does not take


try:
    from pynmeagps.nmeahelpers import dmm2ddd as _dmm2ddd  # what str2val calls for LA / LN
except ImportError:  # pragma: no cover - another pynmeagps layout
    def _dmm2ddd(text: str):
        return NMEAMessage.str2val(text, "LA")

# per sentence: (names, converters, the index of lat and of lon whose N/S, E/W field follows them, or -1)
_PARSE_TABLE = {
    msg_id.encode(): (tuple(name for name, _, _ in table), tuple(_converter(adef, kind) for _, adef, kind in table),
                      next((i - 1 for i, row in enumerate(table) if row[2] == _KIND_LAT), -1),
                      next((i - 1 for i, row in enumerate(table) if row[2] == _KIND_LON), -1))
    for msg_id, table in FIELDS.items()
}


def parse_sentence(line: bytes):
    """``NMEAReader.parse(line, msgmode=GET, validate=VALCKSUM)``, faster for well-formed epoch sentences.

    Raises what ``NMEAReader.parse`` raises (``NMEAParseError`` for a wrong checksum ...).
    """
    match = _WELL_FORMED.fullmatch(line)
    if match is not None:
        talker, msg_id = (match.group(1), match.group(2)) if match.group(2) else (match.group(3), match.group(4))
        entry = _PARSE_TABLE.get(msg_id)
        if entry is not None:
            names, converters, i_lat, i_lon = entry
            fields = match.group(5).decode().split(",")
            if (len(fields) == len(names)
                    and _checksum_one(line[1 : match.start(6) - 1]) == int(match.group(6), 16)):
                try:
                    values = [convert(text) for convert, text in zip(converters, fields)]
                    # pynmeagps signs lat/lon by the N/S, E/W field that follows them
                    for i, negative in ((i_lat, "S"), (i_lon, "W")):
                        if i >= 0 and isinstance(values[i], (int, float)):
                            values[i] = -abs(values[i]) if fields[i + 1] == negative else abs(values[i])
                    sentence = ParsedSentence(talker=talker.decode(), msgID=msg_id.decode())
                    sentence.__dict__.update(zip(names, values))
                    return sentence
                except (TypeError, ValueError, OverflowError):
                    pass  # pynmeagps decides below
    return NMEAReader.parse(line, msgmode=GET, validate=VALCKSUM)
