"""Tendon model, reduced kinematics, DLS, obstacles, trajectories and the controller: against
closed forms, finite differences and the general 3-D code path."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.controller import Controller, dls_inverse
from core.obstacles import Obstacle, critical_point
from core.params import Manipulator, Segment, Tendon
from core.reduced import ReducedModel
from core.rigid_link import reduced_jacobian, reduced_state
from core.tendons import TendonModel
from core.trajectory import catmull_rom, timed_path

# -- tendon model (eqs. 26–36) -------------------------------------------------------------------


def test_bends_give_constant_curvature_through_the_tension_model(manip: Manipulator) -> None:
    tm = TendonModel(manip)
    bends = np.radians([20.0, -35.0])
    sol = tm.for_bends(bends)
    assert (sol.tension_N >= tm.pretension_N - 1e-12).all()
    kappa = tm.curvature_for_tensions(sol.tension_N)  # eqs. 29, 35
    assert np.allclose(kappa[:, 1], bends / np.array([80.0, 80.0]), rtol=1e-12)
    assert np.allclose(kappa[:, 0], 0.0)


def test_pulling_the_plus_x_tendon_bends_toward_plus_x(manip: Manipulator) -> None:
    tm = TendonModel(manip)
    T = np.array([5.0, 0.0, 0.0, 0.0])
    assert tm.curvature_for_tensions(T)[0, 1] > 0  # κ_y > 0 bends the tip toward +x


def test_pull_in_is_the_path_shortening_plus_stretch(manip: Manipulator) -> None:
    """eq. 36 by hand for the distal +x tendon: it runs through both segments."""
    tm = TendonModel(manip)
    sol = tm.for_bends(np.radians([10.0, 30.0]))
    T = sol.tension_N
    kappa = tm.curvature_for_tensions(T)
    d = 6.0  # the distal pair's offset
    shortening = d * (kappa[0, 1] * 80.0 + kappa[1, 1] * 80.0)
    stretch = (T[2] - tm.pretension_N) / 5.12
    assert sol.pull_in_mm[2] == pytest.approx(shortening + stretch, rel=1e-12)


def test_pair_closed_form_matches_nnls_for_a_general_layout(manip: Manipulator) -> None:
    """Three tendons per segment at 120° use NNLS; they realise the same moments."""
    tri = tuple(Tendon(7.0, a, 5.0) for a in (0.0, 120.0, 240.0))
    m3 = dataclasses.replace(
        manip, segments=tuple(dataclasses.replace(s, tendons=tri) for s in manip.segments)
    )
    tm = TendonModel(m3)
    M = np.array([[30.0, -40.0], [-10.0, 25.0]])
    T, sat = tm.tensions_for_moments(M)
    assert not sat and (tm.pretension_N - 1e-9 <= T).all()
    for k in range(2):
        assert np.allclose(tm.arm[3 * k : 3 * k + 3].T @ T[3 * k : 3 * k + 3], M[k], atol=1e-9)


def test_segment_end_moments_invert_eq28(manip: Manipulator) -> None:
    tm = TendonModel(manip)
    m = np.array([[1.0, 50.0], [-2.0, -30.0]])
    M = tm.segment_end_moments(m)
    assert np.allclose(np.cumsum(M[::-1], axis=0)[::-1], m)  # m_i = Σ_{j≥i} M_j


def test_tensions_clip_at_the_limit_and_say_so(manip: Manipulator) -> None:
    tm = TendonModel(manip)
    T, sat = tm.tensions_for_moments(np.array([[0.0, 1000.0], [0.0, 0.0]]))
    assert sat and T.max() == tm.max_tension_N


# -- reduced kinematics --------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    q1=st.floats(0.0, 100.0),
    b1=st.floats(-1.4, 1.4),
    b2=st.floats(-1.4, 1.4),
    s=st.floats(0.0, 160.0),
)
def test_planar_fast_path_matches_the_general_3d_chain(
    manip: Manipulator, q1: Any, b1: Any, b2: Any, s: Any
) -> None:
    model = ReducedModel(manip)
    q = np.array([q1, b1, b2])
    shape = model.shape(q)
    st_ = reduced_state(model.chain, q, planar=True)
    assert np.allclose(shape.p, st_.p, atol=1e-10)
    J = model.jacobian(shape, s)
    J3 = reduced_jacobian(st_, model.chain, s, planar=True)[3:]
    assert np.allclose(J, J3, atol=1e-9)


def test_reduced_jacobian_matches_finite_differences(manip: Manipulator) -> None:
    model = ReducedModel(manip)
    q = np.array([12.0, 0.4, -0.7])
    J = model.jacobian(model.shape(q), 123.0)
    h = 1e-6
    for i in range(3):
        dq = np.zeros(3)
        dq[i] = h
        fd = (model.point(model.shape(q + dq), 123.0) - model.point(model.shape(q - dq), 123.0)) / (
            2 * h
        )
        assert np.allclose(J[:, i], fd, rtol=1e-6, atol=1e-7)


def test_constant_curvature_tip_closed_form(manip: Manipulator) -> None:
    """One bend spread over a segment is an arc: the tip of a single 80 mm segment bent by θ."""
    fbg = dataclasses.replace(manip.fbg, stations_mm=(20.0, 60.0), reference_wavelengths_nm=())
    one = dataclasses.replace(manip, segments=(Segment(80.0, manip.segments[0].tendons),), fbg=fbg)
    model = ReducedModel(one, links=400)
    th = 0.6
    tip = model.shape(np.array([0.0, th])).p_tip_mm
    r = 80.0 / th
    assert tip == pytest.approx([r * (1 - np.cos(th)), 0.0, r * np.sin(th)], abs=1e-3)


# -- DLS and the controller ----------------------------------------------------------------------


def test_dls_is_the_pseudoinverse_away_from_singularities_and_damped_near_them() -> None:
    J = np.array([[1.0, 0.0, 50.0], [0.0, 1.0, 10.0]])
    inv, lam2 = dls_inverse(J, 0.5, 0.5)
    assert lam2 == 0.0 and np.allclose(inv, np.linalg.pinv(J))
    Js = np.array([[1.0, 0.0, 0.0], [1e-3, 0.0, 0.0]])  # nearly rank one
    inv, lam2 = dls_inverse(Js, 0.5, 0.5)
    assert lam2 == pytest.approx(0.25, rel=1e-3)
    assert np.abs(inv).max() < 10.0  # bounded, where the pseudo-inverse blows up


def test_avoidance_moves_only_in_the_null_space_of_the_tip(manip: Manipulator) -> None:
    """eq. 20: the avoidance term changes the joints but not the tip velocity (first order),
    the avoidance along d₀'s normal row (eq. 41's speed) and the plan's pull beneath it."""
    q0 = np.array([5.0, -0.2, 0.1])
    probe = Controller(manip, "cl")
    shape = probe.model.shape(q0)
    p = probe.model.point(shape, 90.0)
    ob = Obstacle("circle", (p[0] - 14.8, 0.0, p[2]), 10.0)  # just inside ε: v ≈ 20 mm/s
    with_av = Controller(manip, "cl", obstacles=[ob])
    no_av = Controller(manip, "cl-noa", obstacles=[ob])
    for c in (with_av, no_av):
        c.reset(q0)
    tip = shape.p_tip_mm
    ref, vel = tip + np.array([-0.1, 0.0, 0.1]), np.array([-2.0, 0.0, 1.0])
    a = with_av.step(0.0, ref, vel, shape.p)
    b = no_av.step(0.0, ref, vel, shape.p)
    assert a.critical is not None and 4.0 < a.critical.distance_mm < 5.0
    assert np.all(np.abs(a.q_dot) < with_av.rate_max)  # no joint held at a bound
    assert a.avoidance_active and not b.avoidance_active and not a.avoidance_priority
    assert a.task_scale == 1.0 and b.task_scale == 1.0
    # the law is evaluated at the joints read off the fed-back backbone: the bends fitted to
    # its tip, linearised (on a first tick) at the tangent turns
    assert a.q_measured is not None and b.q_measured is not None
    assert np.allclose(a.q_measured, b.q_measured)
    assert np.allclose(a.q_measured, q0, atol=0.02)
    s_nodes = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape.p, axis=0), axis=1))])
    Zb = shape.p[:, 0] + 1j * shape.p[:, 2]
    q_lin = np.array([q0[0], *with_av.model.bends_from_xz(Zb, s_nodes)])
    J = with_av.model.jacobian(with_av.model.shape(q_lin), 160.0)[[0, 2]]
    assert not np.allclose(a.q_dot, b.q_dot)
    assert np.allclose(J @ a.q_dot, J @ b.q_dot, atol=1e-9)


def test_open_loop_tracks_the_model_exactly(manip: Manipulator) -> None:
    ctl = Controller(manip, "ol")
    path = timed_path("polyline", np.array([[0, 0, 160.0], [-20, 0, 170.0]]), 5.0, (0.5, 0.5))
    t = 0.0
    while t < path.duration_s:
        x, v = path.at(t)
        ctl.step(t, x, v)
        t += ctl.dt_s
    tip = ctl.model.shape(ctl.q).p_tip_mm
    assert np.linalg.norm(tip - path.at(t)[0]) < 0.05


def test_rate_limits_hold(manip: Manipulator) -> None:
    ctl = Controller(manip, "cl")
    step = ctl.step(0.0, np.array([-60.0, 0.0, 150.0]), np.zeros(3), ctl.model.shape(ctl.q).p)
    assert step.limited
    assert (np.abs(step.q_dot) <= ctl.rate_max + 1e-12).all()


# -- obstacles ---------------------------------------------------------------------------------


def test_critical_point_of_a_circle_beside_a_straight_backbone() -> None:
    pts = np.stack([np.zeros(17), np.zeros(17), np.linspace(0, 160, 17)], axis=1)
    ob = Obstacle("circle", (30.0, 5.0, 100.0), 10.0)  # y ignored for a circle
    cp = critical_point(pts, [ob], 0.0)
    assert cp is not None
    assert cp.distance_mm == pytest.approx(20.0)
    assert cp is not None
    assert cp.s_mm == pytest.approx(100.0)
    assert cp is not None
    assert np.allclose(cp.d0_mm, [-20.0, 0.0, 0.0])  # from the obstacle toward the backbone


def test_capsule_and_moving_sphere_distances() -> None:
    pts = np.stack([np.zeros(3), np.zeros(3), np.array([0.0, 80.0, 160.0])], axis=1)
    cap = Obstacle("capsule", (10.0, -50.0, 120.0), 2.0, end_mm=(10.0, 50.0, 120.0))
    cp = critical_point(pts, [cap], 0.0)
    assert cp is not None and cp.distance_mm == pytest.approx(8.0)
    sph = Obstacle("sphere", (40.0, 0.0, 50.0), 5.0, velocity_mm_per_s=(-10.0, 0.0, 0.0))
    cp = critical_point(pts, [sph], 2.0)
    assert cp is not None and cp.distance_mm == pytest.approx(15.0)
    path = Obstacle(
        "sphere", (0, 0, 0), 1.0, path=((0.0, (50.0, 0.0, 60.0)), (4.0, (10.0, 0.0, 60.0)))
    )
    cp = critical_point(pts, [path], 2.0)
    assert cp is not None and cp.distance_mm == pytest.approx(29.0)


# -- trajectories --------------------------------------------------------------------------------


def test_timed_path_has_constant_speed_and_dwells() -> None:
    tp = timed_path(
        "polyline", np.array([[0, 0, 160.0], [30, 0, 160.0], [30, 0, 200.0]]), 5.0, (1.0, 2.0)
    )
    assert tp.length_mm == pytest.approx(70.0)
    assert tp.duration_s == pytest.approx(1.0 + 14.0 + 2.0)
    x, v = tp.at(0.5)
    assert np.allclose(x, [0, 0, 160]) and not v.any()
    x, v = tp.at(3.0)
    assert np.allclose(x, [10.0, 0, 160.0]) and np.allclose(v, [5.0, 0, 0])
    assert np.allclose(tp.at(100.0)[0], [30, 0, 200])


def test_catmull_rom_passes_through_every_waypoint() -> None:
    wp = np.array([[0, 0, 160.0], [-15, 0, 172.0], [-35, 0, 178.0], [-50, 0, 172.0]])
    curve = catmull_rom(wp)
    for p in wp:
        assert np.min(np.linalg.norm(curve - p, axis=1)) < 1e-9


@settings(max_examples=30, deadline=None)
@given(
    q=st.tuples(st.floats(0.0, 90.0), st.floats(-1.2, 1.2), st.floats(-1.2, 1.2)),
    ref=st.tuples(st.floats(-60.0, 60.0), st.floats(120.0, 200.0)),
    mode=st.sampled_from(["ol", "cl", "cl-noa"]),
    ob_x=st.floats(-60.0, 60.0),
)
def test_fast_planar_tick_equals_the_array_path(
    manip: Manipulator, q: Any, ref: Any, mode: Any, ob_x: Any
) -> None:
    """The loop's plain-float path and the array path compute the same tick."""
    ob = Obstacle("circle", (ob_x, 0.0, 100.0), 12.0, velocity_mm_per_s=(0.5, 0.0, 0.0))
    fast = Controller(manip, mode, [ob], fast=True)
    slow = Controller(manip, mode, [ob], fast=False)
    q0 = np.array(q)
    meas = fast.model.shape(q0 + np.array([0.0, 0.01, -0.02])).p  # a "measured" backbone
    for c in (fast, slow):
        c.reset(q0)
    x_ref = np.array([ref[0], 0.0, ref[1]])
    v_ref = np.array([1.0, 0.0, -2.0])
    a = fast.step(1.5, x_ref, v_ref, meas, fast.model.s_joints)
    b = slow.step(1.5, x_ref, v_ref, meas, slow.model.s_joints)
    assert a.avoidance_active == b.avoidance_active
    assert a.limited == b.limited
    # the avoidance-first solve (within avoidance_priority_mm) goes through the damped,
    # rank-deficient J (I − c⁺c): it amplifies the two Jacobian routines' 1e-12 differences
    tol = 1e-5 if a.avoidance_priority else 1e-9
    assert a.avoidance_priority == b.avoidance_priority
    assert np.allclose(a.q_dot, b.q_dot, rtol=tol, atol=tol)
    assert np.allclose(a.q, b.q, atol=tol * 1e-2)
    assert np.allclose(a.tendons.pull_in_mm, b.tendons.pull_in_mm, atol=1e-12)
    assert np.allclose(a.error_mm, b.error_mm, atol=1e-12)


def test_spatial_controller_tracks_a_3d_reference_in_open_loop(manip: Manipulator) -> None:
    """Two bends per segment: the tip follows a path leaving the x–z plane."""
    ctl = Controller(manip, "ol", planar=False)
    assert ctl.model.n_q == 5
    path = timed_path("polyline", np.array([[0, 0, 160.0], [-10, 15, 165.0]]), 5.0, (0.5, 1.0))
    t = 0.0
    while t < path.duration_s:
        x, v = path.at(t)
        step = ctl.step(t, x, v)
        t += ctl.dt_s
    tip = ctl.model.shape(ctl.q).p_tip_mm
    assert np.linalg.norm(tip - path.at(t)[0]) < 0.05
    assert abs(tip[1]) > 10.0  # it really left the plane
    # the testbed's tendons are one pair per segment in x: they cannot bend out of the plane,
    # and the tendon model says so rather than dropping the moment silently
    assert step.tendons.unrealised_Nmm > 1.0 and step.limited
    tri = tuple(Tendon(7.0, a, 5.0) for a in (0.0, 120.0, 240.0))
    m3 = dataclasses.replace(
        manip, segments=tuple(dataclasses.replace(s, tendons=tri) for s in manip.segments)
    )
    sol = TendonModel(m3).for_bends(np.array([[0.1, -0.2], [-0.15, 0.3]]))
    assert sol.feasible and sol.tension_N.min() >= TendonModel(m3).pretension_N - 1e-9


@pytest.mark.filterwarnings("error::RuntimeWarning")
def test_a_spline_through_a_repeated_waypoint_is_finite() -> None:
    """A waypoint repeated in a row (a double click; the operator fuzz drew one) made the
    spline's span of zero length divide by zero: NaN points. It counts once now."""
    from core.trajectory import timed_path

    twice = np.array([[0, 0, 160.0], [0, 0, 160.0], [10, 0, 165.0], [10, 0, 165.0], [20, 0, 162.0]])
    once = twice[[0, 2, 4]]
    a = timed_path("spline", twice, 5.0, (1.0, 1.0))
    b = timed_path("spline", once, 5.0, (1.0, 1.0))
    assert np.isfinite(a.points_mm).all()
    assert a.length_mm == pytest.approx(b.length_mm)
