"""The turntable DBC: every message round-trips through cantools, and the
resolutions and ranges the issue asks for follow from its scale factors."""
from __future__ import annotations

import math

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.interfaces import TableMode
from drivers.turntable_920e.codec import DBC_PATH, REJECT_REASONS, load_dbc
from drivers.turntable_920e.driver import Turntable920E


def _signal(message: str, signal: str):
    return load_dbc().get_message_by_name(message).get_signal_by_name(signal)


def _raw_range(sig) -> tuple[int, int]:
    if sig.is_signed:
        return -(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1
    return 0, 2**sig.length - 1


def test_dbc_is_classic_can_11_bit_8_bytes():
    db = load_dbc()
    assert DBC_PATH.name == "turntable_920e.dbc"
    names = {m.name for m in db.messages}
    assert names == {"TT_Command", "TT_Heartbeat", "TT_Status", "TT_State"}
    ids = [m.frame_id for m in db.messages]
    assert len(set(ids)) == len(ids)
    for m in db.messages:
        assert not m.is_extended_frame and not m.is_fd
        assert m.frame_id <= 0x7FF
        assert m.length <= 8
        assert sum(s.length for s in m.signals) <= 8 * m.length
        assert m.comment  # every message says what it is for
    assert db.dbc.attributes["Baudrate"].value == 1_000_000


@pytest.mark.parametrize("name", ["TT_Command", "TT_Heartbeat", "TT_Status", "TT_State"])
def test_every_message_round_trips(name):
    db = load_dbc()
    message = db.get_message_by_name(name)
    rng = np.random.default_rng(1234)
    for case in range(50):
        values = {}
        for sig in message.signals:
            lo, hi = _raw_range(sig)
            lo_phys = max(sig.minimum, lo * sig.scale + sig.offset) if sig.minimum is not None else lo * sig.scale
            hi_phys = min(sig.maximum, hi * sig.scale + sig.offset) if sig.maximum is not None else hi * sig.scale
            raw_lo = math.ceil((lo_phys - sig.offset) / sig.scale - 1e-9)
            raw_hi = math.floor((hi_phys - sig.offset) / sig.scale + 1e-9)
            raw = {0: raw_lo, 1: raw_hi}.get(case, int(rng.integers(raw_lo, raw_hi + 1)))
            values[sig.name] = raw * sig.scale + sig.offset
        data = db.encode_message(name, values)
        assert len(data) == message.length
        decoded = db.decode_message(message.frame_id, data, decode_choices=False)
        for sig in message.signals:
            assert decoded[sig.name] == pytest.approx(values[sig.name], abs=sig.scale / 2), sig.name


def test_status_resolution_and_range_from_scale_factors():
    angle = _signal("TT_Status", "Angle_deg")
    assert angle.scale <= 1e-4
    assert angle.offset == 0 and angle.minimum == 0
    assert _raw_range(angle)[1] * angle.scale >= 360.0 - angle.scale  # 0..360 fits
    rate = _signal("TT_Status", "Rate_dps")
    assert rate.scale <= 1e-4 and rate.is_signed
    lo, hi = _raw_range(rate)
    assert lo * rate.scale <= -200.0 and hi * rate.scale >= 200.0
    stamp = _signal("TT_Status", "TimeStamp_ms")
    assert stamp.scale <= 1.0  # at least ms resolution for 100 Hz samples


def test_command_demands_cover_the_table_range():
    rate = _signal("TT_Command", "RateDemand_dps")
    lo, hi = _raw_range(rate)
    assert rate.scale <= 1e-4 and lo * rate.scale <= -200.0 and hi * rate.scale >= 200.0
    position = _signal("TT_Command", "PositionDemand_deg")
    assert position.scale <= 1e-4 and _raw_range(position)[1] * position.scale >= 360.0
    accel = _signal("TT_Command", "AccelLimit_dps2")
    assert _raw_range(accel)[1] * accel.scale >= 100.0


def test_rates_and_value_names():
    db = load_dbc()
    assert db.get_message_by_name("TT_Status").cycle_time <= 10  # >= 100 Hz
    assert db.get_message_by_name("TT_State").cycle_time <= 100  # >= 10 Hz
    assert db.get_message_by_name("TT_Heartbeat").cycle_time == 100  # 10 Hz
    for message in ("TT_Command", "TT_State"):
        choices = {str(v): k for k, v in _signal(message, "Mode").choices.items()}
        assert choices == {m.name: int(m) for m in TableMode}
    state = {s.name for s in db.get_message_by_name("TT_State").signals}
    assert {"Mode", "InPosition", "AckCounter", "Fault_InterlockOpen", "Fault_Overspeed",
            "Fault_Watchdog", "Fault_Encoder"} <= state
    assert REJECT_REASONS["NONE"] == 0


class _NullClock:
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t

    def sleep(self, seconds):
        self.t += seconds


@settings(max_examples=300, deadline=None)
@given(frames=st.lists(
    st.tuples(st.sampled_from([0x180, 0x181, 0x100, 0x101, 0x7FF, 0x123]),
              st.booleans(), st.binary(min_size=0, max_size=8)),
    max_size=20))
def test_driver_survives_any_frame(frames):
    """Random ids, DLCs and payloads: no exception escapes, bad ones are counted,
    and a status record only ever comes from a well-formed TT_Status."""
    bus = can.Bus(interface="virtual", channel="tt-dbc-fuzz")
    driver = Turntable920E(bus, clock=_NullClock(), heartbeat="off")
    try:
        good_status = 0
        for arbitration_id, extended, data in frames:
            msg = can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=data)
            driver._handle(msg)
            if arbitration_id == 0x180 and not extended and len(data) == 8:
                good_status += load_dbc().decode_message(0x180, data)["Angle_deg"] < 360.0
        c = driver.counters
        assert c.frames == len(frames)
        assert c.status_frames == good_status == len(driver.poll())
        assert c.status_frames + c.state_frames + c.unknown_id + c.foreign_frames + c.bad_dlc + c.decode_errors + c.out_of_range == len(frames)
    finally:
        driver.close()
        bus.shutdown()
