"""Preview of a run before it is applied: the plan, then the controller simulated on the model.

:func:`preview_run` plans the joints (core/planner.py) and runs the very controller the loop
runs (eq. 20 with SNS, the planned joints as its null-space attractor) on the controller's own
rigid-link model as the plant, tick by tick at the loop's rate, over the whole path and its
dwells. It predicts what the operator will see: the tip path, each joint's smallest margin to
its range, where avoidance acts, and the largest tracking error. The model has no tendon
friction, so the prediction is the closed loop's (which removes the friction's effect), not the
open loop's. Pure math: no I/O; about 60 µs a tick.

:func:`apply_previews` is what Apply decides by: this preview, then the run on a testbed's
physics by an injected :class:`TestbedOracle` (the simulated testbed's, which ``core`` does
not import), and :class:`TestbedPreview` its result.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from core.controller import Controller
from core.errors import PlanFailure
from core.obstacles import Obstacle
from core.params import Manipulator
from core.planner import JointPlan, PlanError, Planner, joint_names, planner_for
from core.trajectory import TimedPath

__all__ = [
    "ApplyPreviews",
    "Preview",
    "PreviewCancelled",
    "TestbedOracle",
    "TestbedPreview",
    "apply_previews",
    "preview_run",
]


@dataclass
class Preview:
    """What :func:`preview_run` predicts (units in the names; points x, z in mm)."""

    ok: bool
    error: str | None
    plan: JointPlan | None
    tip_xz_mm: list[list[float]] = field(default_factory=list)  # predicted, ≤ 400 points
    max_error_mm: float = math.nan
    mean_error_mm: float = math.nan
    #: per joint: the smallest distance to its range (mm for insertion, deg for bends)
    joint_margin: dict[str, float] = field(default_factory=dict)
    #: (start, end) s of each span where avoidance acts
    avoidance_s: list[tuple[float, float]] = field(default_factory=list)
    min_obstacle_distance_mm: float | None = None
    #: arc length where the plan broke (for drawing the failing part red)
    fail_s_mm: float | None = None
    ticks: int = 0
    #: why it is not ok, for software (a :class:`PlanFailure`; None when ok)
    code: PlanFailure | None = None

    def to_dict(self) -> dict[str, object]:
        return {
            "ok": self.ok,
            "error": self.error,
            "code": None if self.code is None else str(self.code),
            "predicted_xz_mm": self.tip_xz_mm,
            "predicted_max_error_mm": _num(self.max_error_mm),
            "predicted_mean_error_mm": _num(self.mean_error_mm),
            "joint_margin": self.joint_margin,
            "avoidance_s": [list(a) for a in self.avoidance_s],
            "min_obstacle_distance_mm": self.min_obstacle_distance_mm,
            "fail_s_mm": self.fail_s_mm,
        }


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def preview_run(
    manip: Manipulator,
    path: TimedPath,
    insertion_mm: float,
    obstacles: Sequence[Obstacle] = (),
    mode: str = "cl",
    planner: Planner | None = None,
    max_error_mm: float | None = None,
    plan: JointPlan | None = None,
) -> Preview:
    """Plan and simulate a run of ``path`` from the straight pose at ``insertion_mm``.
    ``max_error_mm`` (default ``control.preview_max_error_mm``): a predicted max error above it
    makes the preview not ok, with the reason. ``plan``: one already made for this path, start
    and obstacles (check_feasible's), not made again; in ``cl-noa`` it is made again without
    the obstacles (no avoidance: nor the plan)."""
    ctl = manip.control
    bound = ctl.preview_max_error_mm if max_error_mm is None else max_error_mm
    planner = planner or planner_for(manip)
    n_seg = len(manip.segments)
    q0 = np.zeros(1 + n_seg)
    q0[0] = insertion_mm
    if mode == "cl-noa":
        plan = None
    if plan is None and planner.supported:
        try:
            keep_clear = () if mode == "cl-noa" else obstacles  # no avoidance: nor the plan
            plan = planner.plan(path, q0.tolist(), keep_clear, clearance_mm=ctl.min_clearance_mm)
        except PlanError as e:
            return Preview(False, str(e), None, fail_s_mm=e.s_mm, code=e.kind)
    c = Controller(
        manip,
        "cl-noa" if mode == "cl-noa" else "cl",
        obstacles,
        plan=plan,
        tendons=False,
        skip_far_obstacles=True,  # the smallest distance is exact within ε + 1 mm only
    )
    c.reset(q0)
    dt = 1.0 / ctl.rate_hz
    n = round(path.duration_s / dt) + 1
    names = joint_names(n_seg)
    lo, hi = c.q_min.tolist(), c.q_max.tolist()
    margin = [math.inf] * len(lo)
    tips = np.empty(n, dtype=complex)
    err = np.empty(n)
    avoid: list[tuple[float, float]] = []
    d_min = math.inf
    span_start: float | None = None
    X, V = path.at_many(np.arange(n, dtype=float) * dt)
    for k in range(n):
        t = k * dt
        st = c.step_xz(t, X[k], V[k])  # the model fed back: the plant is the model
        q = st.q.tolist()
        for i in range(len(q)):
            margin[i] = min(margin[i], q[i] - lo[i], hi[i] - q[i])
        tips[k] = complex(st.tip_mm[0], st.tip_mm[2])
        err[k] = math.hypot(st.error_mm[0], st.error_mm[2])
        if st.critical is not None:
            d_min = min(d_min, float(st.critical.distance_mm))
        s = path.s_at(t)
        if st.avoidance_active and span_start is None:
            span_start = s
        elif not st.avoidance_active and span_start is not None:
            avoid.append((span_start, s))
            span_start = None
    if span_start is not None:
        avoid.append((span_start, path.length_mm))
    idx = np.unique(np.linspace(0, n - 1, min(n, 400)).astype(int))
    out = Preview(
        True,
        None,
        plan,
        [[float(tips[i].real), float(tips[i].imag)] for i in idx],
        float(err.max()),
        float(err.mean()),
        {
            names[i]: round(margin[i] if i == 0 else math.degrees(margin[i]), 2)
            for i in range(len(margin))
        },
        avoid,
        d_min if math.isfinite(d_min) else None,
        ticks=n,
    )
    if out.max_error_mm > bound:
        k = int(err.argmax())
        out.ok = False
        out.fail_s_mm = path.s_at(k * dt)
        out.code = PlanFailure.PREDICTED_ERROR
        out.error = (
            f"trajectory: the predicted tracking error reaches {out.max_error_mm:.1f} mm "
            f"{out.fail_s_mm:.0f} mm along the path (at most {bound:g} mm: "
            "control.preview_max_error_mm)"
        )
    return out


class PreviewCancelled(Exception):  # noqa: N818 - a preview given up on request
    """A preview stopped because its ``cancelled`` callback said so (a stop came first)."""


@dataclass
class TestbedPreview:
    """What :func:`testbed_preview` predicts (errors from the FBG tip, as a run measures them)."""

    ok: bool
    error: str | None
    max_error_mm: float
    mean_error_mm: float
    #: arc length along the path where the error peaks (or the shaft first touches an obstacle)
    fail_s_mm: float | None
    min_obstacle_distance_mm: float | None
    collided: bool
    elapsed_ms: float
    #: why it is not ok, for software (``friction`` or ``contact``; None when ok)
    code: PlanFailure | None = None
    #: the simulated loop's step (ms): the loop's period, or a multiple of it (a coarser step,
    #: faster; its accuracy against the runs is `tendril bench steering`'s)
    step_ms: float | None = None

    def to_dict(self) -> dict[str, object]:
        return {
            "ok": self.ok,
            "error": self.error,
            "code": None if self.code is None else str(self.code),
            "predicted_max_error_mm": self.max_error_mm,
            "predicted_mean_error_mm": self.mean_error_mm,
            "fail_s_mm": self.fail_s_mm,
            "min_obstacle_distance_mm": self.min_obstacle_distance_mm,
            "collided": self.collided,
            "step_ms": self.step_ms,
            "elapsed_ms": round(self.elapsed_ms, 1),
        }


class TestbedOracle(Protocol):
    """Runs a path on a testbed's physics (with its friction) before it moves: the plan
    checker's oracle, injected (``drivers/sim/closed_loop.py`` ``testbed_preview``)."""

    def __call__(
        self,
        manip: Manipulator,
        path: TimedPath,
        insertion_mm: float,
        obstacles: Sequence[Obstacle] = (),
        mode: str = "cl",
        plan: JointPlan | None = None,
        max_error_mm: float | None = None,
        cancelled: Callable[[], bool] | None = None,
        progress: Callable[[float, float], None] | None = None,
    ) -> TestbedPreview: ...


@dataclass(frozen=True)
class ApplyPreviews:
    """What Apply decides by: the model's preview, the testbed's (None when not made), and
    the first one's refusal."""

    model: Preview
    testbed: TestbedPreview | None

    @property
    def failed(self) -> Preview | TestbedPreview | None:
        """The first preview that refuses the path (its ``error`` and ``fail_s_mm``)."""
        for pv in (self.model, self.testbed):
            if pv is not None and not pv.ok:
                return pv
        return None

    @property
    def predicted_max_error_mm(self) -> float:
        """The prediction Apply accepts on: the testbed's when made."""
        return (self.testbed or self.model).max_error_mm


def apply_previews(
    manip: Manipulator,
    path: TimedPath,
    insertion_mm: float,
    obstacles: Sequence[Obstacle],
    mode: str,
    plan: JointPlan | None = None,
    cancelled: Callable[[], bool] | None = None,
    testbed: TestbedOracle | None = None,
    progress: Callable[[float, float], None] | None = None,
    model: Preview | None = None,
) -> ApplyPreviews:
    """The preview on the model (``plan``, the feasibility check's, is not made again), then,
    when it passed and ``control.preview_on_testbed`` is on, the run on ``testbed``'s physics
    (an oracle the caller gives: ``drivers/sim/closed_loop.py`` ``testbed_preview``, named in
    ``drivers/backends.py``; None: the model's preview alone); ``progress(done_s, of_s)``: the
    testbed's run time so far against the path's, as it goes; ``model``: the model's preview
    of this very path, plan and mode when already made (the interactive preview's)."""
    pv = model or preview_run(manip, path, insertion_mm, obstacles, mode, plan=plan)
    if not pv.ok or not manip.control.preview_on_testbed or testbed is None:
        return ApplyPreviews(pv, None)
    tp = testbed(
        manip, path, insertion_mm, obstacles, mode, pv.plan, cancelled=cancelled, progress=progress
    )
    return ApplyPreviews(pv, tp)
