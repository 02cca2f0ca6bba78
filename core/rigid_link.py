"""Rigid-link kinematics of a continuum manipulator (paper §II-A, §II-C; eqs. 1–2, 10–14).

The backbone of length L is a chain of ``n`` rigid links of length l_s = L/n. Joint ``i`` sits
at arc length s_i = i·l_s (i = 0 … n): joint 0 at the base, joints 1 … n−1 between links, and
joint n at the tip. The paper puts a spring K_θ = 2EI/l_s at *each end of each link* (eq. 5),
so the base joint is one such spring, each interior joint two in series (EI/l_s, eq. 6), and the
tip joint is the distal spring of the last link: it carries only a tip moment and turns the tip
frame, not the tip point.

Joint coordinates
-----------------
Each joint rotates by ``R_z(q_φ) R_y(q_θ) R_z(−q_φ)`` (eq. 1) — a rotation by q_θ about the
in-plane axis (−sin q_φ, cos q_φ, 0). That parameterisation is singular when straight, so the
solver uses the equivalent **rotation vector** ``a = q_θ (−sin q_φ, cos q_φ)`` (two numbers,
in the frame before the joint, no torsion): ``R = exp([a_x, a_y, 0]x)``. Conversions to the
paper's (q_φ, q_θ) are :func:`paper_angles` and :func:`from_paper_angles`.

Frames: ``Q[i]`` is the orientation after joint i (so ``Q[i]`` is link i's frame and ``Q[n]``
the tip frame); ``Qm[i] = Q[i-1] exp(a_i / 2)`` is the *mid-joint* frame, the best estimate of
the backbone's tangent frame at s_i. ``p[i]`` is the position of joint i; ``p[n]`` the tip.
All in the base frame (z along the undeflected backbone), mm.

Reduced joint space (the controller's, §VI-C): insertion q1 along base z, then per segment its
bend (planar: one angle about body y, bending in x–z; spatial: a 2-vector (θ_x, θ_y) about body
x and y), spread over the joints as constant curvature within the segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import ParameterError
from core.params import Manipulator
from core.so3 import Array, cumulative_product, inplane_exp, inplane_right_jacobian, log_so3

__all__ = [
    "Chain",
    "ChainState",
    "angular_difference",
    "forward_kinematics",
    "from_paper_angles",
    "joint_twists",
    "paper_angles",
    "paper_jacobian",
    "point_jacobian",
    "reduced_jacobian",
    "reduced_state",
    "reduced_to_joints",
    "rotation_jacobians",
]


@dataclass(frozen=True)
class Chain:
    """Geometry and stiffness of the rigid-link discretisation.

    ``EI_link_Nmm2[i]`` is the bending stiffness of link i (its segment's E·I). The joint
    compliances follow eqs. 3–6: ``compliance_minus[i] = l_s / (2 EI of link i−1)`` (the
    distal spring of the link before joint i; 0 at the base) and ``compliance_plus[i] =
    l_s / (2 EI of link i)`` (the proximal spring of the link after it; 0 at the tip).
    """

    n_links: int
    link_length_mm: float
    EI_link_Nmm2: Array
    segment_ends_mm: tuple[float, ...]

    @staticmethod
    def from_manipulator(manip: Manipulator, links: int | None = None) -> Chain:
        n = manip.default_links if links is None else links
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ParameterError("links", f"must be a whole number >= 1, got {links!r}")
        n = int(n)
        L = manip.length_mm
        ls = L / n
        mids = (np.arange(n) + 0.5) * ls
        ends = np.array(manip.segment_ends_mm)
        seg_of_link = np.minimum(np.searchsorted(ends, mids), len(ends) - 1)
        ei = np.array(manip.segment_bending_stiffness_Nmm2())[seg_of_link]
        return Chain(n, ls, ei.astype(float), manip.segment_ends_mm)

    @property
    def n_joints(self) -> int:
        return self.n_links + 1

    @property
    def length_mm(self) -> float:
        return self.n_links * self.link_length_mm

    @property
    def joint_s_mm(self) -> Array:
        return np.arange(self.n_joints, dtype=float) * self.link_length_mm

    @property
    def compliance_minus(self) -> Array:
        c = np.zeros(self.n_joints)
        c[1:] = self.link_length_mm / (2.0 * self.EI_link_Nmm2)
        return c

    @property
    def compliance_plus(self) -> Array:
        c = np.zeros(self.n_joints)
        c[:-1] = self.link_length_mm / (2.0 * self.EI_link_Nmm2)
        return c

    def locate(self, s_mm: float) -> tuple[str, int, float]:
        """Where arc length ``s_mm`` falls: ``("joint", i, 0)`` or ``("link", k, offset_mm)``."""
        ls = self.link_length_mm
        x = s_mm / ls
        i = round(x)
        if abs(x - i) < 1e-9 and 0 <= i <= self.n_links:
            return ("joint", int(i), 0.0)
        k = min(max(int(np.floor(x)), 0), self.n_links - 1)
        return ("link", k, float(s_mm - k * ls))

    def curvature_weights(self, s_mm: Array) -> Array:
        """H (len(s) × n_joints): body curvature (κ_x, κ_y) at arc lengths ``s_mm`` = H @ a.

        In equilibrium each joint's rotation is its compliance times the internal moment
        (eq. 8), so ``κ(s_j) = a_j / l_s`` at an interior joint and ``2 a_j / l_s`` at the base
        and tip joints (one spring). Between joints the curvature is interpolated linearly from
        the two nearest joints *of the same segment*; a joint at an interior segment end is
        skipped (its rotation averages the two sides of the moment jump there), so the
        curvature can jump at segment ends as the tendon moments make it.
        """
        s = np.atleast_1d(np.asarray(s_mm, dtype=float))
        sj = self.joint_s_mm
        L = self.length_mm
        w = np.ones(self.n_joints)
        w[0] = w[-1] = 2.0
        w /= self.link_length_mm
        tol = 1e-9 * L
        starts = (0.0, *self.segment_ends_mm[:-1])
        H = np.zeros((s.shape[0], self.n_joints))
        for row, x in enumerate(s):
            k = min(int(np.searchsorted(self.segment_ends_mm, x - tol)), len(starts) - 1)
            lo, hi = starts[k], self.segment_ends_mm[k]
            ok = (sj >= lo - tol) & (sj <= hi + tol)
            if lo > tol:
                ok &= np.abs(sj - lo) > tol
            if hi < L - tol:
                ok &= np.abs(sj - hi) > tol
            cand = np.flatnonzero(ok)
            if cand.size == 1:
                H[row, cand[0]] = w[cand[0]]
                continue
            i = int(np.clip(np.searchsorted(sj[cand], x) - 1, 0, cand.size - 2))
            j0, j1 = cand[i], cand[i + 1]
            t = (x - sj[j0]) / (sj[j1] - sj[j0])
            H[row, j0] += (1.0 - t) * w[j0]
            H[row, j1] += t * w[j1]
        return H

    def segment_weights(self) -> Array:
        """W (n_joints × n_segments): joint rotation = Σ_seg W[j, seg] · bend_seg under constant
        curvature per segment (half of each adjacent link's share of the segment's arc)."""
        ls = self.link_length_mm
        starts = np.concatenate([[0.0], self.segment_ends_mm[:-1]])
        ends = np.array(self.segment_ends_mm)
        lo = np.arange(self.n_links)[:, None] * ls
        overlap = np.clip(np.minimum(lo + ls, ends) - np.maximum(lo, starts), 0.0, None)
        link_share = overlap / (ends - starts)  # (n_links, n_seg)
        W = np.zeros((self.n_joints, len(ends)))
        W[:-1] += 0.5 * link_share
        W[1:] += 0.5 * link_share
        return W


@dataclass(frozen=True)
class ChainState:
    """Result of forward kinematics (eq. 2 chained): frames and points in the base frame."""

    a: Array  # (n_joints, 2) joint rotation vectors, rad
    Q: Array  # (n_joints, 3, 3) frame after each joint; Q[-1] is the tip frame
    Qm: Array  # (n_joints, 3, 3) mid-joint frames
    p: Array  # (n_joints, 3) joint positions, mm; p[-1] is the tip
    link_length_mm: float

    @property
    def p_tip_mm(self) -> Array:
        return np.asarray(self.p[-1], dtype=float)

    @property
    def R_tip(self) -> Array:
        return np.asarray(self.Q[-1], dtype=float)

    @property
    def T_base_tip(self) -> Array:
        T = np.eye(4)
        T[:3, :3] = self.Q[-1]
        T[:3, 3] = self.p[-1]
        return T

    def point(self, s_mm: float) -> tuple[Array, Array]:
        """Backbone point and frame at arc length ``s_mm`` (on link k: p_k + t·Q_k e_z)."""
        n_links = self.p.shape[0] - 1
        ls = self.link_length_mm
        if s_mm >= n_links * ls * (1 - 1e-12):
            return self.p[-1].copy(), self.Q[-1].copy()
        k = min(max(int(np.floor(s_mm / ls + 1e-9)), 0), n_links - 1)
        t = max(s_mm - k * ls, 0.0)
        return self.p[k] + t * self.Q[k][:, 2], self.Q[k].copy()

    def points(self, count: int) -> Array:
        """``count`` points evenly spaced in arc length, base to tip (mm)."""
        L = (self.p.shape[0] - 1) * self.link_length_mm
        return np.array([self.point(s)[0] for s in np.linspace(0.0, L, count)])


def forward_kinematics(chain: Chain, a: Array, base_z_mm: float = 0.0) -> ChainState:
    """Chain the link transforms H_{i+1}^i of eq. (2): ``Q_i = Q_{i−1} exp(a_i)``,
    ``p_{i+1} = p_i + l_s Q_i e_z``. ``a`` has shape (n_joints, 2)."""
    a = np.asarray(a, dtype=float).reshape(chain.n_joints, 2)
    n = chain.n_joints
    R = inplane_exp(np.concatenate([a, 0.5 * a]))
    Qm = np.empty((n, 3, 3))
    Qm[0] = R[n]
    Q = cumulative_product(R[:n], copy=False)
    Qm[1:] = Q[:-1] @ R[n + 1 :]
    p = np.empty((n, 3))
    p[0] = (0.0, 0.0, base_z_mm)
    p[1:] = np.cumsum(Q[:-1, :, 2] * chain.link_length_mm, axis=0)
    if base_z_mm:
        p[1:, 2] += base_z_mm
    return ChainState(a, Q, Qm, p, chain.link_length_mm)


def rotation_jacobians(state: ChainState) -> tuple[Array, Array]:
    """World angular velocity per unit joint-coordinate rate.

    Returns ``A`` (n_joints, 3, 2): a change δa_j turns everything distal of joint j by
    ``A_j δa_j``; and ``B`` (n_joints, 3, 2): it turns joint j's own mid frame by ``B_j δa_j``.
    (From ``exp(a + δ) ≈ exp(a) exp(J_r(a) δ)``.)
    """
    Jr = inplane_right_jacobian(np.concatenate([state.a, 0.5 * state.a]))
    n = state.a.shape[0]
    return state.Q @ Jr[:n], 0.5 * (state.Qm @ Jr[n:])


def joint_twists(state: ChainState) -> Array:
    """Spatial twists ξ'_j = Ad_{H_j} ξ_j of every joint coordinate (eqs. 13–14).

    Shape (n_joints, 6, 2), rows (ω; v) with v the velocity of the point at the base origin:
    the unit twist of a revolute joint about axis ω̂ through p_j is (ω̂; p_j × ω̂).
    """
    A, _ = rotation_jacobians(state)
    v = np.cross(state.p[:, :, None], A, axis=1)
    return np.concatenate([A, v], axis=1)


def point_jacobian(state: ChainState, s_mm: float) -> Array:
    """Geometric Jacobian (6 × 2·n_joints, rows (ω; ṗ), eq. 10) of the backbone point at
    ``s_mm`` with respect to the joint rotation vectors: the critical-point Jacobian of §III
    for s < L, the tip Jacobian for s = L."""
    n = state.a.shape[0]
    L = (n - 1) * state.link_length_mm
    p, _ = state.point(s_mm)
    xi = joint_twists(state)
    s_j = np.arange(n) * state.link_length_mm
    # Joints proximal of the point move it; the joint at the point itself turns its frame.
    active = s_j <= s_mm + 1e-9 * L
    J = np.zeros((6, 2 * n))
    # Shift the twist's reference point from the base origin to p: ṗ = v + ω × p.
    omega = xi[:, :3, :]
    vel = xi[:, 3:, :] + np.cross(omega, p[None, :, None], axis=1)
    block = np.concatenate([omega, vel], axis=1)  # (n, 6, 2)
    block[~active] = 0.0
    J[:, :] = block.transpose(1, 0, 2).reshape(6, 2 * n)
    return J


def paper_angles(a: Array) -> Array:
    """(q_φ, q_θ) per joint (eq. 1) from rotation vectors: a = q_θ (−sin q_φ, cos q_φ)."""
    a = np.asarray(a, dtype=float).reshape(-1, 2)
    q_theta = np.hypot(a[:, 0], a[:, 1])
    q_phi = np.arctan2(-a[:, 0], a[:, 1])
    return np.stack([q_phi, q_theta], axis=1)


def from_paper_angles(q: Array) -> Array:
    """Rotation vectors from (q_φ, q_θ) per joint."""
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    return np.stack([-q[:, 1] * np.sin(q[:, 0]), q[:, 1] * np.cos(q[:, 0])], axis=1)


def paper_jacobian(state: ChainState, s_mm: float) -> Array:
    """Jacobian of eqs. (11)–(12): columns [ξ'_φ, ξ'_θ] per joint, with respect to the paper's
    (q_φ, q_θ). Singular (ξ'_φ = 0) at q_θ = 0, as the parameterisation is."""
    J = point_jacobian(state, s_mm)
    q = paper_angles(state.a)
    n = q.shape[0]
    out = np.empty_like(J)
    for j in range(n):
        phi, th = q[j]
        da_dphi = th * np.array([-np.cos(phi), -np.sin(phi)])
        da_dth = np.array([-np.sin(phi), np.cos(phi)])
        block = J[:, 2 * j : 2 * j + 2]
        out[:, 2 * j] = block @ da_dphi
        out[:, 2 * j + 1] = block @ da_dth
    return out


def reduced_to_joints(chain: Chain, bends: Array, planar: bool) -> Array:
    """Joint rotation vectors (n_joints, 2) for segment bends under constant curvature.

    ``bends``: planar — one angle (rad) per segment about body y (bending in x–z);
    spatial — (n_seg, 2) bend vectors about body x and y.
    """
    W = chain.segment_weights()
    n_seg = W.shape[1]
    b = np.asarray(bends, dtype=float)
    if planar:
        b = b.reshape(n_seg)
        a = np.zeros((chain.n_joints, 2))
        a[:, 1] = W @ b
        return a
    return np.asarray(W @ b.reshape(n_seg, 2), dtype=float)


def reduced_state(chain: Chain, q: Array, planar: bool = True) -> ChainState:
    """Forward kinematics in the controller's joint space q = (q1 insertion mm, bends…)."""
    q = np.asarray(q, dtype=float)
    return forward_kinematics(chain, reduced_to_joints(chain, q[1:], planar), base_z_mm=q[0])


def reduced_jacobian(state: ChainState, chain: Chain, s_mm: float, planar: bool = True) -> Array:
    """Jacobian (6 × (1 + bends)) of the point at ``s_mm`` with respect to the reduced joints:
    insertion translates everything along base z; each bend acts through the joint weights."""
    J = point_jacobian(state, s_mm)
    n = chain.n_joints
    W = chain.segment_weights()
    n_seg = W.shape[1]
    cols = [np.array([0, 0, 0, 0, 0, 1.0])]
    Jr = J.reshape(6, n, 2)
    if planar:
        cols.extend(Jr[:, :, 1] @ W[:, k] for k in range(n_seg))
    else:
        for k in range(n_seg):
            cols.append(Jr[:, :, 0] @ W[:, k])
            cols.append(Jr[:, :, 1] @ W[:, k])
    return np.stack(cols, axis=1)


def angular_difference(R_plus: Array, R_minus: Array) -> Array:
    """World-frame rotation vector taking R_minus to R_plus (for finite differences)."""
    return log_so3(R_plus @ R_minus.T)
