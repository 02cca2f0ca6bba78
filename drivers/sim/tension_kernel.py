"""The simulated testbed's tension solve, compiled: the testbed preview's (issue 29).

:meth:`drivers.sim.testbed.SimTestbed._solve` in the lumped friction model (one Dahl slip state
per tendon for every guide, the default ``sim.friction_model``) and free space, the same
algorithm step for step: the march of the tension profile from the motors to the tips (the
capstan ratio exp(−µβz) past each guide, curvature M/EI per guide interval; eqs. (26)–(33) with
the testbed's friction), each tendon's pull-in implied by it, and the semismooth Newton solve of
min(T, pull(T) − u) = 0 with a finite-difference Jacobian kept from tick to tick (chord steps),
backtracking. Compiled with numba: in Python it took ~130 µs of the preview's ~420 µs tick
(many tiny numpy calls), compiled ~15 µs (docs/measurements.md, "Apply's testbed preview,
faster": the preview 1.25× faster, measured with the two alternated in one process).

The runs keep the Python solve (their figures, Table II and ``tendril bench steering``, stay bit
for bit); the preview, which already takes a looser tolerance (1e-5 mm of pull-in), takes this
one. ``tests/test_scenarios_sim.py`` compares the two tick by tick. numba compiles it at the
first call and caches the machine code beside this file (``__pycache__``: ~6 s once, then ~0.6 s
to load in a new process; the console's preview worker does it while it warms up).
:func:`compile_now` does it at set-up (``./dev``), so that no console compiles.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

__all__ = ["LumpedSolve", "lumped_solve"]


@njit(cache=True)
def _march(
    x: Any,
    mu: float,
    entry_wrap: float,
    z: Any,
    h: Any,
    EI: Any,
    act: Any,
    guide: Any,
    ax: Any,
    ay: Any,
    routing: float,
    tendon_end: Any,
    pretension: float,
    k: Any,
    pull: Any,
    kap: Any,
    T_tip: Any,
    tsum: Any,
) -> None:
    """One march of motor-side tensions ``x`` (clamped at 0) to the tips, in place: each
    tendon's ``pull`` (mm), each interval's curvature ``kap`` (1/mm, (n_int, 2)), the tension
    at each termination ``T_tip`` and Σ tension through each interval ``tsum`` (N)."""
    p = x.shape[0]
    T_mot = np.empty(p)
    T = np.empty(p)
    bend = np.zeros(p)
    stretch = np.zeros(p)
    for t in range(p):
        T_mot[t] = max(x[t], 0.0)
        T[t] = T_mot[t] * np.exp(-mu * entry_wrap * z[t])
    for i in range(h.shape[0]):
        mx = 0.0
        my = 0.0
        ts = 0.0
        for t in range(p):
            if act[i, t]:
                ts += T[t]
                mx += ax[t] * T[t]
                my += ay[t] * T[t]
        tsum[i] = ts
        kx = mx / EI[i]
        ky = my / EI[i]
        kap[i, 0] = kx
        kap[i, 1] = ky
        beta = np.hypot(kx, ky) * h[i]  # the wrap angle over this guide spacing
        for t in range(p):
            if act[i, t]:
                bend[t] += h[i] * (ax[t] * kx + ay[t] * ky)
                stretch[t] += h[i] * T[t]
        for t in range(p):
            if act[i, t] and guide[i, t]:
                T[t] *= np.exp(-mu * beta * z[t])
    for t in range(p):
        T_tip[t] = T[t]
        mean = (stretch[t] + routing * T_mot[t]) / (tendon_end[t] + routing)
        pull[t] = bend[t] + (mean - pretension) / k[t]


@njit(cache=True)
def _lu_solve(A: Any, b: Any) -> tuple[Any, bool]:
    """x with A x = b by Gaussian elimination with partial pivoting (A, b copied); ``False``
    when a pivot is exactly zero (singular, as LAPACK's gesv says it)."""
    n = b.shape[0]
    M = A.copy()
    y = b.copy()
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[piv, c]):
                piv = r
        if M[piv, c] == 0.0:
            return y, False
        if piv != c:
            for j in range(n):
                M[c, j], M[piv, j] = M[piv, j], M[c, j]
            y[c], y[piv] = y[piv], y[c]
        for r in range(c + 1, n):
            f = M[r, c] / M[c, c]
            if f != 0.0:
                for j in range(c, n):
                    M[r, j] -= f * M[c, j]
                y[r] -= f * y[c]
    for c in range(n - 1, -1, -1):
        s = y[c]
        for j in range(c + 1, n):
            s -= M[c, j] * y[j]
        y[c] = s / M[c, c]
    return y, True


@njit(cache=True)
def _solve(
    T0: Any,
    u: Any,
    Jg: Any,
    have_Jg: bool,
    tol: float,
    mu: float,
    entry_wrap: float,
    z: Any,
    h: Any,
    EI: Any,
    act: Any,
    guide: Any,
    ax: Any,
    ay: Any,
    routing: float,
    tendon_end: Any,
    pretension: float,
    k: Any,
    kap: Any,
    T_tip: Any,
    tsum: Any,
) -> tuple[Any, bool, float, bool]:
    """The semismooth Newton solve of SimTestbed._solve from ``T0``, ``Jg`` (p, p) in place:
    (T ≥ 0, whether ``Jg`` holds a Jacobian, the residual norm, ok); its answer's march in
    ``kap``, ``T_tip``, ``tsum``. Not ok: a fresh Jacobian was singular (the Python solve's
    least-squares step is not here: the caller solves that tick in Python)."""
    p = T0.shape[0]
    n_int = h.shape[0]
    pull = np.empty(p)
    kap_w = np.empty((n_int, 2))
    tip_w = np.empty(p)
    ts_w = np.empty(n_int)
    T = T0.copy()
    _march(T, mu, entry_wrap, z, h, EI, act, guide, ax, ay, routing, tendon_end, pretension, k,
           pull, kap_w, tip_w, ts_w)  # fmt: skip
    g = pull - u
    f = np.minimum(T, g)
    norm = np.max(np.abs(f))
    Tp = np.empty(p)
    pull_p = np.empty(p)
    for _ in range(50):
        if norm < tol:
            break
        fresh = not have_Jg
        if fresh:
            for t in range(p):
                dT = 1e-6 * max(1.0, T[t])
                Tp[:] = T
                Tp[t] += dT
                _march(Tp, mu, entry_wrap, z, h, EI, act, guide, ax, ay, routing, tendon_end,
                       pretension, k, pull_p, kap_w, tip_w, ts_w)  # fmt: skip
                for r in range(p):
                    Jg[r, t] = (pull_p[r] - u[r] - g[r]) / dT
            have_Jg = True
        J = Jg.copy()
        for r in range(p):
            if g[r] > T[r]:  # slack: the row of T = 0
                for c in range(p):
                    J[r, c] = 0.0
        for r in range(p):
            if g[r] > T[r]:
                J[r, r] = 1.0
        step, ok = _lu_solve(J, -f)
        if not ok:
            if not fresh:
                have_Jg = False  # stale and singular here: take a fresh one
                continue
            return np.maximum(T, 0.0), have_Jg, norm, False
        lam = 1.0
        while True:
            T_new = T + lam * step
            _march(T_new, mu, entry_wrap, z, h, EI, act, guide, ax, ay, routing, tendon_end,
                   pretension, k, pull, kap_w, tip_w, ts_w)  # fmt: skip
            g_new = pull - u
            f_new = np.minimum(T_new, g_new)
            n_new = np.max(np.abs(f_new))
            if not fresh and n_new > 0.2 * norm:
                break  # the old Jacobian does not contract well: take a fresh one
            if n_new < (1 - 1e-4 * lam) * norm or lam < 1e-4:
                break
            lam *= 0.5
        if not fresh and n_new > 0.2 * norm:
            have_Jg = False
            if n_new >= norm:
                continue  # reject the chord step
        T, f, g, norm = T_new, f_new, g_new, n_new
    T = np.maximum(T, 0.0)
    _march(T, mu, entry_wrap, z, h, EI, act, guide, ax, ay, routing, tendon_end, pretension, k,
           pull, kap, T_tip, tsum)  # fmt: skip
    return T, have_Jg, norm, True


class LumpedSolve:
    """The compiled solve bound to one simulated testbed's constants (its intervals, tendons,
    friction). Call it with the start tensions, the pull-ins, the Dahl state, the Jacobian kept
    (or None) and the tolerance."""

    def __init__(self, testbed: Any) -> None:
        tb = testbed
        n_int, p = len(tb.h), tb.p
        self._consts: tuple[Any, ...] = (
            float(tb.mu),
            float(tb.entry_wrap_rad),
        )
        self._geometry: tuple[Any, ...] = (
            np.ascontiguousarray(tb.h, dtype=float),
            np.ascontiguousarray(tb.EI, dtype=float),
            np.array([[t in iv[2] for t in range(p)] for iv in tb._intervals], dtype=np.bool_),
            np.array([iv[3] for iv in tb._intervals], dtype=np.bool_).reshape(n_int, p),
            np.ascontiguousarray(tb.arm[:, 0], dtype=float),
            np.ascontiguousarray(tb.arm[:, 1], dtype=float),
            float(tb.routing_mm),
            np.ascontiguousarray(tb.tendon_end_mm, dtype=float),
            float(tb.pretension_N),
            np.ascontiguousarray(tb.k_true, dtype=float),
        )
        self._Jg = np.empty((p, p))
        self._n_int, self._p = n_int, p

    def __call__(
        self, T0: Any, u: Any, z: Any, Jg: Any, tol_mm: float
    ) -> tuple[Any, Any, float, Any, Any, Any] | None:
        """(T, Jg or None, residual norm, curvature (n_int, 2), tip tensions, Σ tension per
        interval) of the solve; None when it needs the Python solve's least squares."""
        have = Jg is not None
        if have:
            self._Jg[:] = Jg
        kap = np.empty((self._n_int, 2))
        tip = np.empty(self._p)
        tsum = np.empty(self._n_int)
        solve: Any = _solve  # numba's Dispatcher: its stub types no arguments
        T, have, norm, ok = solve(
            np.asarray(T0, dtype=float),
            np.asarray(u, dtype=float),
            self._Jg,
            have,
            tol_mm,
            *self._consts,
            np.asarray(z, dtype=float),
            *self._geometry,
            kap,
            tip,
            tsum,
        )
        if not ok:
            return None
        return T, (self._Jg.copy() if have else None), float(norm), kap, tip, tsum


def lumped_solve(testbed: Any) -> LumpedSolve:
    """The compiled solve for ``testbed`` (a :class:`~drivers.sim.testbed.SimTestbed`)."""
    return LumpedSolve(testbed)


def compile_now() -> float:
    """Compile the kernels (or load them from the cache) on the built-in testbed, as the
    preview calls them; the seconds it took. ``./dev``'s set-up runs it once per checkout:
    left to the first preview, a fresh clone's first console spent 7 s (13 s beside two busy
    loops) of its first Apply compiling, and a browser test's Apply waited over 30 s for it on
    a loaded machine."""
    import time

    from core.params import testbed
    from drivers.sim.testbed import SimTestbed

    t0 = time.perf_counter()
    sim = SimTestbed(testbed(), seed=0)
    sim.tol_mm, sim.extrapolate = 1e-5, True  # as drivers.sim.closed_loop.track's preview
    sim.kernel = lumped_solve(sim)
    for k in range(3):
        sim.apply(np.array([0.3 * k, -0.3 * k, 0.2 * k, -0.2 * k]), 0.0)
    return time.perf_counter() - t0
