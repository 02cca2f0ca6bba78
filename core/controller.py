"""The steering controller of §III-A (eqs. 15–20, 41), with limits, in the reduced joints.

Each tick, with the reference x_d(t), ẋ_d(t) and a backbone to feed back (the model's own at q
in open loop, the FBG-measured one in closed loop):

    e     = x_d − x_tip                                                     (tracking error)
    J*    = Jᵀ (J Jᵀ + λ² I)⁻¹,  λ² = λ_max² (1 − (σ_min/σ_0)²) when σ_min < σ_0    (DLS, eq. 15)
    P     = I − J* J                                                        (eq. 18)
    ẋ_cp  = v_m (1 − ‖d₀‖/ε) d₀/‖d₀‖  when ‖d₀‖ ≤ ε, else 0                   (eq. 41)
    q̇     = J* (ẋ_d + K e) + P J_cp* ẋ_cp                                    (eq. 20)

then rate and range limits on every joint, q ← q + q̇ Δt, and the tendon model turns the bends
into moments, tensions and motor set-points (eqs. 21–36). Mode ``cl-noa`` leaves out the
avoidance term. The task is the tip position in the x–z plane for the planar testbed (two rows:
one redundant joint), in 3-D otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.obstacles import CriticalPoint, Obstacle, critical_point, critical_point_xz
from core.params import Manipulator
from core.reduced import ReducedModel, ReducedShape
from core.so3 import Array, CArray
from core.tendons import TendonModel, TendonSolution

__all__ = ["MODES", "ControlStep", "Controller", "dls_inverse"]

MODES = ("ol", "cl", "cl-noa")


def dls_inverse(J: Array, damping_max: float, threshold: float) -> tuple[Array, float]:
    """Damped least-squares inverse with damping rising as the smallest singular value falls
    below ``threshold`` (Nakamura & Hanafusa; eq. 15's J*). Returns (J*, λ²)."""
    JJt = J @ J.T
    if JJt.shape == (2, 2):  # closed forms for the 2 × 2 Gram matrix (the planar task)
        a, b, d = float(JJt[0, 0]), float(JJt[0, 1]), float(JJt[1, 1])
        tr, det = a + d, a * d - b * b
        sigma_min = math.sqrt(max(0.5 * (tr - math.sqrt(max(tr * tr - 4 * det, 0.0))), 0.0))
        lam2 = 0.0
        if sigma_min < threshold:
            lam2 = damping_max**2 * (1.0 - (sigma_min / threshold) ** 2)
        a, d = a + lam2, d + lam2
        det = a * d - b * b
        G = np.array([[d / det, -b / det], [-b / det, a / det]])
        return np.asarray(J.T @ G, dtype=float), lam2
    sigma_min = float(np.sqrt(max(np.linalg.eigvalsh(JJt)[0], 0.0)))
    lam2 = 0.0
    if sigma_min < threshold:
        lam2 = damping_max**2 * (1.0 - (sigma_min / threshold) ** 2)
    inv = J.T @ np.linalg.inv(JJt + lam2 * np.eye(JJt.shape[0]))
    return np.asarray(inv, dtype=float), lam2


@dataclass(frozen=True)
class ControlStep:
    """What one tick decided."""

    t_s: float
    q: Array  # joint targets after the tick
    q_dot: Array
    reference_mm: Array  # (3,)
    tip_mm: Array  # (3,) the fed-back tip
    error_mm: Array  # (3,) x_d − x_tip (zero in y for the planar task)
    critical: CriticalPoint | None
    avoidance_active: bool
    damping: float  # λ²
    limited: bool  # a rate or range limit clipped q̇ or q
    tendons: TendonSolution


class Controller:
    """Eq. 20 in the reduced joints of :class:`ReducedModel`, with the tendon model."""

    def __init__(
        self,
        manip: Manipulator,
        mode: str = "cl",
        obstacles: Sequence[Obstacle] = (),
        planar: bool = True,
        gain_per_s: float | None = None,
        fast: bool = True,
    ) -> None:
        """``fast``: the planar task's plain-float path (:meth:`step_xz`); ``False``
        keeps every tick on the array path (the reference the fast path is tested against)."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        ctl = manip.control
        self.manip = manip
        self.mode = mode
        self.fast = fast
        self.obstacles = tuple(obstacles)
        self.model = ReducedModel(manip, ctl.links, planar)
        self.tendons = TendonModel(manip)
        self.gain = ctl.gain_per_s if gain_per_s is None else float(gain_per_s)
        self.dt_s = 1.0 / ctl.rate_hz
        self.rows = [0, 2] if planar else [0, 1, 2]
        n_bend = self.model.n_q - 1
        self.q_min = np.array([manip.insertion.min_mm] + [-np.radians(ctl.max_bend_deg)] * n_bend)
        self.q_max = -self.q_min
        self.q_max[0] = manip.insertion.max_mm
        self.rate_max = np.array(
            [manip.insertion.max_speed_mm_per_s]
            + [np.radians(ctl.max_bend_rate_deg_per_s)] * n_bend
        )
        self.q = np.zeros(self.model.n_q)
        self.q[0] = np.clip(0.0, self.q_min[0], self.q_max[0])
        self.rate_max_list = self.rate_max.tolist()
        self._pairs = self.tendons.planar_pairs
        self.q_min_list = self.q_min.tolist()
        self.q_max_list = self.q_max.tolist()

    def reset(self, q: Array | None = None) -> None:
        self.q = np.zeros(self.model.n_q) if q is None else np.asarray(q, dtype=float).copy()

    def _jacobian(self, shape: ReducedShape, s_mm: float) -> Array:
        if self.model.planar:
            return self.model.jacobian_xz(shape, s_mm)
        return self.model.jacobian(shape, s_mm)[self.rows]

    def _saturate(self, q_track: list[float], q_avoid: list[float]) -> tuple[list[float], bool]:
        """Rate limits with task priority: the tracking term is kept whole (scaled only if it
        alone breaks a limit); the avoidance term is scaled by the largest α ∈ [0, 1] with
        |q̇_track + α q̇_avoid| within every limit. Plain floats (both paths use it)."""
        lim = self.rate_max_list
        n = len(q_track)
        over = max(abs(q_track[i]) / lim[i] for i in range(n))
        if over > 1.0:
            return [x / over for x in q_track], True
        alpha = 1.0
        for i in range(n):
            a, qt = q_avoid[i], q_track[i]
            if a > 0 and qt + a > lim[i]:
                alpha = min(alpha, (lim[i] - qt) / a)
            elif a < 0 and qt + a < -lim[i]:
                alpha = min(alpha, (-lim[i] - qt) / a)
        alpha = max(alpha, 0.0)
        return [q_track[i] + alpha * q_avoid[i] for i in range(n)], alpha < 1.0

    @staticmethod
    def _dls2(J: list[list[float]], lam_max: float, sig0: float) -> tuple[list[list[float]], float]:
        """:func:`dls_inverse` for a 2 × n Jacobian in plain floats: (J* as n × 2, λ²)."""
        r0, r1 = J
        a = sum(x * x for x in r0)
        b = sum(x * y for x, y in zip(r0, r1, strict=True))
        d = sum(y * y for y in r1)
        tr, det = a + d, a * d - b * b
        smin = math.sqrt(max(0.5 * (tr - math.sqrt(max(tr * tr - 4 * det, 0.0))), 0.0))
        lam2 = lam_max**2 * (1.0 - (smin / sig0) ** 2) if smin < sig0 else 0.0
        a, d = a + lam2, d + lam2
        det = a * d - b * b
        g00, g01, g11 = d / det, -b / det, a / det
        return [[x * g00 + y * g01, x * g01 + y * g11] for x, y in zip(r0, r1, strict=True)], lam2

    def step_xz(
        self,
        t_s: float,
        reference_mm: Array,
        reference_velocity_mm_per_s: Array,
        measured_xz: CArray | None = None,
        measured_s_mm: Array | None = None,
    ) -> ControlStep:
        """:meth:`step` for the planar task, the backbone as complex x + i z points (what
        :meth:`LoopSensor.points_xz` gives), in plain floats: the matrices are 2 × 3, where
        numpy's per-call cost would dominate. Same equations and results as the array path
        (tested). ``measured_xz`` None, or open loop: the model's backbone is fed back."""
        ctl = self.manip.control
        L = self.model.chain.length_mm
        Z = self.model.planar_xz(self.q)
        s_nodes: Array
        if self.mode == "ol" or measured_xz is None:
            Zb, s_nodes = Z, self.model.s_joints
        else:
            Zb = measured_xz
            if measured_s_mm is None:
                s_nodes = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(Zb)))])
            else:
                s_nodes = measured_s_mm
        tip = complex(Zb[-1])
        rx, _, rz = (float(v) for v in reference_mm)
        vx, _, vz = (float(v) for v in reference_velocity_mm_per_s)
        ex, ez = rx - tip.real, rz - tip.imag
        J = self.model.jacobian_xz_complex(self.q, Z, L)
        Jinv, lam2 = self._dls2(J, ctl.damping_max, ctl.singular_threshold)
        ux, uz = vx + self.gain * ex, vz + self.gain * ez
        q_track = [r[0] * ux + r[1] * uz for r in Jinv]
        n = len(q_track)
        q_avoid = [0.0] * n
        cp = critical_point_xz(Zb, s_nodes, self.obstacles, t_s) if self.obstacles else None
        active = False
        eps = ctl.avoidance_distance_mm
        if cp is not None and self.mode != "cl-noa" and cp.distance_mm <= eps:
            dist = cp.distance_mm
            scale = (1.0 if dist >= 0 else -1.0) / max(abs(dist), 1e-9)
            speed = ctl.avoidance_speed_mm_per_s * (1.0 - dist / eps)
            cx, cz = speed * scale * float(cp.d0_mm[0]), speed * scale * float(cp.d0_mm[2])
            Jc = self.model.jacobian_xz_complex(self.q, Z, min(cp.s_mm, L))
            Jcinv, _ = self._dls2(Jc, ctl.damping_max, ctl.singular_threshold)
            w = [r[0] * cx + r[1] * cz for r in Jcinv]  # J_cp* ẋ_cp
            Jw = [sum(J[k][j] * w[j] for j in range(n)) for k in range(2)]
            q_avoid = [w[i] - (Jinv[i][0] * Jw[0] + Jinv[i][1] * Jw[1]) for i in range(n)]  # P w
            active = True
        q_dot, limited = self._saturate(q_track, q_avoid)
        q = self.q.tolist()
        dt = self.dt_s
        for i in range(n):
            v = q[i] + q_dot[i] * dt
            lo, hi = self.q_min_list[i], self.q_max_list[i]
            if v < lo or v > hi:
                limited = True
                v = min(max(v, lo), hi)
            q[i] = v
        self.q = np.array(q)
        if self._pairs:
            tendons = self.tendons.for_planar_bends(q[1:])
        else:
            tendons = self.tendons.for_bends(self.q[1:])
        return ControlStep(
            t_s,
            self.q.copy(),
            np.array(q_dot),
            np.array([rx, 0.0, rz]),
            np.array([tip.real, 0.0, tip.imag]),
            np.array([ex, 0.0, ez]),
            cp,
            active,
            lam2,
            limited or not tendons.feasible,
            tendons,
        )

    def step(
        self,
        t_s: float,
        reference_mm: Array,
        reference_velocity_mm_per_s: Array,
        measured_points_mm: Array | None = None,
        measured_s_mm: Array | None = None,
    ) -> ControlStep:
        """One tick. ``measured_points_mm``: the FBG backbone (base → tip, base frame, mm) in
        the closed-loop modes, ``measured_s_mm`` its nodes' arc lengths if known; ignored in
        open loop (the model's backbone is fed back)."""
        ctl = self.manip.control
        closed = self.mode != "ol" and measured_points_mm is not None
        if self.model.planar and self.fast:
            P = np.asarray(measured_points_mm, dtype=float) if closed else None
            return self.step_xz(
                t_s,
                reference_mm,
                reference_velocity_mm_per_s,
                P[:, 0] + 1j * P[:, 2] if P is not None else None,
                measured_s_mm if closed else None,
            )
        shape = self.model.shape(self.q)
        if not closed:
            points = shape.p
            s_nodes: Array | None = self.model.s_joints
        else:
            points = np.asarray(measured_points_mm, dtype=float)
            s_nodes = measured_s_mm
        tip = points[-1]
        rows = self.rows
        e = np.asarray(reference_mm, float) - tip
        if self.model.planar:
            e[1] = 0.0
        J = self._jacobian(shape, self.model.chain.length_mm)
        Jinv, lam2 = dls_inverse(J, ctl.damping_max, ctl.singular_threshold)
        xd = np.asarray(reference_velocity_mm_per_s, float)[rows]
        q_dot = Jinv @ (xd + self.gain * e[rows])
        cp = (
            critical_point(points, self.obstacles, t_s, s_nodes_mm=s_nodes)
            if self.obstacles
            else None
        )
        active = False
        q_avoid = np.zeros_like(q_dot)
        eps = ctl.avoidance_distance_mm
        if cp is not None and self.mode != "cl-noa" and cp.distance_mm <= eps:
            n = cp.d0_mm / max(abs(cp.distance_mm), 1e-9) * np.sign(cp.distance_mm or 1.0)
            x_cp = ctl.avoidance_speed_mm_per_s * (1.0 - cp.distance_mm / eps) * n
            J_cp = self._jacobian(shape, min(cp.s_mm, self.model.chain.length_mm))
            J_cp_inv, _ = dls_inverse(J_cp, ctl.damping_max, ctl.singular_threshold)
            P = np.eye(self.model.n_q) - Jinv @ J
            q_avoid = P @ (J_cp_inv @ x_cp[rows])
            active = True
        q_list, limited = self._saturate(q_dot.tolist(), q_avoid.tolist())
        q_dot = np.array(q_list)
        q_new = self.q + q_dot * self.dt_s
        clipped = np.minimum(np.maximum(q_new, self.q_min), self.q_max)
        limited = limited or bool((clipped != q_new).any())
        self.q = clipped
        bends = self.q[1:] if self.model.planar else self.q[1:].reshape(-1, 2)
        tendons = self.tendons.for_bends(bends)
        return ControlStep(
            t_s,
            self.q.copy(),
            q_dot,
            np.asarray(reference_mm, float),
            tip,
            e,
            cp,
            active,
            lam2,
            limited or not tendons.feasible,
            tendons,
        )
