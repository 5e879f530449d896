"""`bench <verb>`: the command line of the RSINS bench, the root where each wing registers its verbs.

Every verb validates its input before doing anything and exits non-zero with
one line naming the field on bad input — never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse's own status), no usage dump
        self.exit(2, f"{self.prog}: error: {message}\n")


# verb -> the wing that registers it. Only the verb's own wing is imported: all of them cost ~2 s
# (scipy.stats for characterize, rerun for the review wing), paid by every `bench replay` and every test's
# subprocess otherwise.
_WINGS = {
    "simulate": "bench.studies.simulate", "run": "bench.run.command", "chaos": "bench.studies.chaos",
    "devices": "bench.devices", "design": "bench.studies.design", "study": "bench.studies.study",
    "view": "bench.review.view", "report": "bench.review.report", "replay": "bench.review.replay",
    "characterize": "bench.studies.characterize",
}


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The parser with every verb, or only ``verb``'s when it is one (the rest are not imported)."""
    parser = _Parser(prog="bench", description="RSINS test bench")
    sub = parser.add_subparsers(dest="verb", required=True, parser_class=_Parser)
    for name in ([verb] if verb in _WINGS else _WINGS):
        importlib.import_module(_WINGS[name]).add_parser(sub)
    if "run" in sub.choices:
        from bench.review import live
        sub.choices["run"].set_defaults(live_view=live.LiveSession)  # run is below review: the root hands it in
    return parser


def main(argv: list[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    parser = build_parser(words[0] if words else None)  # the verb is the first word (no options before it)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, OSError) as exc:  # every check's error is a ValueError with one line
        print(f"bench {args.verb}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"bench {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
