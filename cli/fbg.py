"""``tendril reconstruct``, ``fbg-table`` and ``sim interrogator``: FBG shape sensing."""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cli.common import CliError, Parser, at_least, manipulator_of, preset_option, steps


def _read_strain_csv(path: Path, order: Sequence[str]) -> tuple[list[int], list[list[float]]]:
    """Rows of a strain CSV (µε): blank lines and ``#`` comments skipped, an optional header of
    labels (``s1a,s1b,…``). ``order`` is the layout's ``strain_order`` (``s<station><fibre>``).
    Returns file line numbers and values; the first bad row raises :class:`CliError` naming its
    line (and, for a bad value, its station and fibre)."""
    count = len(order)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise CliError(f"--strains: cannot read {path}: {e.strerror}") from None
    lines: list[int] = []
    rows: list[list[float]] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c.strip() for c in line.split(",")]
        if (
            not rows
            and not lines
            and all(
                c and c[0].isalpha() and c.lower() not in ("nan", "inf", "infinity") for c in cells
            )
        ):
            continue  # header
        if len(cells) != count:
            raise CliError(f"--strains: row {number}: expected {count} values, got {len(cells)}")
        values = []
        for k, c in enumerate(cells):
            try:
                values.append(float(c))
            except ValueError:
                raise CliError(
                    f"--strains: row {number}, {_where(order[k])}: not a number: {c!r}"
                ) from None
        lines.append(number)
        rows.append(values)
    if not rows:
        raise CliError(f"--strains: {path} holds no samples")
    return lines, rows


def _where(label: str) -> str:
    """``s2b`` → ``station 2, fibre b`` (a ``strain_order`` label); any other label as it is."""
    m = re.fullmatch(r"s(\d+)(\w+)", label)
    return f"station {m.group(1)}, fibre {m.group(2)}" if m else label


def _finite_or_none(x: Any) -> Any:
    if isinstance(x, list):
        return [_finite_or_none(v) for v in x]
    return float(x) if math.isfinite(x) else None


def cmd_reconstruct(args: argparse.Namespace) -> int:
    import numpy as np

    from core.errors import StrainInputError
    from core.fbg import Reconstructor

    manip = manipulator_of(args)
    lay = manip.fbg
    lines, rows = _read_strain_csv(Path(args.strains), lay.strain_order)
    rec = Reconstructor(manip, args.method, interpolation=args.interp, polish=True)
    try:
        out = rec.reconstruct(np.array(rows))
    except StrainInputError as e:
        row = lines[e.row] if e.row is not None else None
        where = f"row {row}" + (f", station {e.station}, fibre {e.fibre}" if e.station else "")
        raise CliError(f"--strains: {where}: {e.message}") from None
    for w in out.warnings:
        print(f"tendril: warning: {w}", file=sys.stderr)
    records = []
    for i, line in enumerate(lines):
        r: dict[str, Any] = {
            "row": line,
            "tip_mm": _finite_or_none(out.p_tip_mm[i].tolist()),
            "points_mm": _finite_or_none(out.points_mm[i].tolist()),
            "axial_force_N": _finite_or_none(float(out.axial_force_N[i])),
            "dropped_stations": [int(k) + 1 for k in np.flatnonzero(~out.stations.valid[i])],
        }
        if out.tip_force_N is not None and out.tip_force_sigma_N is not None:
            r["tip_force_N"] = out.tip_force_N[i].tolist()
            r["tip_force_sigma_N"] = out.tip_force_sigma_N[i].tolist()
        records.append(r)
    if args.json:
        print(
            json.dumps(
                {
                    "method": args.method,
                    "interpolation": rec.grid.kind,
                    "strain_order": list(lay.strain_order),
                    "s_mm": out.s_mm.tolist(),
                    "rows": records,
                    "warnings": list(out.warnings),
                }
            )
        )
        return 0

    def fmt(v: Any) -> str:
        return " ".join("nan" if x is None else f"{x:.3f}" for x in v)

    for r in records:
        text = f"row {r['row']}: tip_mm {fmt(r['tip_mm'])}"
        if "tip_force_N" in r:
            text += f"  tip_force_N {fmt(r['tip_force_N'])} ± {fmt(r['tip_force_sigma_N'])}"
        if r["dropped_stations"]:
            text += f"  dropped stations {r['dropped_stations']}"
        print(text)
        pts = r["points_mm"]
        # A summary for people: the first two points and the tip; --json gives every point.
        shown = "; ".join(fmt(p) for p in pts[:2]) + (
            "; …; " + fmt(pts[-1]) if len(pts) > 2 else ""
        )
        print(
            f"  points_mm (s = 0 … {manip.length_mm:g} mm, {len(pts)} points; all with --json): "
            f"{shown}"
        )
    return 0


def cmd_fbg_table(args: argparse.Namespace) -> int:
    from core.fbg.validation import accuracy_table

    manip = manipulator_of(args)
    at_least(args, "draws", 2)
    if not (args.noise_ue >= 0.0 and math.isfinite(args.noise_ue)):
        raise CliError(f"--noise-ue: must be a finite number >= 0, got {args.noise_ue}")

    rows = accuracy_table(
        manip, draws=args.draws, noise_ue=args.noise_ue, seed=args.seed, progress=steps
    )
    if args.json:
        print(json.dumps([r.__dict__ for r in rows]))
        return 0
    print(
        f"Tip error (mm) and tip-force error (N, model only): noise-free, then with "
        f"{args.noise_ue:g} µε rms noise over {args.draws} draws"
    )
    head = (
        f"{'case':<32} {'method':<7} {'tip':>7} {'force':>8} | {'mean':>7} {'max':>7} "
        f"{'jitter':>7} {'F mean':>8} {'F max':>8}"
    )
    print(head)
    print("-" * len(head))

    def f(x: float | None, w: int, d: int) -> str:
        return f"{'—':>{w}}" if x is None else f"{x:{w}.{d}f}"

    for r in rows:
        print(
            f"{r.case:<32} {r.method:<7} {f(r.tip_error_mm, 7, 4)} {f(r.force_error_N, 8, 5)} | "
            f"{f(r.noisy_tip_mean_mm, 7, 4)} {f(r.noisy_tip_max_mm, 7, 4)} "
            f"{f(r.noisy_tip_rms_jitter_mm, 7, 4)} {f(r.noisy_force_mean_N, 8, 5)} "
            f"{f(r.noisy_force_max_N, 8, 5)}"
        )
    return 0


def _sim_hyperion(args: argparse.Namespace) -> int:
    """A simulated Hyperion instrument (the testbed at rest, with noise) until Ctrl-C."""
    from drivers.interrogator.sim_hyperion import SCAN_SPEEDS_HZ, SimHyperion
    from drivers.sim import SimTestbed

    if args.port is not None:
        raise CliError(
            "--port: Tendril's datagram only; a Hyperion has --command-port and --stream-port"
        )
    if args.rate not in SCAN_SPEEDS_HZ:
        raise CliError(
            f"--rate: a Hyperion scans at {', '.join(map(str, SCAN_SPEEDS_HZ))} Hz, "
            f"got {args.rate:g}"
        )
    for flag, v in (("--command-port", args.command_port), ("--stream-port", args.stream_port)):
        if not 0 <= v <= 65535:
            raise CliError(f"{flag}: must be 0 … 65535 (0: any free port), got {v}")
    manip = manipulator_of(args)
    sim = SimTestbed(manip, seed=args.seed)
    try:
        h = SimHyperion(
            manip.fbg,
            sim.strains_ue,
            args.host,
            args.command_port,
            args.stream_port,
            int(args.rate),
        )
    except OSError as e:
        raise CliError(f"--command-port/--stream-port: cannot listen on {args.host}: {e}") from e
    print(
        f"simulated Hyperion on {args.host}: commands on port {h.ports[0]}, peaks on port "
        f"{h.ports[1]}, {args.rate:g} scans/s ({manip.fbg.grating_count} gratings on "
        f"{len(manip.fbg.fibres)} channels); Ctrl-C stops",
        file=sys.stderr,
        flush=True,
    )
    t0 = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - t0 < args.duration:
            time.sleep(0.1)
            h.check()
    except KeyboardInterrupt:
        pass
    finally:
        h.close()
    print(f"made {h.scans} scans, answered {h.commands} commands", file=sys.stderr)
    return 0


def cmd_sim_interrogator(args: argparse.Namespace) -> int:
    from drivers.interrogator import SimInterrogator
    from drivers.sim import SimTestbed

    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration: must be > 0 s, got {args.duration:g}")
    if args.protocol == "hyperion":
        return _sim_hyperion(args)
    if args.port is None:
        raise CliError("--port: required for Tendril's datagram (the receiver's UDP port)")
    if not 100.0 <= args.rate <= 20_000.0:
        raise CliError(f"--rate: must be within 100 … 20000 Hz, got {args.rate:g}")
    if not 1 <= args.port <= 65535:
        raise CliError(f"--port: must be 1 … 65535, got {args.port}")
    manip = manipulator_of(args)
    sim = SimTestbed(manip, seed=args.seed)
    print(
        f"sending Tendril datagrams ({manip.fbg.wavelength_count} wavelengths) at "
        f"{args.rate:g} Hz to {args.host}:{args.port}; Ctrl-C stops",
        file=sys.stderr,
    )
    tx = SimInterrogator(manip.fbg, sim.strains_ue, args.port, args.host, args.rate)
    t0 = time.monotonic()
    try:
        while args.duration is None or time.monotonic() - t0 < args.duration:
            time.sleep(0.1)
            tx.check()
    except KeyboardInterrupt:
        pass
    finally:
        tx.close()
    print(f"sent {tx.sent} datagrams in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    return 0


def add_commands(sub: Any) -> None:
    """This area's subcommands, on the ``tendril`` parser's ``sub``."""
    rc = sub.add_parser("reconstruct", help="shape (and tip force) from FBG strains")
    rc.add_argument(
        "--strains",
        required=True,
        metavar="FILE",
        help="CSV, one sample per row, station-major µε (see `config show --json` strain_order)",
    )
    rc.add_argument("--method", choices=("interp", "model", "paper"), default="interp")
    rc.add_argument(
        "--interp",
        choices=("segment", "linear", "cubic"),
        default=None,
        help="curvature interpolation (default: the config's, segment)",
    )
    rc.add_argument("--json", action="store_true")
    rc.add_argument("--config", metavar="FILE")
    preset_option(rc)
    rc.set_defaults(func=cmd_reconstruct)
    ft = sub.add_parser("fbg-table", help="tip and force errors of the FBG methods vs references")
    ft.add_argument("--draws", type=int, default=1000, help="noisy draws per case")
    ft.add_argument("--noise-ue", type=float, default=10.0, help="strain noise rms, µε")
    ft.add_argument("--seed", type=int, default=0)
    ft.add_argument("--json", action="store_true")
    ft.add_argument("--config", metavar="FILE")
    preset_option(ft)
    ft.set_defaults(func=cmd_fbg_table)
    si = sub.add_parser("sim", help="simulated devices, standalone")
    si_sub = si.add_subparsers(dest="device", required=True, parser_class=Parser)
    sint = si_sub.add_parser(
        "interrogator",
        help="an interrogator: Tendril datagrams over UDP, or a Hyperion instrument over TCP",
    )
    sint.add_argument("--protocol", choices=("tendril", "hyperion"), default="tendril")
    sint.add_argument("--rate", type=float, default=1000.0, help="samples per second")
    sint.add_argument("--port", type=int, default=None, help="tendril: the receiver's UDP port")
    sint.add_argument(
        "--command-port", type=int, default=51971, help="hyperion: commands (0: any free)"
    )
    sint.add_argument(
        "--stream-port", type=int, default=51972, help="hyperion: the peak stream (0: any free)"
    )
    sint.add_argument("--host", default="127.0.0.1")
    sint.add_argument("--duration", type=float, default=None, help="seconds (default: forever)")
    sint.add_argument("--seed", type=int, default=0)
    sint.add_argument("--config", metavar="FILE")
    sint.set_defaults(func=cmd_sim_interrogator)
