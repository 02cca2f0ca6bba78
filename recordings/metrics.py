"""Table II metrics of a recorded session (the paper's §VI-C): tracking error between the
reference and the FBG-measured tip, and the obstacle distance of the measured backbone."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["table2_metrics"]


def _tip(t: dict[str, Any]) -> Any:
    """The measured tip (x, z) of a ``/loop/stats`` row or a ``/loop/tick`` snapshot."""
    if t.get("measured_tip_mm"):
        return t["measured_tip_mm"]
    xz = t.get("measured_xz")
    return xz[-1] if xz else None


def table2_metrics(ticks: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """From ``/loop/stats`` rows (every tick) or ``/loop/tick`` snapshots (every tick up to
    100 Hz, decimated above): over the ticks where the loop was running, the mean and
    max ‖reference − measured tip‖ in x–z (mm), the smallest obstacle distance (mm, None
    without obstacles) and whether it went below zero, plus the run's length and timing."""
    run = [t for t in ticks if t.get("state") == "running" and t.get("reference_mm") and _tip(t)]
    out: dict[str, Any] = {
        "ticks": len(ticks),
        "running_ticks": len(run),
        "modes": sorted({t["mode"] for t in run}),
    }
    if not run:
        return out | {
            "mean_error_mm": None,
            "max_error_mm": None,
            "min_obstacle_distance_mm": None,
            "collided": False,
        }
    ref = np.array([t["reference_mm"] for t in run], dtype=float)
    tip = np.array([_tip(t) for t in run], dtype=float)
    err = np.linalg.norm(ref - tip, axis=1)
    dist = [t["obstacle_distance_mm"] for t in run if t.get("obstacle_distance_mm") is not None]
    periods = np.array([t["period_ms"] for t in ticks], dtype=float)
    out.update(
        mean_error_mm=float(err.mean()),
        max_error_mm=float(err.max()),
        min_obstacle_distance_mm=float(min(dist)) if dist else None,
        collided=bool(dist and min(dist) < 0.0),
        duration_s=float(run[-1]["t_run_s"] - run[0]["t_run_s"]),
        period_p50_ms=float(np.median(periods)),
        period_p99_ms=float(np.percentile(periods, 99)),
        overruns=int(ticks[-1].get("overruns", 0)),
    )
    return out
