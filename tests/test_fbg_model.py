"""Model-based reconstruction: loads, tip force and covariance, against the Cosserat reference
and against shapes made by the model itself (property test)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from core.cosserat import CosseratRod
from core.fbg import (
    ModelReconstructor,
    Reconstructor,
    StationFit,
    station_curvature_chain,
    station_curvature_cosserat,
    synthetic_strains_ue,
)
from core.loads import Loads, PointForce, PointMoment
from core.params import Manipulator
from core.rigid_link import Chain
from core.statics import RigidLinkStatics
from core.validation import fig9_cases


def force_ok(estimate: np.ndarray, truth: np.ndarray) -> bool:
    """The acceptance bound: within 2 % of the force, or 0.002 N."""
    err = float(np.linalg.norm(estimate - truth))
    return err <= max(0.02 * float(np.linalg.norm(truth)), 0.002)


@pytest.fixture(scope="module")
def fig9(manip: Manipulator) -> Any:
    rod = CosseratRod(manip, torsion="rigid")
    picked = [
        c
        for c in fig9_cases(manip)
        if c.name
        in ("unloaded", "F=0.2 N at 0°", "F=0.2 N at 90°", "F=0.1 N at 180°", "F=0.2 N at 270°")
    ]
    return {c.name: (c, rod.solve(c.loads)) for c in picked}


def test_fig9_shapes_tip_within_0_1_mm_and_force_within_2_percent(
    manip: Manipulator, fig9: Any
) -> None:
    rec = Reconstructor(manip, "model")
    for case, sol in fig9.values():
        assert rec.model is not None
        rec.model.reset()
        eps = synthetic_strains_ue(manip.fbg, station_curvature_cosserat(sol, manip.fbg))
        out = rec.reconstruct(eps)
        assert np.linalg.norm(out.p_tip_mm[0] - sol.p_tip_mm) <= 0.1, case.name
        assert out.tip_force_N is not None
        assert force_ok(out.tip_force_N[0], np.array(case.tip_force_N)), case.name
        assert out.tip_force_sigma_N is not None
        assert (out.tip_force_sigma_N[0] > 0).all()


def test_model_beats_interpolation_where_curvature_is_not_piecewise_linear(
    manip: Manipulator, fig9: Any
) -> None:
    """With a big tip force the curvature bends away from linear in s; the model knows the
    mechanics, the interpolation does not (the table in docs/measurements.md has every case)."""
    _case, sol = fig9["F=0.2 N at 270°"]  # compressive, along −z
    eps = synthetic_strains_ue(manip.fbg, station_curvature_cosserat(sol, manip.fbg))
    model = Reconstructor(manip, "model").reconstruct(eps).p_tip_mm[0]
    interp = Reconstructor(manip, "interp").reconstruct(eps).p_tip_mm[0]
    assert np.linalg.norm(model - sol.p_tip_mm) < 0.5 * np.linalg.norm(interp - sol.p_tip_mm)


@settings(max_examples=25, deadline=None)
@given(
    # the testbed's working range and beyond: up to ~1.3 rad of bend per segment, any direction
    m1=st.tuples(st.floats(-60, 60), st.floats(-60, 60)),
    m2=st.tuples(st.floats(-60, 60), st.floats(-60, 60)),
    f=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
)
@example(m1=(0.0, 0.0), m2=(0.0, 0.0), f=(0.0, 0.0, 0.0625))  # straight, axial: unseen
@example(m1=(1.0, 0.0), m2=(0.0, 0.0), f=(0.0, 0.0, 0.0625))  # barely bent: still unseen
@example(m1=(30.0, 0.0), m2=(0.0, 0.0), f=(0.0, 0.0, 0.0625))  # bent: seen
def test_random_loads_are_recovered_from_the_strains_they_make(
    manip: Manipulator, m1: Any, m2: Any, f: Any
) -> None:
    """Property: the loads of a random rigid-link shape (same discretisation as the fit) come
    back from its noise-free strains, and so does the shape. A force along a straight backbone
    bends nothing, so the strains cannot show it: there the estimator must say so (σ of that
    component ≥ 0.5 N, its prior) and keep within 3 σ; the acceptance bound holds wherever it
    claims to know the force (every σ ≤ 0.03 N). Hypothesis found the straight, axial case."""
    model = ModelReconstructor(manip)
    chain = model.chain
    loads = Loads(
        (PointMoment(80.0, (*m1, 0.0)), PointMoment(160.0, (*m2, 0.0))),
        (PointForce(160.0, f),),
    )
    truth = RigidLinkStatics(chain, loads).solve()
    eps = synthetic_strains_ue(manip.fbg, station_curvature_chain(chain, truth.a, manip.fbg))
    fit = model.fit(StationFit(manip.fbg).fit(eps))
    err = np.abs(fit.tip_force_N[0] - np.array(f))
    sigma = fit.tip_force_sigma_N[0]
    seen = bool(np.all(sigma <= 0.03))
    # where the prior holds an unseen force at 0, the shape misses its tiny lever arm (1.3 µm
    # for 0.06 N along a backbone bent 1.6 mm)
    tip_err_mm = np.linalg.norm(fit.p_tip_mm[0] - truth.state.p_tip_mm)
    assert tip_err_mm < (1e-3 if seen else 1e-2), tip_err_mm
    assert np.allclose(fit.moments_body_Nmm[0, :, :2], [m1, m2], atol=0.05)
    assert np.all(err <= np.maximum(3 * sigma, 0.002)), (err, sigma)
    if seen:
        assert force_ok(fit.tip_force_N[0], np.array(f)), (fit.tip_force_N[0], sigma)
    # unseen: the component of a force along a straight backbone
    if np.allclose(m1, 0) and np.allclose(m2, 0) and abs(f[2]) > 0.01 and np.allclose(f[:2], 0):
        assert sigma[2] >= 0.5


def test_covariance_matches_the_scatter_of_noisy_estimates(manip: Manipulator, fig9: Any) -> None:
    case, sol = fig9["F=0.2 N at 0°"]
    kappa = station_curvature_cosserat(sol, manip.fbg)
    rng = np.random.default_rng(11)
    eps = synthetic_strains_ue(
        manip.fbg, np.broadcast_to(kappa, (400, *kappa.shape)), noise_ue=10.0, rng=rng
    )
    out = Reconstructor(manip, "model").reconstruct(eps)
    z = (out.tip_force_N - np.array(case.tip_force_N)) / out.tip_force_sigma_N
    for axis in (0, 1):  # lateral components: well observed, the prior plays no part
        assert 0.8 < z[:, axis].std() < 1.25, axis
        assert abs(z[:, axis].mean()) < 0.25, axis


def test_warm_start_needs_few_steps_and_matches_a_cold_fit(manip: Manipulator) -> None:
    chain = Chain.from_manipulator(manip, 60)
    ms = []
    for k in range(30):
        w = 2 * np.pi * 0.1 * k * 1e-3
        loads = Loads(
            (PointMoment(80, (0, 120 * np.cos(w), 0)), PointMoment(160, (0, -90, 0))),
            (PointForce(160, (0.05, 0.0, -0.1)),),
        )
        ms.append(
            station_curvature_chain(chain, RigidLinkStatics(chain, loads).solve().a, manip.fbg)
        )
    rng = np.random.default_rng(2)
    est = StationFit(manip.fbg).fit(
        synthetic_strains_ue(manip.fbg, np.array(ms), noise_ue=10, rng=rng)
    )
    warm_model = ModelReconstructor(manip)
    warm = warm_model.fit(est)
    assert np.median(warm.iterations[1:]) <= 2
    cold_model = ModelReconstructor(manip, polish=True)
    for i in (5, 17, 29):
        cold_model.reset()
        one = dataclasses.replace(
            est,
            kappa_body_per_mm=est.kappa_body_per_mm[i : i + 1],
            axial_ue=est.axial_ue[i : i + 1],
            residual_ue=est.residual_ue[i : i + 1],
            valid=est.valid[i : i + 1],
            reason=est.reason[i : i + 1],
        )
        cold = cold_model.fit(one)
        # the stream reuses Jacobians: a fraction of the estimate's own σ apart
        diff = np.abs(cold.tip_force_N[0] - warm.tip_force_N[i])
        assert (diff < 0.02 * cold.tip_force_sigma_N[0]).all()
        assert np.allclose(cold.p_tip_mm[0], warm.p_tip_mm[i], atol=2e-3)


@pytest.mark.parametrize("dead", [0, 1, 2, 3])
def test_a_dead_station_widens_the_force_sigma_and_still_beats_interpolation(
    manip: Manipulator, fig9: Any, dead: Any
) -> None:
    """With three stations the in-plane loads (two moments and two force components) meet
    three in-plane curvatures: the prior decides what the strains cannot, and the reported
    σ says so; the shape stays close where the interpolation loses millimetres."""
    case, sol = fig9["F=0.2 N at 0°"]
    eps = synthetic_strains_ue(manip.fbg, station_curvature_cosserat(sol, manip.fbg))
    full = Reconstructor(manip, "model", polish=True).reconstruct(eps)
    eps[0, 3 * dead + 1] = 45000.0  # fibre b of this station broken
    out = Reconstructor(manip, "model", polish=True).reconstruct(eps)
    interp = Reconstructor(manip, "interp").reconstruct(eps)
    assert not out.stations.valid[0, dead]
    err = np.linalg.norm(out.p_tip_mm[0] - sol.p_tip_mm)
    assert err < 0.7
    # for every station, the distal one too (0.19 against 0.84 mm there)
    assert err < 0.5 * np.linalg.norm(interp.p_tip_mm[0] - sol.p_tip_mm)
    assert out.tip_force_sigma_N is not None
    assert full.tip_force_sigma_N is not None
    assert out.tip_force_sigma_N[0, 0] > 20 * full.tip_force_sigma_N[0, 0]
    assert out.tip_force_N is not None
    f_err = np.abs(out.tip_force_N[0] - np.array(case.tip_force_N))
    assert out.tip_force_sigma_N is not None
    assert (f_err <= 2 * out.tip_force_sigma_N[0] + 1e-9).all()


def test_planar_fit_leaves_out_of_plane_loads_alone(manip: Manipulator, fig9: Any) -> None:
    planar = dataclasses.replace(
        manip, sensing=dataclasses.replace(manip.sensing, model_planar=True)
    )
    _case, sol = fig9["F=0.2 N at 0°"]
    eps = synthetic_strains_ue(manip.fbg, station_curvature_cosserat(sol, manip.fbg))
    out = Reconstructor(planar, "model").reconstruct(eps)
    spatial = Reconstructor(manip, "model").reconstruct(eps)
    assert out.tip_force_N is not None and spatial.tip_force_N is not None
    assert np.allclose(out.tip_force_N[0], spatial.tip_force_N[0], atol=1e-6)
    assert out.tip_force_sigma_N is not None
    assert out.tip_force_N[0, 1] == 0.0 and out.tip_force_sigma_N[0, 1] == 0.0
