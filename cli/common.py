"""What every ``tendril`` command shares: its error type, its parser, the argument checks
that name what is wrong, and the progress bar."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import NoReturn

from core.params import PRESETS, Manipulator
from drivers.config import load_config

EXIT_BAD_INPUT = 2


class CliError(Exception):
    """Bad command-line input (message already names the argument)."""


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        """One line, exit 2, in the CLI's one form ``tendril: error: <field>: <what is wrong>``:
        argparse's ``argument --links: invalid int value`` becomes ``--links: invalid int …``
        (the sub-command's usage is in ``tendril <command> --help``)."""
        m = re.match(r"argument ([^:]+): (.*)", message, re.S)
        unknown = re.match(r"unrecognized arguments: (\S+)", message)
        required = re.match(r"the following arguments are required: ([^,\s]+)", message)
        if m:
            text = f"{m.group(1).split('/')[0]}: {m.group(2)}"
        elif unknown:
            text = f"{unknown.group(1)}: not an argument here (see tendril <command> --help)"
        elif required:
            text = f"{required.group(1)}: is required ({message})"
        else:
            text = message
        self.exit(EXIT_BAD_INPUT, f"tendril: error: {text}\n")


def number(arg: str, what: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise CliError(f"{arg}: {what} is not a number: {text!r}") from None
    if not math.isfinite(v):
        raise CliError(f"{arg}: {what} must be finite, got {text!r}")
    return v


def vector(arg: str, text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise CliError(f"{arg}: expected three comma-separated numbers, got {text!r}")
    x, y, z = (number(arg, f"component {n}", p) for n, p in zip("xyz", parts, strict=True))
    return (x, y, z)


def moment(text: str) -> tuple[float, tuple[float, float, float]]:
    if ":" not in text:
        raise CliError(f"--moment: expected S:MX,MY,MZ (arc length in mm, N·mm), got {text!r}")
    s_text, vec = text.split(":", 1)
    return number("--moment", "arc length S", s_text), vector("--moment", vec)


def manipulator_of(args: argparse.Namespace) -> Manipulator:
    """The manipulator of ``--config FILE`` laid over ``--preset NAME`` (either may be left
    out: the built-in testbed)."""
    path, preset = getattr(args, "config", None), getattr(args, "preset", None)
    # the [devices] table is checked too
    manip, _devices = load_config(Path(path) if path is not None else None, preset)
    return manip


def preset_option(p: argparse.ArgumentParser) -> None:
    """``--preset NAME``, beside ``--config``: the built-in manipulator (core.params.PRESETS)
    the configuration is laid over."""
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="built-in manipulator the --config file's tables are laid over (default testbed)",
    )


def links_of(args: argparse.Namespace, manip: Manipulator) -> int:
    if args.links is None:
        return manip.default_links
    if args.links < 1:
        raise CliError(f"--links: must be >= 1, got {args.links}")
    return int(args.links)


def bar(stage: str, frac: float) -> None:
    """The CLI's progress bar on stderr: ``frac`` done (0 … 1) of ``stage``."""
    width = 30
    done = int(width * min(max(frac, 0.0), 1.0))
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {100 * frac:5.1f}% {stage[:30]:<30}")
    sys.stderr.flush()


def steps(stage: str, k: int, total: int) -> None:
    """:func:`bar` for ``k`` of ``total`` steps; a new line after the last."""
    bar(f"{stage} {k}/{total}", k / total if total else 1.0)
    if k >= total:
        sys.stderr.write("\n")


def json_out(args: argparse.Namespace, result: object) -> bool:
    """With ``--json``: print ``result`` as JSON (and the caller is done)."""
    if getattr(args, "json", False):
        print(json.dumps(result))
        return True
    return False


def at_least(args: argparse.Namespace, name: str, minimum: int) -> int:
    """The integer argument ``--name``, refused below ``minimum``."""
    value = int(getattr(args, name.replace("-", "_")))
    if value < minimum:
        raise CliError(f"--{name}: must be >= {minimum}, got {value}")
    return value
