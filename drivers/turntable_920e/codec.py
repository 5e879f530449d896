"""The 920E turntable's CAN protocol: the DBC (``turntable_920e.dbc``, the single source of
truth) and the fast per-frame codec derived from it.

The driver (``driver.py``) and the table emulator (``sim_backends.turntable_emulator``) both
encode and decode through this module; nothing else holds a bit position, scale or offset
of the protocol. cantools is the reference: ``FastMessageCodec`` gives its bytes and values
(tests compare over random values, limits included).
"""
from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, Mapping

import cantools
from cantools.database.conversion import IdentityConversion, LinearConversion, NamedSignalConversion

DBC_PATH = Path(__file__).with_name("turntable_920e.dbc")


@functools.lru_cache(maxsize=1)
def load_dbc() -> cantools.database.can.Database:
    """The turntable protocol (cached; the driver and the emulator share it)."""
    return cantools.database.load_file(str(DBC_PATH))


class FastMessageCodec:
    """The DBC's own encode/decode for one message, without cantools' per-call overhead.

    Derived once from the cantools message: each signal's bit position and
    length, its signedness and cantools' own conversion object (so scaling and
    rounding are cantools' arithmetic, not a copy of it). Only plain
    little-endian integer signals are packed here (everything this DBC has);
    a message with anything else (big-endian, float, multiplexed, container)
    just delegates to cantools. Any value the fast path cannot represent
    exactly as cantools would (not a number, raw value out of range, wrong
    length) is handed to cantools too, so errors are cantools' errors.
    Byte-identical with ``message.encode(..., scaling=True, strict=False)`` and
    ``message.decode(..., decode_choices=False)`` (tests compare over random values).

    One packing per message: ``encode`` and ``decode`` (signals by name) go through
    ``encode_values`` and ``decode_values`` (signals in ``signal_names`` order). A message
    of three linear signals (TT_Status, 100 frames a second) gets those two written out
    for three signals; every other message takes the loops.
    """

    def __init__(self, message: cantools.database.can.Message):
        self.message = message
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        # the signals in the order encode_values takes and decode_values returns them
        self.signal_names: tuple[str, ...] = tuple(sig.name for sig in message.signals)
        fast = not (message.is_container or message.is_multiplexed()) and message.length <= 8
        enc, dec = [], []
        for sig in message.signals:
            if sig.byte_order != "little_endian" or sig.conversion.is_float or sig.multiplexer_ids:
                fast = False
                break
            mask = (1 << sig.length) - 1
            lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, mask)
            conv = sig.conversion
            if isinstance(conv, NamedSignalConversion):  # choices are not decoded here: its numeric conversion
                conv = conv._conversion
            kind = 1 if type(conv) is LinearConversion else 2 if type(conv) is IdentityConversion else 0
            sign = 1 << (sig.length - 1) if sig.is_signed else 0
            enc.append((sig.start, mask, lo, hi, kind, conv.scale, conv.offset, sig.conversion.numeric_scaled_to_raw))
            dec.append((sig.start, mask, sign, 1 << sig.length, kind, conv.scale, conv.offset,
                        sig.conversion.raw_to_scaled))
        self.fast = fast
        self._enc, self._dec = (tuple(enc), tuple(dec)) if fast else ((), ())
        if fast and len(enc) == 3 and all(e[4] == 1 for e in enc):
            self.encode_values, self.decode_values = self._unrolled_three_linear()

    def linear_layout(self) -> tuple[tuple[int, int, int, int, float, float], ...] | None:
        """Each signal's (start bit, mask, raw minimum, raw maximum, scale, offset) in
        ``signal_names`` order, packed as ``(round((value - offset) / scale) & mask) << start``
        into one little-endian word of ``length`` bytes; None unless every signal is a linear
        one packed that way. For a batch encoder elsewhere (the table emulator's compiled
        status loop) that must write the bytes this codec writes."""
        if not self.fast or any(kind != 1 for _, _, _, _, kind, _, _, _ in self._enc):
            return None
        return tuple((start, mask, lo, hi, scale, offset) for start, mask, lo, hi, _, scale, offset, _ in self._enc)

    def _unrolled_three_linear(self):
        """``encode_values``/``decode_values`` written out for a message of three linear signals:
        the loops' expressions without the loop, zip and per-signal unpacking, on the conversions'
        own constants. Anything odd takes the loops (and from them cantools)."""
        (st0, m0, lo0, hi0, s0, o0), (st1, m1, lo1, hi1, s1, o1), (st2, m2, lo2, hi2, s2, o2) = self.linear_layout()
        (_, _, sg0, sp0, *_), (_, _, sg1, sp1, *_), (_, _, sg2, sp2, *_) = self._dec
        length, number = self.length, (int, float)
        encode_general = functools.partial(FastMessageCodec.encode_values, self)
        decode_general = functools.partial(FastMessageCodec.decode_values, self)

        def encode_values(values) -> bytes:
            try:
                v0, v1, v2 = values
                if isinstance(v0, number) and isinstance(v1, number) and isinstance(v2, number):
                    r0, r1, r2 = round((v0 - o0) / s0), round((v1 - o1) / s1), round((v2 - o2) / s2)
                    if lo0 <= r0 <= hi0 and lo1 <= r1 <= hi1 and lo2 <= r2 <= hi2:
                        return ((r0 & m0) << st0 | (r1 & m1) << st1 | (r2 & m2) << st2).to_bytes(length, "little")
            except (TypeError, ValueError, OverflowError):
                pass
            return encode_general(values)

        def decode_values(data: bytes) -> tuple:
            if len(data) != length:
                return decode_general(data)
            acc = int.from_bytes(data, "little")
            r0, r1, r2 = (acc >> st0) & m0, (acc >> st1) & m1, (acc >> st2) & m2
            if r0 & sg0:
                r0 -= sp0
            if r1 & sg1:
                r1 -= sp1
            if r2 & sg2:
                r2 -= sp2
            return (r0 * s0 + o0, r1 * s1 + o1, r2 * s2 + o2)

        return encode_values, decode_values

    def encode_values(self, values) -> bytes:
        """As ``encode`` from values in ``signal_names`` order: no dict per frame on a hot path."""
        if self.fast and len(values) == len(self._enc):
            acc = 0
            try:
                for (start, mask, lo, hi, kind, scale, offset, to_raw), value in zip(self._enc, values):
                    if not isinstance(value, (int, float)):
                        break
                    # cantools' own arithmetic, inlined for its two common conversions
                    if kind == 1:  # LinearConversion (integer raw)
                        raw = round((value - offset) / scale)
                    elif kind == 2:  # IdentityConversion (integer raw)
                        raw = round(value)
                    else:
                        raw = to_raw(value)
                    if not lo <= raw <= hi:
                        break
                    acc |= (raw & mask) << start
                else:
                    return acc.to_bytes(self.length, "little")
            except (TypeError, ValueError, OverflowError):  # NaN, inf: cantools decides
                pass
        return self.message.encode(dict(zip(self.signal_names, values)), scaling=True, strict=False)

    def encode(self, signals: Mapping[str, Any]) -> bytes:
        """As ``message.encode(signals, scaling=True, strict=False)``."""
        if self.fast:
            try:
                values = tuple([signals[name] for name in self.signal_names])
            except KeyError:
                pass  # cantools decides (or raises)
            else:
                return self.encode_values(values)
        return self.message.encode(signals, scaling=True, strict=False)

    def decode_values(self, data: bytes) -> tuple:
        """As ``decode`` as a tuple in ``signal_names`` order."""
        if not self.fast or len(data) != self.length:
            decoded = self.message.decode(data, decode_choices=False)
            return tuple(decoded[name] for name in self.signal_names)
        acc = int.from_bytes(data, "little")
        out = []
        for start, mask, sign, span, kind, scale, offset, to_scaled in self._dec:
            raw = (acc >> start) & mask
            if raw & sign:
                raw -= span
            if kind == 1:
                out.append(raw * scale + offset)
            elif kind == 2:
                out.append(raw)
            else:
                out.append(to_scaled(raw, False))
        return tuple(out)

    def decode(self, data: bytes) -> dict:
        """As ``message.decode(data, decode_choices=False)`` (scaled values)."""
        if not self.fast or len(data) != self.length:
            return self.message.decode(data, decode_choices=False)
        return dict(zip(self.signal_names, self.decode_values(data)))


@functools.lru_cache(maxsize=None)
def fast_codec(message_name: str) -> FastMessageCodec:
    """The shared fast codec of one DBC message (built once)."""
    return FastMessageCodec(load_dbc().get_message_by_name(message_name))


def _choices(message: str, signal: str) -> dict[str, int]:
    sig = load_dbc().get_message_by_name(message).get_signal_by_name(signal)
    return {str(name): int(value) for value, name in sig.choices.items()}


REJECT_REASONS: dict[str, int] = _choices("TT_State", "RejectReason")  # name -> TT_State.RejectReason code
_ts_signal = load_dbc().get_message_by_name("TT_Status").get_signal_by_name("TimeStamp_ms")
STATUS_TIMESTAMP_MODULUS_S: float = (2**_ts_signal.length) * _ts_signal.scale / 1000.0  # the time stamp wraps (s)
del _ts_signal
