"""The damped least-squares solvers of the controller (§III-A): the DLS inverse with the
paper's damping (eq. 15), the saturation in the null space (SNS; Flacco, De Luca & Khatib,
ICRA 2012 / IJRR 2015) that keeps each joint within its bounds, and the two-priority solve
that puts not approaching an obstacle before tracking. Fast paths on lists (the 1 kHz tick)
are tested equal to the numpy reference paths."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from core.so3 import Array

__all__ = ["constraint_first", "damping_sq", "dls2", "dls_inverse", "dls_rows", "sns_solve"]


def damping_sq(sigma_min_sq: float, damping_max: float, threshold: float) -> float:
    """λ² of the damped least-squares inverse: λ_max² (1 − (σ_min / σ₀)²) below the threshold
    σ₀, else 0 (Nakamura & Hanafusa; eq. 15's J*). The one definition every DLS here uses."""
    if sigma_min_sq >= threshold * threshold:
        return 0.0
    return damping_max * damping_max * (1.0 - sigma_min_sq / (threshold * threshold))


def dls_inverse(J: Array, damping_max: float, threshold: float) -> tuple[Array, float]:
    """Damped least-squares inverse with damping rising as the smallest singular value falls
    below ``threshold`` (:func:`damping_sq`; eq. 15's J*). Returns (J*, λ²)."""
    JJt = J @ J.T
    m = JJt.shape[0]
    sigma_min_sq = max(float(np.linalg.eigvalsh(JJt)[0]), 0.0) if m else 0.0
    lam2 = damping_sq(sigma_min_sq, damping_max, threshold)
    inv = J.T @ np.linalg.inv(JJt + lam2 * np.eye(m))
    return np.asarray(inv, dtype=float), lam2


def dls2(
    J: Sequence[Sequence[float]], lam_max: float, sig0: float
) -> tuple[list[list[float]], float]:
    """:func:`dls_inverse` for a 2 × n Jacobian in plain floats: (J* as n × 2, λ²)."""
    r0, r1 = J
    a = b = d = 0.0
    for x, y in zip(r0, r1, strict=True):
        a += x * x
        b += x * y
        d += y * y
    tr, det = a + d, a * d - b * b
    smin_sq = max(0.5 * (tr - math.sqrt(max(tr * tr - 4 * det, 0.0))), 0.0)
    lam2 = damping_sq(smin_sq, lam_max, sig0)
    a, d = a + lam2, d + lam2
    det = a * d - b * b
    if det <= 0.0:  # no column left (every joint saturated)
        return [[0.0, 0.0] for _ in r0], lam2
    g00, g01, g11 = d / det, -b / det, a / det
    return [[x * g00 + y * g01, x * g01 + y * g11] for x, y in zip(r0, r1, strict=True)], lam2


def dls_rows(J: list[list[float]], lam_max: float, sig0: float) -> tuple[list[list[float]], float]:
    """DLS inverse (n × m) of an m × n Jacobian given as rows of plain floats."""
    if len(J) == 2:
        return dls2(J, lam_max, sig0)
    inv, lam2 = dls_inverse(np.array(J), lam_max, sig0)
    return inv.tolist(), lam2


def sns_solve(
    J: list[list[float]],
    u: list[float],
    q0_dot: list[float],
    lo: list[float],
    hi: list[float],
    lam_max: float,
    sig0: float,
) -> tuple[list[float], float, float]:
    """Eq. 20 with the saturation in the null space: q̇ = q̇_N + (J W)* (s u − J q̇_N) within
    lo ≤ q̇ ≤ hi. W drops the saturated joints (held at their bound in q̇_N), s ∈ [0, 1] scales
    the task only when the free joints cannot do it. Returns (q̇, s, λ²) — s = 1: the whole
    task. Plain floats (m = 2 rows in the loop's hot path)."""
    n, m = len(J[0]), len(J)
    free = [True] * n
    qN = list(q0_dot)
    best: list[float] | None = None
    best_s = -1.0
    lam2 = 0.0
    rng = range(n)
    for _ in range(n + 1):
        if m == 2:  # the loop's hot path: the products written out
            J0, J1 = J
            Jp, lam2 = dls2(
                (
                    [J0[i] if free[i] else 0.0 for i in rng],
                    [J1[i] if free[i] else 0.0 for i in rng],
                ),
                lam_max,
                sig0,
            )
            c0 = c1 = 0.0
            for i in rng:
                c0 += J0[i] * qN[i]
                c1 += J1[i] * qN[i]
            u0, u1 = u
            q_t = [p0 * u0 + p1 * u1 for p0, p1 in Jp]
            q_n = [qN[i] - (Jp[i][0] * c0 + Jp[i][1] * c1) for i in rng]
        else:
            Jw = [[J[r][i] if free[i] else 0.0 for i in rng] for r in range(m)]
            Jp, lam2 = dls_rows(Jw, lam_max, sig0)
            JqN = [sum(J[r][i] * qN[i] for i in rng) for r in range(m)]
            q_t = [sum(Jp[i][r] * u[r] for r in range(m)) for i in rng]
            q_n = [qN[i] - sum(Jp[i][r] * JqN[r] for r in range(m)) for i in rng]
        # the largest task scale with every joint inside its bounds, and who sets it
        s, worst, at = 1.0, -1, 0.0
        for i in range(n):
            if not free[i]:
                continue
            a, b = q_t[i], q_n[i]
            if b > hi[i] + 1e-12 or b < lo[i] - 1e-12:  # the null-space part alone breaks it
                s_i, bound = -1.0, hi[i] if b > hi[i] else lo[i]
            elif a > 1e-15:
                s_i, bound = (hi[i] - b) / a, hi[i]
            elif a < -1e-15:
                s_i, bound = (lo[i] - b) / a, lo[i]
            else:
                continue
            if s_i < s:
                s, worst, at = s_i, i, bound
        if worst < 0:
            return [q_t[i] + q_n[i] for i in range(n)], 1.0, lam2
        s_ok = max(s, 0.0)
        if s_ok > best_s:
            best_s = s_ok
            best = [s_ok * q_t[i] + q_n[i] for i in range(n)]
        # hold the worst joint at the bound it would cross; redo the task without it
        qN[worst] = at
        free[worst] = False
        if sum(free) < m:
            break
    assert best is not None
    return [min(max(v, lo[i]), hi[i]) for i, v in enumerate(best)], best_s, lam2


def constraint_first(
    J: list[list[float]],
    u: list[float],
    c: list[float],
    need: float,
    lo: list[float],
    hi: list[float],
    lam: float,
    sig: float,
) -> list[float]:
    """Two priorities: c·q̇ = need first (the critical point leaves the obstacle), the
    tracking task J q̇ = u in its null space; the tracking part is scaled to fit the bounds."""
    cv = np.array(c)
    cc = float(cv @ cv)
    if cc < 1e-12:
        return [0.0] * len(c)
    c_pinv = cv / cc
    q1 = c_pinv * need
    P = np.eye(len(c)) - np.outer(c_pinv, cv)
    Jn = np.array(J)
    JP_inv, _ = dls_inverse(Jn @ P, lam, sig)
    q2 = P @ (JP_inv @ (np.array(u) - Jn @ q1))
    lo_a, hi_a = np.array(lo), np.array(hi)
    alpha = 1.0
    for i in range(len(c)):
        if q2[i] > 1e-15 and q1[i] + q2[i] > hi_a[i]:
            alpha = min(alpha, (hi_a[i] - q1[i]) / q2[i])
        elif q2[i] < -1e-15 and q1[i] + q2[i] < lo_a[i]:
            alpha = min(alpha, (lo_a[i] - q1[i]) / q2[i])
    q = q1 + max(alpha, 0.0) * q2
    return [float(v) for v in np.clip(q, lo_a, hi_a)]
