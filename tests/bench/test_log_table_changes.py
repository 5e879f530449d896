"""The writer's checks of a table-status batch (bench.log.kernels.table_status_changes): the first bad log
time, and the rows whose (mode, in_position, faults) differs from the row before, row 0 against the last state
logged. Checked against a plain loop over the rows (the definition), and through the writer: /table/state gets
one record per change, at the times the test put the changes at."""
from __future__ import annotations

import math

import numpy as np
import pytest
from mcap.reader import make_reader

from bench.log import proto
from bench.log.kernels import table_status_changes
from bench.log.schema import TOPIC_TABLE_STATE, LogTimeError
from bench.log.writer import RunLogWriter
from drivers.interfaces import TableStatusColumns


def _reference(time_s, mode, in_position, faults, last):
    for k, t in enumerate(time_s.tolist()):
        if not (t >= 0.0 and t < math.inf):
            return k, []
    rows = list(zip(mode.tolist(), in_position.tolist(), faults.tolist()))
    before = [last] + rows[:-1]
    return -1, [k for k, (row, prev) in enumerate(zip(rows, before)) if prev is None or row != prev]


@pytest.mark.parametrize("seed", range(6))
def test_changes_are_the_rows_that_differ_from_the_row_before(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    time_s = np.sort(rng.uniform(0, 100, n))
    # mostly constant, a few changes: the state of a real table
    mode = np.cumsum(rng.random(n) < 0.02).astype(np.int64) % 4
    in_position = rng.random(n) < (0.5 if seed % 2 else 0.01)
    faults = np.where(rng.random(n) < 0.03, 4, 0).astype(np.int64)
    last = None if seed == 0 else (int(mode[0]), bool(in_position[0]) ^ (seed == 3), int(faults[0]))
    bad, changed = table_status_changes(time_s, mode, in_position, faults, last is not None,
                                        *(last or (0, 0, 0)))
    expected_bad, expected = _reference(time_s, mode, in_position, faults, last)
    assert bad == expected_bad and changed.tolist() == expected


@pytest.mark.parametrize("value", [math.nan, math.inf, -1e-9])
def test_the_first_bad_time_is_found(value):
    time_s = np.array([0.0, 1.0, value, 3.0, math.nan])
    zeros = np.zeros(5, np.int64)
    bad, changed = table_status_changes(time_s, zeros, zeros.astype(bool), zeros, False, 0, 0, 0)
    assert bad == 2 and len(changed) == 0


def _columns(t0, n, mode, in_position, faults):
    t = t0 + np.arange(n) * 0.01
    return TableStatusColumns(t, t * 0.0, t * 0.0, np.asarray(mode, np.int64), np.asarray(in_position, bool),
                              np.asarray(faults, np.int64), np.zeros(n, np.int64))


def test_the_log_gets_a_state_record_per_change_across_batches(tmp_path):
    path = tmp_path / "leg.mcap"
    with RunLogWriter(path) as log:
        log.write_table_status(_columns(1.0, 4, [1] * 4, [False] * 4, [0] * 4))  # 1.00: first
        log.write_table_status(_columns(2.0, 4, [1] * 4, [False] * 4, [0] * 4))  # no change at the boundary
        log.write_table_status(_columns(3.0, 4, [2, 2, 2, 2], [False, True, True, True], [0] * 4))  # 3.00, 3.01
        log.write_table_status(_columns(4.0, 3, [2] * 3, [True] * 3, [0, 0, 8]))  # 4.02
        with pytest.raises(LogTimeError, match="got nan"):
            log.write_table_status(_columns(math.nan, 2, [2] * 2, [True] * 2, [8] * 2))
    with open(path, "rb") as f:
        states = [proto.TableState.FromString(m.data) for _, c, m in make_reader(f).iter_messages()
                  if c.topic == TOPIC_TABLE_STATE]
    assert [round(s.time_s, 6) for s in states] == [1.0, 3.0, 3.01, 4.02]
    assert [s.reason for s in states] == ["first", "changed", "changed", "changed"]
    assert [(s.mode, s.in_position, s.faults) for s in states] == [(1, False, 0), (2, False, 0), (2, True, 0),
                                                                    (2, True, 8)]
