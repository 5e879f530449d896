"""Binary frame codec of the FOG IMU (KVH 1750 "format B" style), 40 bytes.

Layout (all multi-byte fields big-endian)::

    off len  field
      0   4  header FE 81 FF 56
      4  12  gyro x, y, z delta-angle, rad, float32
     16  12  accel x, y, z delta-velocity, m/s, float32
     28   1  status: bits 0-2 gyro x/y/z valid, bits 4-6 accel x/y/z valid,
             bits 3 and 7 zero
     29   1  sequence counter 0..127
     30   2  temperature, int16, 0.01 degC
     32   4  device time, uint32, microseconds (wraps every ~71.6 min)
     36   4  CRC-32/MPEG-2 over bytes 0..35 (poly 0x04C11DB7, init 0xFFFFFFFF,
             not reflected, xor-out 0)

Encoding and the clean decode path are numpy over whole blocks (a structured
dtype laid over the byte buffer, the CRC computed column-wise across all
frames at once); only resynchronisation steps through the buffer, and even
that is vectorised over a search window. Bad bytes are counted and skipped:
``FrameDecoder.feed`` never raises on any input and never returns a frame
whose CRC or reserved bits are wrong.
"""
from __future__ import annotations

import numpy as np

from drivers.interfaces import IMU_SAMPLE_DTYPE, ImuBlock, ImuCounters

FRAME_SIZE = 40
CRC_SPAN = 36  # bytes covered by the CRC
HEADER = b"\xfe\x81\xff\x56"
HEADER_U32 = 0xFE81FF56
STATUS_ALL_VALID = 0x77  # gyro x/y/z (bits 0-2) and accel x/y/z (bits 4-6)
STATUS_RESERVED = 0x88  # bits 3 and 7 must be zero
SEQUENCE_MODULO = 128
DEVICE_TIME_MODULO = 1 << 32  # uint32 microseconds
TEMPERATURE_LSB_C = 0.01

FRAME_DTYPE = np.dtype(
    [
        ("header", ">u4"),
        ("gyro_rad", ">f4", (3,)),
        ("accel_mps", ">f4", (3,)),
        ("status", "u1"),
        ("sequence", "u1"),
        ("temperature_centi_c", ">i2"),
        ("device_time_us", ">u4"),
        ("crc", ">u4"),
    ]
)
assert FRAME_DTYPE.itemsize == FRAME_SIZE

_CRC_POLY = 0x04C11DB7


def _make_crc_table() -> np.ndarray:
    table = np.zeros(256, np.uint32)
    for byte in range(256):
        crc = byte << 24
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC_POLY) if crc & 0x80000000 else (crc << 1)
            crc &= 0xFFFFFFFF
        table[byte] = crc
    return table


_CRC_TABLE = _make_crc_table()


def _make_crc_tables4(table: np.ndarray) -> np.ndarray:
    """Slicing-by-4 tables: row k is the CRC step of a byte followed by k zero bytes, so four bytes
    take one step of four lookups instead of four dependent steps."""
    tables = np.zeros((4, 256), np.int64)
    tables[0] = table
    for k in range(1, 4):
        prev = tables[k - 1]
        tables[k] = ((prev << 8) & 0xFFFFFFFF) ^ tables[0][prev >> 24]
    return tables


_CRC_TABLES4 = _make_crc_tables4(_CRC_TABLE)


def _crc_update_rows_numpy(crc: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """Advance per-row CRC states over the columns of a (rows, k) uint8 array (numpy, column-wise)."""
    table = _CRC_TABLE
    for j in range(columns.shape[1]):
        index = (crc >> np.uint32(24)) ^ columns[:, j]
        crc = (crc << np.uint32(8)) ^ table[index]
    return crc


try:  # the same table-driven CRC as a compiled loop: no per-column numpy calls (~1 us for 200 frames)
    import numba

    @numba.njit(cache=True, nogil=True)
    def _crc_rows_kernel(crc, columns, table):  # pragma: no cover - compiled
        n, k = columns.shape
        out = np.empty(n, np.uint32)
        for i in range(n):
            c = np.int64(crc[i])
            for j in range(k):
                c = ((c << 8) & 0xFFFFFFFF) ^ table[((c >> 24) ^ columns[i, j]) & 0xFF]
            out[i] = c
        return out

    _CRC_TABLE_I64 = _CRC_TABLE.astype(np.int64)

    def _crc_update_rows(crc: np.ndarray, columns: np.ndarray) -> np.ndarray:
        """Advance per-row CRC states over the columns of a (rows, k) uint8 array."""
        crc = np.asarray(crc, np.uint32)
        columns = np.asarray(columns, np.uint8)
        if columns.ndim != 2 or crc.shape != (columns.shape[0],):
            return _crc_update_rows_numpy(crc, columns)
        return _crc_rows_kernel(crc, columns, _CRC_TABLE_I64)

except ImportError:  # pragma: no cover - numba is a project dependency; numpy still works
    _crc_update_rows = _crc_update_rows_numpy


def crc32_mpeg2_rows(rows: np.ndarray) -> np.ndarray:
    """CRC-32/MPEG-2 of every row of a 2-D uint8 array, vectorised across rows."""
    rows = np.asarray(rows, dtype=np.uint8)
    crc = np.full(rows.shape[0], 0xFFFFFFFF, np.uint32)
    return _crc_update_rows(crc, rows)


def crc32_mpeg2(data: bytes) -> int:
    """CRC-32/MPEG-2 of one byte string (check value of b"123456789": 0x0376E6E7)."""
    row = np.frombuffer(bytes(data), np.uint8).reshape(1, -1)
    return int(crc32_mpeg2_rows(row)[0])


# Every frame starts with the same 4 header bytes, so the CRC state after them
# is a constant: frame CRCs start from it and skip 4 of the 36 steps.
_CRC_AFTER_HEADER = np.uint32(crc32_mpeg2(HEADER))
_CRC_AFTER_HEADER_I64 = np.int64(_CRC_AFTER_HEADER)
if "_CRC_TABLE_I64" not in globals():  # pragma: no cover - numba missing
    _CRC_TABLE_I64 = _CRC_TABLE.astype(np.int64)


def _frame_crcs(rows: np.ndarray) -> np.ndarray:
    """CRC of bytes 0..35 of (n, 40) frame rows whose header is already known good."""
    crc = np.full(rows.shape[0], _CRC_AFTER_HEADER, np.uint32)
    return _crc_update_rows(crc, rows[:, 4:CRC_SPAN])


try:  # the decoder's clean path in two compiled passes (the numpy code below stays the reference)
    import numba

    @numba.njit(cache=True, nogil=True, inline="always")
    def _frame_crc(buf, p, tables, crc_after_header):  # pragma: no cover - compiled
        """CRC of the frame at buf[p]: from the state after the header over bytes 4..35, four at a time."""
        c = np.int64(crc_after_header)
        for j in range(p + 4, p + 36, 4):
            c ^= (np.int64(buf[j]) << 24) | (np.int64(buf[j + 1]) << 16) | (np.int64(buf[j + 2]) << 8) \
                | np.int64(buf[j + 3])
            c = tables[3, c >> 24] ^ tables[2, (c >> 16) & 0xFF] ^ tables[1, (c >> 8) & 0xFF] ^ tables[0, c & 0xFF]
        return c

    @numba.njit(cache=True, nogil=True)
    def _count_good_kernel(buf, pos, k, tables, crc_after_header):  # pragma: no cover - compiled
        """Frames starting at buf[pos] that pass _valid_rows' checks, up to the first that fails."""
        for i in range(k):
            p = pos + i * 40
            if buf[p] != 0xFE or buf[p + 1] != 0x81 or buf[p + 2] != 0xFF or buf[p + 3] != 0x56:
                return i
            if (buf[p + 28] & 0x88) != 0 or buf[p + 29] >= 128:
                return i
            c = _frame_crc(buf, p, tables, crc_after_header)
            stored = (np.int64(buf[p + 36]) << 24) | (np.int64(buf[p + 37]) << 16) | (np.int64(buf[p + 38]) << 8) \
                | np.int64(buf[p + 39])
            if c != stored:
                return i
        return k

    @numba.njit(cache=True, nogil=True)
    def _samples_kernel(rows, has_last, last_sequence, last_time_us, period_us):  # pragma: no cover - compiled
        """FrameDecoder._to_samples_numpy over (k, 40) good rows, as one pass. Returns the sample
        columns, then (last sequence, last unwrapped time, period (0: none), sequence gaps,
        missing frames, invalid samples)."""
        k = rows.shape[0]
        bits = np.empty(6 * k, np.uint32)
        for i in range(k):
            for a in range(6):
                o = 4 + 4 * a
                bits[6 * i + a] = (np.uint32(rows[i, o]) << 24) | (np.uint32(rows[i, o + 1]) << 16) \
                    | (np.uint32(rows[i, o + 2]) << 8) | np.uint32(rows[i, o + 3])
        values = bits.view(np.float32)
        dtheta = np.empty((k, 3))
        dv = np.empty((k, 3))
        status = np.empty(k, np.uint8)
        sequence = np.empty(k, np.uint8)
        temperature = np.empty(k, np.float32)
        time_s = np.empty(k)
        time_us = np.empty(k, np.int64)
        lsb = np.float32(0.01)
        invalid = 0
        for i in range(k):
            for a in range(3):
                dtheta[i, a] = values[6 * i + a]
                dv[i, a] = values[6 * i + 3 + a]
            st = rows[i, 28]
            status[i] = st
            if (st & 0x77) != 0x77:
                invalid += 1
            sequence[i] = rows[i, 29]
            centi = (np.int64(rows[i, 30]) << 8) | np.int64(rows[i, 31])
            if centi >= 32768:
                centi -= 65536
            temperature[i] = np.float32(centi) * lsb
        # unwrap the uint32 us time: a backwards step of more than half the range is a wrap
        modulo = np.int64(1) << 32
        raw0 = (np.int64(rows[0, 32]) << 24) | (np.int64(rows[0, 33]) << 16) | (np.int64(rows[0, 34]) << 8) \
            | np.int64(rows[0, 35])
        prev = last_time_us % modulo if has_last else raw0
        base = last_time_us - prev if has_last else np.int64(0)
        wraps = np.int64(0)
        for i in range(k):
            raw = (np.int64(rows[i, 32]) << 24) | (np.int64(rows[i, 33]) << 16) | (np.int64(rows[i, 34]) << 8) \
                | np.int64(rows[i, 35])
            if raw - prev < -(modulo // 2):
                wraps += 1
            prev = raw
            time_us[i] = raw + base + wraps * modulo
            time_s[i] = time_us[i] * 1e-6
        # sequence steps between consecutive good frames (including across feeds)
        first = 0 if has_last else 1
        m = k - first
        seq_step = np.empty(max(m, 0), np.int64)
        dt_us = np.empty(max(m, 0), np.int64)
        for j in range(m):
            i = j + first
            if i == 0:
                seq_step[j] = np.int64(sequence[0]) - last_sequence
                dt_us[j] = time_us[0] - last_time_us
            else:
                seq_step[j] = np.int64(sequence[i]) - np.int64(sequence[i - 1])
                dt_us[j] = time_us[i] - time_us[i - 1]
            seq_step[j] %= 128
        n_pos = 0
        for j in range(m):
            if seq_step[j] == 1 and dt_us[j] > 0:
                n_pos += 1
        if n_pos:
            dts = np.empty(n_pos, np.int64)
            n_pos = 0
            for j in range(m):
                if seq_step[j] == 1 and dt_us[j] > 0:
                    dts[n_pos] = dt_us[j]
                    n_pos += 1
            period_us = np.median(dts.astype(np.float64))
        gaps = 0
        missing = 0
        for j in range(m):
            if seq_step[j] == 1:
                continue
            gaps += 1
            counted = np.int64(128) if seq_step[j] == 0 else seq_step[j]
            if period_us != 0.0:
                extra = np.rint((dt_us[j] / period_us - counted) / 128)
                if extra > 0:
                    counted += np.int64(extra) * 128
            missing += counted - 1
        return (time_s, dtheta, dv, sequence, status, temperature,
                np.int64(sequence[k - 1]), time_us[k - 1], period_us, gaps, missing, invalid)

    @numba.njit(cache=True, nogil=True)
    def _encode_kernel(dtheta, dv, sequence, time_us, status, temperature_c, table, crc_after_header):  # pragma: no cover
        """Frames of n samples in one pass: what encode_frames' structured array holds, bytes and CRC.
        Returns (bytes, True), or (anything, False) for a temperature with no int16 (NaN)."""
        n = dtheta.shape[0]
        out = np.empty(n * 40, np.uint8)
        centi = np.empty(n, np.int64)
        for i in range(n):
            x = np.rint(temperature_c[i] / 0.01)
            if not np.isfinite(x):
                return out, False
            centi[i] = np.int64(min(max(x, -32768.0), 32767.0))
        f32 = np.empty(6, np.float32)
        bits = f32.view(np.uint32)
        for i in range(n):
            p = i * 40
            out[p], out[p + 1], out[p + 2], out[p + 3] = 0xFE, 0x81, 0xFF, 0x56
            for a in range(3):
                f32[a] = dtheta[i, a]
                f32[3 + a] = dv[i, a]
            for a in range(6):
                b = bits[a]
                o = p + 4 + 4 * a
                out[o], out[o + 1], out[o + 2], out[o + 3] = (b >> 24) & 0xFF, (b >> 16) & 0xFF, (b >> 8) & 0xFF, b & 0xFF
            out[p + 28] = status[i] & 0xFF
            out[p + 29] = sequence[i] % 128
            c16 = centi[i] & 0xFFFF
            out[p + 30], out[p + 31] = (c16 >> 8) & 0xFF, c16 & 0xFF
            t = time_us[i] % (np.int64(1) << 32)
            out[p + 32], out[p + 33], out[p + 34], out[p + 35] = (t >> 24) & 0xFF, (t >> 16) & 0xFF, (t >> 8) & 0xFF, \
                t & 0xFF
            c = _frame_crc(out, p, table, crc_after_header)  # table: the slicing-by-4 tables
            out[p + 36], out[p + 37], out[p + 38], out[p + 39] = (c >> 24) & 0xFF, (c >> 16) & 0xFF, (c >> 8) & 0xFF, \
                c & 0xFF
        return out, True

    _HAVE_KERNELS = True
except ImportError:  # pragma: no cover - numba is a project dependency; numpy still works
    _HAVE_KERNELS = False


# --------------------------------------------------------------------------- encode
def encode_frames(
    dtheta_rad,
    dv_mps,
    sequence,
    device_time_us,
    status=STATUS_ALL_VALID,
    temperature_c=25.0,
) -> bytes:
    """Encode n samples into n concatenated 40-byte frames (vectorised, no loop per frame).

    ``dtheta_rad`` and ``dv_mps`` are (n, 3); ``sequence`` and ``device_time_us``
    are length-n integer arrays (or scalars broadcast), stored modulo 128 and
    modulo 2**32; ``status`` and ``temperature_c`` broadcast. Temperature is
    rounded to 0.01 degC and clipped to the int16 range.
    """
    dtheta = np.asarray(dtheta_rad, dtype=np.float64).reshape(-1, 3)
    dv = np.asarray(dv_mps, dtype=np.float64).reshape(-1, 3)
    n = dtheta.shape[0]
    if dv.shape[0] != n:
        raise ValueError(f"dv_mps has {dv.shape[0]} samples, dtheta_rad has {n}")
    if _HAVE_KERNELS and n:
        # Every argument a fresh C-contiguous writable array: one compiled signature whatever the caller
        # passed (scalar or array, a read-only or strided view). A second signature compiled on first
        # use — seconds on a fresh clone — stalled a real-time emulator mid-stream.
        out, ok = _encode_kernel(_kernel_array(dtheta, np.float64), _kernel_array(dv, np.float64),
                                 _kernel_array(sequence, np.int64, n), _kernel_array(device_time_us, np.int64, n),
                                 _kernel_array(status, np.int64, n), _kernel_array(temperature_c, np.float64, n),
                                 _CRC_TABLES4, _CRC_AFTER_HEADER_I64)
        if ok:  # else a NaN temperature: the numpy path below decides
            return out.tobytes()
    return _encode_frames_numpy(dtheta, dv, n, sequence, device_time_us, status, temperature_c)


def _kernel_array(value, dtype, n: int | None = None) -> np.ndarray:
    """``value`` (broadcast to ``n`` rows if given) as a new C-contiguous writable ``dtype`` array."""
    value = np.asarray(value, dtype)
    out = np.empty(value.shape if n is None else n, dtype)
    out[...] = value
    return out


def _encode_frames_numpy(dtheta, dv, n, sequence, device_time_us, status, temperature_c) -> bytes:
    """The reference of the compiled encoder: a FRAME_DTYPE array filled column by column."""
    frames = np.zeros(n, FRAME_DTYPE)
    frames["header"] = HEADER_U32
    frames["gyro_rad"] = dtheta
    frames["accel_mps"] = dv
    frames["status"] = np.broadcast_to(np.asarray(status, np.int64) & 0xFF, n)
    frames["sequence"] = np.broadcast_to(np.asarray(sequence, np.int64) % SEQUENCE_MODULO, n)
    centi = np.rint(np.asarray(temperature_c, np.float64) / TEMPERATURE_LSB_C)
    frames["temperature_centi_c"] = np.broadcast_to(np.clip(centi, -32768, 32767), n)
    frames["device_time_us"] = np.broadcast_to(
        np.asarray(device_time_us, np.int64) % DEVICE_TIME_MODULO, n
    )
    rows = frames.view(np.uint8).reshape(n, FRAME_SIZE)
    frames["crc"] = _frame_crcs(rows)
    return frames.tobytes()


# --------------------------------------------------------------------------- decode
def _valid_rows(rows: np.ndarray) -> np.ndarray:
    """Header, CRC and reserved-bit check of (n, 40) uint8 rows -> bool (n,)."""
    frames = rows.view(FRAME_DTYPE)[:, 0]
    ok = frames["header"] == HEADER_U32
    ok &= (frames["status"] & STATUS_RESERVED) == 0
    ok &= frames["sequence"] < SEQUENCE_MODULO
    if ok.all():
        ok = _frame_crcs(rows) == frames["crc"]
    else:
        good = np.flatnonzero(ok)
        ok[good] = _frame_crcs(rows[good]) == frames["crc"][good]
    return ok


def _header_positions(buf: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Positions p in [start, stop) where buf[p:p+4] is the header (needs stop+3 <= len)."""
    b0 = buf[start:stop]
    hit = b0 == 0xFE
    hit &= buf[start + 1 : stop + 1] == 0x81
    hit &= buf[start + 2 : stop + 2] == 0xFF
    hit &= buf[start + 3 : stop + 3] == 0x56
    return np.flatnonzero(hit) + start


class FrameDecoder:
    """Streaming decoder: feed it bytes in any split, get the good frames back.

    Partial frames are kept between calls. A frame is good when its header,
    CRC and reserved status bits are right; anything else is skipped and
    counted. On a bad frame the decoder drops ONE byte and searches for the
    next header (a CRC-checked candidate), so a frame that starts inside a
    damaged one is never missed.

    Counting rules (``counters``, an ``ImuCounters``):

    * ``crc_errors``: header found but CRC (or reserved bits / sequence range) wrong.
    * ``resyncs``: runs of discarded bytes between good frames (one garbage
      burst = one resync, however many feeds it spans).
    * ``discarded_bytes``: bytes not part of any good frame.
    * ``sequence_gaps`` / ``missing_frames``: from the 7-bit counter between
      consecutive good frames. The counter aliases every 128 frames, so once
      the sample period is known (learnt from consecutive frames) the device
      time picks the right multiple of 128. A gap whose counter step is
      exactly 1 is taken as no gap (a device that paused without losing
      frames looks the same).
    * ``invalid_samples``: good frames whose status marks any axis invalid
      (they are still returned; the consumer sees ``status``).

    Device time (uint32 us) is unwrapped into float seconds across the
    2**32 us wrap.
    """

    # After a resync the clean path checks a small block first and doubles it
    # while frames stay good, so repeated errors cost O(bytes), not O(bytes^2).
    _BLOCK_AFTER_RESYNC = 64
    _BLOCK_MAX = 1 << 16
    _SEARCH_WINDOW_MIN = 512
    _SEARCH_WINDOW_MAX = 1 << 20

    def __init__(self, counters: ImuCounters | None = None):
        self.counters = counters if counters is not None else ImuCounters()
        self._pending = b""
        self._in_sync = True  # so garbage before the first frame counts as one resync
        self._block_frames = self._BLOCK_MAX
        self._last_sequence: int | None = None
        self._last_time_us: int | None = None  # unwrapped
        self._period_us: float | None = None

    # ------------------------------------------------------------------ public
    def feed(self, data: bytes) -> ImuBlock:
        """Decode everything complete in ``data`` (plus what was kept from before)."""
        try:
            return self._feed(data)
        except Exception:  # pragma: no cover - defensive: a stream never raises
            # Should be unreachable; if it happens, drop the buffer and carry on.
            self.counters.discarded_bytes += len(self._pending)
            self._pending = b""
            self._note_discard(1)
            return ImuBlock.empty()

    def drop_partial(self) -> int:
        """Forget a kept partial frame (e.g. after the port reconnects); returns its size."""
        n = len(self._pending)
        if n:
            self.counters.discarded_bytes += n
            self._note_discard(n)
        self._pending = b""
        return n

    @property
    def pending_bytes(self) -> int:
        return len(self._pending)

    @property
    def period_s(self) -> float | None:
        """Sample period learnt from consecutive frames' device times."""
        return None if self._period_us is None else self._period_us * 1e-6

    # ------------------------------------------------------------------ internals
    def _note_discard(self, n_bytes: int) -> None:
        if n_bytes > 0 and self._in_sync:
            self.counters.resyncs += 1
            self._in_sync = False

    def _discard(self, n_bytes: int) -> None:
        if n_bytes > 0:
            self.counters.discarded_bytes += n_bytes
            self._note_discard(n_bytes)

    def _feed(self, data: bytes) -> ImuBlock:
        if not isinstance(data, (bytes, bytearray, memoryview)):
            data = bytes(data)
        raw = self._pending + bytes(data) if self._pending else bytes(data)
        buf = np.frombuffer(raw, np.uint8)
        n = buf.size
        pos = 0
        good_blocks: list[np.ndarray] = []

        while n - pos >= FRAME_SIZE:
            # Clean path: lay whole frames over the buffer and check them all at once.
            k = min((n - pos) // FRAME_SIZE, self._block_frames)
            rows = buf[pos : pos + k * FRAME_SIZE].reshape(k, FRAME_SIZE)
            if _HAVE_KERNELS:
                n_good = int(_count_good_kernel(buf, pos, k, _CRC_TABLES4, _CRC_AFTER_HEADER_I64))
            else:
                ok = _valid_rows(rows)
                n_good = k if ok.all() else int(np.argmin(ok))
            if n_good:
                good_blocks.append(rows[:n_good])
                pos += n_good * FRAME_SIZE
                self._in_sync = True
            if n_good == k:
                self._block_frames = min(self._block_frames * 2, self._BLOCK_MAX)
                continue
            # Bad frame at pos: drop one byte at a time until a good frame starts.
            pos = self._resync(buf, pos)
            self._block_frames = self._BLOCK_AFTER_RESYNC

        pos = self._trim_tail(buf, pos)
        self._pending = raw[pos:]
        if not good_blocks:
            return ImuBlock.empty()
        rows = good_blocks[0] if len(good_blocks) == 1 else np.concatenate(good_blocks)
        if _HAVE_KERNELS:
            return ImuBlock(self._to_samples(rows))
        return ImuBlock(self._to_samples_numpy(rows.view(FRAME_DTYPE)[:, 0]))

    def _resync(self, buf: np.ndarray, pos: int) -> int:
        """From a bad frame at ``pos``, find the next position where a good frame starts.

        Returns that position, or the first position that cannot hold a whole
        frame (the tail is then left to ``_trim_tail``). Header candidates that
        fail the check are counted as CRC errors; everything skipped is discarded.
        """
        n = buf.size
        start = pos
        window = self._SEARCH_WINDOW_MIN
        last_start = n - FRAME_SIZE  # last position that holds a whole frame
        while pos <= last_start:
            stop = min(pos + window, last_start + 1)
            cands = _header_positions(buf, pos, stop)
            if cands.size:
                rows = buf[cands[:, None] + np.arange(FRAME_SIZE)]
                ok = _valid_rows(rows)
                if ok.any():
                    first = int(np.argmax(ok))
                    self.counters.crc_errors += first
                    found = int(cands[first])
                    self._discard(found - start)
                    return found
                self.counters.crc_errors += cands.size
            pos = stop
            window = min(window * 4, self._SEARCH_WINDOW_MAX)
        self._discard(pos - start)
        return pos

    def _trim_tail(self, buf: np.ndarray, pos: int) -> int:
        """Keep only a tail that could still begin a frame (starts with a header prefix)."""
        n = buf.size
        start = pos
        while pos < n:
            m = min(4, n - pos)
            if buf[pos : pos + m].tobytes() == HEADER[:m]:
                break
            nxt = buf[pos + 1 :].tobytes().find(HEADER[:1])
            pos = n if nxt < 0 else pos + 1 + nxt
        self._discard(pos - start)
        return pos

    def _to_samples(self, rows: np.ndarray) -> np.ndarray:
        """Samples of (k, 40) good frame rows, and the counters they move (compiled)."""
        has_last = self._last_sequence is not None
        (time_s, dtheta, dv, sequence, status, temperature, last_sequence, last_time_us, period_us, gaps, missing,
         invalid) = _samples_kernel(np.ascontiguousarray(rows), has_last, self._last_sequence if has_last else 0,
                                    self._last_time_us if has_last else 0, self._period_us or 0.0)
        out = np.empty(rows.shape[0], IMU_SAMPLE_DTYPE)
        out["device_time_s"] = time_s
        out["dtheta_rad"] = dtheta
        out["dv_mps"] = dv
        out["status"] = status
        out["sequence"] = sequence
        out["temperature_c"] = temperature
        c = self.counters
        if period_us:
            self._period_us = float(period_us)
        c.sequence_gaps += int(gaps)
        c.missing_frames += int(missing)
        c.frames += rows.shape[0]
        c.invalid_samples += int(invalid)
        self._last_sequence = int(last_sequence)
        self._last_time_us = int(last_time_us)
        return out

    def _to_samples_numpy(self, frames: np.ndarray) -> np.ndarray:
        """The reference of ``_to_samples`` (numpy over a FRAME_DTYPE array)."""
        c = self.counters
        k = frames.size
        out = np.empty(k, IMU_SAMPLE_DTYPE)
        out["dtheta_rad"] = frames["gyro_rad"]
        out["dv_mps"] = frames["accel_mps"]
        out["status"] = frames["status"]
        out["sequence"] = frames["sequence"]
        out["temperature_c"] = frames["temperature_centi_c"] * np.float32(TEMPERATURE_LSB_C)

        # Unwrap the uint32 us time: a backwards step of more than half the range is a wrap.
        raw_us = frames["device_time_us"].astype(np.int64)
        prev = raw_us[0] if self._last_time_us is None else self._last_time_us % DEVICE_TIME_MODULO
        base = 0 if self._last_time_us is None else self._last_time_us - prev
        steps = np.diff(raw_us, prepend=prev)
        wraps = np.cumsum(steps < -(DEVICE_TIME_MODULO // 2))
        time_us = raw_us + base + wraps * DEVICE_TIME_MODULO
        out["device_time_s"] = time_us * 1e-6

        # Sequence gaps between consecutive good frames (including across feeds).
        seq = frames["sequence"].astype(np.int64)
        if self._last_sequence is None:
            seq_step = np.diff(seq)
            dt_us = np.diff(time_us)
        else:
            seq_step = np.diff(seq, prepend=self._last_sequence)
            dt_us = np.diff(time_us, prepend=self._last_time_us)
        seq_step %= SEQUENCE_MODULO  # 1 = consecutive, 0 = 128 (or a repeat)
        consecutive = seq_step == 1
        if consecutive.any():
            # Learn the sample period; a median shrugs off the odd stall.
            dts = dt_us[consecutive]
            dts = dts[dts > 0]
            if dts.size:
                self._period_us = float(np.median(dts))
        gaps = ~consecutive
        if gaps.any():
            counted = np.where(seq_step[gaps] == 0, SEQUENCE_MODULO, seq_step[gaps])
            if self._period_us:
                # The time says how many periods passed; pick the counter alias nearest it.
                periods = dt_us[gaps] / self._period_us
                extra = np.maximum(np.rint((periods - counted) / SEQUENCE_MODULO), 0)
                counted = counted + extra.astype(np.int64) * SEQUENCE_MODULO
            c.sequence_gaps += int(gaps.sum())
            c.missing_frames += int((counted - 1).sum())

        c.frames += k
        c.invalid_samples += int(((frames["status"] & STATUS_ALL_VALID) != STATUS_ALL_VALID).sum())
        self._last_sequence = int(seq[-1])
        self._last_time_us = int(time_us[-1])
        return out


def concat_samples(parts: list) -> np.ndarray:
    """``np.concatenate`` of ``IMU_SAMPLE_DTYPE`` arrays, the same array (dtype, bytes) at a third of
    its cost: numpy promotes a structured dtype field by field on every concatenate (~50 us for two
    blocks), so contiguous parts are joined as bytes and viewed back (anything else: numpy's)."""
    if len(parts) == 1:
        return parts[0]
    if not all(type(p) is np.ndarray and p.dtype == IMU_SAMPLE_DTYPE and p.ndim == 1 and p.flags.c_contiguous
               for p in parts):
        return np.concatenate(parts)
    return np.concatenate([p.view(np.uint8) for p in parts]).view(IMU_SAMPLE_DTYPE)


def warm_up() -> None:
    """Compile (or load from numba's cache) the encode and decode kernels now.

    The first call otherwise does it: seconds on a cold cache, during which a live
    port's frames queue up (and a listener's time runs out).
    """
    n = 12
    frames = encode_frames(np.zeros((n, 3)), np.zeros((n, 3)), np.arange(n), 1000 * np.arange(n))
    FrameDecoder()._feed(frames)
    # a live port is opened mid-stream: a cut frame and a corrupt one take the resync path, whose
    # arrays (a gathered copy, strided rows) are other kernel signatures than a clean read's
    damaged = bytearray(frames)
    damaged[5 * FRAME_SIZE + 9] ^= 0xFF
    FrameDecoder()._feed(bytes(damaged[FRAME_SIZE // 2:]))


def decode_frames(data: bytes) -> tuple[ImuBlock, ImuCounters]:
    """One-shot decode of a byte buffer: (good samples, counters)."""
    decoder = FrameDecoder()
    block = decoder.feed(data)
    return block, decoder.counters
