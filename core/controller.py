"""The steering controller of §III-A (eqs. 15–20, 41), with limits inside the control law.

Each tick, with the reference x_d(t), ẋ_d(t) and a backbone to feed back (the model's own at
the command in open loop, the FBG-measured one in closed loop):

    q_m   = measured joints: insertion, and each segment's bend read off the fed-back backbone
            (the turn of its tangent, moved by one Gauss–Newton step so that the model's tip is
            the FBG tip: ReducedModel.fit_bends_xz); in open loop the command itself
    e     = x_d − x_tip                                                     (tracking error)
    J     = ∂x_tip/∂q at q_m; J* its DLS inverse, λ² = λ_max² (1 − (σ_min/σ_0)²) (eq. 15),
            in a joint metric where 1 rad of bend counts as ``insertion_weight_mm`` of insertion
    v     = v_m (1 − ‖d₀‖/ε)  when ‖d₀‖ ≤ ε, else 0: eq. 41's speed along d₀/‖d₀‖
    q̇_p   = k_p (q_plan(t) − q_m) while the reference moves (core/planner.py); without a plan
            the bends' pull toward straight
    q̇_0   = c* v + (I − c* c) q̇_p within ε, with c = nᵀ J_cp the critical point's normal row;
            q̇_p otherwise
    q̇     = J* (ẋ_d + K e) + (I − J* J) q̇_0                                  (eq. 20)

**Limits are the manipulator's, on q_m, inside the law.** Each joint's velocity is bounded by
its rate limit and by a braking bound toward its soft range, (q_lim − q_m)/τ. Eq. 20 is solved
with the saturation in the null space (SNS; Flacco, De Luca & Khatib, ICRA 2012 / IJRR 2015):
a joint that would break its bound is held at it and the task is redone with the remaining
joints (the redundant one takes over); only when those cannot do the task is it scaled down.

**The command runs ahead of the shape by the friction offset.** The command integrates q̇
(q_cmd ← q_cmd + q̇ Δt) and, in closed loop, may lead q_m by at most ``max_command_offset_deg``
(anti-windup: the integrator stops at that bound) and never asks for a tendon tension above
``max_tension_N`` (the bends that would are held): neither in the tendon model's tensions nor
in the *measured* ones (:attr:`Controller.measured_tension_N`, the drives' feedback, which the
plant's friction and elasticity put above the model's: Case I's distal tendon read 32.6 N
against a model tension clipped at 30 N): a tendon measured at its limit is pulled no
further. No bound is applied to the command as if it were the manipulator's bend: that wound
the loop up against a limit the manipulator was 40° away from. At rest (the dwells) errors
under ``rest_deadband_mm`` are held, not corrected: each correction reverses a tendon, whose
friction turning over jolts the shape.

**Priorities** (docs/measurements.md, "Steering"): tracking, then avoidance (eq. 41, along d₀'s
normal row), then the planned joints in the null space of both. Within ``avoidance_priority_mm``
of an obstacle, *not approaching it* comes before tracking: when the tracking solution would
move the critical point toward the obstacle, the joints solve the normal-velocity constraint
first and the tracking task in its null space. Mode ``cl-noa`` leaves avoidance out entirely.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from core.dls import constraint_first, damping_sq, dls_inverse, sns_solve
from core.obstacles import CriticalPoint, Obstacle, critical_point, critical_point_xz
from core.params import Manipulator
from core.planner import JointPlan
from core.reduced import ReducedModel
from core.so3 import Array, CArray
from core.tendons import TendonModel, TendonSolution

__all__ = ["MODES", "ControlStep", "Controller", "Mode", "damping_sq", "dls_inverse", "sns_solve"]

#: open loop, closed loop, closed loop without avoidance (§VI-C's three runs)
Mode = Literal["ol", "cl", "cl-noa"]
MODES: tuple[Mode, ...] = get_args(Mode)


@dataclass(frozen=True)
class ControlStep:
    """What one tick decided."""

    t_s: float
    q: Array  # joint targets (the command) after the tick
    q_dot: Array
    reference_mm: Array  # (3,)
    tip_mm: Array  # (3,) the fed-back tip
    error_mm: Array  # (3,) x_d − x_tip (zero in y for the planar task)
    critical: CriticalPoint | None
    avoidance_active: bool
    damping: float  # λ²
    limited: bool  # a joint bound, the task scale, the offset or a tension held something
    tendons: TendonSolution
    #: the joints the law was evaluated at: insertion and the measured bends (closed loop),
    #: the command (open loop)
    q_measured: Array | None = None
    #: task scale s of the SNS (1: the whole tracking task was done)
    task_scale: float = 1.0
    #: avoidance took priority over tracking this tick (within avoidance_priority_mm)
    avoidance_priority: bool = False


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
        plan: JointPlan | None = None,
        tendons: bool = True,
        skip_far_obstacles: bool = False,
    ) -> None:
        """``fast``: the planar task's Jacobians from complex points (:meth:`step_xz`);
        ``False`` computes them with the array routines (the reference the fast path is tested
        against). ``plan``: the planned joints, the null-space attractor. ``tendons`` False
        skips the tendon model (a preview on the model needs no set-points).
        ``skip_far_obstacles`` (the preview, whose plant is the model): after a critical point
        farther than ε + 1 mm, none is sought again until the backbone could have closed the
        gap (every joint at its rate limit, the obstacles at their fastest); the law is the
        same (avoidance acts only within ε), the ticks in between report no critical point."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        ctl = manip.control
        self.manip = manip
        self.mode = mode
        self.fast = fast
        self.plan = plan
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
        soft = np.radians(ctl.max_bend_deg - ctl.bend_soft_margin_deg)
        self._soft_lo = [manip.insertion.min_mm] + [-soft] * n_bend
        self._soft_hi = [manip.insertion.max_mm] + [soft] * n_bend
        self.rate_max = np.array(
            [manip.insertion.max_speed_mm_per_s]
            + [np.radians(ctl.max_bend_rate_deg_per_s)] * n_bend
        )
        self._rate = self.rate_max.tolist()
        self._offset = math.radians(ctl.max_command_offset_deg)
        self._weights = [ctl.insertion_weight_mm] + [1.0] * n_bend
        self.q = np.zeros(self.model.n_q)
        self.q[0] = np.clip(0.0, self.q_min[0], self.q_max[0])
        self._pairs = self.tendons.planar_pairs
        self._with_tendons = tendons
        #: the tendons' measured tensions (N, the drives' feedback), set by the loop each tick
        #: before :meth:`step_xz`; None: not known (the model's tensions alone are limited)
        self.measured_tension_N: Sequence[float] | None = None
        self._last_pull: list[float] | None = None
        self._skip_far = skip_far_obstacles
        L = self.model.chain.length_mm
        # how fast any backbone point can approach any obstacle, mm/s
        self._sweep_mm_per_s = (
            float(self.rate_max[0])
            + float(np.sum(self.rate_max[1:])) * L
            + max((ob.max_speed_mm_per_s() for ob in self.obstacles), default=0.0)
        )
        self._far_until_s = -math.inf
        self._no_tendons = TendonSolution(np.zeros(0), np.zeros(0), np.zeros((0, 2)), False)

    def reset(self, q: Array | None = None) -> None:
        self.q = np.zeros(self.model.n_q) if q is None else np.asarray(q, dtype=float).copy()
        self._fit = None
        self._far_until_s = -math.inf
        self._last_pull = None

    def _critical_xz(self, Zb: CArray, s_nodes: Array, t_s: float) -> CriticalPoint | None:
        """The critical point of the backbone (``skip_far_obstacles``: not while it cannot be
        within ε + 1 mm yet)."""
        if self._skip_far and t_s < self._far_until_s:
            return None
        cp = critical_point_xz(Zb, s_nodes, self.obstacles, t_s)
        if self._skip_far and cp is not None:
            gap = cp.distance_mm - self.manip.control.avoidance_distance_mm - 1.0
            if gap > 0.0:
                self._far_until_s = t_s + gap / self._sweep_mm_per_s
        return cp

    # -- the law, shared by both paths ----------------------------------------------------------
    def _bounds(self, q_m: list[float]) -> tuple[list[float], list[float]]:
        """Joint-velocity bounds at the measured joints: rate limits, and braking toward the
        soft range ((q_lim − q_m)/τ; beyond it, back toward it)."""
        tau = self.manip.control.limit_braking_s
        lo, hi = [], []
        for i, q in enumerate(q_m):
            r = self._rate[i]
            h = min(r, (self._soft_hi[i] - q) / tau)
            low = max(-r, (self._soft_lo[i] - q) / tau)
            lo.append(min(low, h))
            hi.append(max(h, low))
        return lo, hi

    def _secondary(self, t_s: float, q_m: list[float]) -> list[float]:
        """q̇_0 without an obstacle within ε: toward the plan, or the bends toward straight."""
        ctl = self.manip.control
        if self.plan is not None:
            qp = self.plan.at(t_s)
            k = ctl.plan_gain_per_s
            return [k * (qp[i] - q_m[i]) for i in range(len(q_m))]
        k = ctl.limit_gain_per_s
        return [0.0] + [-k * q for q in q_m[1:]]

    def _law(
        self,
        t_s: float,
        J: list[list[float]],
        u: list[float],
        q_m: list[float],
        avoid: tuple[list[list[float]], list[float], list[float]] | None,
    ) -> tuple[list[float], float, float, bool, bool]:
        """q̇ from eq. 20 with SNS; ``avoid``: (J_cp rows, ẋ_cp, unit normal) within ε.
        Returns (q̇, task scale, λ², limited, avoidance took priority)."""
        lo, hi = self._bounds(q_m)
        n = len(q_m)
        plan = self._secondary(t_s, q_m) if self._moving else [0.0] * n
        # the joint-space metric of every minimum-norm solution below: insertion in units of
        # ``insertion_weight_mm`` (1 mm ≡ 1 rad would make the bends do the z motion, through
        # the friction, where the stage does it for free)
        w0 = self._weights[0]  # the bends' weight is 1
        J = [[row[0] * w0, *row[1:]] for row in J]
        lo = [lo[0] / w0, *lo[1:]]
        hi = [hi[0] / w0, *hi[1:]]
        plan = [plan[0] / w0, *plan[1:]]
        if avoid is not None:
            avoid = ([[row[0] * w0, *row[1:]] for row in avoid[0]], avoid[1], avoid[2])
        q_dot, scale, lam2, limited, priority = self._law_scaled(J, u, lo, hi, plan, avoid)
        return [q_dot[0] * w0, *q_dot[1:]], scale, lam2, limited, priority

    def _law_scaled(
        self,
        J: list[list[float]],
        u: list[float],
        lo: list[float],
        hi: list[float],
        plan: list[float],
        avoid: tuple[list[list[float]], list[float], list[float]] | None,
    ) -> tuple[list[float], float, float, bool, bool]:
        ctl = self.manip.control
        lam, sig = ctl.damping_max, ctl.singular_threshold
        n = len(lo)
        if avoid is not None:
            # eq. 41 along d₀: the critical point's normal velocity v = ‖ẋ_cp‖ through the
            # normal row c = nᵀ J_cp (its DLS inverse c* = cᵀ/(c cᵀ + λ_c²)); the plan's pull
            # in the null space of that row (priorities: tracking, avoidance, plan)
            Jc, xc, nrm = avoid
            m_rows = len(nrm)
            c = [sum(nrm[r] * Jc[r][i] for r in range(m_rows)) for i in range(n)]
            v = math.sqrt(sum(x * x for x in xc))
            cc = sum(x * x for x in c)
            lam_c2 = damping_sq(cc, lam, sig)  # one row: σ_min² = c cᵀ
            g = 1.0 / (cc + lam_c2) if cc + lam_c2 > 0.0 else 0.0
            cp_dot = sum(c[i] * plan[i] for i in range(n))
            q0 = [g * c[i] * (v - cp_dot) + plan[i] for i in range(n)]
        else:
            q0 = plan
        q_dot, scale, lam2 = sns_solve(J, u, q0, lo, hi, lam, sig)
        limited = scale < 1.0
        priority = False
        if avoid is not None and self._dist is not None and self._dist < ctl.avoidance_priority_mm:
            Jc, _, nrm = avoid
            c = [sum(nrm[r] * Jc[r][i] for r in range(len(nrm))) for i in range(n)]
            need = 20.0 * (ctl.avoidance_priority_mm - self._dist)  # mm/s away from it
            if sum(c[i] * q_dot[i] for i in range(n)) < need:
                q_dot = constraint_first(J, u, c, need, lo, hi, lam, sig)
                priority = limited = True
        return q_dot, scale, lam2, limited, priority

    def _integrate(
        self, q_dot: list[float], q_m: list[float], closed: bool
    ) -> tuple[bool, TendonSolution]:
        """q_cmd ← q_cmd + q̇ Δt; in closed loop within ±max_command_offset of q_m; bends that
        would need a tension above the limit are held (anti-windup)."""
        q_old = self.q.tolist()
        dt = self.dt_s
        q = [q_old[i] + q_dot[i] * dt for i in range(len(q_old))]
        limited = False
        q[0] = min(max(q[0], self.q_min[0]), self.q_max[0])
        if closed:
            off = self._offset
            for i in range(1, len(q)):
                lo, hi = q_m[i] - off, q_m[i] + off
                # never push further out; a command already beyond (the shape moved back
                # under it) may only come back
                if q[i] > hi:
                    q[i], limited = min(q[i], max(hi, q_old[i])), True
                elif q[i] < lo:
                    q[i], limited = max(q[i], min(lo, q_old[i])), True
        if not self._with_tendons:
            self.q = np.array(q)
            return limited, self._no_tendons
        tendons = self._tendons(q)
        if tendons.saturated:  # a tension at its limit: hold the bends (not the insertion)
            held = [q[0], *q_old[1:]]
            t_held = self._tendons(held)
            if not t_held.saturated or max(t_held.tension_N) <= max(tendons.tension_N):
                q, tendons, limited = held, t_held, True
        if self._pulls_a_tendon_at_its_limit(tendons):
            held = [q[0], *q_old[1:]]
            q, tendons, limited = held, self._tendons(held), True
        self.q = np.array(q)
        self._last_pull = tendons.pull_in_mm.tolist()
        return limited, tendons

    def _pulls_a_tendon_at_its_limit(self, tendons: TendonSolution) -> bool:
        """Whether ``tendons`` pulls in further a tendon whose *measured* tension is at
        ``max_tension_N`` already (the bends are then held, as for a model tension at it)."""
        measured, last = self.measured_tension_N, self._last_pull
        if measured is None or last is None or len(measured) != len(last):
            return False
        limit = self.manip.control.max_tension_N
        new = tendons.pull_in_mm.tolist()
        return any(
            t >= limit and u > u0 + 1e-9 for t, u, u0 in zip(measured, new, last, strict=True)
        )

    def _tendons(self, q: list[float]) -> TendonSolution:
        if self.model.planar and self._pairs:
            return self.tendons.for_planar_bends(q[1:])
        bends = np.array(q[1:]) if self.model.planar else np.array(q[1:]).reshape(-1, 2)
        return self.tendons.for_bends(bends)

    def _avoid_terms(self, cp: CriticalPoint | None) -> tuple[list[float], list[float]] | None:
        """ẋ_cp of eq. 41 and the unit normal d₀/‖d₀‖ (task rows), or None outside ε."""
        self._dist = None if cp is None else float(cp.distance_mm)
        if cp is None or self.mode == "cl-noa":
            return None
        ctl = self.manip.control
        eps = ctl.avoidance_distance_mm
        dist = cp.distance_mm
        if dist > eps:
            return None
        sign = 1.0 if dist >= 0 else -1.0
        nrm = [sign * float(cp.d0_mm[r]) / max(abs(dist), 1e-9) for r in self.rows]
        speed = ctl.avoidance_speed_mm_per_s * (1.0 - dist / eps)
        return [speed * x for x in nrm], nrm

    # -- the planar hot path ---------------------------------------------------------------------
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
        numpy's per-call cost would dominate. ``measured_xz`` None, or open loop: the model's
        backbone at the command is fed back."""
        L = self.model.chain.length_mm
        closed = not (self.mode == "ol" or measured_xz is None)
        s_nodes: Array
        if not closed:
            q_m = self.q.tolist()
            Zb = self.model.planar_xz(self.q)
            s_nodes = self.model.s_joints
            Z = Zb
        else:
            Zb = measured_xz  # type: ignore[assignment]
            if measured_s_mm is None:
                s_nodes = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(Zb)))])
            else:
                s_nodes = measured_s_mm
            tangent = self.model.bends_from_xz(Zb, s_nodes)
            # the fit linearises at its start: the tick's Jacobian is taken there
            self._q_lin = [float(self.q[0]), *(self._fit if self._fit is not None else tangent)]
            bends, Z, self._J_fit = self.model.fit_bends_xz(
                float(self.q[0]), complex(Zb[-1]), tangent, self._fit
            )
            self._fit = bends
            q_m = [float(self.q[0]), *bends]
        return self._finish_planar(
            t_s, reference_mm, reference_velocity_mm_per_s, Zb, s_nodes, Z, q_m, closed, L
        )

    def _finish_planar(
        self,
        t_s: float,
        reference_mm: Array,
        reference_velocity_mm_per_s: Array,
        Zb: CArray,
        s_nodes: Array,
        Z: CArray,
        q_m: list[float],
        closed: bool,
        L: float,
    ) -> ControlStep:
        tip = complex(Zb[-1])
        rx, rz = float(reference_mm[0]), float(reference_mm[2])
        vx, vz = float(reference_velocity_mm_per_s[0]), float(reference_velocity_mm_per_s[2])
        ex, ez = rx - tip.real, rz - tip.imag
        qm_arr = np.array(q_m)
        if closed and self._J_fit:
            # the fit's, at its linearisation (the last tick's fit: a fraction of a degree off)
            J = (
                self._J_fit
                if self.fast
                else self.model.jacobian_xz(self.model.shape(np.array(self._q_lin)), L).tolist()
            )
        elif self.fast:
            J = self.model.jacobian_xz_complex(qm_arr, Z, L)
        else:
            J = self.model.jacobian_xz(self.model.shape(qm_arr), L).tolist()
        u = [vx + self.gain * ex, vz + self.gain * ez]
        cp = self._critical_xz(Zb, s_nodes, t_s) if self.obstacles else None
        terms = self._avoid_terms(cp)
        avoid = None
        if terms is not None and cp is not None:
            s_cp = min(cp.s_mm, L)
            if self.fast:
                Jc = self.model.jacobian_xz_complex(qm_arr, Z, s_cp)
            else:
                # where the fast path takes it: Z, the fit's linearisation when it ran (as J)
                q_at = np.array(self._q_lin) if closed and self._J_fit else qm_arr
                Jc = self.model.jacobian_xz(self.model.shape(q_at), s_cp).tolist()
            avoid = (Jc, terms[0], terms[1])
        # the plan's pull acts while the reference moves: at rest (the dwells) it would only
        # turn the friction over and jolt the shape
        self._moving = vx != 0.0 or vz != 0.0
        if closed and not self._moving:
            # at rest, hold within a dead band: each correction of a fraction of a mm reverses
            # a tendon, whose friction turning over first moves the shape the other way (a
            # hunting limit cycle); correct once the error leaves the band, down to half of it
            band = self.manip.control.rest_deadband_mm
            err = math.hypot(ex, ez)
            if err > band:
                self._holding = False
            elif err < 0.5 * band:
                self._holding = True
            if self._holding:
                u = [0.0, 0.0]
        else:
            self._holding = False
        q_dot, scale, lam2, limited, prio = self._law(t_s, J, u, q_m, avoid)
        lim2, tendons = self._integrate(q_dot, q_m, closed)
        return ControlStep(
            t_s,
            self.q.copy(),
            np.array(q_dot),
            np.array([rx, 0.0, rz]),
            np.array([tip.real, 0.0, tip.imag]),
            np.array([ex, 0.0, ez]),
            cp,
            avoid is not None,
            lam2,
            limited or lim2 or not tendons.feasible,
            tendons,
            qm_arr,
            scale,
            prio,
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
        closed = self.mode != "ol" and measured_points_mm is not None
        if self.model.planar:
            P = np.asarray(measured_points_mm, dtype=float) if closed else None
            return self.step_xz(
                t_s,
                reference_mm,
                reference_velocity_mm_per_s,
                P[:, 0] + 1j * P[:, 2] if P is not None else None,
                measured_s_mm if closed else None,
            )
        # spatial: the command is fed back (the measured bends of a spatial backbone are not
        # read off yet), the same law in three task rows
        shape = self.model.shape(self.q)
        points = shape.p if not closed else np.asarray(measured_points_mm, dtype=float)
        s_nodes = self.model.s_joints if not closed else measured_s_mm
        tip = points[-1]
        e = np.asarray(reference_mm, float) - tip
        L = self.model.chain.length_mm
        J = self.model.jacobian(shape, L).tolist()
        xd = np.asarray(reference_velocity_mm_per_s, float)
        u = (xd + self.gain * e).tolist()
        cp = (
            critical_point(points, self.obstacles, t_s, s_nodes_mm=s_nodes)
            if self.obstacles
            else None
        )
        terms = self._avoid_terms(cp)
        avoid = None
        if terms is not None and cp is not None:
            Jc = self.model.jacobian(shape, min(cp.s_mm, L)).tolist()
            avoid = (Jc, terms[0], terms[1])
        q_m = self.q.tolist()
        self._moving = bool(np.any(xd != 0.0))
        q_dot, scale, lam2, limited, prio = self._law(t_s, J, u, q_m, avoid)
        lim2, tendons = self._integrate(q_dot, q_m, False)
        return ControlStep(
            t_s,
            self.q.copy(),
            np.array(q_dot),
            np.asarray(reference_mm, float),
            tip,
            e,
            cp,
            avoid is not None,
            lam2,
            limited or lim2 or not tendons.feasible,
            tendons,
            np.array(q_m),
            scale,
            prio,
        )

    _dist: float | None = None
    _moving: bool = True
    _holding: bool = False
    _fit: list[float] | None = None  # the last tick's fitted bends (the next fit's start)
    _J_fit: list[list[float]] | None = None  # the fit's tip Jacobian (the tick's)
    _q_lin: list[float] | None = None  # where the fit linearised
