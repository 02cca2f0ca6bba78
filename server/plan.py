"""The console's plan (trajectory, obstacles, start insertion) and its scenarios: the plan
to and from the scenario-file format (``core/scenarios``), checked against the manipulator,
and the preview of a drawn path. Pure functions over plain data (the console holds the plan)."""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from core.errors import ParameterError, PlanFailure
from core.obstacles import Obstacle
from core.params import ControlSettings, Manipulator
from core.planar import xz, xz_points
from core.planner import JointPlan, PlanError, planner_for
from core.preview import (
    ApplyPreviews,
    Preview,
    PreviewCancelled,
    TestbedOracle,
    apply_previews,
    preview_run,
)
from core.scenario import (
    Scenario,
    check_feasible,
    list_scenarios,
    load_scenario,
    scenario_from_dict,
)
from core.trajectory import TimedPath
from core.workspace import workspace_xz
from server.errors import Refused
from server.plan_tables import ObstacleTable, Plan, TrajectoryTable
from server.rt.protocol import JsonObject
from server.sessions import ID_PATTERN

T = TypeVar("T")

__all__ = [
    "MAX_WAYPOINTS",
    "apply_answer",
    "check_key",
    "checked_scenario",
    "controller_table",
    "empty_plan",
    "joint_plan",
    "named_scenario",
    "obstacle_tables",
    "preview_answer",
    "preview_of",
    "previews_to_apply",
    "scenario_file",
    "scenario_of",
    "testbed_check",
    "trajectory_of",
    "trajectory_table",
    "uploaded_scenario",
    "workspace_answer",
]

#: waypoints of one trajectory (as the API's TrajectoryBody)
MAX_WAYPOINTS = 200


def empty_plan(manip: Manipulator) -> Plan:
    """No trajectory, no obstacles, the stage at its start (a new console, a new loop)."""
    return {"trajectory": None, "obstacles": {}, "insertion_mm": manip.insertion.min_mm}


def trajectory_table(body: Mapping[str, Any]) -> TrajectoryTable:
    """A trajectory body (the API's ``TrajectoryBody``) as a scenario file's table."""
    return TrajectoryTable(
        type=str(body["kind"]),
        waypoints_mm=[[float(v) for v in p] for p in body["waypoints_mm"]],
        speed_mm_per_s=float(body["speed_mm_per_s"]),
        dwell_s=[float(v) for v in body["dwell_s"]],
    )


def scenario_obstacle(oid: str, o: ObstacleTable) -> JsonObject:
    """A plan's obstacle (x–z, by id) as a scenario file's obstacle entry."""
    return {
        "shape": "circle",
        "center_mm": o["center_mm"],
        "radius_mm": o["radius_mm"],
        "velocity_mm_per_s": o.get("velocity_mm_per_s", [0.0, 0.0]),
        "name": o.get("name") or oid,
    }


def scenario_of(
    manip: Manipulator,
    trajectory: TrajectoryTable | None,
    obstacles: Mapping[str, ObstacleTable],
    insertion_mm: float,
) -> Scenario:
    """The plan's parts as a checked scenario (a continuous joint motion within the limits,
    clear of the obstacles); no trajectory: the obstacles alone."""
    return checked_scenario(manip, trajectory, obstacles, insertion_mm)[0]


def checked_scenario(
    manip: Manipulator,
    trajectory: TrajectoryTable | None,
    obstacles: Mapping[str, ObstacleTable],
    insertion_mm: float,
) -> tuple[Scenario, JointPlan | None]:
    """:func:`scenario_of`, with the joint plan its check made (clear of the obstacles)."""
    data: JsonObject = {
        "name": "console",
        "kind": "tracking",
        "start": {"insertion_mm": insertion_mm},
        "obstacles": [scenario_obstacle(oid, o) for oid, o in obstacles.items()],
        "trajectory": trajectory or {"type": "polyline", "waypoints_mm": [[0, 1], [0, 2]]},
    }
    try:
        return _checked(data, manip, trajectory is None)
    except PlanError as e:
        text = str(e)
        if e.code == PlanFailure.JOINT_LIMIT and trajectory is not None:
            text += _slower(data, manip, float(trajectory["speed_mm_per_s"]), e)
        raise Refused(text, 422, fail_s_mm=e.s_mm, kind=e.code) from e
    except ParameterError as e:
        # a waypoint's message names it as the canvas does ("waypoint 4"): the 0-based field
        # would only confuse people (software reads the code)
        text = e.message if e.field.startswith("trajectory.waypoints_mm[") else str(e)
        raise Refused(text, 422, kind=e.code) from e


def _checked(
    data: JsonObject, manip: Manipulator, no_path: bool
) -> tuple[Scenario, JointPlan | None]:
    sc = scenario_from_dict(data, manip)
    if no_path:
        sc = replace(sc, path=None, waypoints_mm=None)
    return sc, check_feasible(sc, manip)


def _slower(data: JsonObject, manip: Manipulator, speed: float, why: PlanError) -> str:
    """What a path refused for the joints' limits at ``speed`` (mm/s) does slower: the fastest
    speed that passes (a ladder of halvings, then two bisections: at most five plans), or what
    refuses it there, or that no slower speed helps (the joints' ranges, not their rates)."""

    def at(v: float) -> PlanError | ParameterError | None:
        traj = dict(data["trajectory"])  # type: ignore[call-overload]
        try:
            _checked({**data, "trajectory": {**traj, "speed_mm_per_s": v}}, manip, False)
        except (PlanError, ParameterError) as e:
            return e
        return None

    fail, v = speed, speed
    for _ in range(3):
        v /= 2.0
        e = at(v)
        if e is None:
            break
        if not (isinstance(e, PlanError) and e.code == PlanFailure.JOINT_LIMIT):
            return f". Slower, at {v:g} mm/s, the joints keep up, and then: {e.message}"
        fail = v
    else:
        return (
            f". No slower speed helps (at {v:g} mm/s it fails there too): the joints' ranges end "
            "there, not their rates; move the path there inward"
        )
    ok = v
    for _ in range(2):
        mid = 0.5 * (ok + fail)
        e = at(mid)
        if e is None:
            ok = mid
        elif isinstance(e, PlanError) and e.code == PlanFailure.JOINT_LIMIT:
            fail = mid
        else:
            break
    return (
        f": too fast for the joints' rates (control.max_bend_rate_deg_per_s, the stage's "
        f"speed). At {ok:g} mm/s it passes: set the speed to that or slower"
    )


def preview_of(
    manip: Manipulator,
    sc: Scenario,
    mode: str,
    plan: JointPlan | None = None,
    key: str | None = None,
) -> Preview:
    """The run of ``sc``'s path previewed on the model (plan + controller); ``plan``: the
    check's, clear of the obstacles. ``key`` (:func:`model_key`): the preview is kept (the
    last 16) and given again for the same key: the page previews a path as it is drawn, and
    Apply then needs that very preview (it cost Apply 0.3–0.5 s again)."""
    assert sc.path is not None
    if key is not None:
        with _MODEL_LOCK:
            got = _MODEL_PREVIEWS.get((manip, key))
            if got is not None:
                _MODEL_PREVIEWS.move_to_end((manip, key))
                return got
    pv = preview_run(manip, sc.path, sc.insertion_mm, sc.obstacles, mode, plan=plan)
    if key is not None:
        with _MODEL_LOCK:
            _MODEL_PREVIEWS[(manip, key)] = pv
            while len(_MODEL_PREVIEWS) > 16:
                _MODEL_PREVIEWS.popitem(last=False)
    return pv


def model_key(
    trajectory: TrajectoryTable,
    obstacles: Mapping[str, ObstacleTable],
    insertion_mm: float,
    mode: str,
) -> str:
    """What a model preview is made of, besides the manipulator: the trajectory table (as
    :func:`trajectory_table` normalises it), the obstacles, the start insertion, the mode."""
    return json.dumps([trajectory, obstacles, insertion_mm, mode], sort_keys=True, default=str)


_MODEL_PREVIEWS: OrderedDict[tuple[Manipulator, str], Preview] = OrderedDict()
_MODEL_LOCK = threading.Lock()


def _cancellable(what: str, run: Callable[[], T]) -> T:
    """``run()``; a :class:`PreviewCancelled` becomes a refusal (409, ``cancelled``)."""
    try:
        return run()
    except PreviewCancelled as e:
        raise Refused(f"{what}: cancelled ({e})", refusal="cancelled") from e


def previews_to_apply(
    manip: Manipulator,
    sc: Scenario,
    mode: str,
    plan: JointPlan | None = None,
    cancelled: Callable[[], bool] | None = None,
    testbed: TestbedOracle | None = None,
    progress: Callable[[float, float], None] | None = None,
    key: str | None = None,
) -> ApplyPreviews:
    """Apply's two previews of ``sc``'s path (the model's, then ``testbed``'s: the oracle the
    console was given); ``Refused`` (422) with the first one's reason that fails, (409,
    ``cancelled``) when ``cancelled()`` turned true meanwhile."""
    path = sc.path
    assert path is not None
    model = preview_of(manip, sc, mode, plan, key) if key is not None else None
    pvs = _cancellable(
        "trajectory",
        lambda: apply_previews(
            manip,
            path,
            sc.insertion_mm,
            sc.obstacles,
            mode,
            plan,
            cancelled,
            testbed,
            progress,
            model=model,
        ),
    )
    if (failed := pvs.failed) is not None:
        raise Refused(
            failed.error or "trajectory: the preview failed",
            422,
            failed.fail_s_mm,
            kind=None if failed.code is None else str(failed.code),
        )
    return pvs


def apply_answer(path: TimedPath, pvs: ApplyPreviews) -> JsonObject:
    """Apply's answer: the path's length and duration, the predictions it was accepted on."""
    out: JsonObject = {
        "duration_s": path.duration_s,
        "length_mm": path.length_mm,
        "predicted_max_error_mm": pvs.predicted_max_error_mm,
        "model_predicted_max_error_mm": pvs.model.max_error_mm,
    }
    if pvs.testbed is not None:
        out["testbed_preview"] = pvs.testbed.to_dict()
    return out


def check_key(plan: Plan, mode: str) -> str:
    """What a testbed preview was made for: the path, the obstacles, the start insertion, the
    mode (a change of any makes the last one stale)."""
    parts = (plan["trajectory"], plan["obstacles"], plan["insertion_mm"], mode)
    return json.dumps(parts, sort_keys=True, default=str)


def testbed_check(
    manip: Manipulator,
    path: TimedPath,
    plan: Plan,
    mode: str,
    cancelled: Callable[[], bool] | None = None,
    testbed: TestbedOracle | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> Refused | None:
    """The applied ``path`` previewed again on ``testbed`` (the console's oracle; None: no
    check) for the plan as it stands (the obstacles and start insertion now): why it would
    fail (a 409 with the failure's ``kind``), or None; ``Refused`` (409, ``cancelled``)
    raised when ``cancelled()`` turned true meanwhile."""
    sc = scenario_of(manip, None, plan["obstacles"], plan["insertion_mm"])
    keep_clear = () if mode == "cl-noa" else sc.obstacles
    jp, error = joint_plan(manip, path, sc.insertion_mm, tuple(keep_clear))
    if error is not None or testbed is None:
        return error
    tp = _cancellable(
        "arm",
        lambda: testbed(
            manip,
            path,
            sc.insertion_mm,
            sc.obstacles,
            mode,
            jp,
            cancelled=cancelled,
            progress=progress,
        ),
    )
    if tp.error is None:
        return None
    return Refused(tp.error, kind=None if tp.code is None else str(tp.code))


def preview_answer(
    manip: Manipulator, plan: Plan, body: Mapping[str, Any], mode: str
) -> JsonObject:
    """What applying a trajectory body would give, applying nothing (any client may ask):
    the sampled path (≤ 400 points), whether a continuous joint motion follows it within
    the limits and clear of the present obstacles (and where it breaks), and the run
    simulated on the model (core/preview.py): the predicted tip path, each joint's margin,
    where avoidance acts and the predicted max tracking error."""
    traj = trajectory_table(body)
    error: str | None = None
    fail_s: float | None = None
    kind: str | None = None
    made: JointPlan | None = None
    try:
        sc, made = checked_scenario(manip, traj, plan["obstacles"], plan["insertion_mm"])
    except Refused as e:
        sc, error, fail_s, kind = None, str(e), e.fail_s_mm, e.kind
    if sc is None:
        try:  # draw the path even when it is not feasible
            sc = scenario_from_dict({"name": "preview", "trajectory": traj, "start": {}}, manip)
        except ParameterError as e:
            return {"ok": False, "error": str(e), "code": e.code, "points_mm": []}
    path = sc.path
    assert path is not None  # a trajectory was given
    P, S = path.points_mm, path.s_mm
    idx = np.unique(np.linspace(0, len(P) - 1, min(len(P), 400)).astype(int))
    out: JsonObject = {
        "ok": error is None,
        "error": error,
        "points_mm": xz_points(P[i] for i in idx),
        "s_mm": [round(float(S[i]), 2) for i in idx],
        "length_mm": path.length_mm,
        "duration_s": path.duration_s,
    }
    if error is None:
        key = model_key(traj, plan["obstacles"], plan["insertion_mm"], mode)
        pv = preview_of(manip, sc, mode, made, key)
        out.update(pv.to_dict())
    else:
        out["fail_s_mm"] = fail_s
        out["code"] = kind
    return out


def controller_table(ctl: ControlSettings) -> JsonObject:
    """K, v_m and ε as a scenario file's ``controller`` table (``GET /api/controller``)."""
    return {
        "gain_per_s": ctl.gain_per_s,
        "avoidance_speed_mm_per_s": ctl.avoidance_speed_mm_per_s,
        "avoidance_distance_mm": ctl.avoidance_distance_mm,
    }


def scenario_file(plan: Plan, ctl: ControlSettings) -> JsonObject:
    """The plan as a scenario file (the format an upload reads)."""
    traj = plan["trajectory"]
    return {
        "name": "console-plan",
        "description": f"saved from the console on {datetime.now(UTC).isoformat()[:19]}",
        "kind": "tracking",
        "controller": controller_table(ctl),
        "start": {"insertion_mm": plan["insertion_mm"]},
        **({"trajectory": traj} if traj is not None else {}),
        "obstacles": [scenario_obstacle(oid, o) for oid, o in plan["obstacles"].items()],
        **{
            k: v
            for k, v in (plan.get("environment") or {}).items()
            if k in ("environment", "tip_loads") and v
        },
    }


def named_scenario(name: str, data_dir: Path, manip: Manipulator) -> Scenario:
    """A shipped scenario by name (``case1``, ``case2``, …), or one of the data dir's
    ``scenarios/<name>.json`` (by name only, never a path)."""
    if not ID_PATTERN.fullmatch(name):
        raise Refused(f"no scenario {name[:64]!r}", 404)
    own = Path(data_dir) / "scenarios" / f"{name}.json"
    if name not in list_scenarios() and not own.is_file():
        known = ", ".join(list_scenarios())
        raise Refused(
            f"no scenario {name!r} (shipped: {known}; or <data-dir>/scenarios/{name}.json)",
            404,
        )
    try:
        # by name only: a shipped one, or one of the data dir's (never a path)
        sc = load_scenario(name if name in list_scenarios() else str(own), manip)
    except ParameterError as e:
        raise Refused(str(e), 422, kind=e.code) from e
    return sc


def uploaded_scenario(data: Any, manip: Manipulator) -> Scenario:
    """A scenario file's content (parsed JSON, as a browser uploads it), checked."""
    traj = data.get("trajectory") if isinstance(data, dict) else None
    wp = traj.get("waypoints_mm") if isinstance(traj, dict) else None
    if isinstance(wp, list) and len(wp) > MAX_WAYPOINTS:
        raise Refused(f"trajectory.waypoints_mm: {len(wp)} waypoints, at most {MAX_WAYPOINTS}", 422)
    try:
        sc = scenario_from_dict(data, manip)
        check_feasible(sc, manip)
    except ParameterError as e:
        raise Refused(str(e), 422, kind=e.code) from e
    return sc


def obstacle_tables(sc: Scenario, first_id: int) -> dict[str, ObstacleTable]:
    """A scenario's obstacles as the plan's (x–z, by id ``ob<first_id>``, …)."""
    out: dict[str, ObstacleTable] = {}
    for k, ob in enumerate(sc.obstacles):
        out[f"ob{first_id + k}"] = ObstacleTable(
            shape="circle",
            center_mm=xz(ob.center_mm),
            radius_mm=float(ob.radius_mm),
            velocity_mm_per_s=xz(ob.velocity_mm_per_s),
            name=ob.name,
        )
    return out


def trajectory_of(sc: Scenario) -> TrajectoryTable:
    """A scenario's trajectory as the plan's table (an arc: a spline through its three points,
    as the page draws it; the run follows the arc itself)."""
    assert sc.path is not None and sc.waypoints_mm is not None
    return trajectory_table(
        {
            "kind": "polyline" if sc.trajectory_type == "polyline" else "spline",
            "waypoints_mm": xz_points(sc.waypoints_mm),
            "speed_mm_per_s": sc.path.speed_mm_per_s,
            "dwell_s": (sc.path.dwell_start_s, sc.path.dwell_end_s),
        }
    )


def workspace_answer(manip: Manipulator) -> JsonObject:
    """The tip's reachable x–z points under the controller's joint limits (``GET
    /api/workspace``) and the figures the drawing canvas needs."""
    pts = workspace_xz(manip)
    return {
        "points_mm": [[round(x, 2), round(z, 2)] for x, z in pts],
        "length_mm": manip.segment_ends_mm[-1],
        "insertion_mm": [manip.insertion.min_mm, manip.insertion.max_mm],
        "avoidance_distance_mm": manip.control.avoidance_distance_mm,
        "max_bend_deg": manip.control.max_bend_deg,
        "max_tension_N": manip.control.max_tension_N,
        "max_tip_force_N": manip.control.max_tip_force_N,
        # the tip-force estimate's filter, as the force panel states it
        "force_filter": (f"Kalman, random walk {manip.sensing.force_filter_N_per_sqrt_s:g} N/√s"),
        "force_contact_N": manip.sensing.force_contact_N,
        "segments": len(manip.segments),
        # each tendon's segment (1-based), in the order of the tensions in the telemetry
        "tendon_segments": [i + 1 for i, seg in enumerate(manip.segments) for _ in seg.tendons],
        "gratings": manip.fbg.grating_count,
        "strain_order": list(manip.fbg.strain_order),
    }


def joint_plan(
    manip: Manipulator, path: TimedPath, insertion_mm: float, obstacles: tuple[Obstacle, ...]
) -> tuple[JointPlan | None, Refused | None]:
    """The planned joints of ``path`` from the straight start at ``insertion_mm`` clear of
    ``obstacles`` (core/planner.py), or why no continuous motion follows it; (None, None)
    where the planner does not apply (not the planar testbed)."""
    planner = planner_for(manip)
    if not planner.supported:
        return None, None
    q0 = [insertion_mm] + [0.0] * len(manip.segments)
    try:
        return (
            planner.plan(path, q0, obstacles, clearance_mm=manip.control.min_clearance_mm),
            None,
        )
    except ParameterError as e:
        return None, Refused(str(e), kind=e.code)
