"""Rigid-link kinematics, Jacobians and statics against closed forms and finite differences."""

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import ConvergenceError, ParameterError, SolverError
from core.loads import Loads, PointForce, PointMoment
from core.params import Manipulator
from core.rigid_link import (
    Chain,
    angular_difference,
    forward_kinematics,
    from_paper_angles,
    paper_angles,
    paper_jacobian,
    point_jacobian,
    reduced_jacobian,
    reduced_state,
)
from core.so3 import rot_z
from core.statics import RigidLinkStatics

RNG = np.random.default_rng(42)


def _fd_point_jacobian(chain: Any, a: Any, s: Any, h: Any = 1e-6) -> Any:
    n = a.size
    J = np.zeros((6, n))
    for k in range(n):
        d = np.zeros(n)
        d[k] = h
        sp = forward_kinematics(chain, (a.ravel() + d).reshape(-1, 2))
        sm = forward_kinematics(chain, (a.ravel() - d).reshape(-1, 2))
        (pp, Rp), (pm, Rm) = sp.point(s), sm.point(s)
        J[:3, k] = angular_difference(Rp, Rm) / (2 * h)
        J[3:, k] = (pp - pm) / (2 * h)
    return J


def _rel(J: Any, Jfd: Any) -> Any:
    return np.max(np.abs(J - Jfd)) / np.max(np.abs(Jfd))


@pytest.mark.parametrize("s_mm", [160.0, 80.0, 47.3, 12.0])
def test_point_jacobian_matches_finite_differences(manip: Manipulator, s_mm: Any) -> None:
    chain = Chain.from_manipulator(manip, 20)
    a = RNG.normal(scale=0.15, size=(chain.n_joints, 2))
    st_ = forward_kinematics(chain, a)
    assert _rel(point_jacobian(st_, s_mm), _fd_point_jacobian(chain, a, s_mm)) < 1e-6


def test_paper_jacobian_matches_finite_differences_in_phi_theta(manip: Manipulator) -> None:
    chain = Chain.from_manipulator(manip, 10)
    q = np.c_[RNG.uniform(-np.pi, np.pi, chain.n_joints), RNG.uniform(0.05, 0.3, chain.n_joints)]
    np.testing.assert_allclose(paper_angles(from_paper_angles(q)), q, atol=1e-12)
    J = paper_jacobian(forward_kinematics(chain, from_paper_angles(q)), 160.0)
    h = 1e-6
    Jfd = np.zeros_like(J)
    for k in range(q.size):
        d = np.zeros(q.size)
        d[k] = h
        sp = forward_kinematics(chain, from_paper_angles((q.ravel() + d).reshape(-1, 2)))
        sm = forward_kinematics(chain, from_paper_angles((q.ravel() - d).reshape(-1, 2)))
        Jfd[:3, k] = angular_difference(sp.R_tip, sm.R_tip) / (2 * h)
        Jfd[3:, k] = (sp.p_tip_mm - sm.p_tip_mm) / (2 * h)
    assert _rel(J, Jfd) < 1e-6


@pytest.mark.parametrize("planar", [True, False])
@pytest.mark.parametrize("s_mm", [160.0, 70.0])
def test_reduced_jacobian_matches_finite_differences(
    manip: Manipulator, planar: Any, s_mm: Any
) -> None:
    chain = Chain.from_manipulator(manip, 20)
    q = np.r_[12.0, [0.4, -0.7]] if planar else np.r_[12.0, [0.3, 0.4, -0.2, -0.6]]
    J = reduced_jacobian(reduced_state(chain, q, planar), chain, s_mm, planar)
    h = 1e-6
    Jfd = np.zeros_like(J)
    for k in range(q.size):
        d = np.zeros(q.size)
        d[k] = h
        (pp, Rp) = reduced_state(chain, q + d, planar).point(s_mm)
        (pm, Rm) = reduced_state(chain, q - d, planar).point(s_mm)
        Jfd[:3, k] = angular_difference(Rp, Rm) / (2 * h)
        Jfd[3:, k] = (pp - pm) / (2 * h)
    assert _rel(J, Jfd) < 1e-6
    # Insertion moves every point along base z and turns nothing.
    np.testing.assert_allclose(J[:, 0], [0, 0, 0, 0, 0, 1])


def test_reduced_bend_angles_are_segment_tip_angles(manip: Manipulator) -> None:
    chain = Chain.from_manipulator(manip, 20)
    st_ = reduced_state(chain, np.r_[0.0, 0.3, 0.5], planar=True)
    # Constant curvature per segment: the tangent at the tip turns by the sum of the bends.
    tip_angle = np.arctan2(st_.R_tip[0, 2], st_.R_tip[2, 2])
    assert tip_angle == pytest.approx(0.8, abs=1e-12)


def test_statics_jacobian_matches_finite_differences(manip: Manipulator) -> None:
    chain = Chain.from_manipulator(manip, 12)
    loads = Loads(
        (
            PointMoment(80.0, (30.0, 150.0, 0.0)),
            PointMoment(160.0, (-20.0, -125.0, 10.0)),
            PointMoment(33.0, (5.0, 0.0, 0.0)),
        ),
        (PointForce(160.0, (0.1, 0.05, -0.1)), PointForce(47.3, (0.02, 0.1, 0.0))),
    )
    S = RigidLinkStatics(chain, loads)
    a = RNG.normal(scale=0.1, size=(chain.n_joints, 2))
    _r, J, _ = S._residual_and_jacobian(a)
    h = 1e-6
    Jfd = np.zeros_like(J)
    for k in range(a.size):
        d = np.zeros(a.size)
        d[k] = h
        Jfd[:, k] = (S.residual(a.ravel() + d) - S.residual(a.ravel() - d)) / (2 * h)
    assert _rel(J, Jfd) < 1e-6


def test_zero_load_is_straight(manip: Manipulator) -> None:
    chain = Chain.from_manipulator(manip, 20)
    sol = RigidLinkStatics(chain, Loads()).solve()
    np.testing.assert_allclose(sol.state.p[:, :2], 0.0, atol=1e-15)
    np.testing.assert_allclose(sol.state.p_tip_mm, [0, 0, 160.0], atol=1e-12)


@pytest.mark.parametrize("n_links", [10, 20, 40])
def test_pure_end_moment_gives_circular_arc(manip: Manipulator, n_links: Any) -> None:
    """Joints of a chain bent by a tip moment lie on a circle tangent to z at the base, whose
    radius tends to EI/M at second order."""
    EI = manip.backbone_bending_stiffness_Nmm2
    M = 40.0
    chain = Chain.from_manipulator(manip, n_links)
    st_ = RigidLinkStatics(chain, Loads((PointMoment(160.0, (0.0, M, 0.0)),))).solve().state
    p = st_.p
    # Circle tangent to z at the origin in the x–z plane: centre (R, 0); all joints at distance R.
    x, z = p[:, 0], p[:, 2]
    R_fit = np.mean((x**2 + z**2)[1:] / (2 * x[1:]))
    np.testing.assert_allclose(np.hypot(x - R_fit, z), R_fit, rtol=1e-10)
    np.testing.assert_allclose(p[:, 1], 0.0, atol=1e-12)
    # Radius: l_s / (2 sin(κ l_s / 2)) for a regular polygon inscribed in the arc.
    ls, kappa = chain.link_length_mm, M / EI
    assert R_fit == pytest.approx(ls / (2 * np.sin(kappa * ls / 2)), rel=1e-10)
    assert abs(R_fit - EI / M) / (EI / M) < 0.5 * (kappa * ls) ** 2
    # The tip frame (through the distal half-spring) is tangent to the arc: angle κL.
    assert np.arctan2(st_.R_tip[0, 2], st_.R_tip[2, 2]) == pytest.approx(kappa * 160.0, rel=1e-10)


def test_small_tip_force_matches_cantilever(manip: Manipulator) -> None:
    EI = manip.backbone_bending_stiffness_Nmm2
    F, L = 0.002, 160.0
    chain = Chain.from_manipulator(manip, 20)
    st_ = RigidLinkStatics(chain, Loads((), (PointForce(L, (F, 0.0, 0.0)),))).solve().state
    expected = F * L**3 / (3 * EI)
    assert st_.p_tip_mm[0] == pytest.approx(expected, rel=0.01)


@settings(max_examples=15, deadline=None)
@given(st.floats(-np.pi, np.pi))
def test_rotated_loads_give_rotated_shape(beta: Any) -> None:
    from core.params import testbed

    chain = Chain.from_manipulator(testbed(), 10)
    Rz = rot_z(beta)
    base = Loads(
        (PointMoment(80.0, (10.0, 120.0, 0.0)), PointMoment(160.0, (0.0, -90.0, 0.0))),
        (PointForce(160.0, (0.05, 0.08, -0.1)),),
    )
    rot = Loads(
        tuple(PointMoment(m.s_mm, tuple(Rz @ m.body_Nmm)) for m in base.moments),
        tuple(PointForce(f.s_mm, tuple(Rz @ f.base_N)) for f in base.forces),
    )
    p0 = RigidLinkStatics(chain, base).solve().state.p
    p1 = RigidLinkStatics(chain, rot).solve().state.p
    np.testing.assert_allclose(p1, p0 @ Rz.T, atol=1e-5)


def test_mirrored_loads_give_mirrored_shape(manip: Manipulator) -> None:
    chain = Chain.from_manipulator(manip, 20)
    base = Loads((PointMoment(80.0, (60.0, 100.0, 0.0)),), (PointForce(160.0, (0.0, 0.1, 0.0)),))
    # Mirror y → −y: a polar vector flips y; an axial vector (moment) flips x and z.
    mir = Loads((PointMoment(80.0, (-60.0, 100.0, 0.0)),), (PointForce(160.0, (0.0, -0.1, 0.0)),))
    p0 = RigidLinkStatics(chain, base).solve().state.p
    p1 = RigidLinkStatics(chain, mir).solve().state.p
    np.testing.assert_allclose(p1, p0 * [1, -1, 1], atol=1e-9)
    assert np.max(np.abs(p0[:, 1])) > 1.0  # the case is really out of plane


def test_warm_start_reaches_same_solution_faster(manip: Manipulator) -> None:
    chain = Chain.from_manipulator(manip, 20)
    loads = Loads(
        (PointMoment(80.0, (0.0, 150.0, 0.0)), PointMoment(160.0, (0.0, -125.0, 0.0))),
        (PointForce(160.0, (0.1, 0.0, -0.1)),),
    )
    S = RigidLinkStatics(chain, loads)
    cold = S.solve()
    nudged = Loads(
        (PointMoment(80.0, (0.0, 151.0, 0.0)), PointMoment(160.0, (0.0, -125.0, 0.0))),
        (PointForce(160.0, (0.1, 0.0, -0.1)),),
    )
    warm = S.solve(nudged, a0=cold.a)
    ref = RigidLinkStatics(chain, nudged).solve()
    np.testing.assert_allclose(warm.a, ref.a, atol=1e-7)
    assert warm.iterations < ref.iterations


def test_bad_loads_are_rejected_with_their_field(manip: Manipulator) -> None:
    chain = Chain.from_manipulator(manip, 20)
    with pytest.raises(ParameterError) as e:
        RigidLinkStatics(chain, Loads((PointMoment(170.0, (0, 1, 0)),)))
    assert e.value.field == "moments[0].s_mm"
    with pytest.raises(ParameterError) as e:
        RigidLinkStatics(chain, Loads((), (PointForce(160.0, (0, float("inf"), 0)),)))
    assert e.value.field == "forces[0].base_N"
    with pytest.raises(ParameterError) as e:
        Chain.from_manipulator(manip, 0)
    assert e.value.field == "links"


def test_loads_beyond_the_model_raise(manip: Manipulator) -> None:
    chain = Chain.from_manipulator(manip, 4)
    with pytest.raises(SolverError):
        RigidLinkStatics(chain, Loads((PointMoment(160.0, (0, 5000.0, 0)),))).solve()
    S = RigidLinkStatics(chain, Loads((), (PointForce(160.0, (0.3, 0, 0)),)), max_iterations=1)
    S.tolerance_rad = 1e-30
    with pytest.raises(ConvergenceError, match="did not converge"):
        S.solve()
