"""The nav loop builds its NavSolution objects without the frozen dataclass's __init__ (nav.loop._solutions):
they must be what the constructor makes, for every consumer (==, hash, repr, dataclasses.astuple, fields)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from drivers.interfaces import IMU_SAMPLE_DTYPE, ImuBlock, TableStatus
from nav import strapdown
from nav.loop import NavLoop, NavLoopConfig, _solutions
from nav.solution import NavSolution, NavStatus

LAT, LON = math.radians(45.7), math.radians(126.6)


def test_solutions_are_what_the_constructor_makes():
    rows = [(1.0 + i, 0.1, 0.2, 3.0, (1.0, 2.0, 0.0), 0.1, -0.2, 6.2, math.nan if i == 2 else 0.0, 2.0,
             NavStatus.NAVIGATING | NavStatus.GPS_MISSING, 0.5, None if i % 2 else -0.01) for i in range(4)]
    built, made = _solutions(rows), [NavSolution(*row) for row in rows]
    assert all(type(b) is NavSolution for b in built)
    assert [dataclasses.astuple(b) for b in built] == [dataclasses.astuple(m) for m in made]
    assert [repr(b) for b in built] == [repr(m) for m in made]
    assert [hash(b) for b in built] == [hash(m) for m in made]
    assert built[1] == made[1] and built[0] != made[1]
    assert math.isnan(built[2].position_error_horizontal_m) and built[3].position_error_horizontal_m == 2.0
    frozen = built[0]
    try:
        frozen.time_s = 0.0
    except dataclasses.FrozenInstanceError:
        pass
    else:
        raise AssertionError("a solution must stay frozen")


def test_a_nav_loops_objects_match_its_columns():
    """The objects and the columns of the same blocks (the log takes the columns) describe the same solutions."""
    nav = NavLoop(NavLoopConfig(LAT, LON, align_s=0.0))
    nav.start_from(strapdown.new_state(np.array([1.0, 0.0, 0.0, 0.0]), (0.0, 0.0, 0.0), LAT, LON, 0.0), 0.0)
    objects, columns = [], []
    nav.subscribe(objects.extend)
    nav.subscribe_columns(columns.append)
    for k in range(3):
        n = 200
        samples = np.zeros(n, IMU_SAMPLE_DTYPE)
        samples["device_time_s"] = (k * n + 1 + np.arange(n)) * 0.005
        samples["dv_mps"][:, 2] = 9.8 * 0.005
        nav.on_table([TableStatus(k + 0.01 * j, 0.1, 0.0, 1, True, 0, 0) for j in range(101)])
        nav.on_imu(ImuBlock(samples))
    assert len(objects) == 30  # 10 Hz output, 3 s
    made = [NavSolution(t, la, lo, h, (ve, vn, vu), ro, pi, he, en, ee, NavStatus(st), an, None if hd != hd else hd)
            for c in columns for t, la, lo, h, ve, vn, vu, ro, pi, he, en, ee, st, an, hd in zip(*c.values())]
    assert [repr(dataclasses.astuple(o)) for o in objects] == [repr(dataclasses.astuple(m)) for m in made]
