"""Input checks for every wing of the bench: a TOML value, a CLI argument or a Python API argument
is checked here, and a bad one raises ``ValueError`` with one line naming the field.

Two strictnesses, one wording. A TOML value must already have the right type (``rate_dps = "7"``
is an error: TOML has numbers); a value typed on a command line or passed to a study's Python API
may be text (``text=True``). The sections' own rules (which keys, which defaults, which ranges)
stay with the sections; what a number, an integer, a duration or a key *is* is decided once here.
"""
from __future__ import annotations

import argparse
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from bench.units import UnitError, parse_duration_s
from nav.imu_spec import toml_key  # one spelling of a key for the IMU spec and the bench


def type_name(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


def table(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: expected a table, got {type_name(value)}")
    return value


def reject_unknown(section: Mapping[str, Any], known: Iterable[str], where: str) -> None:
    known = tuple(known)
    for key in section:
        if key not in known:
            name = f"{where}.{toml_key(key)}" if where else toml_key(key)
            raise ValueError(f"{name}: unknown key (known: {', '.join(sorted(known))})")


def number(value: Any, where: str, *, text: bool = False, positive: bool = False,
           minimum: float | None = None, maximum: float | None = None, unit: str = "") -> float:
    """A finite float. ``text``: a string holding a number is accepted (command line, Python API)."""
    if isinstance(value, bool) or not (isinstance(value, (int, float)) or (text and isinstance(value, str))):
        hint = " (the unit is in the field name)" if isinstance(value, str) else ""
        raise ValueError(f"{where}: expected a number, got {type_name(value)}{hint}")
    try:
        v = float(value)
    except OverflowError:  # a TOML integer beyond float range
        v = math.inf
    except ValueError:
        raise ValueError(f"{where}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{where}: must be finite, got {value!r}")
    if positive and not v > 0:
        raise ValueError(f"{where}: must be > 0, got {v:g}")
    if minimum is not None and v < minimum:
        raise ValueError(f"{where}: {v:g}{unit} below {minimum:g}{unit}")
    if maximum is not None and v > maximum:
        raise ValueError(f"{where}: {v:g}{unit} above {maximum:g}{unit}")
    return v


def integer(value: Any, where: str, *, text: bool = False, minimum: int | None = None,
            maximum: int | None = None) -> int:
    """An int (TOML ``1`` is one, ``1.0`` is not). ``text``: its decimal text is accepted too."""
    if isinstance(value, bool) or not (isinstance(value, int) or (text and isinstance(value, str))):
        raise ValueError(f"{where}: expected an integer, got {type_name(value)}")
    try:
        v = int(str(value).strip())
    except ValueError:
        raise ValueError(f"{where}: expected an integer, got {value!r}") from None
    if minimum is not None and v < minimum:
        raise ValueError(f"{where}: must be >= {minimum}, got {v}")
    if maximum is not None and v > maximum:
        raise ValueError(f"{where}: must be <= {maximum}, got {v}")
    return v


def boolean(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{where}: expected true or false, got {value!r}")
    return value


def string(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise ValueError(f"{where}: expected a string, got {type_name(value)}")
    if not value:
        raise ValueError(f"{where}: must not be empty")
    return value


def duration_s(value: Any, where: str) -> float:
    """A duration > 0: text with a unit ("72h", "90s"), or a number of seconds."""
    if isinstance(value, bool):
        raise ValueError(f"{where}: expected a duration like \"72h\", got {value!r}")
    if isinstance(value, (int, float)):
        if not (value > 0 and math.isfinite(value)):
            raise ValueError(f"{where}: must be > 0, got {value!r}")
        return float(value)
    try:
        return parse_duration_s(value)
    except UnitError as exc:
        raise ValueError(f"{where}: {exc}") from None


def argument(check: Callable[..., Any], where: str, **options) -> Callable[[str], Any]:
    """An argparse ``type=`` from a check: ``argument(number, "rate", positive=True)``. The error is
    the check's one line (argparse prints it after ``argument --flag:``)."""
    if check in (number, integer):
        options.setdefault("text", True)

    def parse(text: str):
        try:
            return check(text, where, **options)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = where  # argparse names the type in its own messages
    return parse


def check_writable(path: str, where: str) -> None:
    """Fail now, not after a long job, if ``path`` cannot be written: an existing file must be
    writable, else its directory must exist and take a new file. That is probed by creating and at
    once removing a hidden file beside it (os.access says yes to root where the kernel still
    refuses, e.g. /sys); the target itself is not created."""
    target = Path(path)
    parent = target.parent
    if target.is_dir():
        raise ValueError(f"{where}: {path} is a directory")
    if not parent.exists():
        raise ValueError(f"{where}: directory {parent} does not exist")
    if not parent.is_dir():
        raise ValueError(f"{where}: {parent} is not a directory")
    if target.exists():  # overwritten in place: the file, not the directory, must be writable
        if not os.access(target, os.W_OK):
            raise ValueError(f"{where}: {path} is not writable")
        return
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=f".{target.name}.", suffix=".write-check")
    except OSError as exc:
        raise ValueError(f"{where}: cannot write in {parent}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(probe)
