"""The layering of DESIGN.md as contracts: bench -> sim_backends -> nav -> drivers, never upward;
inside bench, cli -> studies | review | devices -> run -> rig | log -> checks, strict_json, units.

The contracts live in pyproject.toml ``[tool.importlinter]``; import-linter checks them on the
import graph of this tree (lazy imports inside functions included). A second test copies the
packages, adds one forbidden import to the copy and checks that the linter names it, so a
contract that silently stopped matching anything would fail here too.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bench", "sim_backends", "nav", "drivers")
CONTRACTS = ("layers", "drivers-independent", "interfaces-at-the-bottom", "nav-only-interfaces", "bench-wings")


def lint(tree: Path) -> subprocess.CompletedProcess:
    """import-linter on the packages under ``tree``, with this repository's contracts."""
    # the packages are found on sys.path: the tree first, so an installed copy is not the one checked;
    # a fresh process, because a module already imported would be found in sys.modules instead
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")])}
    code = ("import importlib.util, sys; from importlinter.cli import lint_imports\n"
            f"for p in {PACKAGES!r}:\n"
            "    print('package', p, importlib.util.find_spec(p).origin)\n"
            f"sys.exit(lint_imports(config_filename={str(ROOT / 'pyproject.toml')!r}, cache_dir=None))")
    return subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True,
                          timeout=120)


def test_the_tree_keeps_every_contract():
    proc = lint(ROOT)
    for package in PACKAGES:  # the graph was built from this tree, not from an installed copy
        assert f"package {package} {ROOT / package / '__init__.py'}" in proc.stdout
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"Contracts: {len(CONTRACTS)} kept, 0 broken." in proc.stdout


LAYERS = "bench above sim_backends above nav above drivers"
INDEPENDENT = "the three device drivers do not import each other"
BOTTOM = "drivers.interfaces imports no driver (it is what they share)"
NAV = "nav uses the drivers' shared data types, never a driver"
WINGS = "bench's wings: the CLI root over the verbs' wings over run over rig and log over the shared checks"


@pytest.mark.parametrize("module, line, broken", [
    # an upward import: the lowest layer reaching for the navigation
    ("drivers/interfaces.py", "from nav import earth", {LAYERS}),
    # nav reaching for the bench, lazily inside a function (as bench's own lazy imports are)
    ("nav/earth.py", "def _upward():\n    from bench import units", {LAYERS}),
    ("drivers/fog_imu/codec.py", "from drivers.gps_nmea import driver", {INDEPENDENT}),
    # every driver and nav import interfaces, so through it each would reach the IMU driver
    ("drivers/interfaces.py", "from drivers.fog_imu import codec", {BOTTOM, INDEPENDENT, NAV}),
    ("nav/loop.py", "from drivers.turntable_920e import driver", {NAV}),
    # inside bench: the log reaching for the runner, the rig for the CLI, one verb's wing for another's
    ("bench/log/writer.py", "from bench.run import record", {WINGS}),
    ("bench/rig/virtual.py", "def _upward():\n    from bench.cli import main", {WINGS}),
    ("bench/review/report.py", "from bench.studies import jobs", {WINGS}),
])
def test_a_forbidden_import_breaks_its_contract(tmp_path, module, line, broken):
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    target = tmp_path / module
    target.write_text(target.read_text() + "\n\n" + line + "\n")
    proc = lint(tmp_path)
    assert f"package nav {tmp_path / 'nav' / '__init__.py'}" in proc.stdout  # the copy was the one checked
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert {line.removesuffix(" BROKEN") for line in proc.stdout.splitlines() if line.endswith(" BROKEN")} == broken
    assert f"Contracts: {len(CONTRACTS) - len(broken)} kept, {len(broken)} broken." in proc.stdout
