"""The ``tendril`` command line.

Every command validates its arguments at the edge; bad input prints one line
``tendril: error: <field>: <what is wrong>`` and exits with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from core.errors import TendrilError
from core.params import Manipulator, load_manipulator, testbed

EXIT_BAD_INPUT = 2


class CliError(Exception):
    """Bad command-line input (message already names the argument)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def _number(arg: str, what: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise CliError(f"{arg}: {what} is not a number: {text!r}") from None
    if not math.isfinite(v):
        raise CliError(f"{arg}: {what} must be finite, got {text!r}")
    return v


def _vector(arg: str, text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise CliError(f"{arg}: expected three comma-separated numbers, got {text!r}")
    x, y, z = (_number(arg, f"component {n}", p) for n, p in zip("xyz", parts, strict=True))
    return (x, y, z)


def _moment(text: str) -> tuple[float, tuple[float, float, float]]:
    if ":" not in text:
        raise CliError(f"--moment: expected S:MX,MY,MZ (arc length in mm, N·mm), got {text!r}")
    s_text, vec = text.split(":", 1)
    return _number("--moment", "arc length S", s_text), _vector("--moment", vec)


def _manipulator(args: argparse.Namespace) -> Manipulator:
    path = getattr(args, "config", None)
    if path is None:
        return testbed()
    return load_manipulator(Path(path))


def _links(args: argparse.Namespace, manip: Manipulator) -> int:
    if args.links is None:
        return manip.default_links
    if args.links < 1:
        raise CliError(f"--links: must be >= 1, got {args.links}")
    return int(args.links)


# -- commands -----------------------------------------------------------------------------------


def cmd_config_show(args: argparse.Namespace) -> int:
    manip = _manipulator(args)
    d = manip.to_dict()
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    print(f"{manip.name}")
    print(
        f"  length {manip.length_mm:g} mm in {len(manip.segments)} segments "
        f"({', '.join(f'{s.length_mm:g}' for s in manip.segments)} mm)"
    )
    print(f"  bending stiffness EI = {manip.backbone_bending_stiffness_Nmm2:.1f} N·mm²")
    for i, seg in enumerate(manip.segments):
        for t in seg.tendons:
            print(
                f"  segment {i + 1} tendon at {t.offset_mm:g} mm, {t.angle_deg:g}°, "
                f"{t.stiffness_N_per_mm:g} N/mm"
            )
    print(
        f"  FBG stations {', '.join(f'{s:g}' for s in manip.fbg.stations_mm)} mm; fibres "
        + ", ".join(f"{f.name} ({f.radius_mm:g} mm, {f.angle_deg:g}°)" for f in manip.fbg.fibres)
    )
    print(f"  rigid-link model: {manip.default_links} links")
    return 0


def cmd_shape(args: argparse.Namespace) -> int:
    import numpy as np

    from core.constant_curvature import constant_curvature_shape
    from core.cosserat import CosseratRod
    from core.loads import Loads
    from core.rigid_link import Chain
    from core.statics import RigidLinkStatics

    manip = _manipulator(args)
    moments = [_moment(m) for m in args.moment or []]
    force = _vector("--tip-force", args.tip_force) if args.tip_force else None
    loads = Loads.tip(manip.length_mm, moments, force)
    for i, (s, _) in enumerate(moments):
        if not (0.0 < s <= manip.length_mm + 1e-9):
            raise CliError(
                f"--moment[{i + 1}]: arc length {s:g} mm is outside the backbone "
                f"(0 < S <= {manip.length_mm:g} mm)"
            )
    t0 = time.perf_counter()
    if args.model == "rigid":
        chain = Chain.from_manipulator(manip, _links(args, manip))
        sol = RigidLinkStatics(
            chain, loads, manip.rigid_link.tolerance_rad, manip.rigid_link.max_iterations
        ).solve()
        points, R_tip, iterations = sol.state.p, sol.state.R_tip, sol.iterations
    elif args.model == "cosserat":
        cs = CosseratRod(manip).solve(loads)
        points, R_tip, iterations = cs.points_mm, cs.R_tip, cs.iterations
    else:
        cc = constant_curvature_shape(manip, loads)
        points, R_tip, iterations = cc.points_mm, cc.R_tip, 0
    out: dict[str, Any] = {
        "points_mm": points.tolist(),
        "tip_mm": points[-1].tolist(),
        "R_tip": R_tip.tolist(),
        "iterations": iterations,
        "solve_ms": (time.perf_counter() - t0) * 1e3,
    }
    if args.json:
        print(json.dumps(out))
    else:
        tip = np.array(out["tip_mm"])
        print(
            f"model {args.model}: tip at x={tip[0]:.3f} y={tip[1]:.3f} z={tip[2]:.3f} mm "
            f"({out['iterations']} iterations, {out['solve_ms']:.2f} ms)"
        )
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from core.validation import fig9_sweep

    manip = _manipulator(args)
    if args.max_links < 2:
        raise CliError(f"--max-links: must be >= 2, got {args.max_links}")

    def progress(stage: str, k: int, total: int) -> None:
        width = 30
        done = int(width * k / total)
        sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {k}/{total} {stage:<10}")
        if k == total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    res = fig9_sweep(manip, tuple(range(2, args.max_links + 1)), progress)
    err = res.tip_error_mm
    table = [
        {"links": n, "mean_mm": float(e.mean()), "std_mm": float(e.std()), "max_mm": float(e.max())}
        for n, e in zip(res.links, err, strict=True)
    ]
    if args.plot:
        from server.plots import plot_fig9b

        plot_fig9b(res, Path(args.plot))
    if args.json:
        print(
            json.dumps(
                {
                    "cases": [
                        {
                            "name": c.name,
                            "tip_force_N": list(c.tip_force_N),
                            "cosserat_tip_mm": res.cosserat_tip_mm[i].tolist(),
                        }
                        for i, c in enumerate(res.cases)
                    ],
                    "table": table,
                    "order": res.order_of_convergence(),
                }
            )
        )
        return 0
    print(
        "Rigid-link vs Cosserat tip difference (Fig. 9b), "
        f"{len(res.cases)} loadings: M1 = 150 N·mm at 80 mm, M2 = -125 N·mm at the tip, "
        "tip force 0-0.2 N in the x-z plane"
    )
    print(f"{'links':>5} {'mean mm':>9} {'std mm':>9} {'max mm':>9}")
    for row in table:
        print(f"{row['links']:>5} {row['mean_mm']:9.4f} {row['std_mm']:9.4f} {row['max_mm']:9.4f}")
    print(f"order of convergence (upper half of the sweep): {res.order_of_convergence():.2f}")
    if args.plot:
        print(f"plot written to {args.plot}")
    return 0


def cmd_bench_statics(args: argparse.Namespace) -> int:
    from server.bench import bench_statics

    res = bench_statics(repeats=args.repeats)
    if args.json:
        print(json.dumps(res))
    else:
        print(
            f"rigid-link statics, {res['links']} links, 3-D with a tip load "
            f"(medians over {res['samples']} solves)"
        )
        print(f"  warm start (previous tick, 1 kHz)  {res['warm_ms']:8.3f} ms")
        print(f"  cold start (straight)              {res['cold_ms']:8.3f} ms")
        print(f"  fsolve, FD Jacobian, same warm start {res['fsolve_ms']:8.3f} ms")
        print(f"  fsolve, FD Jacobian, cold start     {res['fsolve_cold_ms']:8.3f} ms")
        print(f"  ratio fsolve / warm (same start)   {res['ratio']:8.1f}x")
        print(f"  ratio fsolve cold / warm           {res['ratio_cold_fsolve']:8.1f}x")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="tendril", description=__doc__.splitlines()[0] if __doc__ else None)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    cfg = sub.add_parser("config", help="show the active configuration")
    cfg_sub = cfg.add_subparsers(dest="action", required=True, parser_class=_Parser)
    show = cfg_sub.add_parser("show", help="print the active configuration")
    show.add_argument("--json", action="store_true")
    show.add_argument("--config", metavar="FILE", help="TOML file (default: built-in testbed)")
    show.set_defaults(func=cmd_config_show)

    sh = sub.add_parser("shape", help="shape of the backbone under load")
    sh.add_argument("--model", choices=("rigid", "cosserat", "cc"), default="rigid")
    sh.add_argument("--links", type=int, default=None, help="rigid-link count (default 20)")
    sh.add_argument(
        "--moment",
        action="append",
        metavar="S:MX,MY,MZ",
        help="body-frame moment in N·mm at arc length S mm (repeatable)",
    )
    sh.add_argument("--tip-force", metavar="FX,FY,FZ", help="base-frame tip force in N")
    sh.add_argument("--json", action="store_true")
    sh.add_argument("--config", metavar="FILE")
    sh.set_defaults(func=cmd_shape)

    va = sub.add_parser("validate", help="reproduce Fig. 9b (rigid-link vs Cosserat)")
    va.add_argument("--plot", metavar="FILE.png")
    va.add_argument("--json", action="store_true")
    va.add_argument("--max-links", type=int, default=50)
    va.add_argument("--config", metavar="FILE")
    va.set_defaults(func=cmd_validate)

    be = sub.add_parser("bench", help="benchmarks against named baselines")
    be_sub = be.add_subparsers(dest="what", required=True, parser_class=_Parser)
    bs = be_sub.add_parser("statics", help="rigid-link statics vs scipy fsolve")
    bs.add_argument("--json", action="store_true")
    bs.add_argument("--repeats", type=int, default=200)
    bs.set_defaults(func=cmd_bench_statics)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except CliError as e:
        print(f"tendril: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except TendrilError as e:
        print(f"tendril: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    raise SystemExit(main())
