"""Steering on drawn paths: the limits inside the control law (SNS on the measured bends), the
joint-space plan, the preview on the model, and runs on the simulated testbed (headless)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.controller import Controller, sns_solve
from core.errors import ParameterError, PlanFailure
from core.params import Manipulator, testbed
from core.planner import PlanError, planner_for
from core.preview import preview_run
from core.reduced import ReducedModel
from core.scenario import _check_points, check_feasible, scenario_from_dict
from drivers.sim.closed_loop import preview_step_ticks, testbed_preview
from lab.experiment import run_scenario


@pytest.fixture(scope="module")
def manip() -> Any:
    return testbed()


def _scenario(
    manip: Manipulator,
    waypoints: Any,
    q1: Any = 0.0,
    speed: Any = 3.0,
    kind: Any = "spline",
    obstacles: Any = (),
) -> Any:
    return scenario_from_dict(
        {
            "name": "drawn",
            "start": {"insertion_mm": q1},
            "trajectory": {
                "type": kind,
                "waypoints_mm": waypoints,
                "speed_mm_per_s": speed,
                "dwell_s": [1.0, 1.0],
            },
            "obstacles": list(obstacles),
        },
        manip,
    )


# -- the saturation in the null space ---------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    th=st.tuples(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2)),
    u=st.tuples(st.floats(-40.0, 40.0), st.floats(-40.0, 40.0)),
    q0=st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),
    cap=st.floats(0.05, 1.0),
)
def test_sns_keeps_every_joint_within_its_bounds_and_does_the_task_when_it_can(
    th: Any, u: Any, q0: Any, cap: Any
) -> None:
    manip = testbed()
    model = ReducedModel(manip, 20)
    q = np.array([10.0, *th])
    J = model.jacobian_xz_complex(q, model.planar_xz(q), 160.0)
    lo, hi = [-20.0, -cap, -1.05], [20.0, cap, 1.05]  # the proximal bend's bound is tight
    q_dot, s, lam2 = sns_solve(J, list(u), list(q0), lo, hi, 0.5, 0.5)
    assert all(lo[i] - 1e-9 <= q_dot[i] <= hi[i] + 1e-9 for i in range(3))
    assert 0.0 <= s <= 1.0
    task = np.array(J) @ np.array(q_dot)
    if s == 1.0 and lam2 == 0.0:  # the whole task, undamped: exactly
        assert np.allclose(task, u, atol=1e-6), (task, u)


def test_sns_hands_the_task_to_the_free_joints_when_one_saturates(manip: Manipulator) -> None:
    """A task the proximal bend alone would do at twice its rate: it is held at its bound and
    the distal bend and insertion take over; the tip still moves as asked."""
    model = ReducedModel(manip, 20)
    q = np.array([10.0, 0.3, 0.2])
    J = model.jacobian_xz_complex(q, model.planar_xz(q), 160.0)
    u = [-30.0, 0.0]
    free = sns_solve(J, u, [0.0, 0.0, 0.0], [-20, -1.05, -1.05], [20, 1.05, 1.05], 0.5, 0.5)
    tight = sns_solve(J, u, [0.0, 0.0, 0.0], [-20, -0.05, -1.05], [20, 0.05, 1.05], 0.5, 0.5)
    assert abs(free[0][1]) > 0.05  # unbounded, the proximal bend does a share
    assert tight[1] == 1.0 and abs(tight[0][1]) == pytest.approx(0.05)
    assert np.allclose(np.array(J) @ np.array(tight[0]), u, atol=1e-6)


def test_measured_bends_put_the_model_tip_on_the_fbg_tip(manip: Manipulator) -> None:
    """The fit's bends reproduce the fed-back tip (what the Jacobian and self-motion need);
    on a model backbone they are its own bends."""
    model = ReducedModel(manip, 20)
    q = np.array([5.0, 0.4, -0.6])
    Z = model.planar_xz(q)
    bends = model.bends_from_xz(Z, model.s_joints)
    fit = None
    for _ in range(5):  # one Gauss–Newton step a tick, warm-started
        fit, _, _ = model.fit_bends_xz(5.0, complex(Z[-1]), bends, fit)
    assert fit is not None
    tip = model.planar_xz(np.array([5.0, *fit]))[-1]
    # the tangent turns of 8 mm chords are off by ~1°: the fit moves the tip back onto the
    # measured one, up to the weak pull of that prior (w = 5 mm/rad)
    prior_tip = model.planar_xz(np.array([5.0, *bends]))[-1]
    assert abs(tip - Z[-1]) < 0.1 < abs(prior_tip - Z[-1])
    assert np.allclose(fit, q[1:], atol=0.02)  # about a degree


# -- the plan ----------------------------------------------------------------------------------


def test_the_plan_is_continuous_within_the_limits_and_on_the_path(manip: Manipulator) -> None:
    sc = _scenario(manip, [[0, 170], [-20, 172], [-40, 165], [-30, 155]], q1=10.0)
    planner = planner_for(manip)
    plan = planner.plan(sc.path, [10.0, 0.0, 0.0])
    q = plan.q
    assert np.allclose(q[0], [10.0, 0.0, 0.0])
    assert np.all(np.abs(q[:, 1:]) <= math.radians(manip.control.max_bend_deg) + 1e-9)
    dt = np.diff(plan.s_mm) / sc.path.speed_mm_per_s
    rate = np.abs(np.diff(q[:, 1:], axis=0)) / dt[:, None]
    assert rate.max() <= math.radians(manip.control.max_bend_rate_deg_per_s)
    model = ReducedModel(manip, 20)
    for k in range(5, len(q) - 5, 10):  # the plan's tip is on the path (grid + smoothing)
        tip = model.planar_xz(q[k])[-1]
        p = sc.path.points_mm[np.searchsorted(sc.path.s_mm, plan.s_mm[k])]
        assert abs(tip - complex(p[0], p[2])) < 1.5


def test_a_path_no_continuous_motion_follows_is_refused_where_it_breaks(manip: Manipulator) -> None:
    """Straight down from the straight start at the stage's lower end: every point has an IK
    solution (the old point-wise check accepted it), but no motion within the rate limits
    leaves the straight pose downward: refused before motion, naming where and why."""
    sc = _scenario(manip, [[0, 160], [0, 156], [0, 152]], kind="polyline")
    model = ReducedModel(manip, 20)
    lim = math.radians(manip.control.max_bend_deg)
    q_lo, q_hi = np.array([0.0, -lim, -lim]), np.array([100.0, lim, lim])
    _check_points(sc, model, q_lo, q_hi, np.zeros(3), 0.5)  # point by point: accepted
    with pytest.raises(PlanError) as e:
        check_feasible(sc, manip)
    assert e.value.code == PlanFailure.JOINT_LIMIT and e.value.field == "trajectory"
    msg = str(e.value)  # for people: where and which joint
    assert msg.startswith("trajectory: no continuous motion within the joint limits")
    assert "mm along the path (insertion at 0 mm)" in msg and e.value.s_mm < 5.0
    # with room on the stage the same path is fine
    check_feasible(
        _scenario(manip, [[0, 170], [0, 160], [0, 150]], q1=10.0, kind="polyline"), manip
    )


def test_a_path_through_an_obstacle_is_refused_with_a_collision_reason(manip: Manipulator) -> None:
    ob = {"shape": "circle", "center_mm": [-30.0, 150.0], "radius_mm": 8.0, "name": "wall"}
    sc = _scenario(manip, [[0, 160], [-20, 155], [-45, 145]], q1=5.0, obstacles=[ob])
    with pytest.raises(ParameterError) as e:
        check_feasible(sc, manip)
    assert e.value.code in (PlanFailure.COLLISION, PlanFailure.UNREACHABLE), e.value


def test_a_drawn_path_that_needs_a_lead_in_starts_at_the_tip(manip: Manipulator) -> None:
    """A path drawn away from the tip is reached by a straight lead-in from the start tip."""
    sc = _scenario(manip, [[-10, 160], [-20, 165]], q1=0.0, kind="polyline")
    assert np.allclose(sc.path.points_mm[0], [0.0, 0.0, 160.0])
    assert sc.path.length_mm == pytest.approx(10.0 + math.hypot(10, 5), abs=0.01)


# -- the preview and runs on the simulated testbed -----------------------------------------------


def test_preview_predicts_the_closed_loop_run(manip: Manipulator) -> None:
    sc = _scenario(manip, [[0, 165], [20, 166], [35, 158]], q1=5.0)
    pv = preview_run(manip, sc.path, sc.insertion_mm)
    assert pv.ok and pv.plan is not None and len(pv.tip_xz_mm) > 100
    assert pv.joint_margin["distal bend"] > 0 and pv.joint_margin["insertion"] >= 0
    run = run_scenario(manip, sc, "cl", seed=1).metrics()
    assert abs(pv.max_error_mm - run["max_error_mm"]) < 1.0
    # a bound below what the run needs refuses it, naming the bound
    tight = preview_run(manip, sc.path, sc.insertion_mm, max_error_mm=1e-4)
    assert not tight.ok and "control.preview_max_error_mm" in (tight.error or "")


#: a path the model preview passes (0.2 mm predicted) whose run on the simulated testbed jolts
#: 6 mm when the tendon friction turns over (tendril bench steering, seed 0, path 3)
JOLTING = [[0.0, 160.0], [10.1, 155.0], [19.2, 157.6], [34.2, 151.8], [66.1, 152.3], [57.6, 144.6]]


def test_skipping_far_obstacles_changes_nothing_the_law_uses(manip: Manipulator) -> None:
    """The preview seeks no critical point while the backbone cannot be within ε + 1 mm yet:
    the commands and what is reported near the obstacle are those of the full search."""
    ob = {"shape": "circle", "center_mm": [-40, 120], "radius_mm": 25, "velocity_mm_per_s": [1, 0]}
    sc = _scenario(manip, [[0, 160], [-15, 165], [-30, 160]], obstacles=[ob])
    assert sc.path is not None
    plan = planner_for(manip).plan(sc.path, [0.0, 0.0, 0.0], sc.obstacles)
    runs = []
    for skip in (False, True):
        c = Controller(manip, "cl", sc.obstacles, plan=plan, tendons=False, skip_far_obstacles=skip)
        c.reset(np.zeros(3))
        steps = []
        for k in range(round(sc.path.duration_s * manip.control.rate_hz)):
            x, v = sc.path.at(k / manip.control.rate_hz)
            steps.append(c.step_xz(k / manip.control.rate_hz, x, v))
        runs.append(steps)
    full, lazy = runs
    assert all(np.array_equal(a.q, b.q) for a, b in zip(full, lazy, strict=True))
    eps = manip.control.avoidance_distance_mm
    near = [a for a in full if a.critical is not None and a.critical.distance_mm <= eps + 1.0]
    assert near  # the path does come within ε + 1 mm of it
    for a, b in zip(full, lazy, strict=True):
        if a.critical is not None and a.critical.distance_mm <= eps + 1.0:
            assert b.critical is not None and b.critical.distance_mm == a.critical.distance_mm
    assert sum(b.critical is None for b in lazy) > len(lazy) // 10  # and it did skip


def test_the_testbed_preview_predicts_a_friction_jolt_the_model_cannot(manip: Manipulator) -> None:
    sc = _scenario(manip, JOLTING, q1=0.0, speed=3.0)
    pv = preview_run(manip, sc.path, sc.insertion_mm)
    assert pv.ok and pv.max_error_mm < 1.0  # the friction-free model sees nothing wrong
    tp = testbed_preview(manip, sc.path, sc.insertion_mm, plan=pv.plan)
    run = run_scenario(manip, sc, "cl", seed=3).metrics()
    assert run["max_error_mm"] > manip.control.preview_max_error_mm  # the run does jolt
    assert abs(tp.max_error_mm - run["max_error_mm"]) < 1.0  # and the testbed preview says so
    assert not tp.ok and tp.fail_s_mm is not None
    assert "friction model" in (tp.error or "") and "mm along the path" in (tp.error or "")
    assert 0.0 < tp.fail_s_mm <= sc.path.length_mm
    # open loop's error is the friction's by definition: predicted, not refused
    ol = testbed_preview(manip, sc.path, sc.insertion_mm, mode="ol", plan=pv.plan)
    assert ol.ok and ol.max_error_mm > manip.control.preview_max_error_mm


def test_the_testbed_preview_passes_a_path_the_run_tracks(manip: Manipulator) -> None:
    sc = _scenario(manip, [[0, 165], [20, 166], [35, 158]], q1=5.0)
    pv = preview_run(manip, sc.path, sc.insertion_mm)
    tp = testbed_preview(manip, sc.path, sc.insertion_mm, plan=pv.plan)
    run = run_scenario(manip, sc, "cl", seed=1).metrics()
    assert tp.ok and tp.error is None and not tp.collided
    assert abs(tp.max_error_mm - run["max_error_mm"]) < 0.5


def test_the_testbed_previews_step_is_20_ms_as_the_gain_allows() -> None:
    """The preview's step in loop periods: 20 ms (2 at 100 Hz, 20 at 1 kHz), never so many
    that K·Δt > 1 (the loop's discrete gain), never below one period."""
    assert preview_step_ticks(100.0, 50.0) == 2  # the defaults
    assert preview_step_ticks(1000.0, 50.0) == 20
    assert preview_step_ticks(1000.0, 80.0) == 12  # 13 × 1 ms × 80/s = 1.04 > 1
    assert preview_step_ticks(100.0, 100.0) == 1
    assert preview_step_ticks(20.0, 10.0) == 1  # 20 ms is less than the 50 ms period


def test_the_testbed_preview_predicts_a_1_khz_run(manip: Manipulator) -> None:
    """At 1 kHz the preview steps 20 periods at a time (it took every one: 10× the ticks of
    100 Hz): the run at the loop's own 1 kHz is what it must still predict."""
    from dataclasses import replace

    fast = replace(manip, control=replace(manip.control, rate_hz=1000.0))
    sc = _scenario(fast, [[0, 165], [20, 166], [35, 158]], q1=5.0)
    pv = preview_run(fast, sc.path, sc.insertion_mm)
    tp = testbed_preview(fast, sc.path, sc.insertion_mm, plan=pv.plan)
    assert tp.step_ms == pytest.approx(20.0)
    run = run_scenario(fast, sc, "cl", seed=1).metrics()
    assert tp.ok and abs(tp.max_error_mm - run["max_error_mm"]) < 0.5
    assert abs(tp.mean_error_mm - run["mean_error_mm"]) < 0.2


def test_a_path_the_plant_needs_too_much_tension_for_is_held_at_the_limit_and_refused(
    manip: Manipulator,
) -> None:
    """Friction makes the command lead the shape by tens of degrees, and the tendon's motor
    side carry more than the model's tension: this path's last leg took the distal tendon to
    66 N measured against the 30 N limit (the model's tension clipped at 30 N, the measured one
    not looked at). Now a tendon *measured* at its limit is pulled no further: the run's
    measured tensions stay within the limit and its margin, the tip falls short, and Apply's
    testbed preview refuses the path before any motion."""
    from core import controller as ctl_mod

    seen: list[float] = []
    step = ctl_mod.Controller.step_xz

    def spy(self: Any, *a: Any, **k: Any) -> Any:
        s = step(self, *a, **k)
        assert self.measured_tension_N is not None
        seen.append(float(np.max(self.measured_tension_N)))
        return s

    sc = _scenario(manip, [[0, 160], [39.1, 150.8], [68.6, 126.2]], q1=0.0)
    check_feasible(sc, manip)
    ctl_mod.Controller.step_xz = spy  # type: ignore[method-assign]  # a spy on every tick
    try:
        res = run_scenario(manip, sc, "cl", seed=0).metrics()
    finally:
        ctl_mod.Controller.step_xz = step  # type: ignore[method-assign]
    ctl = manip.control
    assert max(seen) <= ctl.max_tension_N + ctl.tension_margin_N  # measured, on the plant
    assert max(seen) > ctl.max_tension_N - 1.0  # it did reach the limit
    assert res["max_error_mm"] > 15.0  # the tip cannot follow within the limit …
    pv = preview_run(manip, sc.path, sc.insertion_mm)
    tp = testbed_preview(manip, sc.path, sc.insertion_mm, plan=pv.plan)
    assert not tp.ok and tp.error is not None and "tracking error" in tp.error  # … refused


def test_without_avoidance_the_plan_ignores_obstacles_and_the_shaft_hits_them(
    manip: Manipulator,
) -> None:
    """cl-noa is the paper's control without avoidance: nothing steers clear (the plan too)."""
    from core.scenario import load_scenario

    sc = load_scenario("case1", manip)
    m = sc.manipulator(manip)
    noa = run_scenario(m, sc, "cl-noa", seed=0).metrics()
    cl = run_scenario(m, sc, "cl", seed=0).metrics()
    assert noa["collided"] and not cl["collided"]
    assert cl["min_obstacle_distance_mm"] > 1.0


def test_controller_without_a_plan_keeps_the_bends_off_their_range(manip: Manipulator) -> None:
    """No plan (another layout): the null space pulls the bends toward straight."""
    c = Controller(manip, "ol")
    c.reset(np.array([10.0, 0.8, -0.8]))
    tip = c.model.shape(c.q).p_tip_mm
    for k in range(200):  # hold the tip: only the self-motion moves
        c.step(k * c.dt_s, tip, np.array([1e-9, 0.0, 0.0]))
    assert abs(c.q[1]) < 0.8 and abs(c.q[2]) < 0.8
    assert np.linalg.norm(c.model.shape(c.q).p_tip_mm - tip) < 0.05
