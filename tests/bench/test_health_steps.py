"""The device health monitor's compiled step check (``bench.run.health._max_step``) is numpy's
``diff().max()``, NaN included, and the outages found through it are the jumps in the data."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.run.health import DeviceHealth, _max_step, _max_step_numpy
from drivers.interfaces import IMU_SAMPLE_DTYPE, ImuBlock


def _cases():
    rng = np.random.default_rng(5)
    samples = np.zeros(300, IMU_SAMPLE_DTYPE)
    samples["device_time_s"] = np.cumsum(rng.random(300) * 0.01)
    with_nan = np.arange(10.0)
    with_nan[4] = np.nan
    return [np.empty(0), np.array([3.0]), np.arange(0.0, 1.0, 0.005), np.cumsum(rng.random(1000)),
            np.array([5.0, 4.0, 3.0]),  # descending: the largest step is negative
            samples["device_time_s"],  # a strided field view, as the IMU block gives it
            with_nan]


@pytest.mark.parametrize("times", _cases())
def test_max_step_is_numpys(times):
    got, ref = float(_max_step(times)), _max_step_numpy(times)
    assert (math.isnan(got) and math.isnan(ref)) or got == ref


def test_outages_are_the_jumps_longer_than_the_spacing():
    events = []
    health = DeviceHealth(200.0, start_s=0.0, on_event=lambda t, message, **kw: events.append(kw["data"]))
    health._bench = type("B", (), {"imu": type("I", (), {"counters": type("C", (), {"reconnects": 0})})})()
    # 200 Hz samples with two holes: 1.000 -> 1.200 s and 2.000 -> 2.100 s (both longer than 50 ms)
    times = np.concatenate([np.arange(1, 201) / 200.0, np.arange(240, 401) / 200.0, np.arange(420, 601) / 200.0])
    samples = np.zeros(len(times), IMU_SAMPLE_DTYPE)
    samples["device_time_s"] = times
    health._imu(ImuBlock(samples))
    assert [(e["start_s"], e["end_s"]) for e in events] == [(1.0, 1.2), (2.0, 2.1)]
    events.clear()
    samples["device_time_s"] = 3.005 + np.arange(len(times)) / 200.0
    health._imu(ImuBlock(samples))
    assert events == []
