"""``tendril config``, ``shape`` and ``validate``: the manipulator and its models."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from cli.common import (
    CliError,
    Parser,
    at_least,
    links_of,
    manipulator_of,
    moment,
    preset_option,
    steps,
    vector,
)


def cmd_config_show(args: argparse.Namespace) -> int:
    manip = manipulator_of(args)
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
    from core.errors import SolverError
    from core.loads import Loads
    from core.rigid_link import Chain
    from core.statics import RigidLinkStatics

    manip = manipulator_of(args)
    moments = [moment(m) for m in args.moment or []]
    force = vector("--tip-force", args.tip_force) if args.tip_force else None
    loads = Loads.tip(manip.length_mm, moments, force)
    for i, (s, _) in enumerate(moments):
        if not (0.0 < s <= manip.length_mm + 1e-9):
            raise CliError(
                f"--moment[{i + 1}]: arc length {s:g} mm is outside the backbone "
                f"(0 < S <= {manip.length_mm:g} mm)"
            )
    t0 = time.perf_counter()
    try:
        if args.model == "rigid":
            chain = Chain.from_manipulator(manip, links_of(args, manip))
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
    except SolverError as e:
        # The load is what the user gave; the solve failing is the load's fault, not a field's.
        field = (
            "--moment/--tip-force"
            if moments and force is not None
            else ("--moment" if moments else "--tip-force")
        )
        raise CliError(f"{field}: {e}") from None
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

    manip = manipulator_of(args)
    at_least(args, "max-links", 2)

    res = fig9_sweep(manip, tuple(range(2, args.max_links + 1)), steps)
    err = res.tip_error_mm
    table = [
        {"links": n, "mean_mm": float(e.mean()), "std_mm": float(e.std()), "max_mm": float(e.max())}
        for n, e in zip(res.links, err, strict=True)
    ]
    if args.plot:
        from lab.plots import plot_fig9b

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


def add_commands(sub: Any) -> None:
    """This area's subcommands, on the ``tendril`` parser's ``sub``."""
    cfg = sub.add_parser("config", help="show the active configuration")
    cfg_sub = cfg.add_subparsers(dest="action", required=True, parser_class=Parser)
    show = cfg_sub.add_parser("show", help="print the active configuration")
    show.add_argument("--json", action="store_true")
    show.add_argument("--config", metavar="FILE", help="TOML file (default: built-in testbed)")
    preset_option(show)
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
    preset_option(sh)
    sh.set_defaults(func=cmd_shape)
    va = sub.add_parser("validate", help="reproduce Fig. 9b (rigid-link vs Cosserat)")
    va.add_argument("--plot", metavar="FILE.png")
    va.add_argument("--json", action="store_true")
    va.add_argument("--max-links", type=int, default=50)
    va.add_argument("--config", metavar="FILE")
    preset_option(va)
    va.set_defaults(func=cmd_validate)
