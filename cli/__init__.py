"""The ``tendril`` command line.

Every command validates its arguments at the edge; bad input prints one line
``tendril: error: <field>: <what is wrong>`` and exits with status 2, never a traceback.
The commands live by area: :mod:`cli.model` (the manipulator and its models),
:mod:`cli.fbg` (shape sensing), :mod:`cli.lab` (experiments and benchmarks),
:mod:`cli.serve` (the console, its recordings) and :mod:`cli.doctor` (a rig's
bring-up check).

The command line sits above every other package: it may import all of them, and none imports
it (``pyproject.toml``'s import-linter contracts). A bench that needs the console starts it
through this command line as a process (``lab/served.py``), not by an import.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from cli import doctor, fbg, lab, model, serve
from cli.common import EXIT_BAD_INPUT, CliError, Parser
from core.errors import TendrilError
from lab.served import BenchError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="tendril", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for area in (model, fbg, lab, serve, doctor):
        area.add_commands(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (CliError, BenchError) as e:
        print(f"tendril: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except TendrilError as e:
        print(f"tendril: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        # the reader went away (`tendril replay f.mcap | head`): no traceback, as `cat` does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, the shell's status for it


if __name__ == "__main__":
    raise SystemExit(main())
