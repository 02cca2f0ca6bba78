"""``tendril experiment`` and ``tendril bench …``: the lab's runs (:mod:`lab`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from cli.common import CliError, Parser, at_least, bar, json_out, manipulator_of, preset_option


def cmd_experiment(args: argparse.Namespace) -> int:
    from core.scenario import check_feasible, list_scenarios, load_scenario
    from lab.experiment import run_scenario, summarize

    if args.list:
        for name in list_scenarios():
            sc = load_scenario(name, manipulator_of(args))
            print(f"{name:<20} {sc.kind:<10} {sc.description}")
        return 0
    if not args.scenario:
        raise CliError("SCENARIO: give a shipped scenario's name or a file (see --list)")
    at_least(args, "repeat", 1)
    manip = manipulator_of(args)
    manip.check_steerable()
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
                bar(label, (k + f) / total)

            runs[mode].append(run_scenario(manip, sc, mode, seed, progress=progress))
            k += 1
    bar("done", 1.0)
    sys.stderr.write("\n")
    if args.record:
        from lab.experiment import record_run
        from server.channels import CHANNELS  # the console's channels: one file format

        target = Path(args.record)
        several = sum(len(r) for r in runs.values()) > 1
        for mode_runs in runs.values():
            for r in mode_runs:
                f = (
                    target.with_name(f"{target.stem}-{r.mode}-{r.seed}{target.suffix or '.mcap'}")
                    if several
                    else target
                )
                record_run(r, f, sc.manipulator(manip), sc, CHANNELS)
                print(f"session recorded to {f}", file=sys.stderr)
    key = "validation" if sc.kind == "validation" else None
    table = {(key or m): summarize(r) for m, r in runs.items()}
    if args.plot:
        from lab.plots import plot_tracking, plot_validation

        folder = Path(args.plot)
        if sc.kind == "validation":
            paths = plot_validation(runs["ol"][0], folder)
        else:
            paths = plot_tracking(
                {m: r[0] for m, r in runs.items()}, sc, sc.control.avoidance_distance_mm, folder
            )
            if not sc.loads.empty:  # a scenario the shaft can touch: Fig. 14-style panels
                from lab.plots import plot_force

                paths += plot_force({m: r[0] for m, r in runs.items()}, sc.name, folder)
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


def cmd_bench_statics(args: argparse.Namespace) -> int:
    from lab.bench import bench_statics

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


def cmd_bench_pdo(args: argparse.Namespace) -> int:
    from lab.bench_pdo import bench_pdo

    at_least(args, "frames", 100)
    at_least(args, "repeats", 1)
    res = bench_pdo(frames=args.frames, repeats=args.repeats)
    if args.json:
        print(json.dumps(res))
        return 0
    print(
        f"CiA 402 PDOs per frame, Tendril's codec vs canopen's PdoMap (medians of "
        f"{res['repeats']} × {res['frames']} frames, python-can virtual bus)"
    )
    for what, key in (("RPDO1 encode + send", "rpdo"), ("TPDO1 decode", "tpdo")):
        ours, base, ratio = res[f"{key}_us"], res[f"{key}_canopen_us"], res[f"ratio_{key}"]
        print(f"  {what:<20} {ours:7.2f} µs   canopen {base:7.2f} µs   ratio {ratio:5.2f}x")
    print(
        f"  canopen's extra per 1 kHz tick, 5 drives: {res['extra_us_per_tick_5_drives']:.0f} µs; "
        f"same bytes: {'yes' if res['same_bytes'] else 'NO'}"
    )
    return 0 if res["same_bytes"] else 1


def cmd_bench_fbg(args: argparse.Namespace) -> int:
    from lab.bench import bench_fbg

    at_least(args, "repeats", 1)
    res = bench_fbg(repeats=args.repeats)
    if json_out(args, res):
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
    print(
        f"  tip force (actuation-aware, core/force.py) {res['force_per_s']:10.0f} samples/s   "
        f"{res['ratio']['force_vs_model']:.1f}x the model method's fit"
    )
    return 0


def cmd_bench_control(args: argparse.Namespace) -> int:
    from lab.bench import bench_control

    at_least(args, "ticks", 100)
    res = bench_control(ticks=args.ticks)
    if json_out(args, res):
        return 0
    print(
        f"control tick (sense + control + tendon model), {res['links']} links, {res['ticks']} ticks"
    )
    print(f"  Tendril   p50 {res['tick_p50_ms']:.3f} ms   p99 {res['tick_p99_ms']:.3f} ms")
    print(f"  baseline  p50 {res['baseline_p50_ms']:.3f} ms   ({res['baseline_name']})")
    print(f"  ratio     {res['ratio']:.1f}x")
    print(
        f"  tip-force estimate (after the write)  p50 {res['force_p50_ms']:.3f} ms   p99 "
        f"{res['force_p99_ms']:.3f} ms; busy with it p99: every tick (≤ 100 Hz) "
        f"{res['busy_with_force_p99_ms']:.3f} ms, every 10th (1 kHz) "
        f"{res['busy_force_every_10th_p99_ms']:.3f} ms"
    )
    return 0


def cmd_bench_steering(args: argparse.Namespace) -> int:
    from lab.bench_steering import OBSTACLE_SETTINGS, bench_steering

    at_least(args, "paths", 1)
    if args.obstacles not in OBSTACLE_SETTINGS:
        raise CliError(f"--obstacles: must be one of {', '.join(OBSTACLE_SETTINGS)}")
    manip = manipulator_of(args)
    manip.check_steerable()
    res = bench_steering(
        manip,
        args.paths,
        args.seed,
        args.obstacles,
        progress=lambda f: bar(f"{args.obstacles} paths", f),
    )
    sys.stderr.write("\n")
    if json_out(args, res):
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
    print(
        f"  testbed preview: {fmt(res['testbed_preview_x_real_time_p50'])}× real time p50 "
        f"({fmt(res['testbed_preview_x_real_time_p5'])}× p5); "
        f"{fmt(res['testbed_preview_ms_p95_upto_30s'])} ms p95 for the "
        f"{res['testbed_preview_paths_upto_30s']} paths up to 30 s"
    )
    for why, count in res["rejected_reasons"].items():
        print(f"  rejected: {count} × {why}")
    return 0


def _page_cli(args: argparse.Namespace) -> int:
    from lab import bench_page

    return bench_page.cmd_bench_page(args)


def _loop_cli(args: argparse.Namespace) -> int:
    from lab import bench_loop

    return bench_loop.cmd_bench_loop(args)


def _apply_cli(args: argparse.Namespace) -> int:
    from lab import bench_apply

    return bench_apply.cmd_bench_apply(args)


def _alarms_cli(args: argparse.Namespace) -> int:
    from lab import bench_alarms

    return bench_alarms.cmd_bench_alarms(args)


def add_commands(sub: Any) -> None:
    """This area's subcommands, on the ``tendril`` parser's ``sub``."""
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
    preset_option(ex)
    ex.set_defaults(func=cmd_experiment)
    be = sub.add_parser("bench", help="benchmarks against named baselines")
    be_sub = be.add_subparsers(dest="what", required=True, parser_class=Parser)
    bs = be_sub.add_parser("statics", help="rigid-link statics vs scipy fsolve")
    bs.add_argument("--json", action="store_true")
    bs.add_argument("--repeats", type=int, default=200)
    bs.set_defaults(func=cmd_bench_statics)
    bf = be_sub.add_parser("fbg", help="FBG reconstruction samples/s vs per-sample loops")
    bf.add_argument("--json", action="store_true")
    bf.add_argument("--repeats", type=int, default=3)
    bf.set_defaults(func=cmd_bench_fbg)
    bpd = be_sub.add_parser("pdo", help="the drives' PDO codec vs canopen's PdoMap")
    bpd.add_argument("--json", action="store_true")
    bpd.add_argument("--frames", type=int, default=20_000)
    bpd.add_argument("--repeats", type=int, default=5)
    bpd.set_defaults(func=cmd_bench_pdo)
    bc = be_sub.add_parser("control", help="per-tick sense + control + tendon model")
    bc.add_argument("--json", action="store_true")
    bc.add_argument("--ticks", type=int, default=3000)
    bc.set_defaults(func=cmd_bench_control)
    bst = be_sub.add_parser("steering", help="random drawn paths, closed loop, simulated testbed")
    bst.add_argument("--paths", type=int, default=100)
    bst.add_argument("--seed", type=int, default=0)
    bst.add_argument("--obstacles", default="none", help="none | static | moving")
    bst.add_argument("--config", metavar="FILE")
    preset_option(bst)
    bst.add_argument("--json", action="store_true")
    bst.set_defaults(func=cmd_bench_steering)
    bl = be_sub.add_parser("loop", help="the server's loop with clients and recording")
    bl.add_argument("--rate", type=float, default=100.0)
    bl.add_argument("--seconds", type=float, default=10.0)
    bl.add_argument("--clients", type=int, default=3)
    bl.add_argument("--config", metavar="FILE")
    bl.add_argument("--json", action="store_true")
    bl.set_defaults(func=_loop_cli)
    bap = be_sub.add_parser(
        "apply", help="Apply's testbed preview with the console running, against it alone"
    )
    bap.add_argument("--paths", type=int, default=10, help="drawn paths applied")
    bap.add_argument("--seed", type=int, default=0)
    bap.add_argument("--max-s", type=float, default=30.0, help="the paths' longest run time, s")
    bap.add_argument("--json", action="store_true")
    bap.set_defaults(func=_apply_cli)
    ba = be_sub.add_parser(
        "alarms", help="tip-force false alarms in free space on the served console, busy machine"
    )
    ba.add_argument("--runs", type=int, default=20, help="runs each of Case I and Case II")
    ba.add_argument("--paths", type=int, default=10, help="drawn paths (applied ones)")
    ba.add_argument("--busy", type=int, default=2, help="busy loops beside the console")
    ba.add_argument("--seed", type=int, default=0)
    ba.add_argument(
        "--no-indent", dest="indent", action="store_false", help="skip force-indent's delay"
    )
    ba.add_argument("--json", action="store_true")
    ba.set_defaults(func=_alarms_cli)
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
