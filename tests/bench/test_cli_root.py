"""The root of `bench`: a verb imports its own wing only, and every verb is still listed."""
import subprocess
import sys

import pytest

from bench import cli


def test_a_verb_imports_its_own_wing_only():
    # characterize's wing pulls in scipy.stats (~1 s); `bench run` must not pay for it
    probe = ("import sys, bench.cli; bench.cli.build_parser('run'); "
             "print(' '.join(m for m in ('scipy.stats', 'bench.studies.characterize', 'bench.run.command') "
             "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == ["bench.run.command"]


def test_without_a_known_verb_every_verb_is_there(capsys):
    verbs = cli.build_parser()._subparsers._group_actions[0].choices
    assert set(verbs) == {"simulate", "run", "chaos", "devices", "design", "study", "view", "report", "replay",
                          "characterize"}
    with pytest.raises(SystemExit) as exc:
        cli.main(["nosuch"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'nosuch'" in err and "characterize" in err and "replay" in err
