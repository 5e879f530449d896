"""bench.rig.realtime: the --hardware process settings are applied, reported, and undone."""
from __future__ import annotations

import gc
import os
import sys

import pytest

from bench.rig import realtime


def test_enter_then_leave_restores_scheduling_switch_interval_and_collector():
    policy = os.sched_getscheduler(0)
    interval = sys.getswitchinterval()
    session = realtime.enter(priority=10, lock_memory=False)
    try:
        assert sys.getswitchinterval() == pytest.approx(realtime.SWITCH_INTERVAL_S)
        assert gc.get_freeze_count() > 0
        if session.refused:  # no CAP_SYS_NICE here: said so, and scheduling untouched
            assert "SCHED_FIFO" in session.describe() and os.sched_getscheduler(0) == policy
        else:
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
            assert os.sched_getparam(0).sched_priority == 10
    finally:
        session.leave()
    assert os.sched_getscheduler(0) == policy
    assert sys.getswitchinterval() == pytest.approx(interval)
    assert gc.get_freeze_count() == 0


def test_a_refused_setting_is_reported_not_fatal(monkeypatch):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    session = realtime.enter(priority=20, lock_memory=False)
    try:
        text = session.describe()
        assert "not granted: SCHED_FIFO (Operation not permitted)" in text
        assert "GIL switch interval" in text  # the rest still applied
    finally:
        session.leave()


def test_priority_zero_keeps_normal_scheduling_and_bad_priority_names_the_field():
    session = realtime.enter(priority=0, lock_memory=False)
    try:
        assert "SCHED_FIFO" not in session.describe()
    finally:
        session.leave()
    with pytest.raises(ValueError, match="realtime_priority: must be 0-99"):
        realtime.enter(priority=100)
