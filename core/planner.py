"""A joint-space plan for a drawn tip path: a continuous motion within the joint limits.

The planar testbed has three joints q = (q1 insertion [mm], θ_1, θ_2 [rad]) for a two-row task
(the tip's x, z), so every tip point is reached by a one-parameter family of configurations
(the self-motion of the redundant joint), possibly in several branches. A point-wise IK check
says only that each point has *some* solution; a controller has to move through them without
jumping. This module finds, before the run, a sequence of solutions that a motion at the
joints' rate limits can follow from the start pose:

1. the tip offsets F(θ_1, θ_2) of the reduced rigid-link model (eqs. 1–2, planar) on a grid of
   proximal bends θ_1 (``grid_deg`` apart) and a fine grid of distal bends, within the limits
   less ``margin_deg``;
2. for each path sample (every ``step_mm`` of arc length, timed as the run times it), every IK
   solution: for each θ_1 row, the θ_2 where F_x = x crosses (linear interpolation between grid
   columns), then q1 = z − F_z, kept if the stage's range holds it;
3. dynamic programming over the samples: a solution may follow one of the previous sample's if
   every joint moves at most its rate limit × the time between the samples; the cost is the
   joint motion, the closeness to the limits and to obstacles (their position at the sample's
   time); a configuration whose model backbone crosses an obstacle is excluded.

The cheapest chain is the plan: the controller tracks the tip and uses the planned joints as its
null-space attractor (``core.controller``). Where no chain goes on, :class:`PlanError` says how
far along the path and why (``no continuous motion within the joint limits 38 mm along the path
(distal bend at −88°)``). Two planar segments only; other layouts get no plan (the controller
then keeps the joints off their limits by a gradient in the null space).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.errors import ParameterError, PlanFailure
from core.obstacles import Obstacle
from core.params import Manipulator
from core.reduced import ReducedModel
from core.so3 import Array, CArray
from core.trajectory import TimedPath

__all__ = ["JointPlan", "PlanError", "Planner", "joint_names", "planner_for"]


class PlanError(ParameterError):
    """No continuous joint motion follows the path; ``s_mm``: how far along it the plan broke,
    ``code`` why (:class:`PlanFailure`: unreachable, joint_limit, collision)."""

    def __init__(self, field: str, message: str, s_mm: float, kind: PlanFailure) -> None:
        super().__init__(field, message, kind)
        self.s_mm = s_mm
        self.kind = kind


def joint_names(n_seg: int) -> list[str]:
    """Operator names of the reduced joints (insertion, then the bends base → tip)."""
    if n_seg == 2:
        return ["insertion", "proximal bend", "distal bend"]
    return ["insertion"] + [f"bend {k + 1}" for k in range(n_seg)]


@dataclass(frozen=True)
class JointPlan:
    """Planned joints along the path: ``q`` (m, n_q) at evenly spaced arc lengths ``s_mm``."""

    s_mm: Array
    q: Array
    path: TimedPath
    _rows: list[list[float]] = field(init=False, repr=False, compare=False)
    _ds: float = field(init=False, repr=False, compare=False)

    def at(self, t_s: float) -> list[float]:
        """The planned joints at run time ``t_s`` (held before and after the motion). The
        samples are evenly spaced in s: an index and one interpolation, in plain floats
        (the loop asks every tick)."""
        rows = self._rows
        s = self.path.s_at(t_s)
        m = len(rows) - 1
        x = s / self._ds if self._ds > 0.0 else 0.0
        k = min(max(int(x), 0), m - 1) if m > 0 else 0
        if m <= 0:
            return list(rows[0])
        f = min(max(x - k, 0.0), 1.0)
        a, b = rows[k], rows[k + 1]
        return [a[j] + f * (b[j] - a[j]) for j in range(len(a))]

    def __post_init__(self) -> None:
        # plain-float rows and the even spacing, for :meth:`at`
        object.__setattr__(self, "_rows", self.q.tolist())
        ds = float(self.s_mm[1] - self.s_mm[0]) if len(self.s_mm) > 1 else 0.0
        if len(self.s_mm) > 2 and not np.allclose(np.diff(self.s_mm), ds):
            raise ValueError("JointPlan: the samples must be evenly spaced in s")
        object.__setattr__(self, "_ds", ds)


class Planner:
    """Plans for one manipulator and controller settings (the grid is built once, ~10 ms)."""

    def __init__(
        self,
        manip: Manipulator,
        grid_deg: float = 2.0,
        fine_deg: float = 1.0,
        margin_deg: float = 4.0,
        step_mm: float = 1.0,
        max_samples: int = 400,
    ) -> None:
        ctl = manip.control
        self.manip = manip
        self.model = ReducedModel(manip, ctl.links, planar=True)
        self.supported = self.model.n_q == 3
        self.step_mm = step_mm
        self.tolerance_mm = 0.5
        #: cost weights: bends (rad², per sample: small bends need less tension and meet less
        #: friction), joint motion between samples (rate-normalised)
        self.w_bend, self.w_move, self.w_tension = 0.5, 50.0, 0.01
        # tendon tension per rad of bend, segment by segment (antagonistic pairs, eqs. 26–29:
        # segment k's tendons carry the moment EI (θ_k/L_k − θ_{k+1}/L_{k+1}) at offset d_k)
        EI = manip.segment_bending_stiffness_Nmm2()
        lengths = np.diff([0.0, *manip.segment_ends_mm])
        arm = [max(abs(t.position_mm[0]) for t in seg.tendons) for seg in manip.segments]
        self._curv = np.array([EI[k] / lengths[k] for k in range(len(lengths))])
        self._arm = np.array(arm)
        self.max_samples = max_samples
        self.margin_deg = margin_deg
        self.lim_rad = math.radians(ctl.max_bend_deg - margin_deg)
        self.rate = np.array(
            [manip.insertion.max_speed_mm_per_s, *[math.radians(ctl.max_bend_rate_deg_per_s)] * 2]
        )
        self.ins = (manip.insertion.min_mm, manip.insertion.max_mm)
        if not self.supported:
            return
        n1 = round(2 * self.lim_rad / math.radians(grid_deg)) + 1
        n2 = round(2 * self.lim_rad / math.radians(fine_deg)) + 1
        self.th1 = np.linspace(-self.lim_rad, self.lim_rad, n1)
        self.th2 = np.linspace(-self.lim_rad, self.lim_rad, n2)
        B1, B2 = np.meshgrid(self.th1, self.th2, indexing="ij")
        W = self.model.W  # (n_joints, 2)
        a = B1[..., None] * W[:, 0] + B2[..., None] * W[:, 1]  # joint angles (n1, n2, n_joints)
        phi = np.cumsum(a[..., :-1], axis=-1)
        steps = 1j * self.model.link_mm * np.exp(-1j * phi)  # l (sin φ + i cos φ)
        back = np.zeros((*phi.shape[:2], phi.shape[2] + 1), dtype=complex)
        np.cumsum(steps, axis=-1, out=back[..., 1:])
        self.backbone = back  # (n1, n2, n_joints) at zero insertion
        self.F = back[..., -1]  # tip offsets

    # -- IK on the grid ----------------------------------------------------------------------
    def _tension2(self, bends: Array) -> Array:
        """Σ T² (N²) of the tendon tensions above pretension that ``bends`` (k, n_seg) need:
        a configuration with opposite bends needs more, and meets more friction."""
        m = bends * self._curv  # moment each segment's curvature needs, N·mm
        own = m - np.concatenate([m[:, 1:], np.zeros((m.shape[0], 1))], axis=1)
        return np.asarray(np.sum((own / self._arm) ** 2, axis=1))

    def solutions(self, x_mm: float, z_mm: float) -> tuple[Any, Array, Array, CArray]:
        """Every IK solution of tip (x, z): (θ_1 row index, θ_2, q1, backbone (k, n_joints))."""
        X = self.F.real - x_mm
        cross = (X[:, :-1] <= 0) != (X[:, 1:] <= 0)
        i, j = np.nonzero(cross)
        x0, x1 = X[i, j], X[i, j + 1]
        w = np.where(x1 != x0, x0 / (x0 - x1), 0.0)
        th2 = self.th2[j] + w * (self.th2[j + 1] - self.th2[j])
        back = self.backbone[i, j] + w[:, None] * (self.backbone[i, j + 1] - self.backbone[i, j])
        q1 = z_mm - back[:, -1].imag
        # within the grid's interpolation error (and the old point-wise check's 0.5 mm) of the
        # stage's range counts, at the end it reaches
        tol = self.tolerance_mm
        ok = (q1 >= self.ins[0] - tol) & (q1 <= self.ins[1] + tol)
        if not ok.any():  # just outside the reachable set: its grid nodes within tolerance
            dz = z_mm - self.F.imag
            q1g = np.clip(dz, *self.ins)
            near = np.hypot(self.F.real - x_mm, dz - q1g) <= tol
            gi, gj = np.nonzero(near)
            return gi, self.th2[gj], q1g[gi, gj], self.backbone[gi, gj]
        return i[ok], th2[ok], np.clip(q1[ok], *self.ins), back[ok]

    def miss_mm(self, x_mm: float, z_mm: float) -> float:
        """How close the tip gets to (x, z) within the limits (over the grid), mm."""
        nx, nz = self.nearest_mm(x_mm, z_mm)
        return math.hypot(nx - x_mm, nz - z_mm)

    def nearest_mm(self, x_mm: float, z_mm: float) -> tuple[float, float]:
        """The reachable tip position nearest (x, z) (over the grid, within the limits): every
        bend pair's tip offset with the insertion that brings it closest, mm."""
        q1 = np.clip(z_mm - self.F.imag, self.ins[0], self.ins[1])
        d2 = (self.F.real - x_mm) ** 2 + (self.F.imag + q1 - z_mm) ** 2
        i, j = np.unravel_index(int(np.argmin(d2)), d2.shape)
        return float(self.F.real[i, j]), float(self.F.imag[i, j] + q1[i, j])

    def backbone_of(self, q: Array) -> CArray:
        """The planar backbone (joints, x + i z, mm) of joints ``q`` = (q1, θ1, θ2)."""
        W = self.model.W
        a = q[1] * W[:, 0] + q[2] * W[:, 1]
        phi = np.cumsum(a[:-1])
        back = np.zeros(phi.shape[0] + 1, dtype=complex)
        np.cumsum(1j * self.model.link_mm * np.exp(-1j * phi), out=back[1:])
        out: CArray = (back + 1j * q[0])[None, :]
        return out

    # -- the plan ------------------------------------------------------------------------------
    def plan(
        self,
        path: TimedPath,
        q_start: Sequence[float],
        obstacles: Sequence[Obstacle] = (),
        clearance_mm: float = 0.0,
        avoid_mm: float = 5.0,
    ) -> JointPlan:
        """The cheapest continuous joint motion along ``path`` from ``q_start``; raises
        :class:`PlanError` naming where none goes on (and, when the obstacles are what
        leaves no way, saying so: the path is planned again without them to tell)."""
        try:
            return self._plan(path, q_start, obstacles, clearance_mm, avoid_mm)
        except PlanError as e:
            if not obstacles or e.kind is PlanFailure.COLLISION:
                raise
            try:
                free = self._plan(path, q_start, (), clearance_mm, avoid_mm)
            except PlanError:
                raise e from None
            raise PlanError(
                "trajectory",
                f"no collision-free motion within the joint limits {e.s_mm:.0f} mm along the "
                f"path: {self._nearest_obstacles(free, obstacles, e.s_mm)} leave no way "
                "through (without the obstacles there is one: move them, or the path away)",
                e.s_mm,
                PlanFailure.COLLISION,
            ) from None

    def _nearest_obstacles(
        self, free: JointPlan, obstacles: Sequence[Obstacle], s_mm: float
    ) -> str:
        """The (at most two) obstacles the obstacle-free motion ``free`` comes nearest within
        20 mm of the arc length ``s_mm`` where the way closed, as a message names them."""
        near = np.flatnonzero(np.abs(free.s_mm - s_mm) <= 20.0)
        if near.size == 0:
            near = np.array([int(np.argmin(np.abs(free.s_mm - s_mm)))])
        path = free.path
        t = path.dwell_start_s + free.s_mm[near] / path.speed_mm_per_s
        close = [
            min(
                float(_clearance(self.backbone_of(free.q[k]), [ob], float(tk))[0])
                for k, tk in zip(near, t, strict=True)
            )
            for ob in obstacles
        ]
        order = sorted(range(len(obstacles)), key=lambda i: close[i])
        return _names([obstacles[i] for i in order[:2]])

    def _plan(
        self,
        path: TimedPath,
        q_start: Sequence[float],
        obstacles: Sequence[Obstacle],
        clearance_mm: float,
        avoid_mm: float,
    ) -> JointPlan:
        if not self.supported:
            raise ParameterError(
                "trajectory", "the joint-space planner handles two planar segments"
            )
        L = path.length_mm
        m = max(2, min(self.max_samples, math.ceil(L / self.step_mm) + 1))
        s = np.linspace(0.0, L, m)
        pts = np.stack([np.interp(s, path.s_mm, path.points_mm[:, c]) for c in (0, 2)], axis=1)
        t = path.dwell_start_s + s / path.speed_mm_per_s
        dt = np.diff(t)
        names = joint_names(2)
        q0 = np.asarray(q_start, dtype=float)
        prev_q = q0[None, :]
        prev_cost = np.zeros(1)
        choice: list[Array] = []
        qs: list[Array] = []
        for k in range(m):
            i, th2, q1, back = self.solutions(float(pts[k, 0]), float(pts[k, 1]))
            if i.size == 0:
                nx, nz = self.nearest_mm(*pts[k])
                raise PlanError(
                    "trajectory",
                    f"the path is not reachable {s[k]:.0f} mm along it, at ({pts[k, 0]:.1f}, "
                    f"{pts[k, 1]:.1f}) mm: the nearest point the tip reaches is ({nx:.1f}, "
                    f"{nz:.1f}) mm, {math.hypot(nx - pts[k, 0], nz - pts[k, 1]):.1f} mm away "
                    f"(every bend {self.margin_deg:g}° inside its range; move the path inward)",
                    float(s[k]),
                    PlanFailure.UNREACHABLE,
                )
            q = np.stack([q1, self.th1[i], th2], axis=1)
            bends = q[:, 1:]
            node = self.w_bend * np.sum(bends**2, 1) + self.w_tension * self._tension2(bends)
            node = node + 2.0 * np.sum(np.maximum(np.abs(bends) / self.lim_rad - 0.7, 0.0) ** 2, 1)
            blocked_by = ""
            if obstacles:
                d = _clearance(back + 1j * q1[:, None], obstacles, float(t[k]))
                node = node + 0.05 * np.maximum(avoid_mm - d, 0.0) ** 2
                hit = d < clearance_mm
                if hit.all():
                    crossed = _blocking(
                        back + 1j * q1[:, None], obstacles, float(t[k]), clearance_mm
                    )
                    blocked_by = _names(crossed)
                node = np.where(hit, np.inf, node)
            step = self.rate * (0.8 * dt[k - 1] if k else 0.0) + np.array([0.05, 0.02, 0.02])
            if k == 0:
                step = np.array([0.5, math.radians(2.5), math.radians(2.5)])
            dq = np.abs(q[None, :, :] - prev_q[:, None, :])  # (prev, new, 3)
            allowed = np.all(dq <= step, axis=2)
            move = self.w_move * np.sum((dq / self.rate) ** 2, axis=2)
            total = np.where(allowed, prev_cost[:, None] + move, np.inf) + node[None, :]
            best = np.argmin(total, axis=0)
            cost = total[best, np.arange(q.shape[0])]
            if not np.isfinite(cost).any():
                where = f"{s[k]:.0f} mm along the path"
                if blocked_by:
                    raise PlanError(
                        "trajectory",
                        f"no collision-free motion within the joint limits {where}: the "
                        f"manipulator's backbone would cross {blocked_by} (move it, or the "
                        "path away from it)",
                        float(s[k]),
                        PlanFailure.COLLISION,
                    )
                last = prev_q[int(np.argmin(prev_cost))]
                lo, hi = self.ins
                margins = [min(last[0] - lo, hi - last[0]) / max(hi - lo, 1e-9)]
                margins += [1.0 - abs(b) / self.lim_rad for b in last[1:]]
                j = int(np.argmin(margins))
                at = f"{last[0]:.0f} mm" if j == 0 else f"{math.degrees(last[j]):.0f}°"
                raise PlanError(
                    "trajectory",
                    f"no continuous motion within the joint limits {where} ({names[j]} at {at})",
                    float(s[k]),
                    PlanFailure.JOINT_LIMIT,
                )
            keep = np.isfinite(cost)
            choice.append(np.where(keep, best, -1)[keep])
            qs.append(q[keep])
            prev_q, prev_cost = q[keep], cost[keep]
        # back-track the cheapest chain
        idx = int(np.argmin(prev_cost))
        out = np.empty((m, 3))
        for k in range(m - 1, -1, -1):
            out[k] = qs[k][idx]
            idx = int(choice[k][idx])
        # smooth the grid's steps in θ_1 (the plan is an attractor, not a reference)
        if m >= 5:
            ker = np.ones(5) / 5.0
            padded = np.vstack([out[:1].repeat(2, 0), out, out[-1:].repeat(2, 0)])
            out = np.stack([np.convolve(padded[:, c], ker, "valid") for c in range(3)], axis=1)
        out[0] = q0  # the run starts at the start pose
        return JointPlan(s, out, path)


@functools.lru_cache(maxsize=8)
def planner_for(manip: Manipulator) -> Planner:
    """A :class:`Planner` per manipulator description (its grid is built once)."""
    return Planner(manip)


def _blocking(
    back_xz: CArray, obstacles: Sequence[Obstacle], t_s: float, clearance_mm: float
) -> list[Obstacle]:
    """The obstacles that some of the backbones ``back_xz`` (k, n) would cross, most first."""
    hits = [
        (int(np.sum(_clearance(back_xz, [ob], t_s) < clearance_mm)), i)
        for i, ob in enumerate(obstacles)
    ]
    return [obstacles[i] for n, i in sorted(hits, reverse=True) if n > 0]


def _names(obstacles: Sequence[Obstacle]) -> str:
    """Obstacles as a message names them: "obstacle 'ob1'", "obstacles 'ob1' and 'ob2'"."""
    names = [repr(ob.name) if ob.name else "an unnamed obstacle" for ob in obstacles]
    if not names:
        return "an obstacle"
    return ("obstacle " if len(names) == 1 else "obstacles ") + " and ".join(names)


def _clearance(back_xz: CArray, obstacles: Sequence[Obstacle], t_s: float) -> Array:
    """Smallest distance (mm; < 0 inside) of each backbone's joints (k, n), x + i z, to any
    obstacle's surface at ``t_s`` (its core segment: a point for circles and spheres)."""
    d = np.full(back_xz.shape[0], np.inf)
    for ob in obstacles:
        a3, b3 = ob.axis_at(t_s)
        a, ab = complex(a3[0], a3[2]), complex(b3[0] - a3[0], b3[2] - a3[2])
        u = np.clip(((back_xz - a) * np.conj(ab)).real / max(abs(ab) ** 2, 1e-12), 0.0, 1.0)
        d = np.minimum(d, np.min(np.abs(back_xz - (a + u * ab)), axis=1) - ob.radius_mm)
    return d


def bend_reversal(plan: JointPlan, s_mm: float, before_mm: float = 25.0) -> tuple[int, float]:
    """Which segment's bend turns back most in the ``before_mm`` of the path up to ``s_mm``
    (plus 5 mm after), and by how much (deg): at each turn of its planned bend (a dead band of
    0.2°) the smaller of the swings into and out of it; 0 when no bend turns there. Where a
    bend reverses, its tendons' friction sticks and then slips (the simulated testbed's tendon
    friction): where a run's tracking error jumps. Segments are numbered from 1, as the page
    and the tables do."""
    best = (1, 0.0)
    for j in range(1, plan.q.shape[1]):
        b = plan.q[:, j]
        turns = _turning_points(b, math.radians(0.2))
        for a, t, c in zip(turns, turns[1:], turns[2:], strict=False):
            if s_mm - before_mm <= plan.s_mm[t] <= s_mm + 5.0:
                swing = math.degrees(min(abs(b[t] - b[a]), abs(b[c] - b[t])))
                if swing > best[1]:
                    best = (j, swing)
    return best


def _turning_points(b: Array, dead: float) -> list[int]:
    """Indices of ``b``'s first sample, its turns (extremes left by more than ``dead``) and its
    last sample."""
    turns, cand, trend = [0], 0, 0.0
    for k in range(1, len(b)):
        if trend == 0.0:
            if abs(b[k] - b[0]) > dead:
                trend, cand = math.copysign(1.0, b[k] - b[0]), k
        elif (b[k] - b[cand]) * trend > 0.0:
            cand = k
        elif (b[cand] - b[k]) * trend > dead:
            turns.append(cand)
            trend, cand = -trend, k
    return [*turns, len(b) - 1]
