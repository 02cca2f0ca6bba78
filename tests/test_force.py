"""Contact in the simulated testbed and the actuation-aware tip-force estimate (issue 15).

References, not the code itself: the cantilever's FL³/3EI and the Cosserat rod (core/cosserat)
for the loaded statics, a spring's k·δ for a pure axial load, and the simulated force sensor
for the estimate (whose friction model, on the simulated testbed, is the estimate's own)."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from core.contact import Environment, ExternalLoads, TipLoads
from core.cosserat import CosseratRod
from core.errors import ParameterError
from core.force import ForceEstimate, TipForceEstimator
from core.loads import Loads
from core.obstacles import Obstacle
from core.params import Manipulator, testbed
from core.scenario import load_scenario, scenario_from_dict
from core.tendons import TendonModel
from drivers.sim.testbed import SimTestbed, TrueShape
from lab.experiment import run_scenario


@pytest.fixture(scope="module")
def manip() -> Manipulator:
    return testbed()


def _free_shaft(m: Manipulator) -> Manipulator:
    """No friction, tendons too soft to hold the shaft: the bare backbone of the closed forms."""
    sim = dataclasses.replace(
        m.sim, friction_coefficient=0.0, tendon_stiffness_scale=1e-6, fbg_noise_ue=0.0
    )
    return dataclasses.replace(m, sim=sim)


def _true_update(
    est: TipForceEstimator, sim: SimTestbed, sh: TrueShape, tare: np.ndarray | None = None
) -> ForceEstimate:
    """One estimate from the simulated shaft's noise-free station strains (minus ``tare``: as
    a tared interrogator reports them), its exact shape and its motor tensions."""
    axial = sh.station_axial_ue if tare is None else sh.station_axial_ue - tare
    nodes = sh.points_mm[:, 0] + 1j * sh.points_mm[:, 2]
    return est.update(
        sh.station_kappa[:, 1], axial, np.ones(4, bool), nodes, sh.s_mm, sh.tension_motor_N, sim.u
    )


def _tip_load(f_xz: tuple[float, float]) -> ExternalLoads:
    return ExternalLoads(tip_loads=TipLoads(((0.0, f_xz),)))


def test_small_lateral_tip_load_deflects_as_the_cantilever(manip: Manipulator) -> None:
    F, L, EI = 0.001, manip.length_mm, manip.backbone_bending_stiffness_Nmm2
    sim = SimTestbed(_free_shaft(manip), loads=_tip_load((F, 0.0)))
    tip = sim.apply(np.zeros(sim.p), 0.0, 0.0).p_tip_mm
    assert not sim.unconverged
    assert tip[0] == pytest.approx(F * L**3 / (3 * EI), rel=2e-3)  # 0.253 mm


@pytest.mark.parametrize("f_xz", [(0.2, 0.0), (0.1, -0.15)])
def test_large_tip_load_matches_the_cosserat_rod(
    manip: Manipulator, f_xz: tuple[float, float]
) -> None:
    """0.2 N: FL³/3EI would say 50.6 mm; the large-deflection rod deflects 46.2 mm."""
    sim = SimTestbed(_free_shaft(manip), loads=_tip_load(f_xz))
    tip = sim.apply(np.zeros(sim.p), 0.0, 0.0).p_tip_mm
    ref = CosseratRod(manip).solve(Loads.tip(manip.length_mm, tip_force_N=(f_xz[0], 0, f_xz[1])))
    assert np.linalg.norm(tip - ref.p_tip_mm) < 0.02  # mm, of tens of mm of deflection


def test_far_environment_leaves_the_free_statics_unchanged(manip: Manipulator) -> None:
    free = SimTestbed(manip)
    far = SimTestbed(manip, loads=ExternalLoads((Environment("plane", (0.0, 400.0), 0.1),)))
    u = np.array([3.0, -1.0, 2.0, -0.5])
    for k in range(5):
        a = free.apply(u * k / 4, 10.0, 0.01 * k)
        b = far.apply(u * k / 4, 10.0, 0.01 * k)
    assert np.abs(a.points_mm - b.points_mm).max() < 1e-6
    assert np.abs(a.station_axial_ue - b.station_axial_ue).max() < 1e-6
    assert not b.contacts


def test_axial_spring_load_is_k_delta_and_compresses_the_stations(manip: Manipulator) -> None:
    """The straight tip driven into a plane: f = k (q1 − gap), and every station's ε₀ is
    −(f + Σ tension)/E·A: the estimate, given the true strains, reads f back."""
    k, face = 0.1, 165.0
    r = 0.9  # the shaft's outer radius: contact starts that far from the face
    env = Environment("plane", (0.0, face), k, normal=(0.0, -1.0))
    sim = SimTestbed(manip, loads=ExternalLoads((env,)))
    est = TipForceEstimator(manip)
    EA = manip.backbone_axial_stiffness_N
    for q1 in np.arange(0.0, 9.01, 0.25):
        sh = sim.apply(np.zeros(sim.p), float(q1), float(q1))
        fe = _true_update(est, sim, sh)
    expected = k * (q1 - (face - manip.length_mm - r))
    assert -sh.contact_force_N[2] == pytest.approx(expected, rel=1e-6)
    # straight: no wrap at the guides, the distal pair's tension the same all along
    distal = [t for t, seg in enumerate(TendonModel(manip).seg_of_tendon) if seg == 1]
    compression = float(sum(sh.tension_tip_N[t] for t in distal))
    assert sh.station_axial_ue[-1] == pytest.approx(-(expected + compression) / EA * 1e6)
    # this sample's least squares at once; the filtered estimate once it has settled
    assert -fe.raw_force_N[2] == pytest.approx(expected, abs=1e-3)
    for _ in range(200):  # 2 s held
        fe = _true_update(est, sim, sh)
    assert fe.axial_N == pytest.approx(expected, abs=2e-3)
    assert abs(fe.lateral_N) < 1e-3


@pytest.mark.parametrize(
    ("bends", "f_xz"),
    [((0.0, 0.0), (0.2, 0.0)), ((0.3, 0.3), (0.0, -0.2)), ((0.2, -0.4), (0.1, -0.1))],
)
def test_estimate_recovers_a_tip_load_from_true_strains(
    manip: Manipulator, bends: tuple[float, float], f_xz: tuple[float, float]
) -> None:
    """Bent by the tendons (friction on), loaded at the tip: the estimate from noise-free
    strains, the exact shape and the motor tensions is the load to 2 mN."""
    sim = SimTestbed(manip, loads=_tip_load(f_xz))
    est = TipForceEstimator(manip)
    u = TendonModel(manip).for_bends(np.array(bends)).pull_in_mm
    for k in range(40):
        sh = sim.apply(u * min(1.0, k / 20), 0.0, 0.01 * k)
        fe = _true_update(est, sim, sh)
    assert np.abs(fe.force_N[[0, 2]] - np.array(f_xz)).max() < 2e-3
    assert fe.load_s_mm == manip.length_mm


def test_free_space_reads_zero_within_sigma_while_bending(manip: Manipulator) -> None:
    """Case I in closed loop (bending and inserting, tendon friction, FBG noise): the issue's
    free-space figures, mean |F| ≤ 0.02 N and ±2σ covering 90–99 % of the samples."""
    run = run_scenario(manip, load_scenario("case1", manip), "cl", seed=0)
    f = run.metrics()["force"]
    assert f["free_space_mean_abs_N"] <= 0.02
    assert 0.9 <= f["coverage_2sigma"] <= 0.99
    assert f["false_contact_ms"] == 0.0
    # the paper's uncorrected E·A·ε₀ would read the tendons' compression as force
    assert f["axial_uncompensated_rmse_N"] > 10 * f["axial_rmse_N"]


def test_a_stiff_obstacle_deflects_the_shaft_and_shows_as_contact(manip: Manipulator) -> None:
    """Case I without avoidance: geometry only, the shaft goes 2.7 mm into the obstacle; with a
    stiffness it is pushed aside (the centre line stays within the shaft's radius of the
    surface), and the estimate finds the contact on the shaft's side."""
    sc = load_scenario("case1-stiff", manip)  # case1's obstacle at 1 N/mm
    assert len(sc.loads.environments) == 1 and sc.loads.environments[0].obstacle is not None
    run = run_scenario(manip, sc, "cl-noa", seed=0)
    m = run.metrics()
    assert m["min_obstacle_distance_mm"] > -0.5
    f = m["force"]
    assert f["peak_true_force_N"] > 0.5
    assert f["contact_detect_delay_ms"] is not None and f["contact_detect_delay_ms"] <= 150
    assert f["lateral_rmse_N"] < 0.05 and f["axial_rmse_N"] < 0.05


BASE = {
    "name": "t",
    "trajectory": {"type": "polyline", "waypoints_mm": [[0, 160], [-5, 160]]},
}


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        ({"environment": [{"shape": "wall"}]}, "environment[0].shape"),
        (
            {"environment": [{"shape": "plane", "point_mm": [0, 170], "stiffness_N_per_mm": 1}]},
            "environment[0].normal",
        ),
        (
            {
                "environment": [
                    {
                        "shape": "plane",
                        "point_mm": [0, 170],
                        "normal": [0, 0],
                        "stiffness_N_per_mm": 1,
                    }
                ]
            },
            "environment[0].normal",
        ),
        (
            {
                "environment": [
                    {
                        "shape": "circle",
                        "center_mm": [0, 170],
                        "radius_mm": 5,
                        "stiffness_N_per_mm": -1,
                    }
                ]
            },
            "environment[0].stiffness_N_per_mm",
        ),
        (
            {
                "environment": [
                    {
                        "shape": "circle",
                        "center_mm": [0, 170],
                        "radius_mm": 5,
                        "stiffness_N_per_mm": 1,
                        "colour": "red",
                    }
                ]
            },
            "environment[0].colour",
        ),
        (
            {"tip_loads": [{"t_s": 2, "force_N": [0, 1]}, {"t_s": 1, "force_N": [0, 0]}]},
            "tip_loads[1].t_s",
        ),
        ({"tip_loads": [{"t_s": 1, "force_N": [0, "x"]}]}, "tip_loads[0].force_N[1]"),
        (
            {
                "obstacles": [
                    {
                        "shape": "circle",
                        "center_mm": [-40, 100],
                        "radius_mm": 5,
                        "damping_N_s_per_mm": 1,
                    }
                ]
            },
            "obstacles[0].damping_N_s_per_mm",
        ),
        (
            {
                "obstacles": [
                    {
                        "shape": "capsule",
                        "center_mm": [-40, 100],
                        "end_mm": [-40, 120],
                        "radius_mm": 5,
                        "stiffness_N_per_mm": 1,
                    }
                ]
            },
            "obstacles[0].shape",
        ),
    ],
)
def test_bad_environment_field_is_named(
    manip: Manipulator, extra: dict[str, object], field: str
) -> None:
    data = {**copy.deepcopy(BASE), **extra}
    with pytest.raises(ParameterError) as e:
        scenario_from_dict(data, manip)
    assert e.value.field == field


def test_stiff_obstacle_and_environment_become_loads(manip: Manipulator) -> None:
    data = {
        **copy.deepcopy(BASE),
        "obstacles": [
            {"shape": "circle", "center_mm": [-40, 100], "radius_mm": 5, "stiffness_N_per_mm": 2}
        ],
        "environment": [
            {"shape": "plane", "point_mm": [0, 170], "normal": [0, -2], "stiffness_N_per_mm": 0.5}
        ],
        "tip_loads": [{"t_s": 1, "force_N": [0.1, 0]}, {"t_s": 3, "force_N": [0.3, 0]}],
    }
    sc = scenario_from_dict(data, manip)
    envs = sc.loads.environments
    assert [e.shape for e in envs] == ["plane", "circle"]
    assert envs[0].normal == (0.0, -1.0)  # normalised
    assert isinstance(envs[1].obstacle, Obstacle)
    assert sc.loads.tip_loads.at(0.5) == (0.0, 0.0)
    assert sc.loads.tip_loads.at(2.0) == pytest.approx((0.2, 0.0))
    assert sc.loads.tip_loads.at(9.0) == (0.3, 0.0)


def test_a_tare_makes_the_tendons_compression_the_axial_zero(manip: Manipulator) -> None:
    """A tare sets λ₀ at rest, where the pretension already compresses the shaft (ε₀ ≈ −77 µε
    at the proximal stations): the tared strains read ε₀ = 0 there. Without being told, the
    estimate would take the compression it adds back for a pull on the tip; told, it reads
    zero, and then a push as a push."""
    k, face = 0.1, 165.0
    env = Environment("plane", (0.0, face), k, normal=(0.0, -1.0))
    sim = SimTestbed(manip, loads=ExternalLoads((env,)))
    rest = sim.apply(np.zeros(sim.p), 0.0, 0.0)
    assert rest.station_axial_ue[0] < -50.0  # the pretension's compression
    tare = rest.station_axial_ue.copy()

    def read(est: TipForceEstimator, q1: float, n: int = 300) -> float:
        sh = sim.apply(np.zeros(sim.p), q1, q1)
        for _ in range(n):
            fe = _true_update(est, sim, sh, tare)
        return fe.axial_N

    untold = TipForceEstimator(manip)
    assert read(untold, 0.0) < -3.0  # the compression read as a pull on the tip
    told = TipForceEstimator(manip)
    read(told, 0.0, n=1)
    told.tare()
    assert abs(read(told, 0.0)) < 2e-3
    q1 = 7.0  # 2.9 mm into the spring
    assert read(told, q1) == pytest.approx(k * (q1 - (face - manip.length_mm - 0.9)), abs=3e-3)
