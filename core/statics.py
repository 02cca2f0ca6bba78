"""Shape of the rigid-link model under load (paper §II-B, eqs. 7–9), by Newton's method.

Each joint's spring turns it in proportion to the bending moment it carries (eqs. 7–8). With
the two springs of eq. (6) kept apart, joint i's rotation vector is

    a_i = P · Qm_iᵀ · ( c⁻_i m(s_i⁻) + c⁺_i m(s_i⁺) )                        (eq. 8 per spring)

where ``c⁻ = l_s/(2EI)`` of the link before the joint (0 at the base), ``c⁺ = l_s/(2EI)`` of the
link after it (0 at the tip), ``P`` keeps the two bending components (the chain has no torsion,
eq. 1), ``Qm_i`` is the mid-joint frame, and the internal moment about p_i (eq. 9) is

    m(s⁻ or s⁺) = Σ_{loads distal of s} ( R_ℓ M_ℓ  +  (p_ℓ − p_i) × F_ℓ ).

A load sitting exactly at a joint counts on the proximal side (s⁻) only, so a moment applied
at a joint is carried by one of the two springs there: this keeps the model second order where
the internal moment jumps (segment ends). With both springs equal and m continuous this is the
paper's K_r q_θ = ‖m‖ with K_r = EI/l_s (eq. 6).

The residual r(a) = a − (the right-hand side) is solved by Newton's method with its **analytic
Jacobian** (derived by turning the distal chain about each joint), a backtracking line search,
a warm start from a previous solution, and load continuation as the fallback; a solve that still
misses the tolerance raises :class:`~core.errors.ConvergenceError`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from core.errors import ConvergenceError, SolverError
from core.loads import Loads, PointMoment
from core.rigid_link import Chain, ChainState, forward_kinematics, rotation_jacobians
from core.so3 import Array, hat

__all__ = ["RigidLinkStatics", "StaticsSolution"]


@dataclass(frozen=True)
class StaticsSolution:
    """A converged shape: joint rotation vectors, the chain state, and how it was reached."""

    a: Array
    state: ChainState
    iterations: int
    residual_rad: float
    solve_s: float
    used_fallback: bool


@dataclass(frozen=True)
class _Evaluation:
    state: ChainState
    p_load: Array
    M_world: Array
    m: Array
    r: Array
    norm: float


class RigidLinkStatics:
    """Solver for one chain and one *placement* of loads (arc lengths fixed, values vary).

    Build it once per load layout; call :meth:`solve` every tick with new load values and the
    previous solution as the warm start.
    """

    def __init__(
        self, chain: Chain, loads: Loads, tolerance_rad: float = 1e-8, max_iterations: int = 50
    ) -> None:
        loads.validated(chain.length_mm)
        if not loads.moments and not loads.forces:  # keep the arrays non-empty
            loads = Loads((PointMoment(chain.length_mm, (0.0, 0.0, 0.0)),))
        self.chain = chain
        self.tolerance_rad = tolerance_rad
        self.max_iterations = max_iterations
        self._layout = tuple(m.s_mm for m in loads.moments) + tuple(f.s_mm for f in loads.forces)
        self._n_moments = len(loads.moments)
        self.set_loads(loads)
        n = chain.n_joints
        K = len(self._layout)
        # Where each load sits and which joint rotations move it.
        self._host_kind = []
        self._host_index = np.zeros(K, dtype=int)
        self._host_offset = np.zeros(K)
        in_minus = np.zeros((n, K), dtype=bool)
        in_plus = np.zeros((n, K), dtype=bool)
        full = np.zeros((K, n))  # turned by joint j's full rotation
        for ell, s in enumerate(self._layout):
            kind, idx, off = chain.locate(s)
            self._host_kind.append(kind)
            self._host_index[ell] = idx
            self._host_offset[ell] = off
            j = np.arange(n)
            if kind == "joint":
                in_minus[:, ell] = j <= idx
                in_plus[:, ell] = j < idx
                full[ell] = j < idx
            else:
                in_minus[:, ell] = j <= idx
                in_plus[:, ell] = j <= idx
                full[ell] = j <= idx
        self._c = (
            chain.compliance_minus[:, None] * in_minus + chain.compliance_plus[:, None] * in_plus
        )
        self._full = full
        self._on_joint = np.array([k == "joint" for k in self._host_kind])
        self._offset_eff = np.where(self._on_joint, 0.0, self._host_offset)
        self._hat_cF = hat(self._c @ self._F)
        self._any_on_joint = bool(self._on_joint.any())
        self._lower2 = np.kron(np.tril(np.ones((n, n)), -1), np.ones((2, 2)))  # blocks j < i
        self._eye2 = np.eye(2 * n)
        self._arange = np.arange(n)
        self._lu: Array | None = None  # inverse Jacobian of the last solve
        self._last_state: ChainState | None = None  # kinematics of the last solution

    # -- loads --------------------------------------------------------------------------------

    def set_loads(self, loads: Loads) -> None:
        """New load values at the same arc lengths as at construction (values validated)."""
        layout = tuple(m.s_mm for m in loads.moments) + tuple(f.s_mm for f in loads.forces)
        if layout != self._layout or len(loads.moments) != self._n_moments:
            raise ValueError("load layout changed: build a new RigidLinkStatics")
        nm = self._n_moments
        K = len(layout)
        M_body = np.zeros((K, 3))
        F = np.zeros((K, 3))
        if nm:
            M_body[:nm] = [m.body_Nmm for m in loads.moments]
        if nm < K:
            F[nm:] = [f.base_N for f in loads.forces]
        if not (np.isfinite(M_body).all() and np.isfinite(F).all()):
            loads.validated(self.chain.length_mm)  # raises, naming the load
        self._M_body = M_body
        self._F = F
        self._hat_F = hat(F)
        self.loads = loads
        if hasattr(self, "_c"):
            self._hat_cF = hat(self._c @ F)  # hat_cF @ p = −p × (c F)

    def set_load_arrays(self, M_body_Nmm: Array, F_base_N: Array) -> None:
        """Fast path of :meth:`set_loads` for estimators: (K, 3) body moments and (K, 3) base
        forces in the construction layout (moments first, then forces; a moment slot's force
        and a force slot's moment must be zero)."""
        M = np.asarray(M_body_Nmm, dtype=float).reshape(-1, 3)
        F = np.asarray(F_base_N, dtype=float).reshape(-1, 3)
        if M.shape != self._M_body.shape or F.shape != self._F.shape:
            raise ValueError("load arrays do not match the layout")
        if not (np.isfinite(M).all() and np.isfinite(F).all()):
            raise ValueError("load arrays must be finite")
        self._M_body = M
        self._F = F
        self._hat_F = hat(F)
        self._hat_cF = hat(self._c @ F)

    def evaluate(self, a: Array) -> _Evaluation:
        """Kinematics, internal moments and residual at joint rotations ``a`` (n_joints, 2)."""
        return self._evaluate(np.asarray(a, dtype=float).reshape(-1, 2))

    def jacobian_at(self, ev: _Evaluation) -> Array:
        """Analytic ∂r/∂a at an evaluation (see :meth:`_residual_and_jacobian`)."""
        return self._jacobian(ev)

    def load_jacobian(self, ev: _Evaluation) -> Array:
        """∂r/∂(loads) at an evaluation, (2·n_joints, 6K): for each load ℓ in layout order, three
        columns for its body moment M_ℓ then three for its base force F_ℓ.

        r is affine in the loads at fixed joints: ``∂r_i/∂M_ℓ = −c_iℓ U_i R_ℓ`` and
        ``∂r_i/∂F_ℓ = −c_iℓ U_i [p_ℓ − p_i]×`` (from m_i of eq. 9).
        """
        st = ev.state
        n = st.Q.shape[0]
        frames = np.concatenate([st.Q, st.Qm])
        R_l = frames[self._host_index + n * self._on_joint]  # (K, 3, 3)
        U = st.Qm[:, :, :2].transpose(0, 2, 1)  # (n, 2, 3)
        c = self._c[:, :, None, None]
        GM = -c * (U[:, None] @ R_l[None])
        GF = -c * (U[:, None] @ hat(ev.p_load[None] - st.p[:, None]))
        G = np.concatenate([GM, GF], axis=3)  # (n, K, 2, 6)
        return np.asarray(G.transpose(0, 2, 1, 3).reshape(2 * n, -1), dtype=float)

    def _load_geometry(self, st: ChainState) -> tuple[Array, Array]:
        """World position and world moment of every load (link frame mid-link, mid-joint frame
        at a joint)."""
        n = st.Q.shape[0]
        frames = np.concatenate([st.Q, st.Qm])
        R = frames[self._host_index + n * self._on_joint]
        p = st.p[self._host_index] + self._offset_eff[:, None] * st.Q[self._host_index, :, 2]
        Mw = (R @ self._M_body[:, :, None])[:, :, 0]
        return p, Mw

    def _moments(self, st: ChainState, p_l: Array, Mw: Array) -> Array:
        """Compliance-weighted internal moment Σ c_iℓ (Mw_ℓ + (p_ℓ − p_i) × F_ℓ) per joint."""
        own = Mw - (self._hat_F @ p_l[:, :, None])[:, :, 0]  # Mw_ℓ + p_ℓ × F_ℓ
        return self._c @ own + (self._hat_cF @ st.p[:, :, None])[:, :, 0]

    def residual(self, a: Array) -> Array:
        """r(a) of the torque balance, shape (2·n_joints,)."""
        st = forward_kinematics(self.chain, a)
        p_l, Mw = self._load_geometry(st)
        m = self._moments(st, p_l, Mw)
        return self._residual_from(st, m)

    @staticmethod
    def _residual_from(st: ChainState, m: Array) -> Array:
        rhs = (st.Qm[:, :, :2].transpose(0, 2, 1) @ m[:, :, None])[:, :, 0]
        return (st.a - rhs).ravel()

    def _residual_and_jacobian(self, a: Array) -> tuple[Array, Array, ChainState]:
        """r(a), its analytic Jacobian and the chain state (see :meth:`_jacobian`)."""
        ev = self._evaluate(a)
        return ev.r, self._jacobian(ev), ev.state

    def _evaluate(self, a: Array) -> _Evaluation:
        last = self._last_state
        if last is not None and np.array_equal(a, last.a):
            st = last  # same joints as the last solution (a warm start): reuse its kinematics
        else:
            st = forward_kinematics(self.chain, a)
        p_l, Mw = self._load_geometry(st)
        m = self._moments(st, p_l, Mw)
        r = self._residual_from(st, m)
        return _Evaluation(st, p_l, Mw, m, r, float(np.max(np.abs(r))))

    def _jacobian(self, ev: _Evaluation) -> Array:
        """Analytic ∂r/∂a at an evaluated point.

        Turning the chain distal of joint j by δω = A_j δa_j (and joint j's own mid frame by
        B_j δa_j) changes joint i's weighted moment m_i (about p_i) and its frame Qm_i. Every
        such block is a sum of products ``left_i · right_j`` (loads are few), so the whole
        Jacobian is two thin matrix products plus a block diagonal:

        * per load ℓ: c_iℓ U_i (−[Mw_ℓ]× + [F_ℓ]×[p_ℓ]×) · f_ℓj A_j  and
          −c_iℓ U_i [F_ℓ]× · f_ℓj [p_j]× A_j  (ℓ turned by joint j, lever about p_j);
        * per moment at a joint: c_iℓ U_i · (−[Mw_ℓ]×) B_j;
        * for j < i (p_i and Qm_i turn too): U_i([m_i]× − [Fc_i]×[p_i]×) · A_j and
          U_i [Fc_i]× · [p_j]× A_j, with Fc_i = Σ_ℓ c_iℓ F_ℓ;
        * j = i: U_i [m_i]× B_i (the mid frame's own half rotation);

        with U_i = (first two columns of Qm_i)ᵀ, f_ℓj = 1 when load ℓ is distal of joint j.
        """
        st, p_l, Mw, m = ev.state, ev.p_load, ev.M_world, ev.m
        U = st.Qm[:, :, :2].transpose(0, 2, 1)  # (n, 2, 3)
        A, B = rotation_jacobians(st)
        c, F = self._c, self._F
        n = st.p.shape[0]
        K = F.shape[0]
        hat_p = hat(st.p)
        V = np.concatenate([A, hat_p @ A], axis=1)  # (n, 6, 2): [A_j; [p_j]x A_j]
        hat_Mw = hat(Mw)
        # Z_ℓ = [−[Mw]x + [F]x[p_ℓ]x | −[F]x]  (K, 3, 6)
        Z = np.concatenate([self._hat_F @ hat(p_l) - hat_Mw, -self._hat_F], axis=2)
        UZ = U[:, None] @ Z[None]  # (n, K, 2, 6)
        left = (UZ * c[:, :, None, None]).transpose(0, 2, 1, 3).reshape(2 * n, 6 * K)
        right = (self._full[:, :, None, None] * V[None]).transpose(0, 2, 1, 3).reshape(6 * K, 2 * n)
        D = left @ right
        # Terms for j < i: p_i and Qm_i turn with joint j.
        hat_m = hat(m)
        hat_Fc = self._hat_cF
        low_left = np.concatenate([U @ (hat_m - hat_Fc @ hat_p), U @ hat_Fc], axis=2)  # (n,2,6)
        D += (low_left.reshape(2 * n, 6) @ V.transpose(1, 0, 2).reshape(6, 2 * n)) * self._lower2
        # Block diagonal: the mid frame's own half rotation.
        D4 = D.reshape(n, 2, n, 2)
        D4[self._arange, :, self._arange, :] += U @ hat_m @ B
        # Moments applied at a joint turn with that joint's half rotation.
        if self._any_on_joint:
            sel = self._on_joint
            ci = c[:, sel]  # (n, Kj)
            hj = self._host_index[sel]
            blocks = -(hat_Mw[sel] @ B[hj])  # (Kj, 3, 2)
            contrib = (U[:, None] @ blocks[None]) * ci[:, :, None, None]  # (n, Kj, 2, 2)
            for kk, j in enumerate(hj):
                D4[:, :, j, :] += contrib[:, kk]
        return np.asarray(self._eye2 - D, dtype=float)

    def jacobian(self, a: Array) -> Array:
        """Analytic ∂r/∂a (2·n_joints square)."""
        return self._residual_and_jacobian(a)[1]

    # -- solve ---------------------------------------------------------------------------------

    def _newton(
        self, a0: Array, max_iterations: int, lu: Array | None
    ) -> tuple[_Evaluation, int, bool, Array | None]:
        """Newton with backtracking. ``lu``: the inverse Jacobian of an earlier solve, used for
        chord steps while they contract the residual fast (warm starts); a fresh analytic
        Jacobian is inverted whenever they do not (42 × 42 at 20 links: the inverse makes each
        chord step one matrix-vector product)."""
        a = np.asarray(a0, dtype=float).reshape(-1, 2).copy()
        ev = self._evaluate(a)
        H: Array | None = lu  # inverse Jacobian in use
        stale = H is not None
        it = 0
        while ev.norm >= self.tolerance_rad:
            if it >= max_iterations or not np.isfinite(ev.norm):
                return ev, it, False, H
            if H is None:
                try:
                    H = np.asarray(np.linalg.inv(self._jacobian(ev)), dtype=float)
                except np.linalg.LinAlgError:
                    return ev, it, False, None
                stale = False
            step = (H @ -ev.r).reshape(-1, 2)
            t = 1.0
            trial: _Evaluation | None
            while True:
                trial = self._evaluate(ev.state.a + t * step)
                if trial.norm < (1.0 - 1e-4 * t) * ev.norm:
                    break
                if stale or t < 1.0 / 64:
                    trial = None
                    break
                t *= 0.5
            it += 1
            if trial is None:
                if stale:
                    H = None  # the old Jacobian does not help here: take a fresh one
                    continue
                return ev, it, False, H
            if stale and trial.norm > 0.1 * ev.norm:
                H = None  # contracting too slowly for chord steps
            else:
                # "Good" Broyden update of the inverse (Sherman–Morrison): keeps the stored
                # inverse Jacobian tracking the solution path from tick to tick.
                d = t * step.ravel()
                dr = trial.r - ev.r
                Hdr = H @ dr
                denom = float(d @ Hdr)
                if abs(denom) > 1e-300:
                    H = H + np.outer(d - Hdr, d @ H) / denom
            stale = True  # the inverse now belongs to an earlier point
            ev = trial
        return ev, it, True, H

    def solve(self, loads: Loads | None = None, a0: Array | None = None) -> StaticsSolution:
        """Joint rotation vectors in equilibrium with ``loads`` (default: the current ones).

        ``a0`` warm-starts Newton (e.g. the previous tick's solution); default straight.
        """
        t0 = time.perf_counter()
        if loads is not None:
            self.set_loads(loads)
        n = self.chain.n_joints
        start = np.zeros((n, 2)) if a0 is None else np.asarray(a0, dtype=float).reshape(n, 2)
        lu = self._lu if a0 is not None else None
        ev, it, ok, lu = self._newton(start, self.max_iterations, lu)
        used_fallback = False
        if not ok:
            ev, it2, ok, lu = self._continuation()
            it += it2
            used_fallback = True
        if not ok:
            raise ConvergenceError(
                "rigid-link statics (Newton with load continuation)", it, ev.norm
            )
        worst = float(np.max(np.hypot(ev.state.a[:, 0], ev.state.a[:, 1])))
        if worst > np.pi / 2:
            raise SolverError(
                f"a joint turns {worst:.3g} rad (> π/2): the load bends the backbone more than "
                f"{self.chain.n_links} links can represent; use more links or a smaller load"
            )
        self._lu = lu
        self._last_state = ev.state
        return StaticsSolution(
            ev.state.a, ev.state, it, ev.norm, time.perf_counter() - t0, used_fallback
        )

    def _continuation(self) -> tuple[_Evaluation, int, bool, Array | None]:
        """Fallback: raise the load from 0 to 1 in steps, halving a step whenever Newton fails."""
        target = self.loads
        a = np.zeros((self.chain.n_joints, 2))
        lam, step, total = 0.0, 0.25, 0
        ev = self._evaluate(a)
        lu: Array | None = None
        try:
            while lam < 1.0:
                nxt = min(1.0, lam + step)
                self.set_loads(target.scaled(nxt))
                ev_new, it, ok, lu_new = self._newton(ev.state.a, self.max_iterations, None)
                total += it
                if ok:
                    ev, lu, lam = ev_new, lu_new, nxt
                    step = min(2.0 * step, 0.5)
                else:
                    step *= 0.5
                    if step < 1e-4:
                        return ev_new, total, False, None
        finally:
            self.set_loads(target)
        if lam >= 1.0 and ev.norm >= self.tolerance_rad:
            ev = self._evaluate(ev.state.a)
        return ev, total, ev.norm < self.tolerance_rad, lu
