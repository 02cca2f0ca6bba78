"""The controller's joint space (§VI-C): insertion q1 plus bend angles, on the rigid-link chain.

q = (q1 [mm], θ_1, …, θ_k [rad]) for the planar testbed (bending about body y, in the x–z plane),
or q = (q1, θ_1x, θ_1y, …) spatially. Each segment's bend is spread over its joints as constant
curvature (:meth:`Chain.segment_weights`), so the model is the paper's 20-link chain driven by
the controller's few joints.

The planar case has a fast path: every joint turns about body y, so the link directions are a
cumulative sum of angles and the Jacobian of a backbone point is a sum of in-plane levers. The
spatial case uses :func:`core.rigid_link.reduced_state` / :func:`reduced_jacobian` (the same
numbers in the plane; tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.params import Manipulator
from core.rigid_link import Chain, reduced_jacobian, reduced_state
from core.so3 import Array, CArray

__all__ = ["ReducedModel", "ReducedShape"]


def _solve2(A: list[list[float]], b: list[float]) -> list[float]:
    """A 2 × 2 linear solve in plain floats (Cramer)."""
    det = A[0][0] * A[1][1] - A[0][1] * A[1][0]
    return [(b[0] * A[1][1] - A[0][1] * b[1]) / det, (A[0][0] * b[1] - b[0] * A[1][0]) / det]


@dataclass(frozen=True)
class ReducedShape:
    """Backbone of the model at joints q: joint points (n_joints, 3), link directions."""

    q: Array
    p: Array  # (n_joints, 3), p[-1] the tip
    direction: Array  # (n_links, 3) unit tangent of each link

    @property
    def p_tip_mm(self) -> Array:
        return np.asarray(self.p[-1], dtype=float)


class ReducedModel:
    """Forward kinematics and Jacobians in the controller's joints."""

    def __init__(self, manip: Manipulator, links: int | None = None, planar: bool = True):
        self.manip = manip
        self.planar = planar
        self.chain = Chain.from_manipulator(manip, links or manip.control.links)
        self.W = self.chain.segment_weights()  # (n_joints, n_seg)
        self.n_seg = self.W.shape[1]
        self.n_q = 1 + self.n_seg * (1 if planar else 2)
        self.link_mm = self.chain.link_length_mm
        self.s_joints = self.chain.joint_s_mm
        self._W_cols = self.W.T.tolist()
        self._W_links = np.ascontiguousarray(self.W[:-1])
        self._i_link = 1j * self.link_mm
        self._bend_nodes: tuple[tuple[int, int], list[int]] | None = None

    def shape(self, q: Array) -> ReducedShape:
        q = np.asarray(q, dtype=float)
        if not self.planar:
            st = reduced_state(self.chain, q, planar=False)
            return ReducedShape(q, st.p, st.Q[:-1, :, 2])
        a = self.W @ q[1:]  # joint angles about body y
        phi = np.cumsum(a[:-1])  # direction of each link
        d = np.zeros((phi.size, 3))
        d[:, 0] = np.sin(phi)
        d[:, 2] = np.cos(phi)
        p = np.zeros((self.chain.n_joints, 3))
        p[0, 2] = q[0]
        p[1:, 0] = np.cumsum(d[:, 0]) * self.link_mm
        p[1:, 2] = q[0] + np.cumsum(d[:, 2]) * self.link_mm
        return ReducedShape(q, p, d)

    def planar_xz(self, q: Array) -> CArray:
        """Joint positions as complex numbers x + i z (planar; the loop's fast path):
        link k heads φ_k = Σ_{j≤k} a_j from +z toward +x, so it adds l e^{i(π/2 − φ_k)}."""
        phi = np.cumsum(self._W_links @ q[1:])
        Z = np.empty(self.chain.n_joints, dtype=complex)
        z0 = 1j * float(q[0])
        Z[0] = z0
        np.cumsum(self._i_link * np.exp(-1j * phi), out=Z[1:])  # l (sin φ + i cos φ)
        Z[1:] += z0
        return Z

    def bends_from_xz(self, Zb: CArray, s_nodes_mm: Array) -> list[float]:
        """Each segment's bend angle (rad) on a measured planar backbone (complex x + i z
        points at arc lengths ``s_nodes_mm``): the turn of its tangent from the segment's start
        to its end, the quantity the reduced joints' θ_k stand for (the heading at a node is the
        mean of its two chords' headings; at the tip, extrapolated from the last two)."""
        key = (id(s_nodes_mm), len(Zb))
        if self._bend_nodes is None or self._bend_nodes[0] != key:
            s = np.asarray(s_nodes_mm, dtype=float)
            ends = [int(np.argmin(np.abs(s - e))) for e in self.chain.segment_ends_mm]
            self._bend_nodes = (key, ends)
        ends = self._bend_nodes[1]
        last = len(Zb) - 2  # the last chord

        def heading(k: int) -> float:  # chord k, from +z toward +x
            d = complex(Zb[k + 1]) - complex(Zb[k])
            return math.atan2(d.real, d.imag)

        out, prev = [], 0.0
        for k in ends:
            if k <= 0:
                head = 0.0
            elif k > last:
                h1 = heading(last)
                head = h1 + 0.5 * (h1 - heading(last - 1)) if last else h1
            else:
                head = 0.5 * (heading(k - 1) + heading(k))
            out.append(head - prev)
            prev = head
        return out

    def fit_bends_xz(
        self,
        q1_mm: float,
        tip_xz: complex,
        prior: list[float],
        start: list[float] | None = None,
        weight_mm_per_rad: float = 5.0,
    ) -> tuple[list[float], CArray, list[list[float]]]:
        """Bends whose model tip (at insertion ``q1_mm``) is the measured ``tip_xz``, closest to
        ``prior`` (the tangent turns of :meth:`bends_from_xz`): one Gauss–Newton step on
        ‖tip(θ) − tip_m‖² + w² ‖θ − θ_prior‖² (w in mm/rad keeps it defined where the tip cannot
        move, e.g. along z when straight) from ``start``, the last tick's fit (one step a tick
        tracks it; from the prior on the first). With friction the real curvature falls guide
        by guide, so the tangent turns put the model's tip elsewhere; these put it where the FBG
        tip is, so the model's Jacobian and self-motion are taken where the manipulator's tip
        is. Returns (bends, the model's joints x + i z at the linearisation point, the tip
        Jacobian rows there): the loop uses the last two as the tick's, a fraction of a degree
        from the fit, one forward kinematics and one Jacobian a tick."""
        th = list(start if start is not None else prior)
        w2 = weight_mm_per_rad**2
        q = np.array([q1_mm, *th])
        Z = self.planar_xz(q)
        J = self.jacobian_xz_complex(q, Z, self.chain.length_mm)
        tip = complex(Z[-1])
        rx, rz = tip.real - tip_xz.real, tip.imag - tip_xz.imag
        n = len(th)
        # normal equations (n × n): (JᵀJ + w² I) Δ = −Jᵀ r − w² (θ − θ_prior)
        j0, j1 = J[0][1:], J[1][1:]
        A = [[j0[i] * j0[k] + j1[i] * j1[k] for k in range(n)] for i in range(n)]
        b = [-(j0[i] * rx + j1[i] * rz) - w2 * (th[i] - prior[i]) for i in range(n)]
        for i in range(n):
            A[i][i] += w2
        d = _solve2(A, b) if n == 2 else np.linalg.solve(np.array(A), np.array(b)).tolist()
        return [th[i] + d[i] for i in range(n)], Z, J

    def jacobian_xz_complex(self, q: Array, Z: CArray, s_mm: float) -> list[list[float]]:
        """x, z rows of ∂p(s)/∂q from the complex joint positions: turning joint j about +y
        moves p by e_y × (p − p_j), which is −i (Z_p − Z_j) in x + i z. Plain Python over
        the joints (they are few; numpy's per-call cost would dominate)."""
        Zl = Z.tolist() if isinstance(Z, np.ndarray) else Z
        k = min(max(int(s_mm // self.link_mm), 0), self.chain.n_links - 1)
        Zp = Zl[k] + (s_mm - k * self.link_mm) / self.link_mm * (Zl[k + 1] - Zl[k])
        n_act = min(int((s_mm + 1e-9) // self.link_mm) + 1, len(Zl))
        cols = []
        for w_col in self._W_cols:
            acc = 0j
            for j in range(n_act):
                wj = w_col[j]
                if wj:
                    acc += wj * (Zp - Zl[j])
            cols.append(-1j * acc)
        return [[0.0, *(c.real for c in cols)], [1.0, *(c.imag for c in cols)]]

    def point(self, shape: ReducedShape, s_mm: float) -> Array:
        """Backbone point at arc length ``s_mm`` (0 … L)."""
        k = min(max(int(s_mm // self.link_mm), 0), self.chain.n_links - 1)
        return np.asarray(shape.p[k] + (s_mm - k * self.link_mm) * shape.direction[k], float)

    def jacobian_xz(self, shape: ReducedShape, s_mm: float) -> Array:
        """The x and z rows of :meth:`jacobian` (planar task), (2 × n_q), computed directly."""
        if not self.planar:
            return self.jacobian(shape, s_mm)[[0, 2]]
        k = min(max(int(s_mm // self.link_mm), 0), self.chain.n_links - 1)
        p = shape.p[k] + (s_mm - k * self.link_mm) * shape.direction[k]
        n_act = int(np.searchsorted(self.s_joints, s_mm + 1e-9, side="right"))
        Wa = self.W[:n_act]
        J = np.zeros((2, self.n_q))
        J[0, 1:] = (p[2] - shape.p[:n_act, 2]) @ Wa
        J[1, 1:] = (shape.p[:n_act, 0] - p[0]) @ Wa
        J[1, 0] = 1.0
        return J

    def jacobian(self, shape: ReducedShape, s_mm: float) -> Array:
        """∂p(s)/∂q, (3 × n_q): insertion moves every point along base z; bend k turns the
        joints it spreads over, each about its own body axis through its point (eq. 10)."""
        if not self.planar:
            st = reduced_state(self.chain, shape.q, planar=False)
            return np.asarray(reduced_jacobian(st, self.chain, s_mm, planar=False)[3:], float)
        p = self.point(shape, s_mm)
        active = self.s_joints <= s_mm + 1e-9
        r = p - shape.p[active]  # lever from each active joint
        # rotation about +y of r: e_y × r = (r_z, 0, −r_x)
        dp_da = np.stack([r[:, 2], np.zeros(r.shape[0]), -r[:, 0]], axis=1)  # (n_active, 3)
        J = np.zeros((3, self.n_q))
        J[2, 0] = 1.0
        J[:, 1:] = dp_da.T @ self.W[active]
        return J
