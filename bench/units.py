"""Parsing engineering units at the edges (CLI, campaign files)."""
from __future__ import annotations

import math
import re


class UnitError(ValueError):
    pass


_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*(ms|s|m|min|h|d)?\s*$")
_SECONDS = {"ms": 1e-3, "s": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0, "d": 86400.0, None: 1.0}


def parse_duration_s(text: str) -> float:
    """'90s', '20m', '72h', '1.5d', '300' (seconds) -> seconds."""
    m = _DURATION.match(str(text))
    if not m:
        raise UnitError(f"{text!r} is not a duration; use e.g. 90s, 20m, 72h")
    value = float(m.group(1)) * _SECONDS[m.group(2)]
    if not (value > 0 and math.isfinite(value)):
        raise UnitError(f"{text!r}: must be > 0")
    return value
