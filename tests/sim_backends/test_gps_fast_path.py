"""The virtual bench on the GPS fast path (template formatter, compiled scanner) against the reference.

The reference is the same bench with the emulator building every sentence through pynmeagps' field
table (``formatter="pynmeagps"``) and the driver parsing every line with ``NMEAReader.parse``
(``parser="table"`` with the codec's parse replaced). The
wire carries the same bytes (tests/sim_backends/test_gps_formatter.py), so nothing may differ that
the bench, the nav loop or the log sees: the navigation (np.array_equal), the GPS counters, the
leg's record, the log's channels and their rows, and the logged fixes themselves.
"""
from __future__ import annotations

import collections
import math

import numpy as np
import pytest
from pynmeagps import GET, VALCKSUM, NMEAReader

from bench.log import RunLogWriter
from bench.log.reader import RunLogReader
from bench.rig.virtual import VirtualBench
from bench.run.runner import log_bench
from bench.run.scheme_executor import run_scheme
from drivers.gps_nmea import driver as gps_driver
from nav.imu_spec import load_imu_spec
from nav.loop import NavLoopConfig
from sim_backends.gps_emulator import GpsFaults
from sim_backends.motion import RotationScheme
from sim_backends.world import WorldConfig

LAT, LON = math.radians(45.7), math.radians(126.6)


def _leg(reference: bool, log_path, monkeypatch) -> dict:
    if reference:
        monkeypatch.setattr(gps_driver, "parse_sentence",
                            lambda line: NMEAReader.parse(line, msgmode=GET, validate=VALCKSUM))
    faults = GpsFaults(outages=((45.0, 5.0),), bad_checksum_probability=0.05, garbage_probability=0.05)
    world_cfg = WorldConfig(load_imu_spec("harbin-fog"), lat_rad=LAT, lon_rad=LON, seed=8, gps_faults=faults,
                            gps_heading_sentences=("THS", "PASHR"))
    nav_cfg = NavLoopConfig(LAT, LON, imu_rate_hz=200.0, align_s=40.0, coarse_align_s=10.0)
    bench = VirtualBench(world_cfg, nav_cfg)
    if reference:
        bench.world.gps.formatter = "pynmeagps"
        bench.gps.parser = "table"  # every line to NMEAReader.parse, not the compiled scanner first
    writer = RunLogWriter(log_path, metadata={"test": "gps fast path"})
    log_bench(bench, writer)
    try:
        executor = run_scheme(bench, RotationScheme("eight-sequence", math.radians(20), math.radians(5.6), dwell_s=10.0),
                              60.0)
        writer.close()
        solutions = np.array([(s.time_s, s.lat_rad, s.lon_rad, s.height_m, *s.vel_enu_mps, s.roll_rad, s.pitch_rad,
                               s.heading_rad, s.position_error_north_m, s.position_error_east_m, int(s.status))
                              for s in bench.solutions], dtype=float)
        return dict(solutions=solutions, counters=bench.counters(), emulator=vars(bench.world.gps.counters),
                    events=[(e.kind, e.time_s) for e in executor.events], log=log_path)
    finally:
        bench.close()
        monkeypatch.undo()


@pytest.fixture(scope="module")
def legs(tmp_path_factory):
    d = tmp_path_factory.mktemp("gps-fast-path")
    with pytest.MonkeyPatch.context() as monkeypatch:
        return {name: _leg(name == "reference", d / f"{name}.mcap", monkeypatch) for name in ("fast", "reference")}


def test_navigation_and_counters_identical(legs):
    fast, reference = legs["fast"], legs["reference"]
    assert len(reference["solutions"]) > 50
    assert np.array_equal(fast["solutions"], reference["solutions"], equal_nan=True)
    assert fast["counters"].gps == reference["counters"].gps and fast["emulator"] == reference["emulator"]
    assert fast["events"] == reference["events"]
    gps = reference["counters"].gps
    assert gps["bad_checksums"] > 0 and gps["unparsed"] > 0 and gps["invalid_fixes"] > 0  # faults on the wire


def _log(path) -> tuple[collections.Counter, list[str]]:
    reader = RunLogReader(path)
    rows = collections.Counter(m.topic for m in reader.messages())
    return rows, [repr(fix) for fix in RunLogReader(path).gps_fixes()]  # repr: NaN fields compare equal


def test_log_channels_rows_and_fixes_identical(legs):
    fast_rows, fast_fixes = _log(legs["fast"]["log"])
    reference_rows, reference_fixes = _log(legs["reference"]["log"])
    gps_topics = [t for t in reference_rows if "gps" in t.lower()]
    assert gps_topics and len(reference_fixes) >= 55
    assert {t: fast_rows[t] for t in gps_topics} == {t: reference_rows[t] for t in gps_topics}
    assert set(fast_rows) == set(reference_rows)
    assert fast_fixes == reference_fixes
    assert any("heading_rad=" in f and "heading_rad=None" not in f for f in fast_fixes)  # the heading went through
