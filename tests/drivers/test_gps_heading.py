"""Dual-antenna GNSS heading (issue 15): HDT, THS, PASHR from the emulator through the driver.

The emulator's heading noise is white (one draw an epoch from a stream of its own), so its
sample mean over n epochs has a standard deviation of sigma / sqrt(n) and its sample
standard deviation one of about sigma / sqrt(2 n): the tolerances below are those, widened
to 5 sigma, plus the wire's rounding, not tuned to a seed.
"""
from __future__ import annotations

import math
from functools import reduce

import numpy as np
import pynmea2
import pytest
from pynmeagps import GET, VALCKSUM, NMEAReader

from drivers.gps_nmea.driver import NmeaGps
from drivers.interfaces import FixQuality, GpsFix
from sim_backends.gps_emulator import BytesCollector, GnssTruth, GpsEmulator, GpsEpoch, GpsFaults

LAT, LON, HEIGHT = math.radians(45.7), math.radians(126.6), 150.0
HEADINGS = ("HDT", "THS", "PASHR")


def _ship(heading_deg: float = 123.4, roll_deg: float | None = 2.0, pitch_deg: float | None = -1.0,
          turn_dps: float = 0.0):
    def truth(t_s: float) -> GnssTruth:
        heading = math.radians((heading_deg + turn_dps * t_s) % 360.0)
        return GnssTruth(LAT, LON, HEIGHT, (0.5, 1.0, 0.0), heading,
                         None if roll_deg is None else math.radians(roll_deg),
                         None if pitch_deg is None else math.radians(pitch_deg))
    return truth


def _run(truth, seconds: float, **kwargs) -> tuple[bytes, list[GpsEpoch]]:
    sink, epochs = BytesCollector(), []
    GpsEmulator(truth, sink, on_epoch=epochs.append, **kwargs).step(seconds)
    return bytes(sink.buffer), epochs


def _lines(data: bytes) -> list[bytes]:
    return [line.strip() for line in data.split(b"\n") if line.strip()]


def _wrap_deg(x):
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


def _sentence(body: str) -> bytes:
    return f"${body}*{reduce(lambda a, b: a ^ b, body.encode(), 0):02X}\r\n".encode()


# --------------------------------------------------------------------------- emulator
@pytest.mark.parametrize("talker", ["GP", "GN"])
def test_heading_sentences_parse_with_pynmeagps_and_pynmea2(talker):
    data, epochs = _run(_ship(), 5.0, talker=talker, heading_sentences=HEADINGS, rate_hz=2.0)
    lines = _lines(data)
    kinds = [line[1:6] if line.startswith(b"$P") else line[3:6] for line in lines]
    per_epoch = [b"RMC", b"VTG", b"GGA", b"GST", b"ZDA", b"HDT", b"THS", b"PASHR"]
    assert kinds == per_epoch * len(epochs)
    for line, epoch in zip(lines[7::8], epochs):  # PASHR: the published layout, sign always on roll / pitch
        fields = line.split(b"*")[0].split(b",")
        assert len(fields) == 12 and fields[3] == b"T" and fields[4][:1] in b"+-" and fields[5][:1] in b"+-"
        assert fields[1] == f"{epoch.utc:%H%M%S}.{epoch.utc.microsecond // 1000:03d}".encode()
    for line in lines:
        reference = NMEAReader.parse(line, msgmode=GET, validate=VALCKSUM)
        if line[3:6] == b"THS":  # pynmea2 has no THS
            assert reference.mi == "A" and 0.0 <= reference.headt < 360.0
            continue
        other = pynmea2.parse(line.decode(), check=True)
        if line[3:6] == b"HDT":
            assert float(other.heading) == reference.headingT
        elif line.startswith(b"$PASHR"):
            assert (other.true_heading, other.roll, other.pitch) == (
                reference.trueHdg, reference.roll, reference.pitch)
            assert int(other.aiding_status) == reference.gnssQual == int(FixQuality.GPS)


def test_a_truth_without_heading_and_old_four_tuples_send_no_heading_sentence():
    old = lambda t: (LAT, LON, HEIGHT, (0.0, 0.0, 0.0))  # noqa: E731 - every existing caller's truth
    for truth in (old, lambda t: GnssTruth(LAT, LON, HEIGHT, (0.0, 0.0, 0.0))):
        data, epochs = _run(truth, 3.0, heading_sentences=HEADINGS)
        assert all(line[3:6] not in (b"HDT", b"THS") and not line.startswith(b"$P") for line in _lines(data))
        assert all(e.heading_rad is None and e.truth_heading_rad is None for e in epochs)
    plain, _ = _run(old, 3.0)
    assert data == plain


def test_switching_heading_on_moves_no_other_noise_nor_fault():
    """The heading has its own noise and fault streams: the position sentences stay byte for byte."""
    faults = GpsFaults(bad_checksum_probability=0.2, garbage_probability=0.2, outages=((4.0, 2.0),))
    for kwargs in (dict(), dict(faults=faults)):
        _, without = _run(_ship(), 20.0, rate_hz=5.0, seed=9, **kwargs)
        _, with_heading = _run(_ship(), 20.0, rate_hz=5.0, seed=9, heading_sentences=HEADINGS, **kwargs)
        for a, b in zip(without, with_heading, strict=True):
            assert a.sentences == b.sentences[:5] and len(b.sentences) == 8
            assert (a.noise_enu_m, a.vel_enu_mps, a.satellites) == (b.noise_enu_m, b.vel_enu_mps, b.satellites)
    plain, _ = _run(_ship(), 20.0, rate_hz=5.0, seed=9)
    headed, _ = _run(_ship(), 20.0, rate_hz=5.0, seed=9, heading_sentences=("HDT",))
    assert plain == b"".join(line + b"\r\n" for line in _lines(headed) if b"HDT" not in line)


def test_heading_noise_is_white_unbiased_and_of_the_configured_sigma():
    sigma_h, sigma_a, n = 0.05, 0.1, 4000
    data, epochs = _run(_ship(turn_dps=3.0), n / 10.0 - 0.05, rate_hz=10.0, seed=3, heading_sentences=("PASHR", "THS"),
                        sigma_heading_deg=sigma_h, sigma_attitude_deg=sigma_a)
    assert len(epochs) == n
    error = _wrap_deg(np.degrees([e.heading_rad - e.truth_heading_rad for e in epochs]))
    roll_error = np.degrees([e.roll_rad for e in epochs]) - 2.0
    pitch_error = np.degrees([e.pitch_rad for e in epochs]) + 1.0
    for err, sigma in ((error, sigma_h), (roll_error, sigma_a), (pitch_error, sigma_a)):
        assert abs(err.mean()) < 5 * sigma / math.sqrt(n)
        assert err.std(ddof=1) == pytest.approx(sigma, abs=5 * sigma / math.sqrt(2 * n))
        assert abs(np.corrcoef(err[:-1], err[1:])[0, 1]) < 5 / math.sqrt(n)  # white: no lag-1 correlation
    assert abs(np.corrcoef(error, roll_error)[0, 1]) < 5 / math.sqrt(n)
    assert all(0.0 <= e.heading_rad < 2 * math.pi for e in epochs)

    # and what the driver reads off the wire is the same, to the wire's rounding (THS: 0.001 deg)
    fixes = NmeaGps("loop://").feed(data, 0.0)
    assert len(fixes) == n
    wire_error = _wrap_deg(np.degrees([f.heading_rad - e.truth_heading_rad for f, e in zip(fixes, epochs)]))
    assert np.abs(wire_error - error).max() <= 0.0005 + 1e-9
    assert wire_error.std(ddof=1) == pytest.approx(sigma_h, abs=5 * sigma_h / math.sqrt(2 * n))

    again, _ = _run(_ship(turn_dps=3.0), n / 10.0 - 0.05, rate_hz=10.0, seed=3, heading_sentences=("PASHR", "THS"),
                    sigma_heading_deg=sigma_h, sigma_attitude_deg=sigma_a)
    assert again == data  # seeded


def test_emulator_rejects_unknown_heading_sentences_and_negative_sigmas():
    with pytest.raises(ValueError, match="heading_sentences"):
        GpsEmulator(_ship(), BytesCollector(), heading_sentences=("HDG",))
    with pytest.raises(ValueError, match="heading_sentences"):
        GpsEmulator(_ship(), BytesCollector(), heading_sentences="HDT")
    with pytest.raises(ValueError, match="sigma_heading_deg"):
        GpsEmulator(_ship(), BytesCollector(), heading_sentences=("HDT",), sigma_heading_deg=-1.0)
    with pytest.raises(ValueError, match="sigma_attitude_deg"):
        GpsEmulator(_ship(), BytesCollector(), sigma_attitude_deg=float("nan"))


# --------------------------------------------------------------------------- driver
@pytest.mark.parametrize("sentences", [("HDT",), ("THS",), ("PASHR",), ("HDT", "PASHR"), HEADINGS])
def test_driver_joins_the_heading_to_its_epochs_fix(sentences):
    data, epochs = _run(_ship(turn_dps=7.0), 30.0, rate_hz=5.0, seed=1, heading_sentences=sentences,
                        faults=GpsFaults(outages=((10.0, 3.0),)))
    gps = NmeaGps("loop://")
    fixes = gps.feed(data, 0.0)
    assert len(fixes) == len(epochs) and gps.counters.bad_checksums == gps.counters.unparsed == 0
    # THS, else PASHR (0.01 deg on the wire), else HDT: THS and HDT carry 0.001 deg
    resolution_deg = 0.005 if "PASHR" in sentences and "THS" not in sentences else 0.0005
    has_attitude = "PASHR" in sentences
    for fix, epoch in zip(fixes, epochs):
        if epoch.in_outage:
            assert not fix.valid and not fix.heading_valid
            assert fix.heading_rad is None and fix.heading_roll_rad is None and fix.heading_pitch_rad is None
            continue
        assert fix.heading_valid and 0.0 <= fix.heading_rad < 2 * math.pi
        assert abs(_wrap_deg(math.degrees(fix.heading_rad - epoch.heading_rad))) <= resolution_deg + 1e-9
        if has_attitude:
            assert fix.heading_roll_rad == pytest.approx(epoch.roll_rad, abs=math.radians(0.005) + 1e-12)
            assert fix.heading_pitch_rad == pytest.approx(epoch.pitch_rad, abs=math.radians(0.005) + 1e-12)
        else:
            assert fix.heading_roll_rad is None and fix.heading_pitch_rad is None
    assert sum(e.in_outage for e in epochs) == 15 and gps.counters.headings_without_fix == 0


def test_a_fix_without_heading_equals_one_built_without_the_fields():
    data, _ = _run(lambda t: (LAT, LON, HEIGHT, (0.0, 0.0, 0.0)), 3.0)
    for fix in NmeaGps("loop://").feed(data, 0.0):
        assert (fix.heading_rad, fix.heading_roll_rad, fix.heading_pitch_rad, fix.heading_valid) == (
            None, None, None, False)
        fields = {k: getattr(fix, k) for k in ("time_s", "lat_rad", "lon_rad", "height_m", "vel_enu_mps",
                                               "quality", "satellites", "hdop", "sigma_horizontal_m",
                                               "received_time_s")}
        assert fix == GpsFix(**fields)


GGA = "GPGGA,{t},4542.00000,N,12636.00000,E,1,10,0.90,150.000,M,0.000,M,,"


@pytest.mark.parametrize("body,heading_deg,valid", [
    ("GPTHS,10.5,A", 10.5, True),
    ("GPTHS,10.5,E", 10.5, True),  # estimated: dead reckoning, as GGA's 6 counts
    ("GPTHS,10.5,M", 10.5, False),
    ("GPTHS,10.5,S", 10.5, False),
    ("GPTHS,10.5,V", 10.5, False),
    ("GPTHS,,V", None, False),
    ("GPHDT,360.0,T", 0.0, True),  # north, written from above
    ("GPHDT,,T", None, False),
    ("GPHDT,361.0,T", None, False),  # not on the compass: no heading
    ("GPHDT,-1.0,T", None, False),
    ("GPHDT,nan,T", None, False),
    ("PASHR,{t},200.25,T,+1.00,-2.00,,0.1,0.1,0.05,0,0", 200.25, False),  # GNSS only, no fix
    ("PASHR,{t},200.25,T,+1.00,-2.00,,0.1,0.1,0.05,0,3", 200.25, True),  # an aligned INS carries it
    ("PASHR,{t},200.25,T,+1.00,-2.00,,0.1,0.1,0.05,4,0", 200.25, True),
    ("PASHR,{t},,T,,,,,,,0,0", None, False),
])
def test_heading_validity_follows_the_receivers_flags(body, heading_deg, valid):
    gps = NmeaGps("loop://", epoch_sentences={"GGA", "PASHR" if body.startswith("PASHR") else body[2:5]})
    t = "120000.00"
    fixes = gps.feed(_sentence(GGA.format(t=t)) + _sentence(body.format(t="120000.000")), 1.0)
    assert len(fixes) == 1
    fix = fixes[0]
    assert fix.heading_valid is valid
    if heading_deg is None:
        assert fix.heading_rad is None
    else:
        assert fix.heading_rad == pytest.approx(math.radians(heading_deg))
    if body.startswith("PASHR") and heading_deg is not None:
        assert (fix.heading_roll_rad, fix.heading_pitch_rad) == pytest.approx((math.radians(1.0), math.radians(-2.0)))


def test_the_first_valid_heading_of_an_epoch_wins_ths_then_pashr_then_hdt():
    gps = NmeaGps("loop://", epoch_sentences={"GGA", "HDT", "THS", "PASHR"})
    lines = [GGA.format(t="120000.00"), "GPHDT,30.0,T", "PASHR,120000.000,20.0,T,+0.00,+0.00,,,,,1,0",
             "GPTHS,10.0,V"]
    fix, = gps.feed(b"".join(_sentence(line) for line in lines), 1.0)
    assert fix.heading_valid and fix.heading_rad == pytest.approx(math.radians(20.0))  # THS is V: PASHR's


def test_a_pashr_of_another_time_is_another_epoch_and_headings_without_gga_are_counted():
    class Clock:
        realtime, t = False, 1.0

        def now(self):
            return self.t

        def sleep(self, seconds):
            self.t += seconds

    clock = Clock()
    gps = NmeaGps("loop://", clock=clock)
    gps.open()
    data = b"".join(_sentence(line) for line in [
        "PASHR,115959.900,20.0,T,+0.00,+0.00,,,,,1,0",  # a 10 Hz attitude stream between the 1 Hz fixes
        GGA.format(t="120000.00"), "PASHR,120000.000,21.0,T,+0.00,+0.00,,,,,1,0",
        "PASHR,120000.100,22.0,T,+0.00,+0.00,,,,,1,0",
        "GPHDT,23.0,T",  # no time tag: joins the 120000.10 epoch (a second HDT would close it)
        GGA.format(t="120001.00")])
    fixes = gps.feed(data, 1.0)
    clock.sleep(gps.epoch_timeout_s + 1.0)
    fixes += gps.read_fixes()  # the stream stopped: the last epoch is out after epoch_timeout_s
    gps.close()
    assert [round(math.degrees(f.heading_rad), 6) if f.heading_rad is not None else None for f in fixes] == [
        21.0, None]
    assert gps.counters.headings_without_fix == 1 + 2  # 115959.90 (PASHR), 120000.10 (PASHR + HDT)


@pytest.mark.parametrize("line", [
    b"$GPHDT,123.4,T*00\r\n",  # wrong checksum
    b"$GPTHS,12\r\n",  # no checksum
    b"$PASHR,120000.000,20.0,T*00\r\n",
    _sentence("PASHR,120000.000,20.0"),  # short (right checksum)
    _sentence("PASHR,12"),
    _sentence("PASHR,"),
    _sentence("PASHR"),
    _sentence("GPTHS,abc,A,extra,fields"),
    _sentence("PASHR,120000.000,1e999,T,+inf,nan,,,,,x,y"),
    b"\x80\xff$GPHDT,\xff,T*00\r\n",
    _sentence("GPHDT,") + b"\x00garbage\r\n",
    _sentence("PASHR,HPR,120000.00,158.09,1.0,2.0,0.01,0.02,0,0,2.1,1.5"),  # another PASHR: not ours
])
def test_corrupt_heading_sentences_are_counted_and_skipped(line):
    gps = NmeaGps("loop://", epoch_sentences={"GGA", "HDT"})
    before = _sentence(GGA.format(t="120000.00"))
    fixes = gps.feed(before + line + _sentence("GPHDT,45.0,T"), 1.0)
    c = gps.counters
    assert c.sentences + c.bad_checksums + c.unparsed >= 2
    for fix in fixes:
        assert fix.heading_rad is None or 0.0 <= fix.heading_rad < 2 * math.pi
        assert fix.heading_roll_rad is None or math.isfinite(fix.heading_roll_rad)
        assert fix.heading_pitch_rad is None or math.isfinite(fix.heading_pitch_rad)
        assert not fix.heading_valid or fix.heading_rad is not None
