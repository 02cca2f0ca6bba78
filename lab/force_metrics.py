"""The tip-force estimate of a headless run against the simulated force sensor (§VI-D, Fig. 14).

Per tick: the loop's estimate (core/force.py) and the truth (the sum of the external forces the
simulated testbed solved with, drivers/sim/loaded.py), each split along its own tip frame:
axial = −F·t (pushing on the tip: > 0), lateral = F·n (n: t turned toward +x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.so3 import Array
from drivers.sim.closed_loop import Tick

__all__ = ["ForceTrace", "force_metrics"]

#: the comparison figure's filter: the paper's tared E·A·ε₀, a moving average over this long
UNCOMPENSATED_WINDOW_S = 0.2


@dataclass
class ForceTrace:
    t_s: list[float] = field(default_factory=list)
    axial_N: list[float] = field(default_factory=list)
    axial_sigma_N: list[float] = field(default_factory=list)
    lateral_N: list[float] = field(default_factory=list)
    lateral_sigma_N: list[float] = field(default_factory=list)
    in_contact: list[bool] = field(default_factory=list)
    true_axial_N: list[float] = field(default_factory=list)
    true_lateral_N: list[float] = field(default_factory=list)
    true_contact: list[bool] = field(default_factory=list)
    paper_axial_N: list[float] = field(default_factory=list)  # E·A·ε₀, tension positive
    magnitude_N: list[float] = field(default_factory=list)

    def add(self, tick: Tick) -> None:
        fe = tick.force
        if fe is None:
            return
        pts = tick.shape.points_mm
        t = pts[-1] - pts[-2]
        t = t / np.linalg.norm(t)
        tx, tz = float(t[0]), float(t[2])
        F = tick.shape.contact_force_N
        self.t_s.append(tick.t_s)
        self.axial_N.append(fe.axial_N)
        self.axial_sigma_N.append(fe.axial_sigma_N)
        self.lateral_N.append(fe.lateral_N)
        self.lateral_sigma_N.append(fe.lateral_sigma_N)
        self.in_contact.append(fe.in_contact)
        self.true_axial_N.append(-(F[0] * tx + F[2] * tz))
        self.true_lateral_N.append(F[0] * tz - F[2] * tx)
        self.true_contact.append(bool(tick.shape.contacts))
        self.paper_axial_N.append(fe.paper_axial_N)
        self.magnitude_N.append(fe.magnitude_N)

    def arrays(self) -> dict[str, Array]:
        return {k: np.asarray(v, dtype=float) for k, v in self.__dict__.items()}

    def uncompensated_axial_N(self) -> Array:
        """The paper's way for comparison: −E·A·ε₀ at the distal station, tared on the run's
        first 0.5 s (before any contact), moving-averaged over ``UNCOMPENSATED_WINDOW_S``."""
        a = self.arrays()
        t, f = a["t_s"], -a["paper_axial_N"]
        first = t <= t[0] + 0.5
        f = f - np.nanmean(f[first])
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        n = max(1, round(UNCOMPENSATED_WINDOW_S / dt))
        c = np.concatenate([[0.0], np.cumsum(np.nan_to_num(f))])
        k = np.arange(f.size)
        lo = np.maximum(0, k + 1 - n)
        out = (c[k + 1] - c[lo]) / (k + 1 - lo)  # causal: the last n samples (fewer at first)
        return np.asarray(out, dtype=float)


def _rmse(e: Array) -> float:
    return float(np.sqrt(np.mean(e * e))) if e.size else math.nan


def force_metrics(trace: ForceTrace) -> dict[str, Any]:
    """The issue's figures of one run: errors against the simulated truth (N), the mean |F| of
    the samples with no contact, the delay from the first touch to the alarm, and the share of
    (sample, component) pairs whose truth lies within the estimate's ±2σ (axial and lateral)."""
    a = trace.arrays()
    if a["t_s"].size == 0:
        return {}
    ea = a["axial_N"] - a["true_axial_N"]
    el = a["lateral_N"] - a["true_lateral_N"]
    free = a["true_contact"] < 0.5
    inside = np.concatenate(
        [np.abs(ea) <= 2 * a["axial_sigma_N"], np.abs(el) <= 2 * a["lateral_sigma_N"]]
    )
    out: dict[str, Any] = {
        "axial_rmse_N": _rmse(ea),
        "axial_max_error_N": float(np.max(np.abs(ea))),
        "lateral_rmse_N": _rmse(el),
        "lateral_max_error_N": float(np.max(np.abs(el))),
        "free_space_mean_abs_N": float(np.mean(a["magnitude_N"][free])) if free.any() else None,
        "coverage_2sigma": float(np.mean(inside)),
        "contact_detect_delay_ms": None,
        "force_at_detection_N": None,
        "false_contact_ms": 0.0,
        "axial_uncompensated_rmse_N": _rmse(trace.uncompensated_axial_N() - a["true_axial_N"]),
        "peak_true_force_N": float(np.max(np.hypot(a["true_axial_N"], a["true_lateral_N"]))),
    }
    t = a["t_s"]
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    touch = np.flatnonzero(~free)
    if touch.size:
        first = int(touch[0])
        alarm = np.flatnonzero(a["in_contact"][first:] > 0.5)
        out["contact_detect_delay_ms"] = (
            round(1000.0 * float(t[first + alarm[0]] - t[first]), 1) if alarm.size else None
        )
        # the true force when the alarm rose: what the estimate could resolve
        out["force_at_detection_N"] = (
            float(np.hypot(a["true_axial_N"], a["true_lateral_N"])[first + alarm[0]])
            if alarm.size
            else None
        )
    out["false_contact_ms"] = round(1000.0 * dt * float(np.sum((a["in_contact"] > 0.5) & free)), 1)
    return out
