"""The Cosserat reference against closed forms, and the rigid-link model against it (Fig. 9)."""

import numpy as np
import pytest

from core.constant_curvature import constant_curvature_shape
from core.cosserat import CosseratRod
from core.errors import ParameterError
from core.loads import Loads, PointForce, PointMoment
from core.params import Manipulator
from core.rigid_link import Chain
from core.statics import RigidLinkStatics
from core.validation import fig9_cases


def test_pure_moment_is_exact_arc(manip: Manipulator) -> None:
    EI = manip.backbone_bending_stiffness_Nmm2
    M = 60.0
    cs = CosseratRod(manip).solve(Loads((PointMoment(160.0, (0.0, M, 0.0)),)))
    R = EI / M
    x, z = cs.points_mm[:, 0], cs.points_mm[:, 2]
    np.testing.assert_allclose(np.hypot(x - R, z), R, rtol=1e-8)
    kL = 160.0 / R
    np.testing.assert_allclose(cs.p_tip_mm, [R * (1 - np.cos(kL)), 0.0, R * np.sin(kL)], atol=1e-7)


def test_small_tip_force_matches_cantilever(manip: Manipulator) -> None:
    EI = manip.backbone_bending_stiffness_Nmm2
    F = 0.002
    cs = CosseratRod(manip).solve(Loads((), (PointForce(160.0, (F, 0.0, 0.0)),)))
    assert cs.p_tip_mm[0] == pytest.approx(F * 160.0**3 / (3 * EI), rel=0.01)


def test_constant_curvature_matches_cosserat_without_forces(manip: Manipulator) -> None:
    loads = Loads((PointMoment(80.0, (20.0, 150.0, 0.0)), PointMoment(160.0, (0.0, -125.0, 0.0))))
    cc = constant_curvature_shape(manip, Loads(loads.moments[1:]))
    cs = CosseratRod(manip, torsion="rigid").solve(Loads(loads.moments[1:]))
    np.testing.assert_allclose(cc.p_tip_mm, cs.p_tip_mm, atol=1e-7)
    with pytest.raises(ParameterError, match="no external forces"):
        constant_curvature_shape(manip, Loads((), (PointForce(160.0, (0, 0, 1.0)),)))


def test_rigid_link_within_bound_of_cosserat_for_every_fig9_loading(manip: Manipulator) -> None:
    rod = CosseratRod(manip)
    errors: dict[int, list[float]] = {n: [] for n in (10, 20, 40)}
    for case in fig9_cases(manip):
        tip = rod.solve(case.loads).p_tip_mm
        for n in errors:
            sol = RigidLinkStatics(Chain.from_manipulator(manip, n), case.loads).solve()
            errors[n].append(float(np.linalg.norm(sol.state.p_tip_mm - tip)))
    assert max(errors[20]) <= 0.15
    # Second order: about 4x smaller per doubling of links, for every loading.
    for e10, e20, e40 in zip(errors[10], errors[20], errors[40], strict=True):
        assert 3.6 < e10 / e20 < 4.4
        assert 3.6 < e20 / e40 < 4.4


def test_out_of_plane_load_agrees_with_rigid_link(manip: Manipulator) -> None:
    """A 3-D case: torsion-free rod against the torsion-free chain."""
    loads = Loads(
        (PointMoment(80.0, (40.0, 120.0, 0.0)), PointMoment(160.0, (0.0, -90.0, 0.0))),
        (PointForce(160.0, (0.0, 0.1, -0.05)),),
    )
    cs = CosseratRod(manip, torsion="rigid").solve(loads)
    sol = RigidLinkStatics(Chain.from_manipulator(manip, 40), loads).solve()
    assert np.linalg.norm(sol.state.p_tip_mm - cs.p_tip_mm) < 0.1
    assert abs(cs.p_tip_mm[1]) > 5.0
