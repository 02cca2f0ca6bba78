"""``tendril doctor``: the bring-up check of a rig (:mod:`drivers.doctor`), as a table or JSON."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from cli.common import CliError
from core.params import testbed
from drivers.config import DeviceSettings, load_config

__all__ = ["add_commands", "cmd_doctor"]


def cmd_doctor(args: argparse.Namespace) -> int:
    from drivers.doctor import bring_up_check

    if args.config is not None and not Path(args.config).is_file():
        raise CliError(f"--config: {args.config} does not exist")
    manip, devices = load_config(args.config) if args.config else (testbed(), DeviceSettings())
    if args.rate is not None:
        if not 10 <= args.rate <= 2000:
            raise CliError(f"--rate: must be within 10 … 2000 Hz, got {args.rate:g}")
        manip = replace(manip, control=replace(manip.control, rate_hz=float(args.rate)))
    lines = bring_up_check(manip, devices)
    ok = all(x.ok for x in lines)
    if args.json:
        print(json.dumps({"ok": ok, "lines": [x.as_dict() for x in lines]}))
        return 0 if ok else 1
    rows: list[tuple[str, ...]] = [("what", "expected", "found", "ok")]
    rows += [(x.what, x.expected, x.found, "ok" if x.ok else "FAIL") for x in lines]
    width = [min(cap, max(len(r[i]) for r in rows)) for i, cap in enumerate((44, 40, 56))]

    def cut(text: str, n: int) -> str:
        return text if len(text) <= n else text[: n - 1] + "…"

    for r in rows:
        print("  ".join(cut(r[i], width[i]).ljust(width[i]) for i in range(3)) + "  " + r[3])
    failed = [x for x in lines if not x.ok]
    for x in failed:
        print(f"\n{x.what}: {x.found}\n  → {x.fix}" if x.fix else f"\n{x.what}: {x.found}")
    where = "the simulated testbed" if devices.simulate else "the rig"
    print(
        f"\n{len(lines) - len(failed)} of {len(lines)} lines ok on {where}"
        + ("" if ok else f"; {len(failed)} to fix (above)")
    )
    return 0 if ok else 1


def add_commands(sub: Any) -> None:
    """This area's subcommands, on the ``tendril`` parser's ``sub``."""
    dr = sub.add_parser(
        "doctor",
        help="the rig's bring-up check: interrogator, gratings, CAN buses, drives (default: "
        "the simulated testbed)",
    )
    dr.add_argument("--config", metavar="FILE", help="the rig's configuration (TOML)")
    dr.add_argument("--rate", type=float, default=None, help="the loop's rate (Hz) to budget for")
    dr.add_argument("--json", action="store_true")
    dr.set_defaults(func=cmd_doctor)
