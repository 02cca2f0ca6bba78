"""``tendril bench apply``: Apply's testbed preview with the console running, against the same
previews alone.

Drawn paths (``tendril bench steering``'s random paths, seed ``--seed``, those that start at
insertion 0 and run at most ``--max-s`` seconds) are applied to ``tendril serve`` (its own
process, the simulated testbed, recording on, no page) as the page applies them: the page's
model preview first (``POST /api/trajectory/preview``), then ``PUT /api/trajectory``. For each:
the testbed preview's own time (``testbed_preview.elapsed_ms`` of Apply's answer; a refused
path's answer has none, its Apply's wall time stands for it), as a multiple of real time (the
path's duration over it), and Apply's wall time.

The baseline, measured in the same run: the same paths' testbed previews in this process
before the console starts (``drivers.sim.closed_loop.testbed_preview``, as the console's worker
calls it), i.e. what the machine does without the console beside it. The loop's overruns over
the Applies are printed: a preview must take only what the loop leaves.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from core.params import Manipulator, testbed
from core.scenario import check_feasible, scenario_from_dict
from drivers.sim.closed_loop import testbed_preview
from lab.bench_steering import random_scenario
from lab.served import BenchError, serve_process

__all__ = ["cmd_bench_apply", "drawn_bodies"]


def drawn_bodies(
    manip: Manipulator, n: int, seed: int, max_s: float
) -> list[tuple[dict[str, Any], float]]:
    """``n`` drawn paths as Apply's bodies, with their run time (s): the steering bench's
    random paths that start straight at insertion 0, pass the plan and last at most ``max_s``."""
    rng = np.random.default_rng(seed)
    out: list[tuple[dict[str, Any], float]] = []
    for _ in range(50 * n):
        if len(out) == n:
            break
        data = random_scenario(rng, manip, "none")
        if data["start"]["insertion_mm"] != 0.0:
            continue
        sc = scenario_from_dict(data, manip)
        if sc.path is None or sc.path.duration_s > max_s:
            continue
        try:
            check_feasible(sc, sc.manipulator(manip))
        except ValueError:
            continue  # refused by the plan: no testbed preview to time
        t = data["trajectory"]
        body = {
            "waypoints_mm": t["waypoints_mm"],
            "kind": t["type"],
            "speed_mm_per_s": t["speed_mm_per_s"],
            "dwell_s": t["dwell_s"],
        }
        out.append((body, float(sc.path.duration_s)))
    if len(out) < n:
        raise BenchError(f"only {len(out)} of {n} drawn paths up to {max_s:g} s pass the plan")
    return out


def _alone_ms(manip: Manipulator, body: dict[str, Any]) -> float:
    """The testbed preview of Apply's ``body`` in this process (the baseline), ms."""
    data = {
        "name": "drawn",
        "trajectory": {
            "type": body["kind"],
            "waypoints_mm": body["waypoints_mm"],
            "speed_mm_per_s": body["speed_mm_per_s"],
            "dwell_s": body["dwell_s"],
        },
    }
    sc = scenario_from_dict(data, manip)
    m = sc.manipulator(manip)
    plan = check_feasible(sc, m)
    assert sc.path is not None
    t0 = time.perf_counter()
    testbed_preview(m, sc.path, sc.insertion_mm, sc.obstacles, "cl", plan)
    return 1000.0 * (time.perf_counter() - t0)


def _pct(a: list[float], p: float) -> float:
    return float(np.percentile(np.array(a), p))


def bench_apply(manip: Manipulator, paths: int, seed: int, max_s: float) -> dict[str, Any]:
    """The figures of the module docstring."""
    bodies = drawn_bodies(manip, paths, seed, max_s)
    _alone_ms(manip, bodies[0][0])  # warm, as the console's worker is warm
    alone = [_alone_ms(manip, b) for b, _ in bodies]
    rows: list[dict[str, Any]] = []
    data_dir = Path(tempfile.mkdtemp(prefix="tendril-bench-apply-"))
    with serve_process(data_dir, manip.control.rate_hz) as (_port, http):
        r = http.post("/api/control")
        r.raise_for_status()
        http.headers["X-Tendril-Secret"] = r.json()["secret"]
        time.sleep(3.0)  # the worker warm, the devices streaming
        overruns0 = http.get("/api/stats").json().get("overruns") or 0
        for (body, dur_s), alone_ms in zip(bodies, alone, strict=True):
            http.post("/api/trajectory/preview", json=body)  # as the page previews a draft
            t0 = time.perf_counter()
            r = http.put("/api/trajectory", json=body)
            wall_ms = 1000.0 * (time.perf_counter() - t0)
            ans = r.json()
            tp = (ans.get("data") or {}).get("testbed_preview") if r.status_code == 200 else None
            if r.status_code not in (200, 422):
                raise BenchError(f"Apply answered {r.status_code}: {r.text[:300]}")
            ms = float(tp["elapsed_ms"]) if tp else wall_ms
            rows.append(
                {
                    "duration_s": dur_s,
                    "accepted": r.status_code == 200,
                    "preview_ms": ms,
                    "alone_ms": alone_ms,
                    "apply_wall_ms": wall_ms,
                }
            )
        overruns = int((http.get("/api/stats").json().get("overruns") or 0) - overruns0)
    x_console = [1000.0 * r["duration_s"] / r["preview_ms"] for r in rows]
    x_alone = [1000.0 * r["duration_s"] / r["alone_ms"] for r in rows]
    return {
        "paths": len(rows),
        "accepted": sum(r["accepted"] for r in rows),
        "max_duration_s": max_s,
        "x_real_time_console_p50": _pct(x_console, 50),
        "x_real_time_console_p5": _pct(x_console, 5),
        "x_real_time_alone_p50": _pct(x_alone, 50),
        "x_real_time_alone_p5": _pct(x_alone, 5),
        "console_over_alone_p50": _pct([r["preview_ms"] / r["alone_ms"] for r in rows], 50),
        "preview_ms_console_p95": _pct([r["preview_ms"] for r in rows], 95),
        "apply_wall_ms_p50": _pct([r["apply_wall_ms"] for r in rows], 50),
        "apply_wall_ms_p95": _pct([r["apply_wall_ms"] for r in rows], 95),
        "loop_overruns": overruns,
        "rows": rows,
    }


def cmd_bench_apply(args: argparse.Namespace) -> int:
    if not 1 <= args.paths <= 200:
        raise BenchError(f"--paths: must be within 1 … 200, got {args.paths}")
    if not 1.0 <= args.max_s <= 600.0:
        raise BenchError(f"--max-s: must be within 1 … 600 s, got {args.max_s:g}")
    out = bench_apply(testbed(), args.paths, args.seed, args.max_s)
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    print(
        f"apply: {out['paths']} drawn paths of at most {args.max_s:g} s "
        f"({out['accepted']} accepted), seed {args.seed}"
    )
    print(
        f"  testbed preview, console running: {out['x_real_time_console_p50']:.1f}× real time "
        f"p50 ({out['x_real_time_console_p5']:.1f}× p5), p95 {out['preview_ms_console_p95']:.0f} ms"
    )
    print(
        f"  baseline, the same previews alone: {out['x_real_time_alone_p50']:.1f}× p50 "
        f"({out['x_real_time_alone_p5']:.1f}× p5); console / alone p50 "
        f"{out['console_over_alone_p50']:.2f}"
    )
    print(
        f"  Apply's wall time p50 {out['apply_wall_ms_p50']:.0f} ms, "
        f"p95 {out['apply_wall_ms_p95']:.0f} ms; loop overruns meanwhile {out['loop_overruns']}"
    )
    return 0
