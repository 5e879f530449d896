"""Fixtures shared across the test packages."""
from __future__ import annotations

import subprocess

import pytest


@pytest.fixture
def bench_cli(capsys):
    """`bench ARGS` in this process: what ``python -m bench.cli ARGS`` runs, minus the ~2 s of interpreter
    start-up and kernel loading a subprocess pays each time. Returns a ``CompletedProcess`` (returncode,
    stdout, stderr) like ``subprocess.run(..., capture_output=True, text=True)``, so a test reads the same
    either way. For the tests whose subject is the verb's answer to its arguments; a test of the process
    itself (signals, kills, exit status of the interpreter, start-up) keeps a real subprocess."""
    from bench.cli import main

    def run(*args) -> subprocess.CompletedProcess:
        argv = [str(a) for a in args]
        capsys.readouterr()  # only this call's output
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's own errors (exit 2, one line on stderr)
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(["bench", *argv], code, out, err)

    return run
