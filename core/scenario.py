"""Experiment scenarios as data: a documented, validated JSON schema (shipped files in
``core/scenarios/``).

Schema (units in the names; 2-D points are (x, z) in the x–z plane, 3-D points (x, y, z))::

    {
      "name": "case1",
      "description": "…",
      "kind": "tracking" | "validation",
      "controller": {"gain_per_s": 1, "avoidance_speed_mm_per_s": 500,
                     "avoidance_distance_mm": 5, "rate_hz": 100},          (optional overrides)
      "start": {"insertion_mm": 0},                                          (optional)
      # tracking:
      "trajectory": {"type": "polyline" | "spline" | "arc",
                     "waypoints_mm": [[x, z], …],                        (polyline, spline)
                     "center_mm": [x, z], "radius_mm": r,
                     "start_deg": a, "end_deg": b,                        (arc; angle from +z to +x)
                     "speed_mm_per_s": 5, "dwell_s": [2, 2]},
      "obstacles": [{"shape": "circle" | "sphere" | "capsule", "center_mm": [x, z],
                     "radius_mm": r, "end_mm": […] (capsule),
                     "velocity_mm_per_s": [vx, vz] | "path": [{"t_s": t, "center_mm": […]}],
                     "stiffness_N_per_mm": k, "damping_N_s_per_mm": c}],  (k: the simulated
                                         testbed's shaft is pushed out, a contact: circle, sphere)
      "environment": [{"shape": "plane", "point_mm": [x, z], "normal": [nx, nz]   (out of it)
                       | "shape": "circle", "center_mm": [x, z], "radius_mm": r,
                       "stiffness_N_per_mm": k, "damping_N_s_per_mm": c (optional),
                       "velocity_mm_per_s": [vx, vz] (optional),
                       "half_width_mm": w (plane, optional: a plate of that half extent),
                       "name": "…"}],
      "tip_loads": [{"t_s": t, "force_N": [fx, fz]}, …],  (base frame; linear between knots,
                                         zero before the first, held after the last)
      # validation (§VI-B, open loop):
      "validation": {"pattern": "single" | "double", "amplitude_deg": 25,
                     "frequency_hz": 0.1, "cycles": 2}
    }

Validation is at the edge: every bad field raises :class:`ParameterError` naming its path
(``obstacles[1].radius_mm``), and :func:`check_feasible` rejects, before any motion, an
unreachable waypoint or path point, an obstacle over the manipulator's start, and a speed or
gain beyond the configured limits.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from core.contact import Environment, ExternalLoads, TipLoads
from core.errors import ParameterError, PlanFailure
from core.obstacles import Obstacle, critical_point
from core.params import ControlSettings, Manipulator
from core.planner import JointPlan, planner_for
from core.reduced import ReducedModel
from core.so3 import Array
from core.tables import finite, non_negative, positive, table
from core.trajectory import KINDS, TimedPath, arc_points, timed_path, with_lead_in

__all__ = [
    "Scenario",
    "ValidationMotion",
    "check_feasible",
    "list_scenarios",
    "load_scenario",
    "loads_from_dict",
    "scenario_from_dict",
]

#: the simulated testbed solves one contact force per body each tick: a bound on its work
MAX_CONTACT_BODIES = 8
MAX_TIP_KNOTS = 1000

_TOP = {
    "name",
    "description",
    "kind",
    "controller",
    "start",
    "trajectory",
    "obstacles",
    "validation",
    "environment",
    "tip_loads",
}


@dataclass(frozen=True)
class ValidationMotion:
    """§VI-B: sinusoidal bends on both segments, equal (single) or opposite (double)."""

    pattern: str
    amplitude_deg: float
    frequency_hz: float
    cycles: float

    @property
    def duration_s(self) -> float:
        return self.cycles / self.frequency_hz

    def bends_rad(self, t_s: float, n_seg: int) -> Array:
        a = np.radians(self.amplitude_deg) * np.sin(2 * np.pi * self.frequency_hz * t_s)
        signs = np.ones(n_seg) if self.pattern == "single" else (-1.0) ** np.arange(n_seg)
        return np.asarray(a * signs, dtype=float)


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    kind: str
    control: ControlSettings
    insertion_mm: float
    path: TimedPath | None
    waypoints_mm: Array | None
    obstacles: tuple[Obstacle, ...]
    validation: ValidationMotion | None
    #: the trajectory's type as given ("polyline", "spline", "arc"; "" for validation)
    trajectory_type: str = ""
    #: what the simulated testbed's shaft can touch: environments, stiff obstacles, tip loads
    loads: ExternalLoads = field(default_factory=ExternalLoads)

    @property
    def duration_s(self) -> float:
        if self.validation is not None:
            return self.validation.duration_s
        assert self.path is not None
        return self.path.duration_s

    def manipulator(self, manip: Manipulator) -> Manipulator:
        """``manip`` with this scenario's controller settings."""
        return replace(manip, control=self.control)


def _point(path: str, v: Any) -> tuple[float, float, float]:
    if not isinstance(v, list | tuple) or len(v) not in (2, 3):
        raise ParameterError(path, f"must be [x, z] or [x, y, z] in mm, got {v!r}")
    xs = [finite(f"{path}[{i}]", x) for i, x in enumerate(v)]
    return (xs[0], 0.0, xs[1]) if len(xs) == 2 else (xs[0], xs[1], xs[2])


def _xz(path: str, v: Any) -> tuple[float, float]:
    if not isinstance(v, list | tuple) or len(v) != 2:
        raise ParameterError(path, f"must be [x, z], got {v!r}")
    return (finite(f"{path}[0]", v[0]), finite(f"{path}[1]", v[1]))


def _environment(path: str, v: Any) -> Environment:
    d = table(
        path,
        v,
        {
            "shape",
            "point_mm",
            "normal",
            "center_mm",
            "radius_mm",
            "stiffness_N_per_mm",
            "damping_N_s_per_mm",
            "velocity_mm_per_s",
            "half_width_mm",
            "name",
        },
    )
    shape = d.get("shape")
    if shape not in ("plane", "circle"):
        raise ParameterError(f"{path}.shape", f"must be plane or circle, got {shape!r}")
    need = ("point_mm", "normal") if shape == "plane" else ("center_mm", "radius_mm")
    for req in (*need, "stiffness_N_per_mm"):
        if req not in d:
            raise ParameterError(f"{path}.{req}", f"is required for a {shape}")
    wrong = "center_mm" if shape == "plane" and "center_mm" in d else None
    if shape == "circle" and ("point_mm" in d or "normal" in d):
        wrong = "point_mm" if "point_mm" in d else "normal"
    if wrong:
        raise ParameterError(f"{path}.{wrong}", f"does not apply to a {shape}")
    if shape == "plane" and "radius_mm" in d:
        raise ParameterError(f"{path}.radius_mm", "does not apply to a plane")
    if shape == "circle" and "half_width_mm" in d:
        raise ParameterError(f"{path}.half_width_mm", "does not apply to a circle")
    try:
        return Environment(
            shape,
            _xz(f"{path}.{need[0]}", d[need[0]]),
            positive(f"{path}.stiffness_N_per_mm", d["stiffness_N_per_mm"]),
            normal=_xz(f"{path}.normal", d["normal"]) if shape == "plane" else (0.0, -1.0),
            radius_mm=positive(f"{path}.radius_mm", d["radius_mm"]) if shape == "circle" else 0.0,
            damping_N_s_per_mm=non_negative(
                f"{path}.damping_N_s_per_mm", d.get("damping_N_s_per_mm", 0.0)
            ),
            velocity_mm_per_s=_xz(f"{path}.velocity_mm_per_s", d["velocity_mm_per_s"])
            if "velocity_mm_per_s" in d
            else (0.0, 0.0),
            name=str(d.get("name", "")),
            half_width_mm=non_negative(f"{path}.half_width_mm", d.get("half_width_mm", 0.0)),
        )
    except ParameterError as e:
        if e.field.startswith(path):
            raise
        raise e.under(path) from e


def _tip_loads(v: Any) -> TipLoads:
    if not isinstance(v, list):
        raise ParameterError("tip_loads", "must be a list of {t_s, force_N}")
    knots = []
    for i, k in enumerate(v):
        kk = table(f"tip_loads[{i}]", k, {"t_s", "force_N"})
        for req in ("t_s", "force_N"):
            if req not in kk:
                raise ParameterError(f"tip_loads[{i}].{req}", "is required")
        knots.append(
            (
                non_negative(f"tip_loads[{i}].t_s", kk["t_s"]),
                _xz(f"tip_loads[{i}].force_N", kk["force_N"]),
            )
        )
    return TipLoads(tuple(knots))


def _loads(d: dict[str, Any], stiff_obstacles: list[Environment]) -> ExternalLoads:
    env_raw = d.get("environment", [])
    if not isinstance(env_raw, list):
        raise ParameterError("environment", "must be a list")
    envs = [_environment(f"environment[{i}]", e) for i, e in enumerate(env_raw)]
    if len(envs) + len(stiff_obstacles) > MAX_CONTACT_BODIES:
        raise ParameterError(
            "environment",
            f"at most {MAX_CONTACT_BODIES} bodies with a stiffness (environments and stiff "
            f"obstacles), got {len(envs) + len(stiff_obstacles)}",
        )
    tips = d.get("tip_loads", [])
    if isinstance(tips, list) and len(tips) > MAX_TIP_KNOTS:
        raise ParameterError("tip_loads", f"at most {MAX_TIP_KNOTS} knots, got {len(tips)}")
    return ExternalLoads(tuple(envs + stiff_obstacles), _tip_loads(d.get("tip_loads", [])))


def loads_from_dict(data: Any) -> ExternalLoads:
    """What the simulated testbed's shaft can touch, from a scenario's ``environment``,
    ``tip_loads`` and the ``obstacles`` that carry a stiffness (the rest of a scenario is not
    read; every bad field is named as in a scenario)."""
    d = table("", data, {"environment", "tip_loads", "obstacles"})
    raw = d.get("obstacles", [])
    if not isinstance(raw, list):
        raise ParameterError("obstacles", "must be a list")
    stiff = [e for _, e in (_obstacle(f"obstacles[{i}]", o) for i, o in enumerate(raw))]
    return _loads(d, [e for e in stiff if e is not None])


def _obstacle(path: str, v: Any) -> tuple[Obstacle, Environment | None]:
    d = table(
        path,
        v,
        {
            "shape",
            "center_mm",
            "radius_mm",
            "end_mm",
            "velocity_mm_per_s",
            "path",
            "name",
            "stiffness_N_per_mm",
            "damping_N_s_per_mm",
        },
    )
    for req in ("shape", "center_mm", "radius_mm"):
        if req not in d:
            raise ParameterError(f"{path}.{req}", "is required")
    traj = []
    if "path" in d:
        if not isinstance(d["path"], list) or not d["path"]:
            raise ParameterError(f"{path}.path", "must be a non-empty list of {t_s, center_mm}")
        for i, k in enumerate(d["path"]):
            kk = table(f"{path}.path[{i}]", k, {"t_s", "center_mm"})
            traj.append(
                (
                    non_negative(f"{path}.path[{i}].t_s", kk.get("t_s")),
                    _point(f"{path}.path[{i}].center_mm", kk.get("center_mm")),
                )
            )
    try:
        o = Obstacle(
            shape=str(d["shape"]),
            center_mm=_point(f"{path}.center_mm", d["center_mm"]),
            radius_mm=positive(f"{path}.radius_mm", d["radius_mm"]),
            end_mm=_point(f"{path}.end_mm", d["end_mm"]) if "end_mm" in d else None,
            velocity_mm_per_s=_point(f"{path}.velocity_mm_per_s", d["velocity_mm_per_s"])
            if "velocity_mm_per_s" in d
            else (0.0, 0.0, 0.0),
            path=tuple(traj),
            name=str(d.get("name", "")),
        )
        if "stiffness_N_per_mm" not in d:
            if "damping_N_s_per_mm" in d:
                raise ParameterError("damping_N_s_per_mm", "needs stiffness_N_per_mm")
            return o, None
        k = positive(f"{path}.stiffness_N_per_mm", d["stiffness_N_per_mm"])
        c = non_negative(f"{path}.damping_N_s_per_mm", d.get("damping_N_s_per_mm", 0.0))
        return o, Environment.from_obstacle(o, k, c)
    except ParameterError as e:
        if e.field.startswith(path):
            raise
        raise e.under(path) from e


def scenario_from_dict(data: Any, manip: Manipulator) -> Scenario:
    """Validate plain data (parsed JSON) into a :class:`Scenario` for ``manip``."""
    d = table("", data, _TOP)
    name = d.get("name")
    if not isinstance(name, str) or not name:
        raise ParameterError("name", "must be a non-empty string")
    kind = d.get("kind", "tracking")
    if kind not in ("tracking", "validation"):
        raise ParameterError("kind", f"must be tracking or validation, got {kind!r}")
    ctl_over = table(
        "controller", d.get("controller", {}), {f for f in ControlSettings.__dataclass_fields__}
    )
    try:
        control = replace(manip.control, **ctl_over)
    except ParameterError as e:
        raise e.under("controller") from e
    except TypeError as e:
        raise ParameterError("controller", str(e)) from e
    start = table("start", d.get("start", {}), {"insertion_mm"})
    q1 = finite("start.insertion_mm", start.get("insertion_mm", manip.insertion.min_mm))
    if not manip.insertion.min_mm <= q1 <= manip.insertion.max_mm:
        raise ParameterError("start.insertion_mm", f"{q1:g} mm is outside the stage's range")
    obstacles_raw = d.get("obstacles", [])
    if not isinstance(obstacles_raw, list):
        raise ParameterError("obstacles", "must be a list")
    parsed = [_obstacle(f"obstacles[{i}]", o) for i, o in enumerate(obstacles_raw)]
    obstacles = tuple(o for o, _ in parsed)
    loads = _loads(d, [e for _, e in parsed if e is not None])
    path = None
    waypoints = None
    validation = None
    if kind == "tracking":
        if "trajectory" not in d:
            raise ParameterError("trajectory", "is required for a tracking scenario")
        tr = table(
            "trajectory",
            d["trajectory"],
            {
                "type",
                "waypoints_mm",
                "center_mm",
                "radius_mm",
                "start_deg",
                "end_deg",
                "speed_mm_per_s",
                "dwell_s",
            },
        )
        ttype = tr.get("type", "polyline")
        if ttype not in KINDS:
            raise ParameterError(
                "trajectory.type", f"must be one of {', '.join(KINDS)}, got {ttype!r}"
            )
        speed = positive("trajectory.speed_mm_per_s", tr.get("speed_mm_per_s", 5.0))
        if speed > control.max_reference_speed_mm_per_s:
            raise ParameterError(
                "trajectory.speed_mm_per_s",
                f"{speed:g} mm/s exceeds the limit {control.max_reference_speed_mm_per_s:g} mm/s "
                "(control.max_reference_speed_mm_per_s)",
                PlanFailure.SPEED,
            )
        dwell = tr.get("dwell_s", [2.0, 2.0])
        if not isinstance(dwell, list) or len(dwell) != 2:
            raise ParameterError("trajectory.dwell_s", f"must be [start, end] in s, got {dwell!r}")
        dw = (
            non_negative("trajectory.dwell_s[0]", dwell[0]),
            non_negative("trajectory.dwell_s[1]", dwell[1]),
        )
        if ttype == "arc":
            for f in ("center_mm", "radius_mm", "start_deg", "end_deg"):
                if f not in tr:
                    raise ParameterError(f"trajectory.{f}", "is required for an arc")
            pts = arc_points(
                _point("trajectory.center_mm", tr["center_mm"]),
                positive("trajectory.radius_mm", tr["radius_mm"]),
                finite("trajectory.start_deg", tr["start_deg"]),
                finite("trajectory.end_deg", tr["end_deg"]),
            )
            waypoints = pts[[0, len(pts) // 2, -1]]
        else:
            wp = tr.get("waypoints_mm")
            if not isinstance(wp, list) or len(wp) < 2:
                raise ParameterError("trajectory.waypoints_mm", "needs at least two points")
            pts = np.array([_point(f"trajectory.waypoints_mm[{i}]", p) for i, p in enumerate(wp)])
            waypoints = pts
        start_tip = np.array([0.0, 0.0, manip.segment_ends_mm[-1] + q1])
        path = with_lead_in(timed_path(ttype, pts, speed, dw), start_tip)
    else:
        v = table(
            "validation",
            d.get("validation", {}),
            {"pattern", "amplitude_deg", "frequency_hz", "cycles"},
        )
        pattern = v.get("pattern", "single")
        if pattern not in ("single", "double"):
            raise ParameterError("validation.pattern", f"must be single or double, got {pattern!r}")
        validation = ValidationMotion(
            pattern,
            positive("validation.amplitude_deg", v.get("amplitude_deg", 25.0)),
            positive("validation.frequency_hz", v.get("frequency_hz", 0.1)),
            positive("validation.cycles", v.get("cycles", 2.0)),
        )
        if validation.amplitude_deg > control.max_bend_deg:
            raise ParameterError(
                "validation.amplitude_deg",
                f"{validation.amplitude_deg:g}° exceeds control.max_bend_deg "
                f"({control.max_bend_deg:g}°)",
            )
    return Scenario(
        name,
        str(d.get("description", "")),
        kind,
        control,
        q1,
        path,
        waypoints,
        obstacles,
        validation,
        ttype if path is not None else "",
        loads,
    )


def _ik_distance(
    model: ReducedModel, target: Array, q_lo: Array, q_hi: Array, starts: list[Array]
) -> float:
    """How far the model's tip stays from ``target`` at best (bounded least squares)."""
    from scipy.optimize import least_squares

    rows = [0, 2] if model.planar else [0, 1, 2]
    best = np.inf
    for q0 in starts:
        res = least_squares(
            lambda q: (model.shape(q).p_tip_mm - target)[rows],
            np.clip(q0, q_lo, q_hi),
            bounds=(q_lo, q_hi),
            xtol=1e-10,
        )
        best = min(best, float(np.linalg.norm(res.fun)))
        if best < 1e-3:
            break
    return best


def check_feasible(
    scenario: Scenario, manip: Manipulator, tolerance_mm: float = 0.5
) -> JointPlan | None:
    """Reject, before any motion, what the manipulator cannot do; names the offending field.
    Returns the joint-space plan the check made (clear of the obstacles), None without one."""
    model = ReducedModel(manip, scenario.control.links)
    ctl = scenario.control
    n_b = model.n_q - 1
    q_lo = np.array([manip.insertion.min_mm] + [-np.radians(ctl.max_bend_deg)] * n_b)
    q_hi = np.array([manip.insertion.max_mm] + [np.radians(ctl.max_bend_deg)] * n_b)
    q_start = np.zeros(model.n_q)
    q_start[0] = scenario.insertion_mm
    start_shape = model.shape(q_start)
    for i, ob in enumerate(scenario.obstacles):
        cp = critical_point(start_shape.p, [ob], 0.0)
        base_inside = (
            np.linalg.norm(
                (ob.center_at(0.0) - start_shape.p[0]) * ([1, 0, 1] if ob.shape == "circle" else 1)
            )
            < ob.radius_mm
        )
        if cp is not None and (cp.distance_mm < 0.0 or base_inside):
            raise ParameterError(
                f"obstacles[{i}]",
                f"overlaps the manipulator at the start ({cp.distance_mm:.1f} mm from its "
                "backbone)",
                PlanFailure.COLLISION,
            )
    if scenario.path is None or scenario.waypoints_mm is None:
        return None
    planner = planner_for(replace(manip, control=ctl))
    if not planner.supported:  # no joint-space plan for this layout: point-wise IK only
        _check_points(scenario, model, q_lo, q_hi, q_start, tolerance_mm)
        return None
    for i, wp in enumerate(scenario.waypoints_mm):
        if planner.solutions(float(wp[0]), float(wp[2]))[0].size == 0:
            nx, nz = planner.nearest_mm(float(wp[0]), float(wp[2]))
            raise ParameterError(
                f"trajectory.waypoints_mm[{i}]",
                f"waypoint {i + 1} at ({wp[0]:g}, {wp[2]:g}) mm is not reachable: the nearest "
                f"point the tip reaches is ({nx:.1f}, {nz:.1f}) mm, "
                f"{math.hypot(nx - wp[0], nz - wp[2]):.1f} mm away (within the joint limits, "
                f"every bend {planner.margin_deg:g}° inside its range)",
                PlanFailure.UNREACHABLE,
            )
    # a continuous joint motion along the whole path (core/planner.py), or where it breaks
    return planner.plan(
        scenario.path, q_start.tolist(), scenario.obstacles, clearance_mm=ctl.min_clearance_mm
    )


def _check_points(
    scenario: Scenario,
    model: ReducedModel,
    q_lo: Array,
    q_hi: Array,
    q_start: Array,
    tolerance_mm: float,
) -> None:
    """Point-wise reachability (layouts the planner does not handle): every waypoint and every
    5 mm of the path has some IK solution within the limits."""
    assert scenario.path is not None and scenario.waypoints_mm is not None
    n_b = model.n_q - 1
    starts = [
        q_start,
        np.array([q_start[0], 0.5, -0.5] + [0.0] * (n_b - 2))[: model.n_q],
        np.array([q_start[0], -0.5, 0.5] + [0.0] * (n_b - 2))[: model.n_q],
    ]
    for i, wp in enumerate(scenario.waypoints_mm):
        miss = _ik_distance(model, wp, q_lo, q_hi, starts)
        if miss > tolerance_mm:
            raise ParameterError(
                f"trajectory.waypoints_mm[{i}]",
                f"waypoint {i + 1} at ({wp[0]:g}, {wp[2]:g}) mm is not reachable (the tip gets "
                "no closer than "
                f"{miss:.1f} mm within the joint limits)",
                PlanFailure.UNREACHABLE,
            )
    P, s = scenario.path.points_mm, scenario.path.s_mm
    for x in np.arange(0.0, s[-1], 5.0):
        j = int(np.searchsorted(s, x))
        miss = _ik_distance(model, P[min(j, len(P) - 1)], q_lo, q_hi, starts)
        if miss > tolerance_mm:
            raise ParameterError(
                "trajectory",
                f"the path is not reachable {x:.0f} mm along it (the tip gets no closer "
                f"than {miss:.1f} mm)",
                PlanFailure.UNREACHABLE,
            )


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    folder = resources.files("core") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".json"))


def load_scenario(name_or_path: str, manip: Manipulator) -> Scenario:
    """A shipped scenario by name, or a JSON file by path; validated (not yet checked for
    feasibility: see :func:`check_feasible`)."""
    shipped = resources.files("core") / "scenarios" / f"{name_or_path}.json"
    if shipped.is_file():
        text = shipped.read_text(encoding="utf-8")
        where = name_or_path
    else:
        p = Path(name_or_path)
        if not p.is_file():
            raise ParameterError(
                "scenario",
                f"{name_or_path!r} is neither a shipped scenario ({', '.join(list_scenarios())}) "
                "nor a file",
            )
        text = p.read_text(encoding="utf-8")
        where = str(p)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ParameterError(
            where, f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}"
        ) from e
    return scenario_from_dict(data, manip)
