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

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.obstacles import CriticalPoint, Obstacle, critical_point
from core.params import Manipulator
from core.reduced import ReducedModel
from core.so3 import Array
from core.tendons import TendonModel, TendonSolution

__all__ = ["MODES", "ControlStep", "Controller", "dls_inverse"]

MODES = ("ol", "cl", "cl-noa")


def dls_inverse(J: Array, damping_max: float, threshold: float) -> tuple[Array, float]:
    """Damped least-squares inverse with damping rising as the smallest singular value falls
    below ``threshold`` (Nakamura & Hanafusa; eq. 15's J*). Returns (J*, λ²)."""
    JJt = J @ J.T
    if JJt.shape == (2, 2):  # closed-form eigenvalues of the 2 × 2 Gram matrix
        tr, det = JJt[0, 0] + JJt[1, 1], JJt[0, 0] * JJt[1, 1] - JJt[0, 1] * JJt[1, 0]
        sigma_min = float(np.sqrt(max(0.5 * (tr - np.sqrt(max(tr * tr - 4 * det, 0.0))), 0.0)))
    else:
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
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        ctl = manip.control
        self.manip = manip
        self.mode = mode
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

    def reset(self, q: Array | None = None) -> None:
        self.q = np.zeros(self.model.n_q) if q is None else np.asarray(q, dtype=float).copy()

    def _saturate(self, q_track: Array, q_avoid: Array) -> tuple[Array, bool]:
        """Rate limits with task priority: the tracking term is kept whole (scaled only if it
        alone breaks a limit); the avoidance term is scaled by the largest α ∈ [0, 1] with
        |q̇_track + α q̇_avoid| within every limit."""
        lim = self.rate_max
        over = float(np.max(np.abs(q_track) / lim))
        if over > 1.0:
            return q_track / over, True
        alpha = 1.0
        for i in range(q_track.size):
            a = q_avoid[i]
            if a > 0 and q_track[i] + a > lim[i]:
                alpha = min(alpha, (lim[i] - q_track[i]) / a)
            elif a < 0 and q_track[i] + a < -lim[i]:
                alpha = min(alpha, (-lim[i] - q_track[i]) / a)
        return q_track + max(alpha, 0.0) * q_avoid, alpha < 1.0

    def step(
        self,
        t_s: float,
        reference_mm: Array,
        reference_velocity_mm_per_s: Array,
        measured_points_mm: Array | None = None,
    ) -> ControlStep:
        """One tick. ``measured_points_mm``: the FBG backbone (base → tip, base frame, mm) in
        the closed-loop modes; ignored in open loop (the model's backbone is fed back)."""
        ctl = self.manip.control
        shape = self.model.shape(self.q)
        if self.mode == "ol" or measured_points_mm is None:
            points = shape.p
        else:
            points = np.asarray(measured_points_mm, dtype=float)
        tip = points[-1]
        rows = self.rows
        e = np.zeros(3)
        e[rows] = (np.asarray(reference_mm, float) - tip)[rows]
        J = self.model.jacobian(shape, self.model.chain.length_mm)[rows]
        Jinv, lam2 = dls_inverse(J, ctl.damping_max, ctl.singular_threshold)
        xd = np.asarray(reference_velocity_mm_per_s, float)[rows]
        q_dot = Jinv @ (xd + self.gain * e[rows])
        cp = critical_point(points, self.obstacles, t_s) if self.obstacles else None
        active = False
        q_avoid = np.zeros_like(q_dot)
        eps = ctl.avoidance_distance_mm
        if cp is not None and self.mode != "cl-noa" and cp.distance_mm <= eps:
            n = cp.d0_mm / max(abs(cp.distance_mm), 1e-9) * np.sign(cp.distance_mm or 1.0)
            x_cp = ctl.avoidance_speed_mm_per_s * (1.0 - cp.distance_mm / eps) * n
            J_cp = self.model.jacobian(shape, min(cp.s_mm, self.model.chain.length_mm))[rows]
            J_cp_inv, _ = dls_inverse(J_cp, ctl.damping_max, ctl.singular_threshold)
            P = np.eye(self.model.n_q) - Jinv @ J
            q_avoid = P @ (J_cp_inv @ x_cp[rows])
            active = True
        q_dot, limited = self._saturate(q_dot, q_avoid)
        q_new = self.q + q_dot * self.dt_s
        clipped = np.clip(q_new, self.q_min, self.q_max)
        limited |= bool(np.any(clipped != q_new))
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
            limited or tendons.saturated,
            tendons,
        )
