"""``tendril bench steering``: random drawn paths, each run closed loop on the simulated testbed.

What an operator does in the page, N times over: a start insertion, 3–6 waypoints inside the
reachable workspace (spline or polyline), a speed of 2–8 mm/s, the console's default gains
(``ControlSettings``: K = 50/s, v_m = 500 mm/s, ε = 5 mm), optionally one obstacle near the
motion (``static``) or one moving toward the shaft (``moving``). Each path is checked and
previewed as the console does before Apply (core/preview.py: plan + the controller on the
model; then, with ``control.preview_on_testbed``, the run on the testbed's friction model
without FBG noise, drivers/sim/closed_loop.py); a rejected path is counted with its reason;
every accepted one runs closed loop (``cl``) on the simulated testbed (tendon friction, FBG
noise) headless, faster than real time.

Reported (``--json``): paths, within_paper (mean ≤ 0.3 mm and max ≤ 1.5 mm, the paper's
Table II closed-loop level), diverged (max > 5 mm), collided (the simulation's true backbone
inside an obstacle), rejected with their reasons, the error percentiles over the runs, and how
well the preview Apply decides by predicted each run's max error (the testbed's when on; the
model's alone beside it) and how long each took.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from typing import Any

import numpy as np

from core.errors import ParameterError
from core.params import Manipulator
from core.planner import planner_for
from core.preview import apply_previews
from core.reduced import ReducedModel
from core.scenario import Scenario, check_feasible, scenario_from_dict
from drivers.sim.closed_loop import testbed_preview
from lab.experiment import run_scenario

__all__ = ["OBSTACLE_SETTINGS", "bench_steering", "random_scenario"]

OBSTACLE_SETTINGS = ("none", "static", "moving")
WITHIN_PAPER_MEAN_MM, WITHIN_PAPER_MAX_MM, DIVERGED_MM = 0.3, 1.5, 5.0


def _waypoints(rng: np.random.Generator, model: ReducedModel, q1: float) -> list[list[float]]:
    """3–6 waypoints, the first at the tip of the start pose, each reachable with bends within
    ±60° and 8–45 mm from the previous one."""
    L = model.chain.length_mm
    n = int(rng.integers(3, 7))
    wps = [[0.0, L + q1]]
    while len(wps) < n:
        q = np.array([q1 + rng.uniform(-5.0, 15.0), *np.radians(rng.uniform(-60, 60, 2))])
        q[0] = max(q[0], 0.0)
        tip = model.planar_xz(q)[-1]
        gap = math.hypot(tip.real - wps[-1][0], tip.imag - wps[-1][1])
        if 8.0 < gap < 45.0:
            wps.append([round(float(tip.real), 1), round(float(tip.imag), 1)])
    return wps


def _obstacle(
    rng: np.random.Generator, manip: Manipulator, sc: Scenario, q1: float, moving: bool
) -> dict[str, Any] | None:
    """One circle near the motion: beside the planned backbone at a random time (2–12 mm
    off it), clear of the start shaft and of the path; moving ones start farther off and come
    toward the backbone at 0.5–2 mm/s."""
    assert sc.path is not None
    try:
        plan = planner_for(manip).plan(sc.path, [q1, 0.0, 0.0])
    except ParameterError:
        return None
    model = ReducedModel(manip, manip.control.links)
    L = model.chain.length_mm
    P = sc.path.points_mm[:, [0, 2]]
    for _ in range(50):
        k = int(rng.integers(0, len(plan.s_mm)))
        Z = model.planar_xz(plan.q[k])
        j = int(rng.integers(3, len(Z) - 2))
        tangent = Z[j + 1] - Z[j - 1]
        normal = 1j * tangent / abs(tangent) * (1 if rng.random() < 0.5 else -1)
        r = float(rng.uniform(8.0, 25.0))
        gap = float(rng.uniform(2.0, 12.0))
        speed = float(rng.uniform(0.5, 2.0)) if moving else 0.0
        t_near = sc.path.dwell_start_s + plan.s_mm[k] / sc.path.speed_mm_per_s
        c = Z[j] + normal * (r + gap + speed * t_near)
        v = -normal * speed
        # clear of the straight start shaft and of the drawn path (the tip must pass)
        if abs(c.real) < r + 3.0 and -r - 3.0 < c.imag - q1 < L + r + 3.0:
            continue
        if np.min(np.hypot(P[:, 0] - c.real, P[:, 1] - c.imag)) < r + 3.0:
            continue
        ob: dict[str, Any] = {
            "shape": "circle",
            "center_mm": [round(c.real, 1), round(c.imag, 1)],
            "radius_mm": round(r, 1),
            "name": "moving" if moving else "static",
        }
        if moving:
            ob["velocity_mm_per_s"] = [round(v.real, 2), round(v.imag, 2)]
        return ob
    return None


def random_scenario(
    rng: np.random.Generator, manip: Manipulator, obstacles: str = "none"
) -> dict[str, Any]:
    """One random drawn path as a scenario file's content."""
    model = ReducedModel(manip, manip.control.links)
    q1 = float(rng.choice([0.0, 5.0, 10.0, 20.0]))
    data: dict[str, Any] = {
        "name": "drawn",
        "start": {"insertion_mm": q1},
        "trajectory": {
            "type": "spline" if rng.random() < 0.5 else "polyline",
            "waypoints_mm": _waypoints(rng, model, q1),
            "speed_mm_per_s": round(float(rng.uniform(2.0, 8.0)), 2),
            "dwell_s": [1.0, 1.0],
        },
        "obstacles": [],
    }
    if obstacles != "none":
        sc = scenario_from_dict(data, manip)
        ob = _obstacle(rng, manip, sc, q1, obstacles == "moving")
        if ob is not None:
            data["obstacles"] = [ob]
    return data


def bench_steering(
    manip: Manipulator,
    paths: int = 100,
    seed: int = 0,
    obstacles: str = "none",
    progress: Any = None,
) -> dict[str, Any]:
    """Run ``paths`` random drawn paths; the figures of the module docstring."""
    if obstacles not in OBSTACLE_SETTINGS:
        raise ParameterError("--obstacles", f"must be one of {', '.join(OBSTACLE_SETTINGS)}")
    rng = np.random.default_rng(seed)
    rows: list[dict[str, Any]] = []
    reasons: Counter[str] = Counter()
    for k in range(paths):
        data = random_scenario(rng, manip, obstacles)
        data["name"] = f"drawn-{seed}-{k}"
        row: dict[str, Any] = {"scenario": data}
        sc = scenario_from_dict(data, manip)
        m = sc.manipulator(manip)
        t0 = time.perf_counter()
        try:
            plan = check_feasible(sc, m)
            assert sc.path is not None
            # as the console's Apply decides: the model's preview, then the testbed's
            pvs = apply_previews(
                m, sc.path, sc.insertion_mm, sc.obstacles, "cl", plan, testbed=testbed_preview
            )
            testbed_ms = pvs.testbed.elapsed_ms if pvs.testbed is not None else 0.0
            row["preview_ms"] = 1000.0 * (time.perf_counter() - t0) - testbed_ms
            if pvs.testbed is not None:
                row["testbed_preview_ms"] = testbed_ms
                row["duration_s"] = sc.path.duration_s
            if (failed := pvs.failed) is not None:
                code = failed.code or "invalid"
                text = (failed.error or "").removeprefix("trajectory: ")
                raise ParameterError("trajectory", text, code)
            row["model_preview_max_error_mm"] = pvs.model.max_error_mm
        except ParameterError as e:
            row["rejected"] = str(e)
            reasons[e.code] += 1  # the kind (core.errors.PlanFailure), not the text
            rows.append(row)
            if progress:
                progress((k + 1) / paths)
            continue
        res = run_scenario(manip, sc, "cl", seed=k).metrics()
        row.update(res)
        row["preview_max_error_mm"] = pvs.predicted_max_error_mm
        rows.append(row)
        if progress:
            progress((k + 1) / paths)
    return summarize_steering(rows, reasons, paths)


def summarize_steering(
    rows: list[dict[str, Any]], reasons: Counter[str], paths: int
) -> dict[str, Any]:
    ran = [r for r in rows if "rejected" not in r]
    mean = np.array([r["mean_error_mm"] for r in ran]) if ran else np.zeros(0)
    mx = np.array([r["max_error_mm"] for r in ran]) if ran else np.zeros(0)
    pdiff = np.array([abs(r["preview_max_error_mm"] - r["max_error_mm"]) for r in ran])
    mdiff = np.array([abs(r["model_preview_max_error_mm"] - r["max_error_mm"]) for r in ran])
    pms = np.array([r["preview_ms"] for r in rows if "preview_ms" in r])
    tms = np.array([r["testbed_preview_ms"] for r in rows if "testbed_preview_ms" in r])
    timed = [r for r in rows if "testbed_preview_ms" in r and "duration_s" in r]
    # the testbed preview against real time (its baseline: the run it predicts takes the path's
    # duration), and its wall time for the paths up to 30 s (issue 29: ≤ 1 s at p95)
    speed = np.array([1000.0 * r["duration_s"] / max(r["testbed_preview_ms"], 1e-9) for r in timed])
    short = np.array([r["testbed_preview_ms"] for r in timed if r["duration_s"] <= 30.0])

    def pct(a: np.ndarray, p: float) -> float | None:
        return float(np.percentile(a, p)) if a.size else None

    return {
        "paths": paths,
        "ran": len(ran),
        "within_paper": int(np.sum((mean <= WITHIN_PAPER_MEAN_MM) & (mx <= WITHIN_PAPER_MAX_MM))),
        "diverged": int(np.sum(mx > DIVERGED_MM)),
        "collided": sum(bool(r.get("collided")) for r in ran),
        "rejected": len(rows) - len(ran),
        "rejected_reasons": dict(reasons),
        "mean_error_mm_p50": pct(mean, 50),
        "max_error_mm_p95": pct(mx, 95),
        "preview_max_error_diff_mm_p95": pct(pdiff, 95),
        "preview_ms_p95": pct(pms, 95),
        # the preview Apply decides by is the testbed's (when on); the model's alone, to compare
        "model_preview_max_error_diff_mm_p95": pct(mdiff, 95),
        "testbed_preview_ms_p95": pct(tms, 95),
        "testbed_preview_ms_p95_upto_30s": pct(short, 95),
        "testbed_preview_paths_upto_30s": int(short.size),
        "testbed_preview_x_real_time_p50": pct(speed, 50),
        "testbed_preview_x_real_time_p5": pct(speed, 5),
        "runs": [
            {
                "scenario": r["scenario"]["name"],
                **(
                    {"rejected": r["rejected"]}
                    if "rejected" in r
                    else {
                        k: r[k]
                        for k in (
                            "mean_error_mm",
                            "max_error_mm",
                            "preview_max_error_mm",
                            "min_obstacle_distance_mm",
                            "collided",
                        )
                    }
                ),
            }
            for r in rows
        ],
        "worst": _worst(ran),
        "worst_max_error_mm": max((r["max_error_mm"] for r in ran), default=None),
    }


def _worst(ran: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The scenario file of the run with the largest max error, as it is: saved alone (``jq
    .worst``) it is what ``tendril experiment FILE`` runs to reproduce it; its description says
    what the bench measured."""
    if not ran:
        return None
    w = max(ran, key=lambda r: r["max_error_mm"])
    scenario = dict(w["scenario"])
    scenario["description"] = (
        f"the worst run of tendril bench steering: max error {w['max_error_mm']:.3f} mm, "
        f"mean {w['mean_error_mm']:.3f} mm (closed loop). {scenario.get('description', '')}"
    ).strip()
    return scenario
