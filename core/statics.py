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

from core.errors import ConvergenceError
from core.loads import Loads
from core.rigid_link import Chain, ChainState, forward_kinematics, rotation_jacobians
from core.so3 import Array, cross, hat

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


class RigidLinkStatics:
    """Solver for one chain and one *placement* of loads (arc lengths fixed, values vary).

    Build it once per load layout; call :meth:`solve` every tick with new load values and the
    previous solution as the warm start.
    """

    def __init__(self, chain: Chain, loads: Loads, tolerance_rad: float = 1e-10,
                 max_iterations: int = 50) -> None:
        loads.validated(chain.length_mm)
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
        half = np.zeros((K, n))  # turned by joint j's half rotation (its mid frame)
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
                half[ell, idx] = 1.0
            else:
                in_minus[:, ell] = j <= idx
                in_plus[:, ell] = j <= idx
                full[ell] = j <= idx
        self._c = chain.compliance_minus[:, None] * in_minus + chain.compliance_plus[:, None] * in_plus
        self._full = full
        self._half = half
        self._on_joint = np.array([k == "joint" for k in self._host_kind])
        self._offset_eff = np.where(self._on_joint, 0.0, self._host_offset)
        self._hat_cF = hat(self._c @ self._F)
        self._any_on_joint = bool(self._on_joint.any())
        self._lower2 = np.kron(np.tril(np.ones((n, n)), -1), np.ones((2, 2)))  # blocks j < i
        self._eye2 = np.eye(2 * n)

    # -- loads --------------------------------------------------------------------------------

    def set_loads(self, loads: Loads) -> None:
        """New load values at the same arc lengths as at construction."""
        layout = tuple(m.s_mm for m in loads.moments) + tuple(f.s_mm for f in loads.forces)
        if layout != self._layout or len(loads.moments) != self._n_moments:
            raise ValueError("load layout changed: build a new RigidLinkStatics")
        loads.validated(self.chain.length_mm)
        K = len(layout)
        self._M_body = np.zeros((K, 3))
        self._F = np.zeros((K, 3))
        for i, m in enumerate(loads.moments):
            self._M_body[i] = m.body_Nmm
        for i, f in enumerate(loads.forces):
            self._F[self._n_moments + i] = f.base_N
        self._hat_F = hat(self._F)
        self.loads = loads
        if hasattr(self, "_c"):
            self._hat_cF = hat(self._c @ self._F)  # hat_cF @ p = −p × (c F)

    # -- residual and Jacobian ----------------------------------------------------------------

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
        """r(a) and its analytic Jacobian.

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
        st = forward_kinematics(self.chain, a)
        p_l, Mw = self._load_geometry(st)
        m = self._moments(st, p_l, Mw)
        U = st.Qm[:, :, :2].transpose(0, 2, 1)  # (n, 2, 3)
        r = self._residual_from(st, m)

        A, B = rotation_jacobians(st)
        c, F, f = self._c, self._F, self._full
        n = st.p.shape[0]
        K = F.shape[0]
        hat_p = hat(st.p)
        pA = hat_p @ A  # (n, 3, 2)
        hat_F = self._hat_F
        hat_Mw = hat(Mw)
        Y = -hat_Mw + hat_F @ hat(p_l)  # (K, 3, 3)
        # Unmasked terms: left (n, 2, T, 3), right (T, 3, n, 2).
        lefts = [
            (c.T[:, :, None, None] * (U[None] @ Y[:, None])),  # (K, n, 2, 3)
            (-c.T[:, :, None, None] * (U[None] @ hat_F[:, None])),
        ]
        rights = [
            f[:, :, None, None] * A[None],  # (K, n, 3, 2)
            f[:, :, None, None] * pA[None],
        ]
        if self._any_on_joint:
            sel = self._on_joint
            lefts.append(c.T[sel][:, :, None, None] * U[None])
            rights.append(-self._half[sel][:, :, None, None] * (hat_Mw[sel][:, None] @ B[None]))
        left = np.concatenate(lefts, axis=0)  # (T, n, 2, 3)
        right = np.concatenate(rights, axis=0)  # (T, n, 3, 2)
        T = left.shape[0]
        L2 = left.transpose(1, 2, 0, 3).reshape(2 * n, 3 * T)
        R2 = right.transpose(0, 2, 1, 3).reshape(3 * T, 2 * n)
        D = L2 @ R2
        # Terms for j < i.
        hat_m = hat(m)
        hat_Fc = self._hat_cF
        low_left = np.concatenate([U @ (hat_m - hat_Fc @ hat_p), U @ hat_Fc], axis=2)  # (n,2,6)
        low_right = np.concatenate([A, pA], axis=1)  # (n, 6, 2)
        D += (low_left.reshape(2 * n, 6) @ low_right.transpose(1, 0, 2).reshape(6, 2 * n)) * self._lower2
        # Block diagonal: own half rotation of the mid frame.
        diag = U @ hat_m @ B  # (n, 2, 2)
        idx = np.arange(n)
        D4 = D.reshape(n, 2, n, 2)
        D4[idx, :, idx, :] += diag
        del K
        return r, self._eye2 - D, st

    def jacobian(self, a: Array) -> Array:
        """Analytic ∂r/∂a (2·n_joints square)."""
        return self._residual_and_jacobian(a)[1]

    # -- solve ---------------------------------------------------------------------------------

    def _newton(self, a0: Array, max_iterations: int) -> tuple[Array, ChainState, int, float, bool]:
        a = np.asarray(a0, dtype=float).reshape(-1, 2).copy()
        r, Jac, st = self._residual_and_jacobian(a)
        norm = float(np.max(np.abs(r)))
        for k in range(max_iterations):
            if norm < self.tolerance_rad:
                return a, st, k, norm, True
            try:
                step = np.linalg.solve(Jac, -r).reshape(-1, 2)
            except np.linalg.LinAlgError:
                return a, st, k, norm, False
            t = 1.0
            base = float(r @ r)
            while True:
                trial = a + t * step
                r_t, Jac_t, st_t = self._residual_and_jacobian(trial)
                if float(r_t @ r_t) < (1.0 - 1e-4 * t) * base or t < 1.0 / 64:
                    break
                t *= 0.5
            if not np.all(np.isfinite(r_t)):
                return a, st, k + 1, norm, False
            a, r, Jac, st = trial, r_t, Jac_t, st_t
            norm = float(np.max(np.abs(r)))
        return a, st, max_iterations, norm, norm < self.tolerance_rad

    def solve(self, loads: Loads | None = None, a0: Array | None = None) -> StaticsSolution:
        """Joint rotation vectors in equilibrium with ``loads`` (default: the current ones).

        ``a0`` warm-starts Newton (e.g. the previous tick's solution); default straight.
        """
        t0 = time.perf_counter()
        if loads is not None:
            self.set_loads(loads)
        n = self.chain.n_joints
        start = np.zeros((n, 2)) if a0 is None else np.asarray(a0, dtype=float).reshape(n, 2)
        a, st, it, res, ok = self._newton(start, self.max_iterations)
        used_fallback = False
        if not ok:
            a, st, it2, res, ok = self._continuation()
            it += it2
            used_fallback = True
        if not ok:
            raise ConvergenceError("rigid-link statics (Newton with load continuation)", it, res)
        return StaticsSolution(a, st, it, res, time.perf_counter() - t0, used_fallback)

    def _continuation(self) -> tuple[Array, ChainState, int, float, bool]:
        """Fallback: raise the load from 0 to 1 in steps, halving a step whenever Newton fails."""
        target = self.loads
        a = np.zeros((self.chain.n_joints, 2))
        lam, step, total = 0.0, 0.25, 0
        st = forward_kinematics(self.chain, a)
        res = float("inf")
        try:
            while lam < 1.0:
                nxt = min(1.0, lam + step)
                self.set_loads(target.scaled(nxt))
                a_new, st_new, it, res, ok = self._newton(a, self.max_iterations)
                total += it
                if ok:
                    a, st, lam = a_new, st_new, nxt
                    step = min(2.0 * step, 0.5)
                else:
                    step *= 0.5
                    if step < 1e-4:
                        return a, st, total, res, False
        finally:
            self.set_loads(target)
        return a, st, total, res, True
