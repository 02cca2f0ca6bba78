"""FBG sensing: wavelengths → strain → station curvature → shape, against closed forms and
independent integrators (scipy DOP853), with bad input and dead gratings."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.errors import ParameterError, StrainInputError
from core.fbg import (
    BackboneGrid,
    Reconstructor,
    StationFit,
    strain_to_wavelengths_nm,
    synthetic_strains_ue,
    wavelengths_to_strain_ue,
)
from core.fbg.integrate import integrate_frames, integrate_paper
from core.fbg.stations import AXIAL_OUTLIER, MISSING, OUT_OF_RANGE, RESIDUAL
from core.fbg.validation import curvature_field_shape
from core.params import Fibre, Manipulator


def arc_tip(kappa: np.ndarray, L: float) -> np.ndarray:
    """Closed form: a constant body curvature (κx, κy) bends toward (κy, −κx)/|κ|."""
    k = float(np.hypot(*kappa))
    d = np.array([kappa[1], -kappa[0]]) / k
    r = (1.0 - np.cos(k * L)) / k
    return np.array([r * d[0], r * d[1], np.sin(k * L) / k])


def with_fbg(manip: Manipulator, **changes: Any) -> Manipulator:
    return dataclasses.replace(manip, fbg=dataclasses.replace(manip.fbg, **changes))


# -- wavelengths ↔ strain ----------------------------------------------------------------------


def test_wavelength_strain_round_trip_uses_photoelastic_coefficient(manip: Manipulator) -> None:
    rng = np.random.default_rng(3)
    eps = rng.normal(0, 2000, (5, 12))
    lam = strain_to_wavelengths_nm(eps, manip.fbg)
    lam0 = np.array(manip.fbg.reference_wavelengths_nm)
    # Δλ/λ₀ = (1 − p_e) ε, by hand for one grating
    assert lam[2, 7] == pytest.approx(lam0[7] * (1 + 0.78 * eps[2, 7] * 1e-6), rel=1e-14)
    assert np.allclose(wavelengths_to_strain_ue(lam, manip.fbg), eps, atol=1e-8)


def test_temperature_reference_removes_thermal_strain_and_keeps_axial(manip: Manipulator) -> None:
    ref = with_fbg(manip, temperature_reference_nm=1580.0, temperature_compensation="reference")
    kappa = np.array([[0.002, 0.001]] * 4)
    eps = synthetic_strains_ue(ref.fbg, kappa, axial_ue=-40.0)
    lam = strain_to_wavelengths_nm(eps, ref.fbg, temperature_K=7.0)
    assert lam.shape == (1, 13)
    back = wavelengths_to_strain_ue(lam, ref.fbg)
    assert np.allclose(back, eps, atol=1e-8)
    est = StationFit(ref.fbg).fit(back)
    assert np.allclose(est.axial_ue, -40.0, atol=1e-8)


def test_without_compensation_temperature_shows_in_axial_strain_only(manip: Manipulator) -> None:
    kappa = np.array([[0.003, -0.002]] * 4)
    lam = strain_to_wavelengths_nm(synthetic_strains_ue(manip.fbg, kappa), manip.fbg, 5.0)
    est = StationFit(manip.fbg).fit(wavelengths_to_strain_ue(lam, manip.fbg))
    per_K = 1e6 * manip.fbg.thermal_sensitivity_per_K / (1 - manip.fbg.photoelastic_coefficient)
    assert np.allclose(est.axial_ue, 5.0 * per_K, rtol=1e-9)
    assert np.allclose(est.kappa_body_per_mm[0], kappa, atol=1e-12)


def test_common_mode_removes_temperature_and_the_axial_force_signal(manip: Manipulator) -> None:
    cm = with_fbg(manip, temperature_compensation="common_mode")
    kappa = np.array([[0.003, -0.002]] * 4)
    eps = synthetic_strains_ue(cm.fbg, kappa, axial_ue=-60.0)
    lam = strain_to_wavelengths_nm(eps, cm.fbg, 3.0)
    rec = Reconstructor(cm, "interp")
    out = rec.reconstruct(wavelengths_to_strain_ue(lam, cm.fbg))
    assert np.allclose(out.stations.axial_ue, 0.0, atol=1e-8)
    assert np.allclose(out.stations.kappa_body_per_mm[0], kappa, atol=1e-12)
    assert np.isnan(out.axial_force_N).all()


def test_reference_mode_needs_a_reference_grating(manip: Manipulator) -> None:
    with pytest.raises(ParameterError, match="temperature_reference_nm") as e:  # what to set
        with_fbg(manip, temperature_compensation="reference")
    assert e.value.field.endswith("temperature_compensation"), e.value.field


def test_no_reference_wavelengths_asks_for_a_tare(manip: Manipulator) -> None:
    bare = with_fbg(manip, reference_wavelengths_nm=())
    with pytest.raises(ParameterError, match="tare"):
        wavelengths_to_strain_ue(np.full(12, 1550.0), bare.fbg)


def test_bad_wavelengths_name_row_station_fibre(manip: Manipulator) -> None:
    lam = strain_to_wavelengths_nm(np.zeros((3, 12)), manip.fbg)
    lam[2, 4] = np.inf
    with pytest.raises(StrainInputError) as e:
        wavelengths_to_strain_ue(lam, manip.fbg)
    assert (e.value.row, e.value.station, e.value.fibre) == (2, 2, "b")
    lam[2, 4] = -1.0
    with pytest.raises(StrainInputError, match="row 3, station 2, fibre b") as e:  # people's
        wavelengths_to_strain_ue(lam, manip.fbg)
    assert (e.value.row, e.value.station, e.value.fibre) == (2, 2, "b")


# -- stations (eq. 37) -------------------------------------------------------------------------


def test_station_fit_inverts_eq37_exactly(manip: Manipulator) -> None:
    rng = np.random.default_rng(0)
    kappa = rng.normal(0, 0.01, (20, 4, 2))
    axial = rng.normal(0, 100, (20, 4))
    eps = synthetic_strains_ue(manip.fbg, kappa, axial_ue=axial)
    est = StationFit(manip.fbg).fit(eps)
    assert np.allclose(est.kappa_body_per_mm, kappa, atol=1e-13)
    assert np.allclose(est.axial_ue, axial, atol=1e-9)
    assert est.valid.all()


def test_eq37_matches_the_papers_sinusoidal_form(manip: Manipulator) -> None:
    """ε = κ r sin(φ + α) + ε₀ (eq. 37) with κ = |κ| and a fixed angle offset of φ."""
    kappa = np.array([0.004, -0.007])
    eps = synthetic_strains_ue(manip.fbg, np.tile(kappa, (4, 1)))[0, :3]
    k = np.hypot(*kappa)
    phi = np.arctan2(-kappa[1], kappa[0])  # κ = k (cos φ, −sin φ)
    for f, e in zip(manip.fbg.fibres, eps, strict=True):
        alpha = np.radians(f.angle_deg)
        assert e == pytest.approx(1e6 * k * f.radius_mm * np.sin(phi + alpha), rel=1e-12)


def test_out_of_range_grating_drops_its_station_and_warns(manip: Manipulator) -> None:
    eps = synthetic_strains_ue(manip.fbg, np.tile([0.003, 0.0], (4, 1)))
    eps = np.repeat(eps, 3, axis=0)
    eps[1, 4] = 25000.0  # station 2, fibre b: beyond 20000 µε
    est = StationFit(manip.fbg).fit(eps)
    assert est.valid[0].all() and est.valid[2].all()
    assert not est.valid[1, 1] and est.reason[1, 1] == OUT_OF_RANGE
    (w,) = est.warnings()
    assert "station 2 (60 mm)" in w and "1 of 3" in w and "sample 2" in w


def test_a_grating_off_by_thousands_of_ue_is_caught_by_the_axial_check(manip: Manipulator) -> None:
    eps = synthetic_strains_ue(manip.fbg, np.tile([0.002, 0.001], (4, 1)), axial_ue=-30.0)
    eps[0, 9] += 4000.0  # station 4, fibre a, still in range
    est = StationFit(manip.fbg).fit(eps)
    assert est.reason[0].tolist() == [0, 0, 0, AXIAL_OUTLIER]


def test_four_fibres_detect_a_bad_grating_by_residual(manip: Manipulator) -> None:
    four = with_fbg(
        manip,
        fibres=(*manip.fbg.fibres, Fibre("d", 0.45, 60.0)),
        reference_wavelengths_nm=(),
    )
    eps = synthetic_strains_ue(four.fbg, np.tile([0.002, 0.001], (4, 1)))
    eps[0, 5] += 500.0  # station 2, fibre b
    est = StationFit(four.fbg).fit(eps)
    assert est.residual_ue[0, 0] < 1e-9
    assert est.residual_ue[0, 1] > 100.0
    assert est.reason[0].tolist() == [0, RESIDUAL, 0, 0]


def test_dropped_station_does_not_corrupt_the_shape(manip: Manipulator) -> None:
    kappa = np.array([[0.004, 0.0], [0.004, 0.0], [-0.006, 0.002], [-0.006, 0.002]])
    eps = synthetic_strains_ue(manip.fbg, kappa)
    rec = Reconstructor(manip, "interp")
    good = rec.reconstruct(eps).p_tip_mm[0]
    broken = eps.copy()
    broken[0, 0] = -30000.0  # station 1 fibre a dead: segment 1 keeps station 2
    out = rec.reconstruct(broken)
    assert not out.stations.valid[0, 0]
    assert np.linalg.norm(out.p_tip_mm[0] - good) < 1e-9


def test_strain_rows_of_wrong_count_or_nonfinite_are_rejected(manip: Manipulator) -> None:
    fit = StationFit(manip.fbg)
    with pytest.raises(StrainInputError, match="expected 12 strain"):
        fit.fit(np.zeros((2, 11)))
    bad = np.zeros((4, 12))
    bad[3, 8] = np.nan
    with pytest.raises(StrainInputError) as e:
        fit.fit(bad)
    assert (e.value.row, e.value.station, e.value.fibre) == (3, 3, "c")
    assert "row 4, station 3, fibre c" in str(e.value)


def test_a_missing_grating_drops_its_station_only_where_missing_is_allowed(
    manip: Manipulator,
) -> None:
    """NaN is a missing grating for the loop's fit (``missing_ok``: station MISSING, the
    shape from the others as for any dropped station, and the strain conversion passes it
    through); for everyone else it stays an input error naming the grating."""
    kappa = np.array([[0.004, 0.0], [0.004, 0.0], [-0.006, 0.002], [-0.006, 0.002]])
    eps = synthetic_strains_ue(manip.fbg, kappa)
    gone = eps.copy()
    gone[0, 1] = np.nan  # station 1, fibre b
    est = StationFit(manip.fbg, missing_ok=True).fit(gone)
    assert est.reason[0].tolist() == [MISSING, 0, 0, 0]
    assert "no reading" in est.warnings()[0]
    rec = Reconstructor(manip, "interp", missing_ok=True)
    good = Reconstructor(manip, "interp").reconstruct(eps).p_tip_mm[0]
    assert np.linalg.norm(rec.reconstruct(gone).p_tip_mm[0] - good) < 1e-9
    with pytest.raises(StrainInputError) as e:
        StationFit(manip.fbg).fit(gone)
    assert (e.value.station, e.value.fibre) == (1, "b")
    lam = strain_to_wavelengths_nm(eps, manip.fbg)
    lam[0, 1] = np.nan
    with pytest.raises(StrainInputError):
        wavelengths_to_strain_ue(lam, manip.fbg)
    back = wavelengths_to_strain_ue(lam, manip.fbg, missing_ok=True)
    assert np.isnan(back[0, 1]) and np.allclose(np.delete(back[0], 1), np.delete(eps[0], 1))


# -- interpolation and integration -------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    direction_deg=st.floats(0.0, 360.0),
    radius_mm=st.floats(60.0, 2000.0),
)
def test_constant_curvature_in_any_direction_is_exact(
    manip: Manipulator, direction_deg: Any, radius_mm: Any
) -> None:
    b = np.radians(direction_deg)
    kappa = np.array([np.cos(b), np.sin(b)]) / radius_mm
    eps = synthetic_strains_ue(manip.fbg, np.tile(kappa, (4, 1)))
    truth = arc_tip(kappa, manip.length_mm)
    for kind in ("segment", "linear", "cubic"):
        out = Reconstructor(manip, "interp", interpolation=kind).reconstruct(eps)
        assert np.linalg.norm(out.p_tip_mm[0] - truth) < 1e-9
    paper = Reconstructor(manip, "paper").reconstruct(eps)
    # eq. 40's trapezoidal rule: error ≤ h²/12 ∫|t''| ds = h² k² L / 12 for the 2 mm step
    bound = 2.0**2 * manip.length_mm / radius_mm**2 / 12.0
    assert np.linalg.norm(paper.p_tip_mm[0] - truth) < 1.01 * bound + 1e-9


def test_frame_integration_matches_scipy_on_a_helix_and_is_second_order(manip: Manipulator) -> None:
    L = manip.length_mm
    tau = 2 * np.pi / L

    def field(s: Any) -> Any:
        return 0.006 * np.array([np.cos(tau * s), np.sin(tau * s)])

    truth = curvature_field_shape(field, L)
    errors = []
    for step in (4.0, 2.0, 1.0):
        grid = BackboneGrid(manip, step_mm=step)
        kappa_mid = np.array([field(s) for s in grid.s_mid])[None]
        errors.append(np.linalg.norm(integrate_frames(grid, kappa_mid).p_tip_mm[0] - truth))
        paper = integrate_paper(grid, kappa_mid).p_tip_mm[0]
    assert errors[-1] < 2e-3
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.1)
    assert errors[1] / errors[2] == pytest.approx(4.0, rel=0.1)
    # eqs. 38–40 ignore the frame rotation: hundreds of µm off on this 3-D shape
    assert np.linalg.norm(paper - truth) > 0.3


def test_batched_and_scanned_integration_agree(manip: Manipulator) -> None:
    grid = BackboneGrid(manip)
    rng = np.random.default_rng(5)
    kappa = rng.normal(0, 0.006, (200, grid.s_mid.size, 2))
    many = integrate_frames(grid, kappa)  # ≥ G samples: stepping along s
    few = [integrate_frames(grid, kappa[i : i + 1]) for i in range(0, 200, 37)]  # scans
    for j, i in enumerate(range(0, 200, 37)):
        assert np.allclose(few[j].points_mm[0], many.points_mm[i], atol=1e-10)
        assert np.allclose(few[j].R_tip[0], many.R_tip[i], atol=1e-12)
    R = many.R_tip
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-12)


def test_segment_interpolation_keeps_the_jump_at_the_segment_end(manip: Manipulator) -> None:
    kappa = np.array([[0.0, 0.005], [0.0, 0.005], [0.0, -0.008], [0.0, -0.008]])
    eps = synthetic_strains_ue(manip.fbg, kappa)
    truth = curvature_field_shape(lambda s: kappa[0] if s < 80 else kappa[2], 160.0, (80.0,))
    seg = Reconstructor(manip, "interp", "segment").reconstruct(eps).p_tip_mm[0]
    lin = Reconstructor(manip, "interp", "linear").reconstruct(eps).p_tip_mm[0]
    assert np.linalg.norm(seg - truth) < 1e-9
    assert np.linalg.norm(lin - truth) > 0.5  # smeared across 60–100 mm


@settings(max_examples=20, deadline=None)
@given(
    k1=st.tuples(st.floats(-0.01, 0.01), st.floats(-0.01, 0.01)),
    k2=st.tuples(st.floats(-0.012, 0.012), st.floats(-0.012, 0.012)),
)
def test_random_two_segment_shapes_reconstruct_to_themselves(
    manip: Manipulator, k1: Any, k2: Any
) -> None:
    """Property: strains synthesised from a piecewise-constant-curvature backbone (any
    directions) reconstruct to that backbone, tip and every node."""
    k1a, k2a = np.array(k1), np.array(k2)
    kappa = np.array([k1a, k1a, k2a, k2a])
    eps = synthetic_strains_ue(manip.fbg, kappa)
    out = Reconstructor(manip, "interp").reconstruct(eps)
    for s, p in zip(out.s_mm[::10], out.points_mm[0, ::10], strict=True):
        truth = curvature_field_shape(lambda x: k1a if x < 80 else k2a, s, (80.0,)) if s else 0
        assert np.linalg.norm(p - truth) < 1e-7


def test_all_stations_dropped_gives_no_shape_not_a_wrong_one(manip: Manipulator) -> None:
    eps = np.full((1, 12), 50000.0)
    out = Reconstructor(manip, "interp").reconstruct(eps)
    assert not out.stations.valid.any()
    assert np.isnan(out.p_tip_mm).all()


def test_axial_force_is_EA_times_distal_axial_strain(manip: Manipulator) -> None:
    eps = synthetic_strains_ue(manip.fbg, np.zeros((4, 2)), axial_ue=-50.0)
    out = Reconstructor(manip, "interp").reconstruct(eps)
    assert out.axial_force_N[0] == pytest.approx(-50e-6 * manip.backbone_axial_stiffness_N)
    eps[0, 9] = 40000.0  # distal station dead → no axial force
    assert np.isnan(Reconstructor(manip, "interp").reconstruct(eps).axial_force_N[0])


def test_natural_cubic_weights_match_scipy() -> None:
    from scipy.interpolate import CubicSpline

    from core.fbg.integrate import _natural_cubic

    knots = np.array([20.0, 60.0, 100.0, 140.0, 150.0])
    s = np.linspace(-5.0, 165.0, 57)
    ref = CubicSpline(knots, np.eye(5), bc_type="natural")(s)
    assert np.allclose(_natural_cubic(s, knots), ref, atol=1e-12)


def test_loop_sensor_axial_force_matches_the_reconstructor(manip: Manipulator) -> None:
    """The loop's E·A·ε₀ (§VI-D) is the full reconstruction's, on the fast path and on the
    fallback (a dropped station), and a uniform strain ε₀ gives E·A·ε₀."""
    from core.fbg import LoopSensor, Reconstructor

    sensor = LoopSensor(manip, planar=True)
    full = Reconstructor(manip, "interp")
    rng = np.random.default_rng(3)
    for eps in (np.full(12, 150.0), 150.0 + rng.normal(0, 5, 12), np.r_[np.zeros(11), 5e4]):
        sensor.points_xz(eps)
        want = float(full.reconstruct(eps).axial_force_N[0])
        got = sensor.axial_force_N()
        assert (np.isnan(want) and np.isnan(got)) or got == pytest.approx(want, rel=1e-9)
    sensor.points_xz(np.full(12, 150.0))
    assert sensor.axial_force_N() == pytest.approx(manip.backbone_axial_stiffness_N * 150e-6)
