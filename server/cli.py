"""The ``tendril`` command line.

Every command validates its arguments at the edge; bad input prints one line
``tendril: error: <field>: <what is wrong>`` and exits with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from core.errors import TendrilError
from core.params import Manipulator, testbed
from drivers.config import load_config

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
    manip, _devices = load_config(Path(path))  # the [devices] table is checked too
    return manip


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


def _bar(stage: str, frac: float) -> None:
    """The CLI's progress bar on stderr: ``frac`` done (0 … 1) of ``stage``."""
    width = 30
    done = int(width * min(max(frac, 0.0), 1.0))
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {100 * frac:5.1f}% {stage[:30]:<30}")
    sys.stderr.flush()


def _steps(stage: str, k: int, total: int) -> None:
    """:func:`_bar` for ``k`` of ``total`` steps; a new line after the last."""
    _bar(f"{stage} {k}/{total}", k / total if total else 1.0)
    if k >= total:
        sys.stderr.write("\n")


def cmd_validate(args: argparse.Namespace) -> int:
    from core.validation import fig9_sweep

    manip = _manipulator(args)
    if args.max_links < 2:
        raise CliError(f"--max-links: must be >= 2, got {args.max_links}")

    res = fig9_sweep(manip, tuple(range(2, args.max_links + 1)), _steps)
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


def _read_strain_csv(path: Path, count: int) -> tuple[list[int], list[list[float]]]:
    """Rows of a strain CSV (µε): blank lines and ``#`` comments skipped, an optional header of
    labels (``s1a,s1b,…``). Returns file line numbers and values; the first bad row raises
    :class:`CliError` naming its line."""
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
                    f"--strains: row {number}, value {k + 1}: not a number: {c!r}"
                ) from None
        lines.append(number)
        rows.append(values)
    if not rows:
        raise CliError(f"--strains: {path} holds no samples")
    return lines, rows


def _finite_or_none(x: Any) -> Any:
    if isinstance(x, list):
        return [_finite_or_none(v) for v in x]
    return float(x) if math.isfinite(x) else None


def cmd_reconstruct(args: argparse.Namespace) -> int:
    import numpy as np

    from core.errors import StrainInputError
    from core.fbg import Reconstructor

    manip = _manipulator(args)
    lay = manip.fbg
    lines, rows = _read_strain_csv(Path(args.strains), lay.grating_count)
    rec = Reconstructor(manip, args.method, interpolation=args.interp, polish=True)
    try:
        out = rec.reconstruct(np.array(rows))
    except StrainInputError as e:
        row = lines[e.row] if e.row is not None else None
        where = f"row {row}" + (f", station {e.station}, fibre {e.fibre}" if e.station else "")
        raise CliError(f"--strains: {where}: {str(e).split(': ', 1)[1]}") from None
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
        pts = "; ".join(fmt(p) for p in r["points_mm"])
        print(f"  points_mm (s = 0 … {manip.length_mm:g} mm, {len(r['points_mm'])} points): {pts}")
    return 0


def cmd_fbg_table(args: argparse.Namespace) -> int:
    from core.fbg.validation import accuracy_table

    manip = _manipulator(args)
    if args.draws < 2:
        raise CliError(f"--draws: must be >= 2, got {args.draws}")
    if not (args.noise_ue >= 0.0 and math.isfinite(args.noise_ue)):
        raise CliError(f"--noise-ue: must be a finite number >= 0, got {args.noise_ue}")

    rows = accuracy_table(
        manip, draws=args.draws, noise_ue=args.noise_ue, seed=args.seed, progress=_steps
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


def cmd_bench_fbg(args: argparse.Namespace) -> int:
    from server.bench import bench_fbg

    if args.repeats < 1:
        raise CliError(f"--repeats: must be >= 1, got {args.repeats}")
    res = bench_fbg(repeats=args.repeats)
    if args.json:
        print(json.dumps(res))
        return 0
    print(
        f"FBG reconstruction on {res['cpus']} core, {res['noise_ue']:g} µε noise "
        f"(medians of {args.repeats} runs)"
    )
    for m in ("interp", "paper", "model"):
        print(
            f"  {m:<7} {res[f'{m}_per_s']:10.0f} samples/s   baseline "
            f"{res['baseline_per_s'][m]:9.0f}/s ({res['baseline_names'][m]})  "
            f"ratio {res['ratio'][m]:.1f}x"
        )
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from core.scenario import check_feasible, list_scenarios, load_scenario
    from server.experiment import run_scenario, summarize

    if args.list:
        for name in list_scenarios():
            sc = load_scenario(name, _manipulator(args))
            print(f"{name:<20} {sc.kind:<10} {sc.description}")
        return 0
    if not args.scenario:
        raise CliError("SCENARIO: give a shipped scenario's name or a file (see --list)")
    if args.repeat < 1:
        raise CliError(f"--repeat: must be >= 1, got {args.repeat}")
    manip = _manipulator(args)
    sc = load_scenario(args.scenario, manip)
    check_feasible(sc, sc.manipulator(manip))
    if sc.kind == "validation":
        modes = ["ol"]
    else:
        modes = ["ol", "cl", "cl-noa"] if args.mode == "all" else [args.mode]
    runs: dict[str, list[Any]] = {}
    total = len(modes) * args.repeat
    k = 0
    for mode in modes:
        runs[mode] = []
        for seed in range(args.repeat):
            label = f"{mode} run {seed + 1}/{args.repeat}"

            def progress(f: float, k: int = k, label: str = label) -> None:
                _bar(label, (k + f) / total)

            runs[mode].append(run_scenario(manip, sc, mode, seed, progress=progress))
            k += 1
    _bar("done", 1.0)
    sys.stderr.write("\n")
    if args.record:
        from server.experiment import record_run

        target = Path(args.record)
        several = sum(len(r) for r in runs.values()) > 1
        for mode_runs in runs.values():
            for r in mode_runs:
                f = (
                    target.with_name(f"{target.stem}-{r.mode}-{r.seed}{target.suffix or '.mcap'}")
                    if several
                    else target
                )
                record_run(r, f, sc.manipulator(manip), sc)
                print(f"session recorded to {f}", file=sys.stderr)
    key = "validation" if sc.kind == "validation" else None
    table = {(key or m): summarize(r) for m, r in runs.items()}
    if args.plot:
        from server.plots import plot_tracking, plot_validation

        folder = Path(args.plot)
        if sc.kind == "validation":
            paths = plot_validation(runs["ol"][0], folder)
        else:
            paths = plot_tracking(
                {m: r[0] for m, r in runs.items()}, sc, sc.control.avoidance_distance_mm, folder
            )
        for p in paths:
            print(f"figure written to {p}", file=sys.stderr)
    if args.json:
        print(json.dumps({"scenario": sc.name, "modes": table}))
        return 0
    what = "model vs FBG tip (open loop)" if sc.kind == "validation" else "tracking error ‖e_t‖"
    print(f"{sc.name}: {what}, {args.repeat} run(s) per mode (mean, std in brackets), mm")
    print(f"{'mode':<11} {'mean':>14} {'max':>14} {'min distance':>16} {'collided':>9}")

    def cell(row: dict[str, Any], key: str) -> str:
        v = row.get(key)
        if v is None:
            return "—"
        s = row.get(f"{key}_std")
        return f"{v:.2f}" + (f" ({s:.2f})" if s is not None else "")

    for mode, row in table.items():
        collided = "yes" if row["collided"] else "no"
        if "collided_runs" in row:
            collided = f"{row['collided_runs']}/{row['repeats']}"
        print(
            f"{mode.upper():<11} {cell(row, 'mean_error_mm'):>14} {cell(row, 'max_error_mm'):>14} "
            f"{cell(row, 'min_obstacle_distance_mm'):>16} {collided:>9}"
        )
    return 0


def cmd_bench_control(args: argparse.Namespace) -> int:
    from server.bench import bench_control

    if args.ticks < 100:
        raise CliError(f"--ticks: must be >= 100, got {args.ticks}")
    res = bench_control(ticks=args.ticks)
    if args.json:
        print(json.dumps(res))
        return 0
    print(
        f"control tick (sense + control + tendon model), {res['links']} links, {res['ticks']} ticks"
    )
    print(f"  Tendril   p50 {res['tick_p50_ms']:.3f} ms   p99 {res['tick_p99_ms']:.3f} ms")
    print(f"  baseline  p50 {res['baseline_p50_ms']:.3f} ms   ({res['baseline_name']})")
    print(f"  ratio     {res['ratio']:.1f}x")
    return 0


def cmd_bench_steering(args: argparse.Namespace) -> int:
    from server.bench_steering import OBSTACLE_SETTINGS, bench_steering

    if args.paths < 1:
        raise CliError(f"--paths: must be >= 1, got {args.paths}")
    if args.obstacles not in OBSTACLE_SETTINGS:
        raise CliError(f"--obstacles: must be one of {', '.join(OBSTACLE_SETTINGS)}")
    res = bench_steering(
        _manipulator(args),
        args.paths,
        args.seed,
        args.obstacles,
        progress=lambda f: _bar(f"{args.obstacles} paths", f),
    )
    sys.stderr.write("\n")
    if args.json:
        print(json.dumps(res))
        return 0
    n, ran = res["paths"], res["ran"]

    def fmt(v: float | None) -> str:
        return "—" if v is None else f"{v:.2f}"

    print(f"steering: {n} random drawn paths, obstacles {args.obstacles}, seed {args.seed}")
    print(f"  ran {ran}, rejected before motion {res['rejected']}")
    print(f"  within paper-level error (mean ≤ 0.3, max ≤ 1.5 mm): {res['within_paper']} of {ran}")
    print(f"  diverged (max > 5 mm): {res['diverged']}   collided: {res['collided']}")
    print(
        f"  mean error p50 {fmt(res['mean_error_mm_p50'])} mm, "
        f"max error p95 {fmt(res['max_error_mm_p95'])} mm"
    )
    print(
        f"  preview: |predicted − run| max error p95 {fmt(res['preview_max_error_diff_mm_p95'])} "
        f"mm, {fmt(res['preview_ms_p95'])} ms p95"
    )
    for why, count in res["rejected_reasons"].items():
        print(f"  rejected: {count} × {why}")
    return 0


def cmd_sim_interrogator(args: argparse.Namespace) -> int:
    from drivers.interrogator import SimInterrogator
    from drivers.sim import SimTestbed

    if not 100.0 <= args.rate <= 20_000.0:
        raise CliError(f"--rate: must be within 100 … 20000 Hz, got {args.rate:g}")
    if not 1 <= args.port <= 65535:
        raise CliError(f"--port: must be 1 … 65535, got {args.port}")
    if args.duration is not None and not args.duration > 0:
        raise CliError(f"--duration: must be > 0 s, got {args.duration:g}")
    manip = _manipulator(args)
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
    rc.set_defaults(func=cmd_reconstruct)

    ft = sub.add_parser("fbg-table", help="tip and force errors of the FBG methods vs references")
    ft.add_argument("--draws", type=int, default=1000, help="noisy draws per case")
    ft.add_argument("--noise-ue", type=float, default=10.0, help="strain noise rms, µε")
    ft.add_argument("--seed", type=int, default=0)
    ft.add_argument("--json", action="store_true")
    ft.add_argument("--config", metavar="FILE")
    ft.set_defaults(func=cmd_fbg_table)

    ex = sub.add_parser("experiment", help="run a scenario on the simulated testbed (Table II)")
    ex.add_argument("scenario", nargs="?", metavar="SCENARIO", help="shipped name or JSON file")
    ex.add_argument("--mode", choices=("ol", "cl", "cl-noa", "all"), default="all")
    ex.add_argument("--repeat", type=int, default=1, help="runs per mode, each a new noise seed")
    ex.add_argument("--json", action="store_true")
    ex.add_argument("--plot", metavar="DIR", help="write figures like Figs. 10, 12, 13 here")
    ex.add_argument("--list", action="store_true", help="list the shipped scenarios")
    ex.add_argument(
        "--record",
        metavar="FILE",
        help="record each run as an MCAP session (-MODE-SEED added for several)",
    )
    ex.add_argument("--config", metavar="FILE")
    ex.set_defaults(func=cmd_experiment)

    si = sub.add_parser("sim", help="simulated devices, standalone")
    si_sub = si.add_subparsers(dest="device", required=True, parser_class=_Parser)
    sint = si_sub.add_parser("interrogator", help="send interrogator datagrams over UDP")
    sint.add_argument("--rate", type=float, default=1000.0, help="samples per second")
    sint.add_argument("--port", type=int, required=True)
    sint.add_argument("--host", default="127.0.0.1")
    sint.add_argument("--duration", type=float, default=None, help="seconds (default: forever)")
    sint.add_argument("--seed", type=int, default=0)
    sint.add_argument("--config", metavar="FILE")
    sint.set_defaults(func=cmd_sim_interrogator)

    sv = sub.add_parser(
        "serve", help="start the console (FastAPI + viser) on the simulated testbed"
    )
    sv.add_argument("--host", default="127.0.0.1")
    sv.add_argument("--port", type=int, default=8000)
    sv.add_argument("--viser-port", type=int, default=8080, help="0: no 3-D view")
    sv.add_argument("--config", metavar="FILE", help="TOML (manipulator and [devices])")
    sv.add_argument("--data-dir", default="recordings/data", help="sessions are recorded here")
    sv.add_argument("--token", default=None, help="access token (needed off loopback)")
    sv.add_argument("--operator", default=os.environ.get("USER", "operator"))
    sv.add_argument("--rate", type=float, default=None, help="loop rate, Hz (overrides the config)")
    sv.set_defaults(func=_serve_cli("cmd_serve"))
    rp = sub.add_parser("replay", help="Table II metrics of a recorded session (.mcap)")
    rp.add_argument("file", metavar="FILE")
    rp.add_argument("--json", action="store_true")
    rp.set_defaults(func=_serve_cli("cmd_replay"))
    rc = sub.add_parser(
        "recover", help="finish a session file a crash left open (complete, indexed, in place)"
    )
    rc.add_argument("file", metavar="FILE")
    rc.add_argument("--json", action="store_true")
    rc.set_defaults(func=_serve_cli("cmd_recover"))

    be = sub.add_parser("bench", help="benchmarks against named baselines")
    be_sub = be.add_subparsers(dest="what", required=True, parser_class=_Parser)
    bs = be_sub.add_parser("statics", help="rigid-link statics vs scipy fsolve")
    bs.add_argument("--json", action="store_true")
    bs.add_argument("--repeats", type=int, default=200)
    bs.set_defaults(func=cmd_bench_statics)
    bf = be_sub.add_parser("fbg", help="FBG reconstruction samples/s vs per-sample loops")
    bf.add_argument("--json", action="store_true")
    bf.add_argument("--repeats", type=int, default=3)
    bf.set_defaults(func=cmd_bench_fbg)
    bc = be_sub.add_parser("control", help="per-tick sense + control + tendon model")
    bc.add_argument("--json", action="store_true")
    bc.add_argument("--ticks", type=int, default=3000)
    bc.set_defaults(func=cmd_bench_control)
    bst = be_sub.add_parser("steering", help="random drawn paths, closed loop, simulated testbed")
    bst.add_argument("--paths", type=int, default=100)
    bst.add_argument("--seed", type=int, default=0)
    bst.add_argument("--obstacles", default="none", help="none | static | moving")
    bst.add_argument("--config", metavar="FILE")
    bst.add_argument("--json", action="store_true")
    bst.set_defaults(func=cmd_bench_steering)
    bl = be_sub.add_parser("loop", help="the server's loop with clients and recording")
    bl.add_argument("--rate", type=float, default=100.0)
    bl.add_argument("--seconds", type=float, default=10.0)
    bl.add_argument("--clients", type=int, default=3)
    bl.add_argument("--config", metavar="FILE")
    bl.add_argument("--json", action="store_true")
    bl.set_defaults(func=_serve_cli("cmd_bench_loop"))
    bp = be_sub.add_parser("page", help="the console page's plot rate and memory in Chromium")
    bp.add_argument("--clients", type=int, default=3)
    bp.add_argument("--seconds", type=float, default=60.0)
    bp.add_argument("--rate", type=float, default=100.0, help="loop rate, Hz")
    bp.add_argument("--view3d", action="store_true", help="with the embedded 3-D view")
    bp.add_argument(
        "--pin-browser",
        action="store_true",
        help="keep Chromium off the loop's CPU too (by default it runs where the OS puts it, as "
        "an operator's browser on the same machine does)",
    )
    bp.add_argument("--json", action="store_true")
    bp.set_defaults(func=_page_cli)
    return p


def _serve_cli(name: str) -> Any:
    """Import the server's commands only when one runs (FastAPI/viser cost start-up time)."""

    def run(args: argparse.Namespace) -> int:
        from server import serve_cli

        try:
            return int(getattr(serve_cli, name)(args))
        except serve_cli.ServeError as e:
            raise CliError(str(e)) from e

    return run


def _page_cli(args: argparse.Namespace) -> int:
    from server import bench_page, serve_cli

    try:
        return bench_page.cmd_bench_page(args)
    except serve_cli.ServeError as e:
        raise CliError(str(e)) from e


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
