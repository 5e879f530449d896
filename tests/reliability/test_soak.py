"""A short real-time soak (issue 8): benchmarks/soak.py for ~25 s with relaxed bounds.

The full soak is ``make soak`` (30 min, the issue's goals). Here the run is
short and the machine is shared, so:

* kept strict: zero frames lost (IMU sequence gaps / CRC errors, bad NMEA, CAN
  status gaps) and the IMU actually flowing at its rate -- losing a frame is a
  bug whatever the load;
* RSS growth < 20 MB: kept (25 s cannot show a slow leak, but it catches a fast one);
* relaxed: nav latency p99 <= 100 ms (not 5 ms) and CPU < 90 % (not 50 %): both
  are wall-clock figures that another job on a 2-core CI runner inflates --
  a preempted bench thread shows up as tens of ms of "latency" and a loaded
  core stretches CPU per sample -- so strict values would make this test flaky
  without saying anything about the code. The 30-min soak checks them strictly.

Skipped where ptys are unavailable (the emulators need them).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SOAK = REPO / "benchmarks" / "soak.py"
SECONDS = float(os.environ.get("RSINS_SOAK_TEST_S", "25"))


def _ptys_available() -> bool:
    try:
        master, slave = os.openpty()
    except OSError:
        return False
    os.close(master)
    os.close(slave)
    return True


pytestmark = pytest.mark.skipif(not _ptys_available(), reason="no ptys on this machine")


@pytest.mark.long_realtime
def test_short_real_time_soak_loses_nothing():
    cmd = [sys.executable, str(SOAK), "--seconds", f"{SECONDS:g}", "--warmup-s", "8", "--json",
           "--max-latency-p99-ms", "100", "--max-cpu-percent", "90", "--max-rss-growth-mb", "20"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=SECONDS + 180)
    assert done.stdout.strip(), f"soak printed nothing; stderr:\n{done.stderr[-3000:]}"
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["frames_lost"] == 0, result["lost"]
    assert result["verdict"]["imu_flowing"], result["rates_hz"]
    assert result["rates_hz"]["table_status_measured"] >= 95.0, result["rates_hz"]
    assert result["rates_hz"]["gps_fixes_measured"] >= 0.5 * result["rates_hz"]["gps"], result["rates_hz"]
    assert result["imu_discarded_bytes"] == 0
    assert result["rss_mb"]["growth"] < 20.0, result["rss_mb"]
    assert result["cpu_percent"] < 90.0
    assert result["latency_ms"]["p99"] <= 100.0, result["latency_ms"]
    assert result["pass"] and done.returncode == 0, result["verdict"]
