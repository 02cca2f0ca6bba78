"""Benchmarks: each prints a ratio against a named baseline measured in the same run.

Noisy shared machines: every figure is a median over many repeats.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from core.loads import Loads, PointForce, PointMoment
from core.params import testbed
from core.rigid_link import Chain
from core.statics import RigidLinkStatics

_OMEGA = 2 * np.pi * 0.1  # the paper's 0.1 Hz validation motion (§VI-B)


def _loads(t_s: float, length_mm: float, s1_mm: float) -> Loads:
    """3-D loading at time t: segment moments swinging at 0.1 Hz, a constant oblique tip force."""
    c, s = np.cos(_OMEGA * t_s), np.sin(_OMEGA * t_s)
    return Loads(
        (
            PointMoment(s1_mm, (40.0 * s, 150.0 * c, 0.0)),
            PointMoment(length_mm, (-25.0 * s, -125.0 * c, 0.0)),
        ),
        (PointForce(length_mm, (0.1, 0.05, -0.1)),),
    )


def bench_statics(repeats: int = 200, rate_hz: float = 1000.0, links: int = 20) -> dict[str, Any]:
    """Rigid-link statics (analytic Jacobian, Newton/chord) against scipy's ``fsolve`` with its
    finite-difference Jacobian on the same residual.

    * warm: each tick of a 1 kHz loop starts from the previous tick's solution;
    * cold: from the straight configuration;
    * fsolve (baseline): MINPACK hybrd from the same warm start, and from straight.
    """
    from scipy.optimize import fsolve

    if repeats < 10:
        raise ValueError(f"repeats must be >= 10, got {repeats}")
    manip = testbed()
    L, s1 = manip.length_mm, manip.segment_ends_mm[0]
    chain = Chain.from_manipulator(manip, links)
    times = [k / rate_hz for k in range(repeats + 1)]
    solver = RigidLinkStatics(chain, _loads(times[0], L, s1))
    prev = solver.solve().a
    warm_ms, solutions = [], [prev]
    for t in times[1:]:
        sol = solver.solve(_loads(t, L, s1), a0=prev)
        warm_ms.append(sol.solve_s * 1e3)
        prev = sol.a
        solutions.append(prev)

    n_base = max(10, repeats // 10)
    cold_ms = []
    for t in times[1 : n_base + 1]:
        cold = RigidLinkStatics(chain, _loads(t, L, s1))
        t0 = time.perf_counter()
        cold.solve()
        cold_ms.append((time.perf_counter() - t0) * 1e3)

    fs_warm, fs_cold, worst = [], [], 0.0
    base = RigidLinkStatics(chain, _loads(times[0], L, s1))
    for k, t in enumerate(times[1 : n_base + 1], start=1):
        base.set_loads(_loads(t, L, s1))
        t0 = time.perf_counter()
        x = fsolve(base.residual, solutions[k - 1].ravel(), xtol=1e-8)
        fs_warm.append((time.perf_counter() - t0) * 1e3)
        worst = max(worst, float(np.max(np.abs(x - solutions[k].ravel()))))
        t0 = time.perf_counter()
        fsolve(base.residual, np.zeros(2 * chain.n_joints), xtol=1e-8)
        fs_cold.append((time.perf_counter() - t0) * 1e3)

    warm = float(np.median(warm_ms))
    fsw = float(np.median(fs_warm))
    fsc = float(np.median(fs_cold))
    return {
        "links": links,
        "samples": repeats,
        "warm_ms": warm,
        "warm_p90_ms": float(np.percentile(warm_ms, 90)),
        "cold_ms": float(np.median(cold_ms)),
        "fsolve_ms": fsw,
        "fsolve_cold_ms": fsc,
        "ratio": fsw / warm,
        "ratio_cold_fsolve": fsc / warm,
        "max_solution_difference_rad": worst,
    }
