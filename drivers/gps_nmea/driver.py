"""NMEA 0183 GNSS receiver driver (GGA, RMC, VTG, ZDA, GST; HDT, THS, PASHR) over any pyserial port or URL.

``NmeaGps("/dev/ttyUSB0")``, ``NmeaGps("/dev/pts/7")``, ``NmeaGps("socket://127.0.0.1:5000")``
and ``NmeaGps("loop://")`` all work the same way: the port is opened with
``serial.serial_for_url`` and read without blocking.

What the driver does with the byte stream
------------------------------------------
* Splits it into lines, keeping a partial line until the rest arrives.
* Skips anything before the last ``$`` of a line (junk glued to a sentence).
* Parses each sentence as ``pynmeagps.NMEAReader.parse`` with checksum
  validation does (``drivers.gps_nmea.codec.parse_sentence``, the field table the
  emulator serialises with). A wrong checksum counts in ``counters.bad_checksums``; anything
  else that is not an NMEA sentence counts in ``counters.unparsed``. Neither
  ever raises. With ``parser="compiled"`` (the default) a read's lines are first scanned in one
  compiled call (``drivers.gps_nmea.scanner``), which converts the sentences a receiver writes
  to the codec's values exactly and hands every other line to the codec; ``parser="table"``
  gives every line to the codec (the reference).
* Groups the sentences of one epoch (they share the UTC time tag; VTG has no
  time tag and joins the epoch being assembled) into one :class:`GpsFix`:
  GGA gives position, quality, satellites, HDOP and altitude; VTG (else RMC)
  gives speed over ground and course; ZDA (else RMC) gives the date; GST gives
  the position sigmas. An epoch without GGA carries no position and yields no fix.
* A dual-antenna receiver's heading sentences join the epoch as the others do: HDT and
  THS have no time tag (they join the epoch being assembled, like VTG), PASHR has its
  own (it must match). They give ``heading_rad``, ``heading_valid`` and, from PASHR,
  ``heading_roll_rad`` / ``heading_pitch_rad`` (see below). A heading in an epoch without
  GGA (a heading at a higher rate than the position, or the epoch's GGA lost) is not
  carried over to a later fix, whose time it does not share: it counts in
  ``counters.headings_without_fix`` and is dropped. A corrupt heading sentence counts in
  ``counters.bad_checksums`` / ``counters.unparsed`` as any other and is skipped; one that
  parses but holds nonsense (a heading outside 0..360, a non-number) gives no heading.

An epoch is complete, and its fix returned, when (first of)
  1. every sentence type seen in the last few epochs has arrived (or the
     types given as ``epoch_sentences``, which may name HDT, THS, PASHR), so a fix
     is out with its last sentence;
  2. a sentence with another time tag, or a second sentence of a type already
     in the epoch, arrives (a sentence of the epoch was lost);
     (a VTG, HDT or THS arriving right after a lost sentence while an epoch is
     incomplete could belong to either epoch and is ignored);
  3. nothing more arrived for ``epoch_timeout_s`` (the stream stopped).

Units and conventions of the returned fixes
--------------------------------------------
* ``lat_rad``/``lon_rad``: WGS-84, radians; NaN when there is no fix.
* ``height_m``: *ellipsoidal* height = GGA altitude above mean sea level +
  GGA geoid separation (an empty separation is taken as 0).
* ``vel_enu_mps``: (speed * sin(course), speed * cos(course), 0.0). NMEA has no
  vertical velocity, so up is reported as 0.0; east/north are NaN when the
  epoch had neither VTG nor RMC speed and course.
* ``time_s``: UTC time of the fix in seconds of the first day seen, unwrapped
  across midnight (day changes come from the ZDA/RMC date when present, else
  from a backward jump of more than 12 h). NMEA carries it to 0.01 s.
* ``sigma_horizontal_m``: per-axis horizontal sigma from GST,
  sqrt((sigma_lat**2 + sigma_lon**2) / 2); DRMS is sqrt(2) times this. NaN without GST.
* ``received_time_s``: the driver clock's time when the GGA sentence was read.
* ``quality``: GGA quality; 3 (PPS) is reported as GPS, 7 (manual) and 8
  (simulation) and anything without a position as INVALID.
* ``heading_rad``: true heading in [0, 2π) from THS, else PASHR, else HDT (the first of
  them the receiver marked valid, else the first with a number); None when the epoch
  had no heading number. ``heading_valid``: THS mode A (autonomous) or E (estimated,
  as GGA's dead reckoning counts as a fix); PASHR with GNSS quality > 0 or an IMU
  alignment status > 0 (an inertial solution carries the heading through an outage);
  HDT with a heading (it has no status: receivers leave it empty when they have none).
  M (manual), S (simulator) and V (invalid) THS headings are reported with
  ``heading_valid`` False. ``heading_roll_rad`` / ``heading_pitch_rad``: PASHR's roll and
  pitch, None without PASHR or with the fields empty.
* Invalid fixes (receiver without fix) are returned too, so consumers see the
  outage; ``counters.fixes`` counts all fixes returned, ``counters.invalid_fixes``
  those among them that are not valid. Epochs with no UTC time at all are not
  returned (nothing can be aligned with them) but count as invalid fixes.

Link loss: when reading fails (port closed, device unplugged, socket closed) the
port is closed and reopened from ``read_fixes`` every ``reconnect_interval_s``;
after ``reconnect_attempts`` consecutive failures :class:`GpsLinkError` is raised
(``reconnect_attempts=None``: keep trying for ever, as a bench whose reference may come back does).
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque
from datetime import date, datetime, time as dtime, timedelta, timezone
from typing import Iterable

import serial

from pynmeagps.exceptions import NMEAMessageError, NMEAParseError, NMEAStreamError, NMEATypeError

from drivers.gps_nmea.codec import (HEADING_SENTENCE_TYPES, KMPH_MPS, KNOT_MPS, SENTENCE_TYPES, parse_sentence,
                                    warm_up)
from drivers.gps_nmea import scanner
from drivers.serial_fd import PortDescriptor, read_available
from drivers.interfaces import Clock, FixQuality, GpsCounters, GpsFix, MonotonicClock

BAUD_RATES = (9600, 19200, 38400, 57600, 115200)
EPOCH_SENTENCE_TYPES = frozenset(SENTENCE_TYPES)
# heading sentences by pynmeagps msgID (PASHR is talker P, msgID ASHR); they join an epoch
HEADING_MSG_IDS = frozenset({"HDT", "THS", "ASHR"})
_ACCEPTED_MSG_IDS = EPOCH_SENTENCE_TYPES | HEADING_MSG_IDS
_UNTIMED = frozenset({"VTG", "HDT", "THS"})  # sentences without a UTC time tag
THS_VALID_MODES = frozenset({"A", "E"})  # autonomous, estimated; not M manual, S simulator, V invalid
SECONDS_PER_DAY = 86400.0

MAX_LINE_BYTES = 1024  # NMEA allows 82; generous for proprietary receivers, bounded against junk
READ_CHUNK_BYTES = 4096
MAX_READS_PER_CALL = 64  # bounds one read_fixes() call even on a firehose
EPOCH_HISTORY = 3  # epochs whose sentence types define a complete epoch
# how lines are parsed: "compiled" (scanner first, the codec for what it does not take) or "table"
# (the codec for every line, the reference); the same fixes and counters
PARSERS = ("compiled", "table")


# GPS time begins in 1980; a receiver date outside this range is a garbled sentence
_PLAUSIBLE_YEARS = (1980, 2200)


class GpsLinkError(ConnectionError):
    """The GPS port could not be opened, or stayed lost after the bounded reconnect attempts."""


def _number(value: object) -> float:
    """pynmeagps gives '' for empty fields; map those (and anything odd) to NaN."""
    if isinstance(value, (int, float)):
        return float(value)
    return math.nan


def _time_key(t: object) -> int | None:
    """A UTC time tag as microseconds of the day (equal keys: equal ``datetime.time``); None if not a time."""
    if not isinstance(t, dtime):
        return None
    return ((t.hour * 60 + t.minute) * 60 + t.second) * 1000000 + t.microsecond


def _time_parts(key: int) -> tuple[int, int, int, int]:
    seconds, microsecond = divmod(key, 1000000)
    return seconds // 3600, seconds // 60 % 60, seconds % 60, microsecond




def _quality(code: object) -> FixQuality:
    if not isinstance(code, int):
        return FixQuality.INVALID
    if code == 3:  # PPS fix: a GPS fix for our purposes
        return FixQuality.GPS
    try:
        return FixQuality(code)
    except ValueError:  # 7 manual input, 8 simulation, or vendor codes: not a measurement
        return FixQuality.INVALID


def _plausible(day: object) -> date | None:
    return day if isinstance(day, date) and _PLAUSIBLE_YEARS[0] <= day.year <= _PLAUSIBLE_YEARS[1] else None


def _zda_date(year: object, month: object, day: object) -> date | None:
    try:
        return _plausible(date(int(year), int(month), int(day)))
    except (TypeError, ValueError, AttributeError, OverflowError):
        return None  # empty or nonsense date fields: the epoch falls back to RMC


# What the fix takes from each sentence, one tuple a sentence (no per-sentence object), the same
# from a pynmeagps message (the codec, below) and from the scanner's values (_SCANNED):
#   GGA (time key, lat_deg, lon_deg, FixQuality, satellites, hdop, alt_m, sep_m)
#   RMC (date | None, speed_kn, course_deg)   VTG (speed_kmh, speed_kn, course_deg)
#   ZDA (date | None,)   GST (sigma_lat_m, sigma_lon_m)
#   THS (heading_deg, valid)   ASHR (heading_deg, aided, roll_deg, pitch_deg)   HDT (heading_deg,)
def _message_record(message: object) -> tuple[str, int | None, tuple] | None:
    """(msgID, time key, record) of a parsed sentence; None for one the driver does not use."""
    kind = getattr(message, "msgID", "")
    if kind not in _ACCEPTED_MSG_IDS:
        return None  # GSV, GSA, other proprietary ...: counted, not needed
    if kind == "ASHR" and (getattr(message, "talker", "") != "P" or hasattr(message, "msgId")):
        return None  # not the roll-and-pitch PASHR (PASHR,HPR / ,ATT ... carry a message id first)
    def get(name: str, default: object) -> object:
        return getattr(message, name, default)

    time_key = _time_key(get("utctime" if kind == "ASHR" else "time", None))
    if kind == "GGA":
        satellites = get("numSV", 0)
        record = (time_key, _number(get("lat", "")), _number(get("lon", "")), _quality(get("quality", "")),
                  satellites if isinstance(satellites, int) else 0, _number(get("HDOP", "")),
                  _number(get("alt", "")), _number(get("sep", "")))
    elif kind == "RMC":
        record = (_plausible(get("date", None)), _number(get("spd", "")), _number(get("cog", "")))
    elif kind == "VTG":
        record = (_number(get("sogk", "")), _number(get("sogn", "")), _number(get("cogt", "")))
    elif kind == "ZDA":
        record = (_zda_date(get("year", None), get("month", None), get("day", None)),)
    elif kind == "GST":
        record = (_number(get("stdLat", "")), _number(get("stdLong", "")))
    elif kind == "THS":
        record = (_number(get("headt", "")), get("mi", "") in THS_VALID_MODES)
    elif kind == "ASHR":
        quality, alignment = get("gnssQual", ""), get("imuAlign", "")
        aided = (isinstance(quality, int) and quality > 0) or (isinstance(alignment, int) and alignment > 0)
        record = (_number(get("trueHdg", "")), aided, _number(get("roll", "")), _number(get("pitch", "")))
    else:  # HDT
        record = (_number(get("headingT", "")),)
    return kind, time_key, record


def _key(v: float) -> int | None:
    return None if v != v else int(v)


_RMC_DATES: dict[float, date | None] = {}  # the scanner's yymmdd codes seen (a run has a handful)


def _rmc_date(code: float) -> date | None:
    if code != code:
        return None  # an empty date field
    day = _RMC_DATES.get(code, False)
    if day is False:
        yy, mmdd = divmod(int(code), 10000)
        try:  # the codec's _date_field: strptime's %y pivot; '' for an impossible date
            day = _plausible(date(yy + (2000 if yy < 69 else 1900), mmdd // 100, mmdd % 100))
        except ValueError:
            day = None
        if len(_RMC_DATES) < 4096:
            _RMC_DATES[code] = day
    return day


# the scanner's values (one list of floats a line, the codec's field order; NaN for an empty field)
# as _message_record's (time key, record)
_SCANNED = {
    "GGA": lambda v: (_key(v[0]), (_key(v[0]), v[1], v[3], _quality("" if v[5] != v[5] else int(v[5])),
                                   0 if v[6] != v[6] else int(v[6]), v[7], v[8], v[10])),
    "RMC": lambda v: (_key(v[0]), (_rmc_date(v[8]), v[6], v[7])),
    "VTG": lambda v: (None, (v[6], v[4], v[0])),
    "GST": lambda v: (_key(v[0]), (v[5], v[6])),
    "ZDA": lambda v: (_key(v[0]), (_zda_date(v[3], v[2], v[1]),)),
    "HDT": lambda v: (None, (v[0],)),
    "THS": lambda v: (None, (v[0], v[1] == 65.0 or v[1] == 69.0)),  # mode A or E
    "ASHR": lambda v: (_key(v[0]), (v[1], v[9] > 0.0 or v[10] > 0.0, v[3], v[4])),  # NaN > 0 is False
}
_SCANNED_BY_CODE = tuple(_SCANNED[kind] for kind in scanner.KINDS)
_SCANNED_KINDS, _ACCEPTED, _DELEGATE = scanner.KINDS, scanner.ACCEPTED, scanner.DELEGATE
_GPS_FIX_FIELDS = tuple(f.name for f in dataclasses.fields(GpsFix))


def _gps_fix(*values) -> GpsFix:
    """``GpsFix(*values)`` without the frozen dataclass's per-field ``object.__setattr__`` (the same
    object: its fields in its __dict__, in order; eq, hash and repr read them)."""
    fix = object.__new__(GpsFix)
    fix.__dict__.update(zip(_GPS_FIX_FIELDS, values))
    return fix


class _Epoch:
    """The records (see _message_record) of one receiver epoch's sentences as they arrive, by msgID
    (its keys are the epoch's sentence types)."""

    __slots__ = ("first_clock_s", "last_clock_s", "time_tag", "records", "gga_clock_s")

    def __init__(self, now: float) -> None:
        self.first_clock_s = self.last_clock_s = now
        self.time_tag: int | None = None  # microseconds of the day
        self.records: dict[str, tuple] = {}
        self.gga_clock_s = math.nan


class NmeaGps:
    """NMEA GNSS receiver on a serial port or pyserial URL (implements ``GnssReceiver``)."""

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        clock: Clock | None = None,
        epoch_sentences: Iterable[str] | None = None,
        epoch_timeout_s: float = 1.5,
        reconnect_attempts: int | None = 10,
        reconnect_interval_s: float = 0.5,
        parser: str = "compiled",
    ) -> None:
        if parser not in PARSERS:
            raise ValueError(f"parser must be one of {PARSERS}, got {parser!r}")
        if baud not in BAUD_RATES:
            raise ValueError(f"baud must be one of {BAUD_RATES} (9600-115200), got {baud!r}")
        if epoch_sentences is not None:
            epoch_sentences = frozenset(epoch_sentences)
            allowed = EPOCH_SENTENCE_TYPES | frozenset(HEADING_SENTENCE_TYPES)
            if not epoch_sentences or not epoch_sentences <= allowed:
                raise ValueError(
                    f"epoch_sentences must be a non-empty subset of {sorted(allowed)}, "
                    f"got {sorted(epoch_sentences)}"
                )
            # the wire's PASHR is pynmeagps' msgID ASHR (talker P)
            epoch_sentences = frozenset("ASHR" if t == "PASHR" else t for t in epoch_sentences)
        if not epoch_timeout_s > 0:
            raise ValueError(f"epoch_timeout_s must be > 0, got {epoch_timeout_s}")
        if reconnect_attempts is not None and reconnect_attempts < 0:
            raise ValueError(f"reconnect_attempts must be >= 0 or None, got {reconnect_attempts}")
        if not reconnect_interval_s >= 0:
            raise ValueError(f"reconnect_interval_s must be >= 0, got {reconnect_interval_s}")

        self.port = port
        self.baud = int(baud)
        self.clock: Clock = clock or MonotonicClock()
        self.epoch_sentences = epoch_sentences
        self.epoch_timeout_s = float(epoch_timeout_s)
        self.reconnect_attempts = None if reconnect_attempts is None else int(reconnect_attempts)
        self.reconnect_interval_s = float(reconnect_interval_s)
        self.parser = parser

        self.counters = GpsCounters()
        # raw bytes as read, for forensics logging: callback(data: bytes, clock_time_s: float)
        self.on_bytes: list = []
        self.last_fix: GpsFix | None = None
        self.last_valid_fix: GpsFix | None = None
        self.last_utc: datetime | None = None
        # heading sentences whose epoch had no GGA (so no fix to carry them); not in GpsCounters

        self._serial: serial.SerialBase | None = None
        self._descriptor = PortDescriptor()
        self._opened = False  # open() called and close() not
        self._failed_reconnects = 0
        self._next_reconnect_s = 0.0
        self._buffer = bytearray()
        self._pending: _Epoch | None = None
        self._type_history: deque[frozenset[str]] = deque(maxlen=EPOCH_HISTORY)
        self._history_types: frozenset[str] | None = None  # their union (None: to be computed)
        self._day_offset = 0
        self._reference_date: date | None = None
        self._last_time_s: float | None = None
        self._sentence_lost = False  # a bad line since the last good sentence: see _accept

    # ------------------------------------------------------------------ link
    def open(self) -> None:
        if self._serial is not None:
            return
        warm_up()  # the parse's compiled checksum and the scanner, before the port's bytes wait for them
        scanner.warm_up()
        try:
            self._serial = self._open_port()
        except (serial.SerialException, OSError, ValueError) as err:
            raise GpsLinkError(f"GPS: cannot open {self.port!r} at {self.baud} baud: {err}") from err
        self._opened = True
        self._failed_reconnects = 0

    def _open_port(self) -> serial.SerialBase:
        # timeout=0: read() returns what is waiting and never blocks the caller
        return serial.serial_for_url(self.port, baudrate=self.baud, timeout=0)

    def close(self) -> None:
        self._opened = False
        self._drop_port()
        self._pending = None

    @property
    def connected(self) -> bool:
        return self._serial is not None

    def _drop_port(self) -> None:
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass  # already gone; nothing to clean up
        self._serial = None
        self._buffer.clear()  # a partial line from a dead link is junk
        self._sentence_lost = True

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    @property
    def serial(self) -> serial.SerialBase | None:
        """The underlying pyserial object (e.g. to feed ``loop://`` or send receiver commands)."""
        return self._serial

    def __enter__(self) -> "NmeaGps":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _try_reconnect(self, now: float) -> None:
        if now < self._next_reconnect_s:
            return
        try:
            self._serial = self._open_port()
        except (serial.SerialException, OSError, ValueError) as err:
            self._failed_reconnects += 1
            if self.reconnect_attempts is not None and self._failed_reconnects > self.reconnect_attempts:
                self._opened = False
                raise GpsLinkError(
                    f"GPS: lost {self.port!r}; {self._failed_reconnects} reconnect attempts failed: {err}"
                ) from err
            self._next_reconnect_s = now + self.reconnect_interval_s
            return
        self._failed_reconnects = 0
        self.counters.reconnects += 1

    # ------------------------------------------------------------------ reading
    def read_fixes(self) -> list[GpsFix]:
        """Read what is waiting on the port (never blocks) and return the fixes completed."""
        if not self._opened:
            raise GpsLinkError(f"GPS: {self.port!r} is not open; call open() first")
        now = self.clock.now()
        if self._serial is None:
            self._try_reconnect(now)
        chunks: list[bytes] = []
        link_lost = False
        if self._serial is not None:
            try:
                fd = self._fd
                if fd is not None:
                    read_available(fd, chunks, MAX_READS_PER_CALL * READ_CHUNK_BYTES, READ_CHUNK_BYTES)
                else:
                    for _ in range(MAX_READS_PER_CALL):
                        chunk = self._serial.read(READ_CHUNK_BYTES)
                        if not chunk:
                            break
                        chunks.append(chunk)
            except (serial.SerialException, OSError):
                link_lost = True
        data = b"".join(chunks)
        if data:
            for callback in self.on_bytes:
                callback(data, now)
        fixes = self.feed(data, now)
        if link_lost:
            self._drop_port()
            self._next_reconnect_s = now  # first attempt straight away on the next call
        if self._pending is not None and now - self._pending.last_clock_s > self.epoch_timeout_s:
            self._flush(fixes)
        return fixes

    @property
    def _fd(self) -> int | None:
        """The port's descriptor where it may be read directly (``drivers.serial_fd``), else None."""
        return self._descriptor.of(self._serial)

    def feed(self, data: bytes, received_time_s: float | None = None) -> list[GpsFix]:
        """Parse raw bytes as if read from the port (also for replaying logged serial chunks)."""
        now = self.clock.now() if received_time_s is None else received_time_s
        fixes: list[GpsFix] = []
        if not data:
            return fixes
        self._buffer += data
        if self.parser == "compiled":
            end = self._buffer.rfind(b"\n") + 1
            if end:
                lines = bytes(self._buffer[:end])
                del self._buffer[:end]
                self._scan_lines(lines, now, fixes)
        else:
            *lines, rest = self._buffer.split(b"\n")
            self._buffer = bytearray(rest)
            for line in lines:
                self._handle_line(bytes(line), now, fixes)
        if len(self._buffer) > MAX_LINE_BYTES:
            # no line end in sight: junk, except perhaps a sentence that has just started
            start = self._buffer.rfind(b"$")
            keep_from = start if start >= 0 and len(self._buffer) - start <= MAX_LINE_BYTES else len(self._buffer)
            del self._buffer[:keep_from]
            self.counters.unparsed += 1
            self._sentence_lost = True
        return fixes

    def _scan_lines(self, lines: bytes, now: float, fixes: list[GpsFix]) -> None:
        """``\\n``-terminated lines through the scanner; what it does not take, line by line through the codec."""
        facts, values = scanner.scan_lines(lines)
        counters = self.counters
        for (status, kind_code, junk, start, end), row in zip(facts.tolist(), values.tolist()):
            if status == _ACCEPTED:
                if junk:
                    counters.unparsed += 1  # junk glued in front of a sentence
                counters.sentences += 1
                self._accept(_SCANNED_KINDS[kind_code], *_SCANNED_BY_CODE[kind_code](row), now, fixes)
                self._sentence_lost = False
            elif status == _DELEGATE:
                self._handle_line(lines[start:end], now, fixes)

    def _handle_line(self, line: bytes, now: float, fixes: list[GpsFix]) -> None:
        line = line.strip()
        if not line:
            return
        start = line.rfind(b"$")  # '$' never occurs inside a sentence, so the last one starts it
        if start < 0:
            self.counters.unparsed += 1
            self._sentence_lost = True  # may have been a sentence whose '$' was hit
            return
        if start > 0:
            self.counters.unparsed += 1  # junk glued in front of a sentence
            line = line[start:]
        try:
            message = parse_sentence(line)
        except NMEAParseError:
            # with msgmode fixed, parse() raises NMEAParseError only for a checksum mismatch
            self.counters.bad_checksums += 1
            self._sentence_lost = True
            return
        except (NMEAMessageError, NMEATypeError, NMEAStreamError, ValueError):
            message = None
        except Exception:  # noqa: BLE001 - hostile bytes must never take the bench down
            message = None
        if message is None:  # badly formed (no '*', no header, not UTF-8, bad field)
            self.counters.unparsed += 1
            self._sentence_lost = True
            return
        self.counters.sentences += 1
        accepted = _message_record(message)
        if accepted is not None:
            self._accept(*accepted, now, fixes)
        self._sentence_lost = False

    # ------------------------------------------------------------------ epochs
    def _expected_types(self) -> frozenset[str]:
        if self.epoch_sentences is not None:
            return self.epoch_sentences
        if self._history_types is None:  # the union changes only when an epoch is flushed
            self._history_types = frozenset().union(*self._type_history)
        return self._history_types

    def _accept(self, kind: str, time_tag: int | None, record: tuple, now: float, fixes: list[GpsFix]) -> None:
        """One sentence's record into the epoch being assembled (``time_tag`` None: VTG, or an empty time)."""
        epoch = self._pending
        if epoch is not None:
            if self._sentence_lost and kind in _UNTIMED:
                # VTG (HDT, THS) has no time tag. Right after a lost sentence it may open the next
                # epoch (whose first timed sentence was lost) or continue this one: we cannot tell,
                # so it is not used; the epoch falls back to RMC speed and course (another heading).
                return
            if kind in epoch.records or (time_tag is not None and epoch.time_tag is not None
                                         and time_tag != epoch.time_tag):
                self._flush(fixes)
                epoch = None
        if epoch is None:
            epoch = self._pending = _Epoch(now)
        if epoch.time_tag is None:
            epoch.time_tag = time_tag
        records = epoch.records
        records[kind] = record
        epoch.last_clock_s = now
        if kind == "GGA":
            epoch.gga_clock_s = now
        expected = self.epoch_sentences
        if expected is None:
            expected = self._history_types
            if expected is None:
                expected = self._expected_types()
        if expected and records.keys() >= expected:
            self._flush(fixes)

    def _flush(self, fixes: list[GpsFix]) -> None:
        epoch, self._pending = self._pending, None
        if epoch is None:
            return
        records = epoch.records
        self._type_history.append(frozenset(records))
        self._history_types = None
        if "GGA" not in records:
            # no position in this epoch; its sentences are already counted
            self.counters.headings_without_fix += ("HDT" in records) + ("THS" in records) + ("ASHR" in records)
            return
        fix = self._build_fix(epoch)
        if fix is None:
            self.counters.invalid_fixes += 1
            return
        self.counters.fixes += 1
        if not fix.valid:
            self.counters.invalid_fixes += 1
        else:
            self.last_valid_fix = fix
        self.last_fix = fix
        fixes.append(fix)

    @staticmethod
    def _epoch_date(records: dict[str, tuple]) -> date | None:
        zda, rmc = records.get("ZDA"), records.get("RMC")
        day = zda[0] if zda is not None else None
        if day is None and rmc is not None:
            day = rmc[0]
        return day

    def _unwrapped_time_s(self, seconds_of_day: float, day: date | None) -> float:
        if day is not None and self._reference_date is not None and abs((day - self._reference_date).days
                                                                         - self._day_offset) > 1:
            day = None  # a date jumping by more than a day is garbled: unwrap as if it were absent
        if day is not None:
            if self._reference_date is None:
                self._reference_date = day - timedelta(days=self._day_offset)
            self._day_offset = (day - self._reference_date).days
        elif self._last_time_s is not None:
            # no date: a jump back of more than half a day is a midnight rollover
            if seconds_of_day + self._day_offset * SECONDS_PER_DAY < self._last_time_s - SECONDS_PER_DAY / 2:
                self._day_offset += 1
        time_s = seconds_of_day + self._day_offset * SECONDS_PER_DAY
        self._last_time_s = time_s
        return time_s

    def _build_fix(self, epoch: _Epoch) -> GpsFix | None:
        records = epoch.records
        time_key, lat_deg, lon_deg, quality, satellites, hdop, altitude_msl_m, geoid_separation_m = records["GGA"]
        if time_key is None:
            time_key = epoch.time_tag
        if time_key is None:
            return None
        day = self._epoch_date(records)
        hour, minute, second, microsecond = _time_parts(time_key)
        # the order datetime.time's fields were added in
        time_s = self._unwrapped_time_s(hour * 3600.0 + minute * 60.0 + second + microsecond * 1e-6, day)
        if day is not None:
            self.last_utc = datetime(day.year, day.month, day.day, hour, minute, second, microsecond,
                                     tzinfo=timezone.utc)

        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            quality = FixQuality.INVALID
        if math.isnan(geoid_separation_m):
            geoid_separation_m = 0.0
        heading_rad, heading_valid, roll_rad, pitch_rad = self._heading(records)

        # GpsFix's fields in order: time_s, lat_rad, lon_rad, height_m, vel_enu_mps, quality, satellites,
        # hdop, sigma_horizontal_m, received_time_s, heading_rad, heading_roll_rad, heading_pitch_rad,
        # heading_valid
        return _gps_fix(time_s, math.radians(lat_deg), math.radians(lon_deg), altitude_msl_m + geoid_separation_m,
                        self._velocity_enu(records), quality, satellites, hdop, self._sigma_horizontal_m(records),
                        epoch.gga_clock_s, heading_rad, roll_rad, pitch_rad, heading_valid)

    @staticmethod
    def _heading(records: dict[str, tuple]) -> tuple[float | None, bool, float | None, float | None]:
        """(heading_rad, heading_valid, roll_rad, pitch_rad) from the epoch's THS, PASHR, HDT."""
        roll_rad = pitch_rad = None
        ths, ashr, hdt = records.get("THS"), records.get("ASHR"), records.get("HDT")
        if ths is None and ashr is None and hdt is None:
            return None, False, roll_rad, pitch_rad
        candidates = []  # (heading_deg, valid) in order of preference
        if ths is not None:
            candidates.append(ths)
        if ashr is not None:
            heading_deg, aided, roll_deg, pitch_deg = ashr
            candidates.append((heading_deg, aided))
            roll_rad = math.radians(roll_deg) if -180.0 <= roll_deg <= 180.0 else None
            pitch_rad = math.radians(pitch_deg) if -90.0 <= pitch_deg <= 90.0 else None
        if hdt is not None:
            candidates.append((hdt[0], True))
        # a number on the compass (360.0 is north written from above); NaN, inf and the rest are no heading
        numbers = [(deg, valid) for deg, valid in candidates if 0.0 <= deg <= 360.0]
        if not numbers:
            return None, False, roll_rad, pitch_rad
        heading_deg, valid = next((c for c in numbers if c[1]), numbers[0])
        return math.radians(heading_deg) % (2.0 * math.pi), valid, roll_rad, pitch_rad

    @staticmethod
    def _velocity_enu(records: dict[str, tuple]) -> tuple[float, float, float]:
        speed_mps = course_deg = math.nan
        vtg, rmc = records.get("VTG"), records.get("RMC")
        if vtg is not None:
            speed_kmh, speed_kn, course_deg = vtg
            speed_mps = speed_kmh * KMPH_MPS
            if math.isnan(speed_mps):
                speed_mps = speed_kn * KNOT_MPS
        if math.isnan(speed_mps) and rmc is not None:
            _, speed_kn, course_deg = rmc
            speed_mps = speed_kn * KNOT_MPS
        if speed_mps == 0.0 and math.isnan(course_deg):
            course_deg = 0.0  # receivers leave the course empty at rest
        course_rad = math.radians(course_deg)
        return (speed_mps * math.sin(course_rad), speed_mps * math.cos(course_rad), 0.0)

    @staticmethod
    def _sigma_horizontal_m(records: dict[str, tuple]) -> float:
        gst = records.get("GST")
        if gst is None:
            return math.nan
        sigma_lat_m, sigma_lon_m = gst
        return math.sqrt((sigma_lat_m**2 + sigma_lon_m**2) / 2.0)

    # ------------------------------------------------------------------ status
    @property
    def last_quality(self) -> FixQuality:
        return self.last_fix.quality if self.last_fix is not None else FixQuality.INVALID

    def age_s(self, now: float | None = None) -> float:
        """Seconds since the last *valid* fix arrived (inf if there has been none)."""
        if self.last_valid_fix is None:
            return math.inf
        now = self.clock.now() if now is None else now
        return now - self.last_valid_fix.received_time_s
