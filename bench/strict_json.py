"""RFC 8259 JSON for everything the bench writes (summaries, reports, ``--json``): NaN and
Infinity become null, and reading refuses them, so another tool never meets a bare ``NaN``."""
from __future__ import annotations

import json
import math


def strict_json(value):
    """``value`` with every non-finite float as None (JSON has no NaN or Infinity) and tuples as lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


def dumps(value, **kwargs) -> str:
    """RFC 8259 JSON: NaN and Infinity become null (``allow_nan=False`` proves none is left)."""
    return json.dumps(strict_json(value), allow_nan=False, **kwargs)


def _reject_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def loads_strict(text: str):
    return json.loads(text, parse_constant=_reject_constant)
