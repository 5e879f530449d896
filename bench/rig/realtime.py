"""Real-time settings of the bench process for ``--hardware`` runs.

The 1000 Hz IMU leaves a millisecond per frame. On a general-purpose Linux host
the latency budget (p99 <= 5 ms, issue 4) is lost to three things, measured on
this bench: the scheduler (other processes run first for tens of ms when the
host is busy), the GIL handoff (the log flusher thread can hold it for the
interpreter's 5 ms switch interval) and collection pauses. So, for the run:

* SCHED_FIFO at a moderate priority (the usual practice for a control loop on
  a non-RT kernel; the kernel's RT throttling still leaves the host 5 % even
  if the loop were to spin) -- needs CAP_SYS_NICE, otherwise reported and skipped;
* a 0.5 ms GIL switch interval;
* objects from the setup frozen out of the collector (``gc.freeze``);
* optionally all pages locked in memory (``mlockall``), so a page fault never
  waits for the disk -- needs CAP_IPC_LOCK or a large RLIMIT_MEMLOCK.

Everything is undone by ``leave()``: tests and the process after a leg run
with the settings they had before.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from dataclasses import dataclass, field

SWITCH_INTERVAL_S = 0.0005
MAX_PRIORITY = 99
_MCL_CURRENT, _MCL_FUTURE = 1, 2


@dataclass
class RealtimeSession:
    """What ``enter`` changed, to report and to undo."""

    priority: int
    lock_memory: bool
    applied: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)
    _policy: tuple[int, int] | None = None
    _switch_interval_s: float | None = None
    _locked: bool = False
    _frozen: bool = False

    def describe(self) -> str:
        text = "real-time: " + (", ".join(self.applied) or "nothing applied")
        if self.refused:
            text += "; not granted: " + "; ".join(self.refused) + " (latency may exceed 5 ms on a busy host)"
        return text

    def leave(self) -> None:
        if self._policy is not None:
            policy, priority = self._policy
            try:
                os.sched_setscheduler(0, policy, os.sched_param(priority))
            except OSError:
                pass  # lowering our own priority is always allowed; nothing else to do
            self._policy = None
        if self._switch_interval_s is not None:
            sys.setswitchinterval(self._switch_interval_s)
            self._switch_interval_s = None
        if self._locked:
            _libc().munlockall()
            self._locked = False
        if self._frozen:
            gc.unfreeze()
            self._frozen = False


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def enter(priority: int = 20, lock_memory: bool = True) -> RealtimeSession:
    """Apply the real-time settings; ``priority`` 0 keeps normal scheduling."""
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"realtime_priority: must be 0-{MAX_PRIORITY}, got {priority}")
    session = RealtimeSession(priority, lock_memory)
    if priority > 0:
        if not hasattr(os, "sched_setscheduler"):
            session.refused.append("SCHED_FIFO (not available on this platform)")
        else:
            previous = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                session._policy = previous
                session.applied.append(f"SCHED_FIFO priority {priority}")
            except OSError as exc:
                session.refused.append(f"SCHED_FIFO ({exc.strerror})")
    session._switch_interval_s = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    session.applied.append(f"GIL switch interval {SWITCH_INTERVAL_S * 1e3:g} ms")
    gc.collect()
    gc.freeze()
    session._frozen = True
    session.applied.append("setup objects frozen out of the collector")
    if lock_memory:
        libc = _libc()
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            session._locked = True
            session.applied.append("memory locked")
        else:
            session.refused.append(f"mlockall ({os.strerror(ctypes.get_errno())})")
    return session
