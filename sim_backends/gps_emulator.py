"""GPS receiver emulator: NMEA 0183 (GGA, RMC, VTG, ZDA, GST; HDT, THS, PASHR) from a truth trajectory.

The emulator plays a GNSS receiver, single-antenna, or dual-antenna with
``heading_sentences``. Each epoch it evaluates the
truth callable, adds receiver error and writes that epoch's sentences to a sink
(anything with ``.write(bytes)``: a :class:`sim_backends.pty_link.PtyLink`, a
pyserial port, a socket wrapper, or a ``bytearray`` collector).

Error model (all seeded, deterministic):

* Position: independent first-order Gauss-Markov processes on east, north and
  up, discretised exactly, ``x[k+1] = phi x[k] + sigma sqrt(1 - phi**2) w[k]``
  with ``phi = exp(-dt / tau)``. The initial state is drawn from the stationary
  distribution, so statistics hold from the first epoch. ``sigma_horizontal_m``
  is the sigma of *each* horizontal axis (east and north); the 2-D DRMS is
  sqrt(2) times that.
* Velocity: white noise of ``sigma_velocity_mps`` on east and north (NMEA
  carries only horizontal speed and course).
* Satellite count: a slow random walk around the configured count; HDOP
  follows from it.
* Heading (dual antenna, when ``heading_sentences`` is set and the truth has a
  heading, see :class:`GnssTruth`): white noise of ``sigma_heading_deg`` on the
  heading (0.05 deg: a baseline of about 2 m) and ``sigma_attitude_deg`` on PASHR's
  roll and pitch, drawn from a stream of its own, so switching heading on changes no
  other noise realisation, and its sentences' faults from another, so it changes no
  other sentence's faults either. In an outage the heading sentences go out invalid:
  HDT empty, THS mode V, PASHR with empty angles and GNSS quality 0.

Heights: GGA carries altitude above mean sea level and the geoid separation,
so the emulator writes ``alt = h_ellipsoid - geoid_separation_m`` and
``sep = geoid_separation_m``; the driver adds them back.

Outages (see :class:`GpsFaults`): by default the receiver keeps talking with
"no fix" content, as real receivers do: GGA quality 0 with empty position,
RMC status V, VTG mode N, GST with empty fields, ZDA still carrying time (the
receiver clock keeps running). With ``outage_silent=True`` it sends nothing.

The sentences are pynmeagps' (``NMEAMessage(..., GET).serialize()``, byte for byte). The
reference builds them through ``drivers.gps_nmea.codec.serialize_sentence``, the field table
the driver parses with (``formatter="pynmeagps"``); ``formatter="template"`` writes each from one
format string and takes the epoch's checksums in one compiled call (a fifth of the cost); the
default, ``formatter="compiled"``, writes the whole epoch in one compiled call (the template where a
value cannot be written exactly). Both are held to the reference's bytes under every fault
(tests/sim_backends/test_gps_formatter.py); a test parses them with pynmea2, an independent parser.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timedelta, timezone
from typing import Callable, NamedTuple, Protocol, Sequence

import numpy as np
from drivers.gps_nmea.codec import HEADING_SENTENCE_TYPES, KNOT_MPS, SENTENCE_TYPES, checksums, serialize_sentence
from drivers.interfaces import FixQuality
from nav import earth
from nav.paper import HARBIN_HEIGHT_M, HARBIN_LAT_DEG, HARBIN_LON_DEG

class GnssTruth(NamedTuple):
    """What the antenna(s) truly did at one instant; a truth callable returns this or its first four fields.

    ``heading_rad``: the true heading of the antenna baseline (= the ship's), clockwise from
    north; ``roll_rad`` / ``pitch_rad``: the ship's roll and pitch as PASHR reports them.
    None: not known (a single-antenna truth): no heading sentence goes out.
    """

    lat_rad: float
    lon_rad: float
    height_m: float  # ellipsoidal
    vel_enu_mps: Sequence[float]  # (v_east, v_north, v_up)
    heading_rad: float | None = None
    roll_rad: float | None = None
    pitch_rad: float | None = None


# truth(t_s) -> GnssTruth, or the 4-tuple (lat_rad, lon_rad, height_m (ellipsoidal), (v_east, v_north, v_up) m/s)
Truth = Callable[[float], "GnssTruth | tuple[float, float, float, Sequence[float]]"]

TALKERS = ("GP", "GN")
NOISE_BLOCK = 640  # normals drawn at once from the position and velocity noise stream (5 an epoch)
# how the sentences are built: "compiled" (the epoch written in one compiled call, the fast path),
# "template" (one Python format string a sentence, where the compiled call gives up) or "pynmeagps"
# (serialize_sentence's walk of pynmeagps' field table, the reference); the same bytes
FORMATTERS = ("compiled", "template", "pynmeagps")
RATE_RANGE_HZ = (1.0, 10.0)


def stationary_truth(lat_deg: float = HARBIN_LAT_DEG, lon_deg: float = HARBIN_LON_DEG,
                     height_m: float = HARBIN_HEIGHT_M) -> Truth:
    """A truth callable for a receiver at rest (default: the Harbin site)."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)

    def truth(t_s: float):
        return lat, lon, height_m, (0.0, 0.0, 0.0)

    return truth


class ByteSink(Protocol):
    def write(self, data: bytes) -> object: ...


class BytesCollector:
    """A sink that keeps everything written to it (for tests and offline use)."""

    def __init__(self) -> None:
        self.buffer = bytearray()

    def write(self, data: bytes) -> int:
        self.buffer += data
        return len(data)


@dataclass(frozen=True)
class GpsFaults:
    """Fault injection. All randomness comes from the emulator's seeded generator.

    outages: ``(start_s, duration_s)`` pairs in sim time; the receiver has no fix
        for ``start_s <= t < start_s + duration_s``.
    outage_silent: during an outage send nothing instead of quality-0 sentences.
    bad_checksum_probability: per sentence, the checksum is replaced by a wrong one.
    garbage_probability: per sentence, a burst of random bytes is written before it.
    garbage_max_bytes: bursts are 1..garbage_max_bytes bytes long.
    """

    outages: tuple[tuple[float, float], ...] = ()
    outage_silent: bool = False
    bad_checksum_probability: float = 0.0
    garbage_probability: float = 0.0
    garbage_max_bytes: int = 32

    def __post_init__(self) -> None:
        for name in ("bad_checksum_probability", "garbage_probability"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {p}")
        if not 1 <= self.garbage_max_bytes <= 1024:
            raise ValueError(f"garbage_max_bytes must be in 1..1024, got {self.garbage_max_bytes}")
        for start_s, duration_s in self.outages:
            if duration_s < 0:
                raise ValueError(f"outages: duration_s must be >= 0, got {duration_s}")

    def in_outage(self, t_s: float) -> bool:
        return any(start <= t_s < start + dur for start, dur in self.outages)


@dataclass
class GpsEmulatorCounters:
    epochs: int = 0
    sentences: int = 0  # sentences written, including corrupted ones
    bad_checksums: int = 0  # sentences written with a wrong checksum
    garbage_bursts: int = 0
    garbage_bytes: int = 0
    outage_epochs: int = 0


@dataclass(frozen=True)
class GpsEpoch:
    """What the emulator decided for one epoch (truth, error, output); for logging and tests."""

    t_s: float  # sim time
    utc: datetime
    truth_lat_rad: float
    truth_lon_rad: float
    truth_height_m: float
    noise_enu_m: tuple[float, float, float]
    lat_rad: float  # reported (truth + noise)
    lon_rad: float
    height_m: float
    vel_enu_mps: tuple[float, float, float]  # reported horizontal velocity; up is not on the wire
    quality: FixQuality
    satellites: int
    hdop: float
    in_outage: bool
    sentences: tuple[bytes, ...] = field(default=(), repr=False)
    # dual antenna (None without heading sentences or a truth heading): truth and reported, radians
    truth_heading_rad: float | None = None
    heading_rad: float | None = None  # reported, wrapped to [0, 2π)
    roll_rad: float | None = None  # reported PASHR roll / pitch (None without a truth roll / pitch)
    pitch_rad: float | None = None


class GpsEmulator:
    """NMEA GPS receiver emulator.

    Epoch ``k`` is at sim time ``k / rate_hz`` (k = 0, 1, ...), stamped with UTC
    ``start_utc + k / rate_hz`` rounded to the 0.01 s NMEA resolution.
    """

    def __init__(
        self,
        truth: Truth,
        sink: ByteSink,
        *,
        rate_hz: float = 1.0,
        seed: int = 0,
        start_utc: datetime = datetime(2024, 6, 1, 0, 0, 0, tzinfo=timezone.utc),
        talker: str = "GP",
        sentences: Sequence[str] = SENTENCE_TYPES,
        sigma_horizontal_m: float = 2.0,
        sigma_vertical_m: float = 3.5,
        correlation_time_s: float = 60.0,
        sigma_velocity_mps: float = 0.05,
        fix_quality: FixQuality = FixQuality.GPS,
        satellites: int = 10,
        geoid_separation_m: float = 0.0,
        faults: GpsFaults | None = None,
        on_epoch: Callable[[GpsEpoch], None] | None = None,
        heading_sentences: Sequence[str] = (),
        sigma_heading_deg: float = 0.05,
        sigma_attitude_deg: float = 0.1,
        formatter: str = "compiled",
    ) -> None:
        if not (RATE_RANGE_HZ[0] <= rate_hz <= RATE_RANGE_HZ[1]):
            raise ValueError(f"rate_hz must be in {RATE_RANGE_HZ[0]:g}..{RATE_RANGE_HZ[1]:g} Hz, got {rate_hz}")
        if talker not in TALKERS:
            raise ValueError(f"talker must be one of {TALKERS}, got {talker!r}")
        unknown = [s for s in sentences if s not in SENTENCE_TYPES]
        if unknown or not sentences:
            raise ValueError(f"sentences must be a non-empty subset of {SENTENCE_TYPES}, got {tuple(sentences)}")
        if isinstance(heading_sentences, str) or any(s not in HEADING_SENTENCE_TYPES for s in heading_sentences):
            raise ValueError(f"heading_sentences must be a subset of {HEADING_SENTENCE_TYPES}, "
                             f"got {heading_sentences!r}")
        for name, value in (
            ("sigma_horizontal_m", sigma_horizontal_m),
            ("sigma_vertical_m", sigma_vertical_m),
            ("sigma_velocity_mps", sigma_velocity_mps),
            ("sigma_heading_deg", sigma_heading_deg),
            ("sigma_attitude_deg", sigma_attitude_deg),
        ):
            if not value >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        if not correlation_time_s > 0.0:
            raise ValueError(f"correlation_time_s must be > 0, got {correlation_time_s}")
        if FixQuality(fix_quality) == FixQuality.INVALID:
            raise ValueError("fix_quality must be a valid fix kind; use GpsFaults.outages for no fix")
        if not 4 <= satellites <= 40:
            raise ValueError(f"satellites must be in 4..40, got {satellites}")
        if start_utc.tzinfo is None:
            raise ValueError("start_utc must be timezone-aware (UTC)")
        if formatter not in FORMATTERS:
            raise ValueError(f"formatter must be one of {FORMATTERS}, got {formatter!r}")

        self.truth = truth
        self.sink = sink
        self.rate_hz = float(rate_hz)
        self.talker = talker
        # keep the receiver's order whatever order the caller listed them in
        self.sentence_types = tuple(s for s in SENTENCE_TYPES if s in sentences)
        self.heading_sentence_types = tuple(s for s in HEADING_SENTENCE_TYPES if s in heading_sentences)
        self.sigma_heading_deg = float(sigma_heading_deg)
        self.sigma_attitude_deg = float(sigma_attitude_deg)
        self.sigma_horizontal_m = float(sigma_horizontal_m)
        self.sigma_vertical_m = float(sigma_vertical_m)
        self.correlation_time_s = float(correlation_time_s)
        self.sigma_velocity_mps = float(sigma_velocity_mps)
        self.fix_quality = FixQuality(fix_quality)
        self.nominal_satellites = int(satellites)
        self.geoid_separation_m = float(geoid_separation_m)
        self.faults = faults or GpsFaults()
        self.on_epoch = on_epoch
        self.formatter = formatter
        self._codes = np.array([_SENTENCE_CODES[t] for t in self.sentence_types], np.int64)
        self._codes_heading = np.array([_SENTENCE_CODES[t] for t in (*self.sentence_types,
                                                                     *self.heading_sentence_types)], np.int64)
        self._talker_bytes = np.frombuffer(self.talker.encode("ascii"), np.uint8).copy()
        if formatter == "compiled":
            warm_up_formatter()  # loaded (or compiled) now, not at a real-time receiver's first epoch
        start_utc = start_utc.astimezone(timezone.utc)
        # NMEA time has 0.01 s resolution; a start between ticks would skew every stamp
        self.start_utc = start_utc - timedelta(microseconds=start_utc.microsecond % 10000)
        self.counters = GpsEmulatorCounters()
        self._last_epoch: GpsEpoch | None = None
        self._last_epoch_fields: tuple | None = None  # GpsEpoch's fields in order: the frozen dataclass only when asked

        # Separate streams so that switching faults (heading) on does not change the noise realisation.
        # (A SeedSequence's k-th child does not depend on how many are spawned.)
        noise_seq, sat_seq, fault_seq, heading_seq, heading_fault_seq = np.random.SeedSequence(seed).spawn(5)
        self._noise_rng = np.random.default_rng(noise_seq)
        self._sat_rng = np.random.default_rng(sat_seq)
        self._fault_rng = np.random.default_rng(fault_seq)
        self._heading_rng = np.random.default_rng(heading_seq)
        self._heading_fault_rng = np.random.default_rng(heading_fault_seq)

        self._dt_s = 1.0 / self.rate_hz
        self._phi = math.exp(-self._dt_s / self.correlation_time_s)
        self._drive = math.sqrt(1.0 - self._phi**2)  # keeps the variance stationary
        self._sigma_enu_m = (self.sigma_horizontal_m, self.sigma_horizontal_m, self.sigma_vertical_m)
        # the noise stream's normals, drawn NOISE_BLOCK at a time: a Generator's normals come one after
        # another from its bit stream, so a block holds the values the draws of 3 and 2 would give
        self._normals: list[float] = []
        self._normals_used = 0
        self._noise_enu_m = [s * w for s, w in zip(self._sigma_enu_m, self._noise_normals(3))]  # stationary start
        self._satellites = self.nominal_satellites
        self._next_index = 0
        self.time_s = 0.0  # latest until_s passed to step()

    # ------------------------------------------------------------------ timing
    @property
    def next_epoch_time_s(self) -> float:
        return self._next_index * self._dt_s

    def step(self, until_s: float) -> int:
        """Emit every epoch due at or before ``until_s`` (sim time); return how many."""
        emitted = 0
        # the tolerance keeps k/rate epochs from slipping a tick through float rounding
        while self._next_index * self._dt_s <= until_s + 1e-9:
            self._emit_epoch(self._next_index * self._dt_s)
            self._next_index += 1
            emitted += 1
        self.time_s = max(self.time_s, until_s)
        return emitted

    def run_realtime(self, stop_event: threading.Event, duration_s: float | None = None) -> None:
        """Emit epochs paced by the wall clock until ``stop_event`` is set or ``duration_s`` passes.

        Sim time continues from where ``step`` left it; meant to run in a thread.
        """
        wall_start = time.monotonic()
        sim_start = self.time_s
        while not stop_event.is_set():
            elapsed_s = time.monotonic() - wall_start
            if duration_s is not None and elapsed_s >= duration_s:
                self.step(sim_start + duration_s)
                return
            self.step(sim_start + elapsed_s)
            wait_s = self.next_epoch_time_s - (sim_start + elapsed_s)
            stop_event.wait(min(max(wait_s, 0.0), 0.1))

    def utc_at(self, t_s: float) -> datetime:
        """UTC stamp of sim time ``t_s``, at the 0.01 s resolution NMEA carries."""
        return self.start_utc + timedelta(seconds=round(t_s * 100.0) / 100.0)

    # ------------------------------------------------------------------ one epoch
    def _advance_models(self) -> None:
        phi, drive = self._phi, self._drive
        # x phi + (sigma drive) w per axis, the operations (and so the bits) of the numpy expression it was
        self._noise_enu_m = [phi * x + (s * drive) * w
                             for x, s, w in zip(self._noise_enu_m, self._sigma_enu_m, self._noise_normals(3))]
        # satellites rise and set on a time scale of tens of seconds
        if self._sat_rng.random() < self._dt_s / 30.0:
            low, high = max(4, self.nominal_satellites - 3), self.nominal_satellites + 3
            self._satellites = int(np.clip(self._satellites + self._sat_rng.choice((-1, 1)), low, high))

    def _noise_normals(self, n: int) -> list[float]:
        k = self._normals_used
        if k + n > len(self._normals):
            self._normals = self._normals[k:] + self._noise_rng.standard_normal(NOISE_BLOCK).tolist()
            k = 0
        self._normals_used = k + n
        return self._normals[k:k + n]

    def _emit_epoch(self, t_s: float) -> None:
        if self._next_index > 0:
            self._advance_models()
        truth = self.truth(t_s)
        truth = truth if isinstance(truth, GnssTruth) else GnssTruth(*truth)
        lat, lon, h, vel = truth.lat_rad, truth.lon_rad, truth.height_m, truth.vel_enu_mps
        noise_e, noise_n, noise_u = self._noise_enu_m
        radius_m, radius_n = earth.radii(lat)
        lat_rep = lat + noise_n / (radius_m + h)
        lon_rep = lon + noise_e / ((radius_n + h) * math.cos(lat))
        lon_rep = (lon_rep + math.pi) % (2.0 * math.pi) - math.pi
        h_rep = h + noise_u
        w_east, w_north = self._noise_normals(2)
        v_east = float(vel[0]) + self.sigma_velocity_mps * w_east
        v_north = float(vel[1]) + self.sigma_velocity_mps * w_north

        in_outage = self.faults.in_outage(t_s)
        quality = FixQuality.INVALID if in_outage else self.fix_quality
        satellites = min(self._satellites, 3) if in_outage else self._satellites
        hdop = round(0.3 + 6.0 / self._satellites, 2)  # about 0.9 with 10 satellites
        utc = self.utc_at(t_s)
        heading = self._heading(truth)

        written: list[bytes] = []
        if not (in_outage and self.faults.outage_silent):
            fix = _EpochFix(utc, lat_rep, lon_rep, h_rep, v_east, v_north, quality, satellites, hdop)
            out: list[bytes] = []  # the epoch's bytes, garbage included, go out in one write
            if self.formatter == "pynmeagps":
                raws = [self._build(sentence_type, fix) for sentence_type in self.sentence_types]
                if heading is not None:
                    raws += [self._build_heading(sentence_type, fix, *heading)
                             for sentence_type in self.heading_sentence_types]
            elif self.formatter == "compiled" and COMPILED_FORMATTER:
                raws = self._compiled_epoch(fix, heading) or self._format_epoch(fix, heading)
            else:
                raws = self._format_epoch(fix, heading)
            faults = self.faults
            if faults.garbage_probability or faults.bad_checksum_probability:
                n_position = len(self.sentence_types)
                for k, raw in enumerate(raws):
                    written.append(self._write_sentence(raw, out, None if k < n_position else self._heading_fault_rng))
            else:  # _write_sentence draws nothing without faults: the sentences go as they are
                written = out = raws
                self.counters.sentences += len(raws)
            self.sink.write(b"".join(out))

        self.counters.epochs += 1
        self.counters.outage_epochs += in_outage
        self._last_epoch = None
        # GpsEpoch's fields in order: t_s, utc, truth lat, lon, height, noise_enu_m, lat_rad, lon_rad,
        # height_m, vel_enu_mps, quality, satellites, hdop, in_outage, sentences, truth_heading_rad,
        # heading_rad, roll_rad, pitch_rad
        self._last_epoch_fields = (
            t_s, utc, lat, lon, h, (noise_e, noise_n, noise_u), lat_rep, lon_rep, h_rep, (v_east, v_north, 0.0),
            quality, satellites, hdop, in_outage, tuple(written),
            *((truth.heading_rad, *heading) if heading is not None else (None, None, None, None)))
        if self.on_epoch is not None:
            self.on_epoch(self.last_epoch)

    @property
    def last_epoch(self) -> GpsEpoch | None:
        """What the emulator decided for the latest epoch (None before the first), built when asked."""
        if self._last_epoch is None and self._last_epoch_fields is not None:
            self._last_epoch = GpsEpoch(*self._last_epoch_fields)
        return self._last_epoch

    def _heading(self, truth: GnssTruth) -> tuple[float, float | None, float | None] | None:
        """The reported (heading [0, 2π), roll, pitch) in radians, or None when no heading goes out.

        Three normals a configured epoch, whatever the truth holds, so the realisation of one
        epoch does not depend on what the others had."""
        if not self.heading_sentence_types:
            return None
        w = self._heading_rng.standard_normal(3)
        if truth.heading_rad is None:
            return None
        heading = (float(truth.heading_rad) + math.radians(self.sigma_heading_deg) * float(w[0])) % (2.0 * math.pi)
        sigma_att = math.radians(self.sigma_attitude_deg)
        roll = None if truth.roll_rad is None else float(truth.roll_rad) + sigma_att * float(w[1])
        pitch = None if truth.pitch_rad is None else float(truth.pitch_rad) + sigma_att * float(w[2])
        return heading, roll, pitch

    def _write_sentence(self, raw: bytes, out: list[bytes], rng: np.random.Generator | None = None) -> bytes:
        """Append ``raw`` (after any injected garbage or checksum fault) to ``out``; return the sentence sent.

        ``rng``: the fault stream (the position sentences' by default)."""
        faults, rng = self.faults, (self._fault_rng if rng is None else rng)
        if faults.garbage_probability and rng.random() < faults.garbage_probability:
            burst = rng.integers(0, 256, size=int(rng.integers(1, faults.garbage_max_bytes + 1)), dtype=np.uint8)
            out.append(burst.tobytes())
            self.counters.garbage_bursts += 1
            self.counters.garbage_bytes += len(burst)
        if faults.bad_checksum_probability and rng.random() < faults.bad_checksum_probability:
            good = int(raw[-4:-2], 16)
            bad = good ^ int(rng.integers(1, 256))  # never equal to the good one
            raw = raw[:-4] + f"{bad:02X}".encode("ascii") + b"\r\n"
            self.counters.bad_checksums += 1
        out.append(raw)
        self.counters.sentences += 1
        return raw

    # ------------------------------------------------------------------ sentences
    def _compiled_epoch(self, fix: "_EpochFix", heading: tuple | None) -> list[bytes] | None:
        """:meth:`_format_epoch`'s sentences from one compiled call (``_format_kernel``); None where the
        kernel cannot write a value exactly. The values are _format_epoch's expressions."""
        utc, quality = fix.utc, fix.quality
        valid = quality != FixQuality.INVALID
        codes, heading_deg, roll_deg, pitch_deg, roll_ok, pitch_ok = self._codes, 0.0, 0.0, 0.0, False, False
        if heading is not None:
            codes = self._codes_heading
            heading_rad, roll_rad, pitch_rad = heading
            heading_deg = math.degrees(heading_rad) % 360.0
            roll_ok, pitch_ok = roll_rad is not None, pitch_rad is not None
            roll_deg = math.degrees(roll_rad) if roll_ok else 0.0
            pitch_deg = math.degrees(pitch_rad) if pitch_ok else 0.0
        microsecond = utc.microsecond
        # in the order of the _I_ indices
        ints = [utc.hour, utc.minute, utc.second, microsecond // 10000, microsecond // 1000, utc.day, utc.month,
                utc.year, int(quality), fix.satellites, valid, quality == FixQuality.DGPS, roll_ok, pitch_ok]
        if valid:
            speed_mps = math.hypot(fix.v_east, fix.v_north)
            sh = self.sigma_horizontal_m
            # in the order of the _F_ indices
            floats = [math.degrees(fix.lat_rad), math.degrees(fix.lon_rad),
                      math.degrees(math.atan2(fix.v_east, fix.v_north)) % 360.0, speed_mps / KNOT_MPS, speed_mps * 3.6,
                      fix.hdop, fix.height_m - self.geoid_separation_m, self.geoid_separation_m,
                      sh / max(fix.hdop, 0.1), sh, self.sigma_vertical_m, heading_deg, roll_deg, pitch_deg,
                      self.sigma_attitude_deg, self.sigma_heading_deg]
        else:  # nothing but the time, the date, the quality and the satellites is written
            floats = [0.0] * _F_HEADING + [heading_deg, roll_deg, pitch_deg, self.sigma_attitude_deg,
                                           self.sigma_heading_deg]
        out, ends = _format_kernel(codes, self._talker_bytes, np.array(ints, np.int64), np.array(floats))
        ends = ends.tolist()
        if ends[0] < 0:
            return None
        data = out.tobytes()
        return [data[a:b] for a, b in zip([0, *ends[:-1]], ends)]

    def _format_epoch(self, fix: "_EpochFix", heading: tuple | None) -> list[bytes]:
        """All of an epoch's sentences, byte for byte what :meth:`_build` and :meth:`_build_heading`
        give through pynmeagps' field table (``serialize_sentence``), in one pass: each sentence is
        one template over the fields this receiver writes, the checksums one compiled call.

        Through ``serialize_sentence`` the five epoch sentences cost ~120 us of CPU (a kwargs dict
        and ``val2str`` per field); this ~25 us. The values are the same expressions as in
        ``_build``; what ``val2str`` adds is inlined: ``str`` of the strings and ints, ``ddd2dmm``
        of lat/lon, ``%d%m%y`` of the date, N/S and E/W from the sign.
        tests/sim_backends/test_gps_formatter.py holds both to the same bytes.
        """
        talker, utc, quality = self.talker, fix.utc, fix.quality
        valid = quality != FixQuality.INVALID
        hms = "%02d%02d%02d" % (utc.hour, utc.minute, utc.second)
        time_str = "%s.%02d" % (hms, utc.microsecond // 10000)
        if valid:
            lat_deg, lon_deg = math.degrees(fix.lat_rad), math.degrees(fix.lon_rad)
            position = "%s,%s,%s,%s" % (_ddd2dmm(lat_deg, 10), "S" if lat_deg < 0 else "N",
                                        _ddd2dmm(lon_deg, 11), "W" if lon_deg < 0 else "E")
            speed_mps = math.hypot(fix.v_east, fix.v_north)
            course = "%.2f" % (math.degrees(math.atan2(fix.v_east, fix.v_north)) % 360.0)
            knots = "%.3f" % (speed_mps / KNOT_MPS)
            mode = "D" if quality == FixQuality.DGPS else "A"
        else:
            position, course, knots, mode = ",N,,E", "", "", "N"
        bodies = []
        for sentence_type in self.sentence_types:
            if sentence_type == "RMC":
                bodies.append("%sRMC,%s,%s,%s,%s,%s,%02d%02d%02d,,,%s,V" % (
                    talker, time_str, "A" if valid else "V", position, knots, course,
                    utc.day, utc.month, utc.year % 100, mode))
            elif sentence_type == "VTG":
                kmh = "%.3f" % (speed_mps * 3.6) if valid else ""
                bodies.append("%sVTG,%s,T,,M,%s,N,%s,K,%s" % (talker, course, knots, kmh, mode))
            elif sentence_type == "GGA":
                if valid:
                    differential = quality == FixQuality.DGPS
                    rest = "%.2f,%.3f,M,%.3f,M,%s" % (fix.hdop, fix.height_m - self.geoid_separation_m,
                                                      self.geoid_separation_m,
                                                      "1.0,0000" if differential else ",")
                else:
                    rest = ",,M,,M,,"
                bodies.append("%sGGA,%s,%s,%d,%02d,%s" % (talker, time_str, position, int(quality),
                                                          fix.satellites, rest))
            elif sentence_type == "GST":
                if valid:
                    sh = self.sigma_horizontal_m
                    rest = "%.2f,%.2f,%.2f,0.0,%.2f,%.2f,%.2f" % (sh / max(fix.hdop, 0.1), sh, sh, sh, sh,
                                                                  self.sigma_vertical_m)
                else:
                    rest = ",,,,,,"
                bodies.append("%sGST,%s,%s" % (talker, time_str, rest))
            else:  # ZDA
                bodies.append("%sZDA,%s,%02d,%02d,%04d,00,00" % (talker, time_str, utc.day, utc.month, utc.year))
        if heading is not None:
            heading_rad, roll_rad, pitch_rad = heading
            heading_deg = math.degrees(heading_rad) % 360.0
            heading_str = ("%.3f" % heading_deg if round(heading_deg, 3) < 360.0 else "0.000") if valid else ""
            for sentence_type in self.heading_sentence_types:
                if sentence_type == "HDT":
                    bodies.append("%sHDT,%s,T" % (talker, heading_str))
                elif sentence_type == "THS":
                    bodies.append("%sTHS,%s,%s" % (talker, heading_str, "A" if valid else "V"))
                else:  # PASHR
                    roll_ok, pitch_ok = valid and roll_rad is not None, valid and pitch_rad is not None
                    sa = "%.3f" % self.sigma_attitude_deg
                    bodies.append("PASHR,%s.%03d,%s,T,%s,%s,,%s,%s,%s,%d,0" % (
                        hms, utc.microsecond // 1000,
                        ("%.2f" % heading_deg if round(heading_deg, 2) < 360.0 else "0.00") if valid else "",
                        "%+.2f" % math.degrees(roll_rad) if roll_ok else "",
                        "%+.2f" % math.degrees(pitch_rad) if pitch_ok else "",
                        sa if roll_ok else "", sa if pitch_ok else "",
                        "%.3f" % self.sigma_heading_deg if valid else "", int(quality)))
        joined = "\n".join(bodies).encode("utf-8")
        return [b"$%s*%02X\r\n" % (body, checksum)
                for body, checksum in zip(joined.split(b"\n"), checksums(joined))]

    def _build(self, sentence_type: str, fix: "_EpochFix") -> bytes:
        valid = fix.quality != FixQuality.INVALID
        time_str = f"{fix.utc:%H%M%S}.{fix.utc.microsecond // 10000:02d}"
        lat_deg = math.degrees(fix.lat_rad) if valid else ""
        lon_deg = math.degrees(fix.lon_rad) if valid else ""
        speed_mps = math.hypot(fix.v_east, fix.v_north)
        course_deg = math.degrees(math.atan2(fix.v_east, fix.v_north)) % 360.0
        mode = "" if not valid else ("D" if fix.quality == FixQuality.DGPS else "A")
        kwargs: dict[str, object]
        if sentence_type == "GGA":
            differential = fix.quality == FixQuality.DGPS
            kwargs = dict(
                time=time_str,
                lat=lat_deg,
                lon=lon_deg,
                quality=int(fix.quality),
                numSV=f"{fix.satellites:02d}",
                HDOP=f"{fix.hdop:.2f}" if valid else "",
                alt=f"{fix.height_m - self.geoid_separation_m:.3f}" if valid else "",
                altUnit="M",
                sep=f"{self.geoid_separation_m:.3f}" if valid else "",
                sepUnit="M",
                diffAge="1.0" if differential and valid else "",
                diffStation="0000" if differential and valid else "",
            )
        elif sentence_type == "RMC":
            kwargs = dict(
                time=time_str,
                status="A" if valid else "V",
                lat=lat_deg,
                lon=lon_deg,
                spd=f"{speed_mps / KNOT_MPS:.3f}" if valid else "",
                cog=f"{course_deg:.2f}" if valid else "",
                date=fix.utc.date(),
                mv="",
                mvEW="",
                posMode=mode or "N",
                navStatus="V",  # NMEA 4.10 field; receivers without integrity report V
            )
        elif sentence_type == "VTG":
            kwargs = dict(
                cogt=f"{course_deg:.2f}" if valid else "",
                cogtUnit="T",
                cogm="",
                cogmUnit="M",
                sogn=f"{speed_mps / KNOT_MPS:.3f}" if valid else "",
                sognUnit="N",
                sogk=f"{speed_mps * 3.6:.3f}" if valid else "",
                sogkUnit="K",
                posMode=mode or "N",
            )
        elif sentence_type == "GST":
            # the receiver's own error estimate: the configured sigmas
            sh, sv = self.sigma_horizontal_m, self.sigma_vertical_m
            kwargs = dict(
                time=time_str,
                rangeRms=f"{sh / max(fix.hdop, 0.1):.2f}" if valid else "",
                stdMajor=f"{sh:.2f}" if valid else "",
                stdMinor=f"{sh:.2f}" if valid else "",
                orient="0.0" if valid else "",
                stdLat=f"{sh:.2f}" if valid else "",
                stdLong=f"{sh:.2f}" if valid else "",
                stdAlt=f"{sv:.2f}" if valid else "",
            )
        else:  # ZDA: the receiver clock runs through outages
            kwargs = dict(
                time=time_str,
                day=f"{fix.utc.day:02d}",
                month=f"{fix.utc.month:02d}",
                year=f"{fix.utc.year:04d}",
                ltzh="00",
                ltzn="00",
            )
        return serialize_sentence(self.talker, sentence_type, **kwargs)

    def _build_heading(self, sentence_type: str, fix: "_EpochFix", heading_rad: float,
                       roll_rad: float | None, pitch_rad: float | None) -> bytes:
        """One heading sentence; invalid in an outage (no fix: no carrier-phase baseline either)."""
        valid = fix.quality != FixQuality.INVALID
        # 0.001 deg: below the noise; "%.3f" of 359.9996 would write 360.000, which is north
        heading_deg = math.degrees(heading_rad) % 360.0
        heading_str = f"{heading_deg:.3f}" if round(heading_deg, 3) < 360.0 else "0.000"
        if sentence_type == "HDT":
            return serialize_sentence(self.talker, "HDT", headingT=heading_str if valid else "", headingTu="T")
        if sentence_type == "THS":
            return serialize_sentence(self.talker, "THS", headt=heading_str if valid else "", mi="A" if valid else "V")
        # PASHR, the published layout: hhmmss.sss,hhh.hh,T,rrr.rr,ppp.pp,xxx.xx,a.aaa,b.bbb,c.ccc,d,e
        pashr_heading = f"{heading_deg:.2f}" if round(heading_deg, 2) < 360.0 else "0.00"
        roll_ok, pitch_ok = valid and roll_rad is not None, valid and pitch_rad is not None
        sh, sa = self.sigma_heading_deg, self.sigma_attitude_deg
        return serialize_sentence(
            "P", "ASHR",
            utctime=f"{fix.utc:%H%M%S}.{fix.utc.microsecond // 1000:03d}",
            trueHdg=pashr_heading if valid else "",
            trueHdgInd="T",
            roll=f"{math.degrees(roll_rad):+.2f}" if roll_ok else "",  # the sign always written
            pitch=f"{math.degrees(pitch_rad):+.2f}" if pitch_ok else "",
            reserved="",  # heave (NovAtel) / not supported (Trimble): a receiver without an IMU has none
            rollAcc=f"{sa:.3f}" if roll_ok else "",
            pitchAcc=f"{sa:.3f}" if pitch_ok else "",
            hdgAcc=f"{sh:.3f}" if valid else "",
            gnssQual=int(fix.quality),  # GGA's codes: 0 in an outage
            imuAlign=0,  # GPS only
        )


def _ddd2dmm(degrees: float, width: int) -> str:
    """pynmeagps' ``ddd2dmm`` (nmeahelpers, 5 decimals of a minute) of lat (width 10) or lon (11)."""
    try:
        degrees, minutes = divmod(abs(degrees) * 60, 60)
        return f"{int(degrees * 100) + minutes:.5f}".zfill(width)
    except (TypeError, ValueError):
        return ""


class _EpochFix(NamedTuple):
    utc: datetime
    lat_rad: float
    lon_rad: float
    height_m: float
    v_east: float
    v_north: float
    quality: FixQuality
    satellites: int
    hdop: float


# ----------------------------------------------------------------------------- the compiled formatter
# An epoch's sentences written in one compiled call, byte for byte _format_epoch's: the values are
# the same Python expressions (computed before the call), the kernel only writes them. "%.kf" % x
# is the exact x * 10**k rounded half to even (scanner.scaled_round, as CPython's dtoa rounds), so
# the digits are Python's; a value it cannot write exactly (NaN, inf, |x| * 10**k >= 2**52) makes the
# call give up and the epoch goes through _format_epoch.
_SENTENCE_CODES = {name: k for k, name in enumerate((*SENTENCE_TYPES, *HEADING_SENTENCE_TYPES))}
_C_RMC, _C_VTG, _C_GGA, _C_GST, _C_ZDA, _C_HDT, _C_THS, _C_PASHR = (_SENTENCE_CODES[n] for n in (
    "RMC", "VTG", "GGA", "GST", "ZDA", "HDT", "THS", "PASHR"))
# the kernel's integer and float inputs, by index
(_I_HH, _I_MM, _I_SS, _I_CS, _I_MS, _I_DAY, _I_MONTH, _I_YEAR, _I_QUALITY, _I_SATS, _I_VALID, _I_DGPS,
 _I_ROLL_OK, _I_PITCH_OK, _I_N) = range(15)
(_F_LAT, _F_LON, _F_COURSE, _F_KNOTS, _F_KMH, _F_HDOP, _F_ALT, _F_SEP, _F_RANGE_RMS, _F_SH, _F_SV, _F_HEADING,
 _F_ROLL, _F_PITCH, _F_SA, _F_SHDG, _F_N) = range(17)

try:
    import numba

    from drivers.gps_nmea.scanner import scaled_round as _scaled_round

    @numba.njit(cache=True, nogil=True)
    def _put(out, pos, text):  # pragma: no cover - compiled
        for c in text:
            out[pos] = c
            pos += 1
        return pos

    @numba.njit(cache=True, nogil=True)
    def _put_int(out, pos, value, width):  # pragma: no cover - compiled
        """'%0{width}d' % value of a value >= 0."""
        n = 1
        v = value
        while v >= 10:
            v //= 10
            n += 1
        while n < width:
            out[pos] = 48
            pos += 1
            width -= 1
        end = pos + n
        for i in range(end - 1, pos - 1, -1):
            out[i] = 48 + value % 10
            value //= 10
        return end

    @numba.njit(cache=True, nogil=True)
    def _put_fixed(out, pos, x, decimals, plus, width):  # pragma: no cover - compiled
        """'%.{decimals}f' % x ('%+.{decimals}f' with plus), zero-filled to width as str.zfill; -1 if not exact."""
        scale = 10.0 ** decimals
        a = abs(x)
        if not a * scale < 4.0e15:
            return -1  # NaN, inf, too large: Python's formatting decides
        n = int(_scaled_round(a, scale))
        negative = x < 0.0 or (x == 0.0 and math.copysign(1.0, x) < 0.0)
        if negative:
            out[pos] = 45
            pos += 1
        elif plus:
            out[pos] = 43
            pos += 1
        unit = 1
        for _ in range(decimals):
            unit *= 10
        digits = 1
        v = n // unit
        while v >= 10:
            v //= 10
            digits += 1
        length = digits + (decimals + 1 if decimals else 0) + (1 if negative or plus else 0)
        pos = _put_int(out, pos, n // unit, digits + max(width - length, 0))
        if decimals:
            out[pos] = 46
            pos += 1
            pos = _put_int(out, pos, n % unit, decimals)
        return pos

    @numba.njit(cache=True, nogil=True)
    def _put_dmm(out, pos, degrees, width):  # pragma: no cover - compiled
        """_ddd2dmm(degrees, width): Python's float divmod(abs(degrees) * 60, 60), then '%.5f', zfill."""
        a = abs(degrees) * 60.0
        mod = np.fmod(a, 60.0)  # exact, as C fmod (what Python's float divmod takes) always is
        div = (a - mod) / 60.0
        if div != 0.0:
            whole = math.floor(div)
            if div - whole > 0.5:
                whole += 1.0
        else:
            whole = 0.0
        if not abs(whole) < 1e15:
            return -1
        return _put_fixed(out, pos, float(int(whole * 100.0)) + mod, 5, False, width)

    @numba.njit(cache=True, nogil=True)
    def _format_kernel(codes, talker, iv, fv):  # pragma: no cover - compiled
        """The epoch's sentences into one buffer: (bytes, the end of each sentence); ends[0] == -1 if not exact."""
        out = np.empty(160 * len(codes) + 16, np.uint8)
        ends = np.empty(len(codes), np.int64)
        ends[0] = -1
        valid = iv[_I_VALID] != 0
        pos = 0
        for k in range(len(codes)):
            code = codes[k]
            start = pos
            out[pos] = 36  # $
            pos += 1
            if code == _C_PASHR:
                pos = _put(out, pos, b"PASHR,")
            else:
                out[pos] = talker[0]
                out[pos + 1] = talker[1]
                pos += 2
            timed = code == _C_RMC or code == _C_GGA or code == _C_GST or code == _C_ZDA
            if code == _C_RMC:
                pos = _put(out, pos, b"RMC,")
            elif code == _C_VTG:
                pos = _put(out, pos, b"VTG,")
            elif code == _C_GGA:
                pos = _put(out, pos, b"GGA,")
            elif code == _C_GST:
                pos = _put(out, pos, b"GST,")
            elif code == _C_ZDA:
                pos = _put(out, pos, b"ZDA,")
            elif code == _C_HDT:
                pos = _put(out, pos, b"HDT,")
            elif code == _C_THS:
                pos = _put(out, pos, b"THS,")
            if timed or code == _C_PASHR:  # hhmmss.cc, PASHR's hhmmss.mmm
                pos = _put_int(out, pos, iv[_I_HH], 2)
                pos = _put_int(out, pos, iv[_I_MM], 2)
                pos = _put_int(out, pos, iv[_I_SS], 2)
                out[pos] = 46
                pos += 1
                if code == _C_PASHR:
                    pos = _put_int(out, pos, iv[_I_MS], 3)
                else:
                    pos = _put_int(out, pos, iv[_I_CS], 2)
                out[pos] = 44
                pos += 1
            if code == _C_RMC or code == _C_GGA:
                if code == _C_RMC:
                    pos = _put(out, pos, b"A," if valid else b"V,")
                if valid:
                    pos = _put_dmm(out, pos, fv[_F_LAT], 10)
                    if pos < 0:
                        return out, ends
                    pos = _put(out, pos, b",S," if fv[_F_LAT] < 0.0 else b",N,")
                    pos = _put_dmm(out, pos, fv[_F_LON], 11)
                    if pos < 0:
                        return out, ends
                    pos = _put(out, pos, b",W," if fv[_F_LON] < 0.0 else b",E,")
                else:
                    pos = _put(out, pos, b",N,,E,")
            if code == _C_RMC or code == _C_VTG:
                mode = (b"D" if iv[_I_DGPS] != 0 else b"A") if valid else b"N"
                if code == _C_RMC:  # knots, course, date, mode
                    if valid:
                        pos = _put_fixed(out, pos, fv[_F_KNOTS], 3, False, 0)
                        if pos < 0:
                            return out, ends
                    out[pos] = 44
                    pos += 1
                    if valid:
                        pos = _put_fixed(out, pos, fv[_F_COURSE], 2, False, 0)
                        if pos < 0:
                            return out, ends
                    out[pos] = 44
                    pos += 1
                    pos = _put_int(out, pos, iv[_I_DAY], 2)
                    pos = _put_int(out, pos, iv[_I_MONTH], 2)
                    pos = _put_int(out, pos, iv[_I_YEAR] % 100, 2)
                    pos = _put(out, pos, b",,,")
                    pos = _put(out, pos, mode)
                    pos = _put(out, pos, b",V")
                else:  # VTG: course,T,,M,knots,N,kmh,K,mode
                    if valid:
                        pos = _put_fixed(out, pos, fv[_F_COURSE], 2, False, 0)
                        if pos < 0:
                            return out, ends
                    pos = _put(out, pos, b",T,,M,")
                    if valid:
                        pos = _put_fixed(out, pos, fv[_F_KNOTS], 3, False, 0)
                        if pos < 0:
                            return out, ends
                    pos = _put(out, pos, b",N,")
                    if valid:
                        pos = _put_fixed(out, pos, fv[_F_KMH], 3, False, 0)
                        if pos < 0:
                            return out, ends
                    pos = _put(out, pos, b",K,")
                    pos = _put(out, pos, mode)
            elif code == _C_GGA:  # quality,sats,hdop,alt,M,sep,M,diffAge,diffStation
                pos = _put_int(out, pos, iv[_I_QUALITY], 1)
                out[pos] = 44
                pos += 1
                pos = _put_int(out, pos, iv[_I_SATS], 2)
                out[pos] = 44
                pos += 1
                if valid:
                    pos = _put_fixed(out, pos, fv[_F_HDOP], 2, False, 0)
                    if pos < 0:
                        return out, ends
                    out[pos] = 44
                    pos += 1
                    pos = _put_fixed(out, pos, fv[_F_ALT], 3, False, 0)
                    if pos < 0:
                        return out, ends
                    pos = _put(out, pos, b",M,")
                    pos = _put_fixed(out, pos, fv[_F_SEP], 3, False, 0)
                    if pos < 0:
                        return out, ends
                    pos = _put(out, pos, b",M,")
                    pos = _put(out, pos, b"1.0,0000" if iv[_I_DGPS] != 0 else b",")
                else:
                    pos = _put(out, pos, b",,M,,M,,")
            elif code == _C_GST:
                if valid:
                    for j in range(7):
                        if j == 3:
                            pos = _put(out, pos, b"0.0")
                        else:
                            x = fv[_F_RANGE_RMS] if j == 0 else (fv[_F_SV] if j == 6 else fv[_F_SH])
                            pos = _put_fixed(out, pos, x, 2, False, 0)
                            if pos < 0:
                                return out, ends
                        if j < 6:
                            out[pos] = 44
                            pos += 1
                else:
                    pos = _put(out, pos, b",,,,,,")
            elif code == _C_ZDA:
                pos = _put_int(out, pos, iv[_I_DAY], 2)
                out[pos] = 44
                pos += 1
                pos = _put_int(out, pos, iv[_I_MONTH], 2)
                out[pos] = 44
                pos += 1
                pos = _put_int(out, pos, iv[_I_YEAR], 4)
                pos = _put(out, pos, b",00,00")
            elif code == _C_HDT or code == _C_THS:
                if valid:
                    if _scaled_round(fv[_F_HEADING], 1e3) < 360000.0:  # round(heading_deg, 3) < 360
                        pos = _put_fixed(out, pos, fv[_F_HEADING], 3, False, 0)
                    else:
                        pos = _put(out, pos, b"0.000")
                if code == _C_HDT:
                    pos = _put(out, pos, b",T")
                else:
                    pos = _put(out, pos, b",A" if valid else b",V")
            elif code == _C_PASHR:  # heading,T,roll,pitch,,rollAcc,pitchAcc,hdgAcc,quality,0
                if valid:
                    if _scaled_round(fv[_F_HEADING], 1e2) < 36000.0:
                        pos = _put_fixed(out, pos, fv[_F_HEADING], 2, False, 0)
                    else:
                        pos = _put(out, pos, b"0.00")
                pos = _put(out, pos, b",T,")
                roll_ok, pitch_ok = valid and iv[_I_ROLL_OK] != 0, valid and iv[_I_PITCH_OK] != 0
                if roll_ok:
                    pos = _put_fixed(out, pos, fv[_F_ROLL], 2, True, 0)
                    if pos < 0:
                        return out, ends
                out[pos] = 44
                pos += 1
                if pitch_ok:
                    pos = _put_fixed(out, pos, fv[_F_PITCH], 2, True, 0)
                    if pos < 0:
                        return out, ends
                pos = _put(out, pos, b",,")
                if roll_ok:
                    pos = _put_fixed(out, pos, fv[_F_SA], 3, False, 0)
                    if pos < 0:
                        return out, ends
                out[pos] = 44
                pos += 1
                if pitch_ok:
                    pos = _put_fixed(out, pos, fv[_F_SA], 3, False, 0)
                    if pos < 0:
                        return out, ends
                out[pos] = 44
                pos += 1
                if valid:
                    pos = _put_fixed(out, pos, fv[_F_SHDG], 3, False, 0)
                    if pos < 0:
                        return out, ends
                out[pos] = 44
                pos += 1
                pos = _put_int(out, pos, iv[_I_QUALITY], 1)
                pos = _put(out, pos, b",0")
            if pos < 0 or pos > len(out) - 16 * (len(codes) - k):
                return out, ends  # pragma: no cover - a value too wide for the buffer
            checksum = 0
            for i in range(start + 1, pos):
                checksum ^= out[i]
            out[pos] = 42  # *
            hi, lo = checksum >> 4, checksum & 15
            out[pos + 1] = 48 + hi if hi < 10 else 55 + hi
            out[pos + 2] = 48 + lo if lo < 10 else 55 + lo
            out[pos + 3] = 13
            out[pos + 4] = 10
            pos += 5
            ends[k] = pos
        return out[:pos], ends

    COMPILED_FORMATTER = True
except ImportError:  # pragma: no cover - numba is a project dependency
    COMPILED_FORMATTER = False


def warm_up_formatter() -> None:
    """Load (or compile, on a cold cache) the compiled formatter's kernel once."""
    global _formatter_warm
    if COMPILED_FORMATTER and not _formatter_warm:
        _format_kernel(np.array([_C_GGA], np.int64), np.frombuffer(b"GP", np.uint8).copy(),
                       np.zeros(_I_N, np.int64), np.zeros(_F_N))
        _formatter_warm = True


_formatter_warm = False
