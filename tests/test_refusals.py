"""Refusals that teach (issue 29's item 1): a path refused names what the operator can change:
the speed that passes when the joints' rates are the cause (and that speed does pass), the
nearest point the tip reaches for an unreachable waypoint (numbered as the canvas numbers, from
1; and reachable), the obstacle a collision names, and the segment whose bend reverses where
the friction model's error peaks."""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
import pytest

from core.errors import PlanFailure
from core.params import Manipulator
from core.planner import JointPlan, bend_reversal, planner_for
from core.trajectory import timed_path
from server.errors import Refused
from server.plan import checked_scenario


def _traj(wp: list[list[float]], v: float = 5.0, kind: str = "spline") -> Any:
    return {"type": kind, "waypoints_mm": wp, "speed_mm_per_s": v, "dwell_s": [0.5, 0.5]}


def _refusal(manip: Manipulator, traj: Any, obstacles: Any = None) -> Refused:
    with pytest.raises(Refused) as e:
        checked_scenario(manip, traj, obstacles or {}, 0.0)
    return e.value


def test_too_fast_for_the_joints_names_the_speed_that_passes(manip: Manipulator) -> None:
    """Straight down from the straight start: the bends cannot leave the straight pose fast
    enough at 5 mm/s. The refusal says which speed passes, and the same path at that speed is
    accepted (at twice it, refused)."""
    wp = [[0.0, 160.0], [0.0, 156.0], [0.0, 152.0]]
    e = _refusal(manip, _traj(wp, 5.0, "polyline"))
    assert e.kind == PlanFailure.JOINT_LIMIT
    m = re.search(r"too fast for the joints' rates .* At ([0-9.]+) mm/s it passes", str(e))
    assert m, str(e)
    v_ok = float(m.group(1))
    assert 0.5 <= v_ok < 5.0
    checked_scenario(manip, _traj(wp, v_ok, "polyline"), {}, 0.0)  # accepted: it teaches true
    assert (
        _refusal(manip, _traj(wp, min(2 * v_ok, 5.0), "polyline")).kind == PlanFailure.JOINT_LIMIT
    )


def test_an_unreachable_waypoint_is_numbered_from_one_and_the_nearest_reachable_point_given(
    manip: Manipulator,
) -> None:
    e = _refusal(manip, _traj([[0.0, 160.0], [-12.0, 168.0], [-40.0, 20.0]]))
    assert e.kind == PlanFailure.UNREACHABLE
    text = str(e)
    assert "waypoint 3 at (-40, 20) mm is not reachable" in text, text  # the canvas's "3"
    m = re.search(
        r"nearest point the tip reaches is \((-?[0-9.]+), (-?[0-9.]+)\) mm, ([0-9.]+) mm", text
    )
    assert m, text
    x, z, away = (float(v) for v in m.groups())
    assert math.hypot(x + 40.0, z - 20.0) == pytest.approx(away, abs=0.06)
    # that point is reachable (an IK solution within the limits), and no grid tip is nearer
    planner = planner_for(manip)
    assert planner.solutions(x, z)[0].size > 0
    assert planner.miss_mm(-40.0, 20.0) == pytest.approx(away, abs=0.06)


def test_a_collision_names_the_obstacle(manip: Manipulator) -> None:
    obstacles = {
        "ob1": {"center_mm": [-15.0, 164.0], "radius_mm": 4.0, "velocity_mm_per_s": [0.0, 0.0]},
        "ob2": {"center_mm": [60.0, 100.0], "radius_mm": 4.0, "velocity_mm_per_s": [0.0, 0.0]},
    }
    e = _refusal(manip, _traj([[0.0, 160.0], [-15.0, 165.0], [-30.0, 160.0]]), obstacles)
    assert e.kind == PlanFailure.COLLISION
    assert "obstacle 'ob1'" in str(e) and "ob2" not in str(e), str(e)


def test_the_segment_whose_bend_reverses_is_named(manip: Manipulator) -> None:
    """A planned motion whose distal bend goes out and back before s = 60 mm while the proximal
    one only rises: segment 2, by the way back (10°); elsewhere nothing reverses."""
    path = timed_path("polyline", np.array([[0.0, 0.0, 100.0], [0.0, 0.0, 200.0]]), 5.0, (0.0, 0.0))
    s = np.linspace(0.0, 100.0, 101)
    th1 = np.radians(0.2 * s)  # only rises
    th2 = np.radians(np.interp(s, [0.0, 40.0, 55.0, 100.0], [0.0, 10.0, 0.0, 0.0]))
    plan = JointPlan(s, np.stack([np.zeros_like(s), th1, th2], axis=1), path)
    seg, back = bend_reversal(plan, 60.0)
    assert seg == 2 and back == pytest.approx(10.0, abs=0.5)
    seg, back = bend_reversal(plan, 95.0, before_mm=20.0)
    assert back < 0.5
