"""Scenario files (schema, feasibility) and the simulated testbed's physics."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from core.errors import ParameterError
from core.params import Manipulator
from core.scenario import check_feasible, list_scenarios, load_scenario, scenario_from_dict
from core.tendons import TendonModel
from drivers.sim import SimTestbed
from lab.experiment import rest_jitter_mm

CASE = {
    "name": "mine",
    "kind": "tracking",
    "trajectory": {"type": "polyline", "waypoints_mm": [[0, 160], [-20, 170]]},
    "obstacles": [{"shape": "circle", "center_mm": [-40, 100], "radius_mm": 20}],
}


def edit(**changes: Any) -> Any:
    d = json.loads(json.dumps(CASE))
    for path, value in changes.items():
        node = d
        keys = path.split("__")
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        last = keys[-1]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return d


def test_shipped_scenarios_load_and_are_feasible(manip: Manipulator) -> None:
    names = list_scenarios()
    assert {"case1", "case2", "validation-single", "validation-double"} <= set(names)
    for name in names:
        sc = load_scenario(name, manip)
        check_feasible(sc, sc.manipulator(manip))
        assert sc.duration_s > 5.0


def test_shipped_cases_use_the_papers_parameters(manip: Manipulator) -> None:
    for name in ("case1", "case2"):
        sc = load_scenario(name, manip)
        assert sc.control.avoidance_speed_mm_per_s == 500.0
        assert sc.control.avoidance_distance_mm == 5.0
        assert sc.path is not None
        assert sc.path.speed_mm_per_s == 5.0
        assert sc.path is not None
        assert np.allclose(sc.path.points_mm[0], [0, 0, 160])
    r = {n: load_scenario(n, manip).obstacles[0].radius_mm for n in ("case1", "case2")}
    assert r == {"case1": 35.0, "case2": 20.0}


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (edit(kind="dance"), "kind"),
        (edit(colour="red"), "colour"),
        (edit(trajectory__type="zigzag"), "trajectory.type"),
        (edit(trajectory__waypoints_mm=[[0, 160]]), "trajectory.waypoints_mm"),
        (edit(trajectory__waypoints_mm=[[0, 160], [1, "x"]]), "trajectory.waypoints_mm[1][1]"),
        (edit(trajectory__speed_mm_per_s=50), "trajectory.speed_mm_per_s"),
        (edit(trajectory__speed_mm_per_s=-1), "trajectory.speed_mm_per_s"),
        (edit(obstacles__0__radius_mm=0), "obstacles[0].radius_mm"),
        (edit(obstacles__0__shape="cube"), "obstacles[0].shape"),
        (edit(controller={"gain_per_s": 500}), "controller.gain_per_s"),
        (edit(controller={"gains": 1}), "controller.gains"),
    ],
)
def test_bad_scenarios_name_the_field(manip: Manipulator, data: Any, field: Any) -> None:
    with pytest.raises(ParameterError) as e:
        scenario_from_dict(data, manip)
    assert e.value.field == field, str(e.value)


def test_unreachable_waypoint_is_named_before_any_motion(manip: Manipulator) -> None:
    sc = scenario_from_dict(edit(trajectory__waypoints_mm=[[0, 160], [-20, 170], [0, 300]]), manip)
    with pytest.raises(ParameterError) as e:
        check_feasible(sc, manip)
    assert e.value.field == "trajectory.waypoints_mm[2]"
    assert "not reachable" in str(e.value)


def test_obstacle_over_the_base_is_rejected(manip: Manipulator) -> None:
    sc = scenario_from_dict(edit(obstacles__0__center_mm=[5, 30]), manip)
    with pytest.raises(ParameterError, match="overlaps the manipulator") as e:
        check_feasible(sc, manip)
    assert e.value.field == "obstacles[0]"


def test_malformed_json_names_line_and_column(tmp_path: Path, manip: Manipulator) -> None:
    f = tmp_path / "bad.json"
    f.write_text('{"name": "x",\n "kind": }')
    with pytest.raises(ParameterError, match="line 2, column 10"):
        load_scenario(str(f), manip)
    with pytest.raises(ParameterError, match="neither a shipped scenario"):
        load_scenario("no-such-case", manip)


# -- simulated testbed -------------------------------------------------------------------------


def no_friction(manip: Manipulator) -> Any:
    return dataclasses.replace(manip, sim=dataclasses.replace(manip.sim, friction_coefficient=0.0))


def test_without_friction_the_testbed_does_what_the_tendon_model_says(manip: Manipulator) -> None:
    m = no_friction(manip)
    sim = SimTestbed(m)
    tm = TendonModel(m)
    bends = np.radians([20.0, -30.0])
    shape = sim.apply(tm.for_bends(bends).pull_in_mm, 0.0)
    assert np.allclose(shape.tension_motor_N, tm.for_bends(bends).tension_N, atol=1e-6)
    assert np.allclose(shape.kappa_intervals[:5, 1], bends[0] / 80.0, rtol=1e-6)
    assert np.allclose(shape.kappa_intervals[5:, 1], bends[1] / 80.0, rtol=1e-6)
    # exact arcs: the tip of two constant-curvature segments
    r1, r2 = 80.0 / bends[0], 80.0 / bends[1]
    p1 = np.array([r1 * (1 - np.cos(bends[0])), r1 * np.sin(bends[0])])
    d = np.array([r2 * (1 - np.cos(bends[1])), r2 * np.sin(bends[1])])
    c, s = np.cos(bends[0]), np.sin(bends[0])
    tip = p1 + np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    assert shape.p_tip_mm[[0, 2]] == pytest.approx(tip, abs=1e-7)  # solver: 10 nm of pull-in


def test_friction_makes_hysteresis(manip: Manipulator) -> None:
    """Going out and coming back through the same set-point, the tip is not where it was."""
    sim = SimTestbed(manip)
    tm = TendonModel(manip)
    out = []
    for th in list(np.linspace(0, 25, 26)) + list(np.linspace(25, 0, 26)):
        out.append(sim.apply(tm.for_bends(np.radians([th, th])).pull_in_mm, 0.0).p_tip_mm[0])
    going, coming = np.array(out[:26]), np.array(out[26:][::-1])
    assert np.max(np.abs(going - coming)) > 1.0  # mm, at the same command
    assert not sim.unconverged and sim.worst_misfit_mm < 1e-6


def test_a_paid_out_tendon_goes_slack_not_negative(manip: Manipulator) -> None:
    sim = SimTestbed(no_friction(manip))
    u = np.array([0.0, -5.0, 0.0, 0.0])  # pay tendon 2 out by 5 mm, nothing else
    shape = sim.apply(u, 0.0)
    assert (shape.tension_motor_N >= 0).all()
    assert shape.tension_motor_N[1] == 0.0


def test_fbg_noise_calibration_gives_the_papers_rest_jitter(manip: Manipulator) -> None:
    """§VI-C: the closed-loop error floor is FBG noise; calibrated to ≈ 0.05 mm rms at rest."""
    jitter = rest_jitter_mm(manip, samples=3000)
    assert 0.04 < jitter < 0.06
