"""Scenario files (schema, feasibility) and the simulated testbed's physics."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from core.errors import ParameterError, PlanFailure
from core.params import Manipulator, manipulator_from_config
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
    assert e.value.code == PlanFailure.UNREACHABLE
    assert "not reachable" in e.value.message  # and says so to people


def test_obstacle_over_the_base_is_rejected(manip: Manipulator) -> None:
    sc = scenario_from_dict(edit(obstacles__0__center_mm=[5, 30]), manip)
    with pytest.raises(ParameterError) as e:
        check_feasible(sc, manip)
    assert e.value.field == "obstacles[0]" and e.value.code == PlanFailure.COLLISION


def test_a_path_too_fast_is_refused_as_speed(manip: Manipulator) -> None:
    fast = {"waypoints_mm": [[0, 160], [-10, 170]], "speed_mm_per_s": 90}
    with pytest.raises(ParameterError) as e:
        scenario_from_dict({"name": "x", "trajectory": fast}, manip)
    assert e.value.field == "trajectory.speed_mm_per_s" and e.value.code == PlanFailure.SPEED


def test_a_nested_field_error_keeps_its_message_and_code(manip: Manipulator) -> None:
    """Prefixing a field (``controller.`` + ``gain_per_s``) keeps the message whole: it was
    cut at the first ': ' of the text."""
    with pytest.raises(ParameterError) as e:
        scenario_from_dict({"name": "x", "controller": {"gain_per_s": -1}}, manip)
    assert e.value.field == "controller.gain_per_s"
    assert str(e.value) == f"controller.gain_per_s: {e.value.message}"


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


def _tip_bend_deg(shape: Any) -> float:
    d = shape.points_mm[-1] - shape.points_mm[-3]
    return float(np.degrees(np.arctan2(d[0], d[2])))


def friction(manip: Manipulator, model: str) -> Any:
    return dataclasses.replace(manip, sim=dataclasses.replace(manip.sim, friction_model=model))


def test_a_reversal_holds_the_tip_then_turns_it_never_the_old_way(manip: Manipulator) -> None:
    """Coulomb friction at each guide (Kaneko's tendon-sheath model): reversing a strongly bent
    distal segment, the tip holds while the slip front runs toward it (the dead band), then
    moves the new way. It never moves the old way: no guide's tension can rise on a release.
    The lumped Dahl model (one slip state for the whole tendon) does move it the old way."""
    tm = TendonModel(manip)
    out_deg = list(np.linspace(0.0, 80.0, 81))
    back_deg = list(np.linspace(80.0, 40.0, 81))

    def run(model: str) -> tuple[float, list[float]]:
        sim = SimTestbed(friction(manip, model))
        for b in out_deg:
            sim.apply(tm.for_planar_bends([0.0, float(np.radians(b))]).pull_in_mm, 0.0)
        at_turn = _tip_bend_deg(sim.shape)
        back = []
        for b in back_deg:
            sim.apply(tm.for_planar_bends([0.0, float(np.radians(b))]).pull_in_mm, 0.0)
            back.append(_tip_bend_deg(sim.shape))
        assert not sim.unconverged
        return at_turn, back

    at_turn, back = run("distributed")
    assert max(back) <= at_turn + 1e-6  # never the old way
    assert abs(back[4] - at_turn) < 1e-6  # 2° of command back: still stuck
    assert back[-1] < at_turn - 5.0  # and then it turns
    assert np.all(np.diff(back) <= 1e-6)  # monotone: the way it is commanded, or held
    lumped_turn, lumped_back = run("lumped")
    assert max(lumped_back) > lumped_turn + 1.0  # the lumped model's jolt the old way


def test_a_release_leaves_kanekos_tension_profile(manip: Manipulator) -> None:
    """Closed form of a release (Kaneko et al. 1991): paying a pulled tendon out, its tension
    is T(s) = min(T_old(s), T_m e^(µΘ(s))), Θ the wrap from the motor to s: the motor end slips
    back, the rest of the tendon keeps the profile it had."""
    m = friction(manip, "distributed")
    sim = SimTestbed(m)
    tm = TendonModel(m)
    sim.apply(tm.for_planar_bends([0.5, 0.8]).pull_in_mm, 0.0)
    old = np.array(sim._profile)  # (intervals, tendons)
    u = sim.u.copy()
    t = int(np.argmax(u))  # the most pulled tendon
    # pay it out until its motor end slips back past the routing's stick zone (the entry wrap)
    for _ in range(200):
        u[t] -= 0.02  # mm
        shape = sim.apply(u, 0.0)
        new = np.array(sim._profile)
        if new[0, t] < old[0, t] - 1e-9:
            break
    assert new[0, t] < old[0, t]  # the motor end slipped back
    wrap = np.radians(m.sim.entry_wrap_deg) + np.concatenate(
        [[0.0], np.cumsum(np.hypot(*shape.kappa_intervals.T) * sim.h)[:-1]]
    )
    end = int(np.sum(sim.active[:, t]))  # the intervals the tendon runs through
    slip = shape.tension_motor_N[t] * np.exp(m.sim.friction_coefficient * wrap[:end])
    expect = np.minimum(old[:end, t], slip)
    # the stuck part's wrap changes a little as the shape relaxes (its capstan bound with it)
    assert new[:end, t] == pytest.approx(expect, rel=2e-3)
    assert new[end - 1, t] == pytest.approx(old[end - 1, t], rel=2e-3)  # the tip end held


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


def test_an_unknown_friction_model_is_named() -> None:
    with pytest.raises(ParameterError) as e:
        manipulator_from_config({"sim": {"friction_model": "wet"}})
    assert e.value.field == "sim.friction_model"
    assert "distributed" in str(e.value) and "lumped" in str(e.value)


def test_the_testbed_preview_is_a_setting_true_or_false() -> None:
    off = manipulator_from_config({"control": {"preview_on_testbed": False}})
    assert off.control.preview_on_testbed is False
    with pytest.raises(ParameterError, match="must be true or false") as e:
        manipulator_from_config({"control": {"preview_on_testbed": "no"}})
    assert e.value.field == "control.preview_on_testbed"


def test_the_compiled_tension_solve_is_the_python_one(manip: Manipulator) -> None:
    """The testbed preview's compiled solve (drivers/sim/tension_kernel.py) against this
    module's Python solve, tick by tick on the same commands, at the preview's tolerance: out
    to 40° and back (friction reversing), then a tendon paid out until it goes slack (the
    complementarity's rows). The same shape, to rounding."""
    from drivers.sim.tension_kernel import lumped_solve

    tm = TendonModel(manip)
    fast, ref = SimTestbed(manip), SimTestbed(manip)
    for s in (fast, ref):
        s.tol_mm, s.extrapolate = 1e-5, True
    fast.kernel = lumped_solve(fast)
    bends = list(np.linspace(0, 40, 41)) + list(np.linspace(40, -10, 51))
    commands = [tm.for_bends(np.radians([b, 0.7 * b])).pull_in_mm for b in bends]
    slack = commands[-1].copy()
    for _ in range(30):
        slack[1] -= 0.2  # paid out: tendon 2 runs slack on the way
        commands.append(slack.copy())
    saw_slack = False
    for k, u in enumerate(commands):
        a, b = fast.apply(u, 5.0, 0.01 * k), ref.apply(u, 5.0, 0.01 * k)
        # the same arithmetic but the 4 × 4 linear solve's (measured: 1e-11 mm, 2e-12 N)
        assert np.max(np.abs(a.points_mm - b.points_mm)) < 1e-8, k  # mm
        assert np.max(np.abs(a.tension_motor_N - b.tension_motor_N)) < 1e-8, k  # N
        assert np.allclose(a.station_axial_ue, b.station_axial_ue, atol=1e-6), k  # µε
        saw_slack |= bool(b.tension_motor_N[1] == 0.0)
        assert (a.tension_motor_N == 0.0).tolist() == (b.tension_motor_N == 0.0).tolist()
    assert saw_slack and not fast.unconverged and fast.worst_misfit_mm < 1e-4


def test_set_up_compiles_the_kernels_the_preview_calls() -> None:
    """``compile_now`` (``./dev``'s set-up) calls the compiled solve with the types the preview
    calls it with: a fresh process then loads machine code from the cache, and no console's
    first Apply waits for the compiler. In a process of its own (this one may have compiled it
    already): before, nothing is compiled; after, the entry the preview calls is (numba lists
    the signatures it compiled; the functions it calls are compiled into it)."""
    import subprocess
    import sys

    code = (
        "from drivers.sim import tension_kernel as k\n"
        "assert not k._solve.signatures\n"
        "assert k.compile_now() > 0.0\n"
        "print(len(k._solve.signatures))\n"
    )
    root = Path(__file__).resolve().parent.parent
    p = subprocess.run(
        [sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 0, p.stderr
    assert int(p.stdout.strip()) >= 1, p.stdout
