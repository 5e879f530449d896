"""A read's NMEA lines scanned, checked and converted in one compiled call (the GPS driver's fast path).

:func:`scan` takes the complete lines of a read (everything up to its last ``\\n``) and gives, per
line, a status and the values of its fields. It knows the sentences of the codec's field table
(GGA, RMC, VTG, GST, ZDA, HDT, THS, PASHR) in the shape a receiver writes them, and reproduces
``codec.parse_sentence``'s values for them exactly (the reference, which the tests compare it
with): the same well-formedness test (the codec's ``_WELL_FORMED`` pattern), field count and
checksum; ``float(text)`` of a decimal field, ``int(text)`` of an integer one, pynmeagps'
``dmm2ddd`` (``round(deg + min / 60, 10)``) of lat/lon signed by N/S, E/W, the time and the date.
Anything outside that subset (another sentence, a bad checksum, a line without ``$``, a field in a
shape it does not convert: ``1e5``, `` 1.5``, ``123519`` without decimals, more digits than a
double holds exactly ...) is marked :data:`DELEGATE`, and the driver gives that line to the codec,
so every odd case is still decided by the reference path.

Exactness: a decimal ``[+-]digits[.digits]`` with an integer mantissa m <= 2**53 and k <= 22
decimals is m / 10**k, both exact doubles, so the one IEEE division is the correctly rounded value,
which is what ``float`` returns (Clinger's fast path). ``round(x, 10)`` is done on the exact product
x * 10**10 (Dekker's two-product), rounded half to even as CPython's dtoa does, then N / 1e10,
again one correctly rounded division of exact operands.

Per line the values are in ``values[line, field]`` in the table's field order: decimals and
integers as floats (NaN for an empty field), lat/lon in signed degrees (NaN for what ``dmm2ddd``
gives "" for), a time as microseconds of the day, a date as ``yy * 10000 + mm * 100 + dd``, a
one-character text field as its character code (else -1).
"""
from __future__ import annotations

import numba
import numpy as np

from drivers.gps_nmea.codec import FIELDS

# line status
EMPTY, ACCEPTED, DELEGATE = 0, 1, 2
# the sentences scanned, by pynmeagps msgID (index = the kind code in scan's output)
KINDS = ("GGA", "RMC", "VTG", "GST", "ZDA", "HDT", "THS", "ASHR")
# field type codes
T_TEXT, T_DE, T_IN, T_LAT, T_LON, T_TM, T_DT, T_NS, T_EW = range(9)
_TYPE_CODES = {"DE": T_DE, "IN": T_IN, "LA": T_LAT, "LN": T_LON, "TM": T_TM, "DT": T_DT, "LAD": T_NS, "LND": T_EW}
MAX_FIELDS = 16


def _tables() -> tuple[np.ndarray, np.ndarray]:
    types = np.full((len(KINDS), MAX_FIELDS), T_TEXT, np.int64)
    counts = np.zeros(len(KINDS), np.int64)  # 0: a sentence the codec's table lacks: always delegated
    for k, msg_id in enumerate(KINDS):
        table = FIELDS.get(msg_id)
        if table is None or len(table) > MAX_FIELDS:
            continue  # pragma: no cover - another pynmeagps layout
        counts[k] = len(table)
        for j, (_, adef, _) in enumerate(table):
            types[k, j] = _TYPE_CODES.get(adef, T_TEXT)
    return types, counts


FIELD_TYPES, FIELD_COUNTS = _tables()

# exact powers of ten (10**22 is the largest that is a double exactly)
_POW10 = np.array([10.0 ** k for k in range(23)])
_TWO53 = 9007199254740992
_SPLIT = 134217729.0  # 2**27 + 1, Dekker's splitter


@numba.njit(cache=True, nogil=True)
def _decimal(buf, a, b):  # pragma: no cover - compiled
    """(ok, float(text)) of buf[a:b] in the subset ``[+-](digits[.digits] | .digits)``; NaN for ''."""
    if a == b:
        return True, np.nan
    i = a
    negative = False
    if buf[i] == 43 or buf[i] == 45:  # + -
        negative = buf[i] == 45
        i += 1
    m = 0
    digits = 0
    decimals = 0
    point = False
    while i < b:
        c = buf[i]
        if 48 <= c <= 57:
            m = m * 10 + (c - 48)
            if m > _TWO53:
                return False, 0.0
            digits += 1
            if point:
                decimals += 1
        elif c == 46 and not point:
            point = True
        else:
            return False, 0.0
        i += 1
    if digits == 0 or decimals > 22:
        return False, 0.0
    value = m / _POW10[decimals]
    return True, -value if negative else value


@numba.njit(cache=True, nogil=True)
def _integer(buf, a, b):  # pragma: no cover - compiled
    """(ok, int(text)) of buf[a:b] as a float in the subset ``[+-]digits`` (15 at most); NaN for ''."""
    if a == b:
        return True, np.nan
    i = a
    negative = False
    if buf[i] == 43 or buf[i] == 45:
        negative = buf[i] == 45
        i += 1
    if i == b or b - i > 15:
        return False, 0.0
    m = 0
    while i < b:
        c = buf[i]
        if not 48 <= c <= 57:
            return False, 0.0
        m = m * 10 + (c - 48)
        i += 1
    return True, -float(m) if negative else float(m)


@numba.njit(cache=True, nogil=True)
def scaled_round(x, scale):  # pragma: no cover - compiled
    """The exact x * scale rounded half to even, as a float: finite 0 <= x, x * scale < 2**52, scale < 2**53 exact.

    ``round(x, k)`` is this / 10**k and ``"%.kf" % x`` its digits (CPython's dtoa rounds the exact
    binary value, ties to even)."""
    p = x * scale
    # Dekker's two-product: p + err == x * scale exactly (no FMA contraction without fastmath)
    c = _SPLIT * x
    xh = c - (c - x)
    xl = x - xh
    c = _SPLIT * scale
    yh = c - (c - scale)
    yl = scale - yh
    err = ((xh * yh - p) + xh * yl + xl * yh) + xl * yl
    f = np.floor(p)
    d = (p - f) - 0.5  # exact: p - floor(p) and the half are multiples of p's ulp (p < 2**52)
    if d > 0.0 or (d == 0.0 and err > 0.0):
        f += 1.0
    elif d == 0.0 and err == 0.0 and f % 2.0 == 1.0:  # an exact tie: to even
        f += 1.0
    return f


@numba.njit(cache=True, nogil=True)
def round10(x):  # pragma: no cover - compiled
    """Python's ``round(x, 10)`` of a finite 0 <= x < 2**52 / 1e10 (one correctly rounded division of exact operands)."""
    return scaled_round(x, 1e10) / 1e10


@numba.njit(cache=True, nogil=True)
def _dmm(buf, a, b):  # pragma: no cover - compiled
    """(ok, pynmeagps' dmm2ddd(text) unsigned) of a lat/lon field; NaN where dmm2ddd gives ''."""
    dp = -1
    for i in range(a, b):
        if buf[i] == 46:
            dp = i - a
            break
    if dp < 4:  # dmm2ddd: no point, or fewer than two digits of degrees: ''
        return True, np.nan
    degrees = 0
    for i in range(a, a + dp - 2):
        c = buf[i]
        if not 48 <= c <= 57 or dp > 17:
            return False, 0.0  # a sign, a space ...: float() may take it, the codec decides
        degrees = degrees * 10 + (c - 48)
    for i in range(a + dp - 2, a + dp):
        if not 48 <= buf[i] <= 57:
            return False, 0.0
    ok, minutes = _decimal(buf, a + dp - 2, b)
    if not ok:
        return False, 0.0
    x = degrees + minutes / 60.0
    if not x * 1e10 < 4.0e15:
        return False, 0.0
    return True, round10(x)


@numba.njit(cache=True, nogil=True)
def _two_digits(buf, i):  # pragma: no cover - compiled
    c0, c1 = buf[i], buf[i + 1]
    if 48 <= c0 <= 57 and 48 <= c1 <= 57:
        return (c0 - 48) * 10 + (c1 - 48)
    return -1


@numba.njit(cache=True, nogil=True)
def _time(buf, a, b):  # pragma: no cover - compiled
    """(ok, microseconds of the day) of ``hhmmss.f`` (1 to 6 decimals, in range); NaN for ''."""
    if a == b:
        return True, np.nan  # str2val('', TM) is '': no time
    n = b - a
    if n < 8 or n > 13 or buf[a + 6] != 46:
        return False, 0.0
    hh, mm, ss = _two_digits(buf, a), _two_digits(buf, a + 2), _two_digits(buf, a + 4)
    if hh < 0 or mm < 0 or ss < 0 or hh > 23 or mm > 59 or ss > 59:
        return False, 0.0
    us = 0
    for i in range(a + 7, a + 13):  # strptime's %f: the digits padded to six
        us *= 10
        if i < b:
            c = buf[i]
            if not 48 <= c <= 57:
                return False, 0.0
            us += c - 48
    return True, float(((hh * 60 + mm) * 60 + ss) * 1000000 + us)


@numba.njit(cache=True, nogil=True)
def _date(buf, a, b):  # pragma: no cover - compiled
    """(ok, yy * 10000 + mm * 100 + dd) of ``ddmmyy`` (day 1..31, month 1..12); NaN for ''."""
    if a == b:
        return True, np.nan
    if b - a != 6:
        return False, 0.0
    dd, mm, yy = _two_digits(buf, a), _two_digits(buf, a + 2), _two_digits(buf, a + 4)
    if dd < 1 or dd > 31 or mm < 1 or mm > 12 or yy < 0:
        return False, 0.0
    return True, float(yy * 10000 + mm * 100 + dd)


@numba.njit(cache=True, nogil=True)
def _payload_byte(c):  # pragma: no cover - compiled
    # the codec's [ -#%-)+-~]: printable ASCII but $ and *
    return 32 <= c <= 126 and c != 36 and c != 42


@numba.njit(cache=True, nogil=True)
def _hex(c):  # pragma: no cover - compiled
    if 48 <= c <= 57:
        return c - 48
    if 65 <= c <= 70:
        return c - 55
    if 97 <= c <= 102:
        return c - 87
    return -1


@numba.njit(cache=True, nogil=True)
def _kind(buf, s):  # pragma: no cover - compiled
    """The kind code of the address at buf[s] ('$' there), and where its first field starts; -1 if none."""
    t0, t1 = buf[s + 1], buf[s + 2]
    if t0 == 80 and t1 == 65 and buf[s + 3] == 83 and buf[s + 4] == 72 and buf[s + 5] == 82:  # PASHR
        if buf[s + 6] == 44 and 48 <= buf[s + 7] <= 57 and 48 <= buf[s + 8] <= 57:
            return 7, s + 7
        return -1, 0
    if not (65 <= t0 <= 90 and t0 != 80 and 65 <= t1 <= 90) or buf[s + 6] != 44:
        return -1, 0
    a, b, c = buf[s + 3], buf[s + 4], buf[s + 5]
    if a == 71 and b == 71 and c == 65:
        return 0, s + 7  # GGA
    if a == 82 and b == 77 and c == 67:
        return 1, s + 7  # RMC
    if a == 86 and b == 84 and c == 71:
        return 2, s + 7  # VTG
    if a == 71 and b == 83 and c == 84:
        return 3, s + 7  # GST
    if a == 90 and b == 68 and c == 65:
        return 4, s + 7  # ZDA
    if a == 72 and b == 68 and c == 84:
        return 5, s + 7  # HDT
    if a == 84 and b == 72 and c == 83:
        return 6, s + 7  # THS
    return -1, 0


@numba.njit(cache=True, nogil=True)
def _is_space(c):  # pragma: no cover - compiled
    return c == 32 or 9 <= c <= 13  # bytes.strip(): space \t \n \v \f \r


@numba.njit(cache=True, nogil=True)
def _scan_line(buf, a, b, types, counts, row):  # pragma: no cover - compiled
    """(status, kind, junk before the '$') of the stripped line buf[a:b]; its values into row."""
    while a < b and _is_space(buf[a]):
        a += 1
    while b > a and _is_space(buf[b - 1]):
        b -= 1
    if a == b:
        return EMPTY, -1, False
    s = b - 1
    while s >= a and buf[s] != 36:
        s -= 1
    # the shortest sentence scanned is $xxHDT,,*hh (11 bytes)
    if s < a or b - s < 11:
        return DELEGATE, -1, False
    kind, f = _kind(buf, s)
    if kind < 0 or counts[kind] == 0 or buf[b - 3] != 42:
        return DELEGATE, -1, False
    h0, h1 = _hex(buf[b - 2]), _hex(buf[b - 1])
    if h0 < 0 or h1 < 0:
        return DELEGATE, -1, False
    checksum = 0
    for i in range(s + 1, b - 3):
        c = buf[i]
        if i >= f and not _payload_byte(c):
            return DELEGATE, -1, False
        checksum ^= c
    if checksum != h0 * 16 + h1:
        return DELEGATE, -1, False  # the codec counts it (a bad checksum)
    n = counts[kind]
    j = 0
    start = f
    end_payload = b - 3
    for i in range(f, end_payload + 1):
        if i < end_payload and buf[i] != 44:
            continue
        if j >= n:
            return DELEGATE, -1, False  # more fields than the table's
        t = types[kind, j]
        ok = True
        value = np.nan
        if t == T_DE:
            ok, value = _decimal(buf, start, i)
        elif t == T_IN:
            ok, value = _integer(buf, start, i)
        elif t == T_LAT or t == T_LON:
            ok, value = _dmm(buf, start, i)
        elif t == T_TM:
            ok, value = _time(buf, start, i)
        elif t == T_DT:
            ok, value = _date(buf, start, i)
        else:  # text: a one-character field as its code; N/S, E/W sign the field before
            value = float(buf[start]) if i - start == 1 else -1.0
            before = types[kind, j - 1] if j > 0 else T_TEXT
            if (t == T_NS or t == T_EW) and (before == T_LAT or before == T_LON) and row[j - 1] == row[j - 1]:
                south_west = 83 if t == T_NS else 87
                row[j - 1] = -abs(row[j - 1]) if value == south_west else abs(row[j - 1])
        if not ok:
            return DELEGATE, -1, False
        row[j] = value
        j += 1
        start = i + 1
    if j != n:
        return DELEGATE, -1, False
    return ACCEPTED, kind, s > a


@numba.njit(cache=True, nogil=True)
def _scan(buf, types, counts):  # pragma: no cover - compiled
    n_lines = 0
    for c in buf:
        if c == 10:
            n_lines += 1
    # one array of line facts and one of values: each array a compiled call returns costs a boxing
    lines = np.zeros((n_lines, 5), np.int64)  # status, kind, junk, start, end
    values = np.full((n_lines, MAX_FIELDS), np.nan)
    k = 0
    a = 0
    for i in range(len(buf)):
        if buf[i] != 10:
            continue
        status, kind, junk = _scan_line(buf, a, i, types, counts, values[k])
        lines[k, 0], lines[k, 1], lines[k, 2], lines[k, 3], lines[k, 4] = status, kind, junk, a, i
        k += 1
        a = i + 1
    return lines, values


def scan_lines(lines: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Scan the ``\\n``-terminated lines of ``lines``: (facts, values), one row a line.

    ``facts[i]`` = (status, kind, junk, start, end): status EMPTY (nothing after strip), ACCEPTED
    (``kind`` indexes :data:`KINDS`, ``values[i]`` holds its fields, junk: bytes before its ``$``)
    or DELEGATE (give ``lines[start:end]`` to the codec). Bytes after the last ``\\n`` are not looked at.
    """
    return _scan(np.frombuffer(lines, np.uint8), FIELD_TYPES, FIELD_COUNTS)


def scan(lines: bytes):
    """:func:`scan_lines` as separate columns: (status, kind, junk, bounds, values)."""
    facts, values = scan_lines(lines)
    return facts[:, 0], facts[:, 1], facts[:, 2].astype(bool), facts[:, 3:5], values


def warm_up() -> None:
    """Load (or compile, on a cold cache) the kernel now, not at a port's first read."""
    scan_lines(b"$GPHDT,1.0,T*00\n\n")
    round10(1.5)
