"""Run a scenario on the simulated testbed, faster than real time (§VI-B, §VI-C).

Each tick: the simulated manipulator's strains (with noise) → FBG reconstruction (interp, the
loop's method) → controller (eq. 20) → tendon set-points → the simulated manipulator moves.
Tracking error is measured as in the paper, from the FBG-reconstructed tip; the obstacle
distance from the simulation's true backbone (the ground truth a simulation has).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from core.fbg import LoopSensor, Reconstructor
from core.params import Manipulator
from core.planar import xz, xz_points
from core.planner import JointPlan, planner_for
from core.reduced import ReducedModel
from core.scenario import Scenario
from core.so3 import Array
from core.tendons import TendonModel
from drivers.sim import SimTestbed, TrueShape
from drivers.sim.closed_loop import track
from lab.force_metrics import ForceTrace, force_metrics

__all__ = ["RunResult", "run_scenario", "summarize"]


@dataclass
class RunResult:
    scenario: str
    mode: str
    seed: int
    t_s: list[float] = field(default_factory=list)
    reference_mm: list[Array] = field(default_factory=list)
    measured_tip_mm: list[Array] = field(default_factory=list)
    true_tip_mm: list[Array] = field(default_factory=list)
    model_tip_mm: list[Array] = field(default_factory=list)
    q: list[Array] = field(default_factory=list)
    obstacle_distance_mm: list[float] = field(default_factory=list)
    shapes: dict[float, Array] = field(default_factory=dict)  # t → true backbone snapshots
    #: the wall clock when the run began (ns since the epoch): its recording's time anchor
    started_wall_ns: int = field(default_factory=time.time_ns)
    model_shapes: dict[float, Array] = field(default_factory=dict)
    #: the loop's tip-force estimate against the simulated force sensor (tracking runs)
    force: ForceTrace = field(default_factory=ForceTrace)

    def arrays(self) -> dict[str, Array]:
        return {
            "t_s": np.array(self.t_s),
            "reference_mm": np.array(self.reference_mm),
            "measured_tip_mm": np.array(self.measured_tip_mm),
            "true_tip_mm": np.array(self.true_tip_mm),
            "model_tip_mm": np.array(self.model_tip_mm),
            "q": np.array(self.q),
            "obstacle_distance_mm": np.array(self.obstacle_distance_mm),
        }

    def metrics(self) -> dict[str, Any]:
        a = self.arrays()
        rows = [0, 2]
        if self.mode == "validation":
            err = np.linalg.norm((a["model_tip_mm"] - a["measured_tip_mm"])[:, rows], axis=1)
        else:
            err = np.linalg.norm((a["reference_mm"] - a["measured_tip_mm"])[:, rows], axis=1)
        out: dict[str, Any] = {"mean_error_mm": float(err.mean()), "max_error_mm": float(err.max())}
        d = a["obstacle_distance_mm"]
        if d.size and np.isfinite(d).any():
            out["min_obstacle_distance_mm"] = float(np.nanmin(d))
            out["collided"] = bool(np.nanmin(d) < 0.0)
        else:
            out["min_obstacle_distance_mm"] = None
            out["collided"] = False
        if self.force.t_s:
            out["force"] = force_metrics(self.force)
        return out


def run_scenario(
    manip: Manipulator,
    scenario: Scenario,
    mode: str,
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
    snapshot_every_s: float = 1.0,
) -> RunResult:
    """One run. ``mode``: ol / cl / cl-noa for tracking scenarios; validation scenarios are
    open loop by definition (``mode`` is then recorded as ``validation``)."""
    manip = scenario.manipulator(manip)
    dt = 1.0 / manip.control.rate_hz
    n = round(scenario.duration_s / dt) + 1
    result = RunResult(scenario.name, "validation" if scenario.validation else mode, seed)
    next_snap = 0.0
    if scenario.validation is not None:
        sim = SimTestbed(manip, seed=seed)
        sensor = LoopSensor(manip, planar=True)  # the loop's sense phase
        model = ReducedModel(manip, manip.control.links)
        tendon = TendonModel(manip)
        n_seg = len(manip.segments)
        for k in range(n):
            t = k * dt
            bends = scenario.validation.bends_rad(t, n_seg)
            q = np.concatenate([[scenario.insertion_mm], bends])
            shape = sim.apply(tendon.for_bends(bends).pull_in_mm, scenario.insertion_mm)
            meas = sensor.points_mm(sim.strains_ue(), shape.q1_mm)
            mshape = model.shape(q)
            result.t_s.append(t)
            result.reference_mm.append(mshape.p_tip_mm)
            result.model_tip_mm.append(mshape.p_tip_mm)
            result.measured_tip_mm.append(meas[-1])
            result.true_tip_mm.append(shape.p_tip_mm)
            result.q.append(q)
            if t >= next_snap - 1e-9:
                result.shapes[t] = meas
                result.model_shapes[t] = mshape.p
                next_snap += snapshot_every_s
            if progress and k % 50 == 0:
                progress(k / n)
        return result
    model = ReducedModel(manip, manip.control.links)
    q0 = np.zeros(model.n_q)
    q0[0] = scenario.insertion_mm
    assert scenario.path is not None
    plan = plan_for(manip, scenario, q0, mode)
    last: TrueShape | None = None
    ticks = track(
        manip,
        scenario.path,
        scenario.insertion_mm,
        scenario.obstacles,
        mode,
        plan,
        seed,
        loads=scenario.loads,
        force=True,
    )
    for k, tick in enumerate(ticks):
        t, last = tick.t_s, tick.shape
        result.force.add(tick)
        result.t_s.append(t)
        result.reference_mm.append(tick.reference_mm)
        z = tick.measured_tip_xz
        result.measured_tip_mm.append(np.array([z.real, 0.0, z.imag]))
        result.true_tip_mm.append(last.p_tip_mm)
        result.model_tip_mm.append(model.shape(tick.step.q).p_tip_mm)
        result.q.append(tick.step.q)
        cp = tick.critical
        result.obstacle_distance_mm.append(cp.distance_mm if cp is not None else float("nan"))
        if t >= next_snap - 1e-9:
            result.shapes[t] = last.points_mm
            next_snap += snapshot_every_s
        if progress and k % 50 == 0:
            progress(k / n)
    if last is not None:
        result.shapes[result.t_s[-1]] = last.points_mm
    return result


def plan_for(
    manip: Manipulator, scenario: Scenario, q0: Array, mode: str = "cl"
) -> JointPlan | None:
    """The joint-space plan of a tracking scenario (None where the planner does not apply:
    not two planar segments)."""
    planner = planner_for(manip)
    if not planner.supported or scenario.path is None:
        return None
    # without avoidance (cl-noa) the plan ignores the obstacles too: nothing steers clear
    obstacles = () if mode == "cl-noa" else scenario.obstacles
    return planner.plan(
        scenario.path, q0.tolist(), obstacles, clearance_mm=manip.control.min_clearance_mm
    )


def summarize(runs: list[RunResult]) -> dict[str, Any]:
    """Mean (and standard deviation over repeats) of each metric."""
    ms = [r.metrics() for r in runs]
    out: dict[str, Any] = {}
    for key in ("mean_error_mm", "max_error_mm", "min_obstacle_distance_mm"):
        vals = [m[key] for m in ms if m[key] is not None]
        if not vals:
            out[key] = None
            continue
        out[key] = float(np.mean(vals))
        if len(runs) > 1:
            out[f"{key}_std"] = float(np.std(vals, ddof=1))
    out["collided"] = any(m["collided"] for m in ms)
    forces = [m["force"] for m in ms if "force" in m]
    if forces:
        out["force"] = {
            k: (
                float(np.mean([f[k] for f in forces]))
                if all(f[k] is not None for f in forces)
                else None
            )
            for k in forces[0]
        }
    if len(runs) > 1:
        out["collided_runs"] = sum(m["collided"] for m in ms)
    out["repeats"] = len(runs)
    return out


def rest_jitter_mm(manip: Manipulator, samples: int = 2000, seed: int = 0) -> float:
    """RMS scatter of the FBG-reconstructed tip (interp) of the simulated manipulator at rest,
    straight: the closed-loop error floor the paper attributes to FBG noise."""
    sim = SimTestbed(manip, seed=seed)
    strains = np.array([sim.strains_ue() for _ in range(samples)])
    tips = Reconstructor(manip, "interp").reconstruct(strains).p_tip_mm
    return float(np.sqrt(np.mean(np.sum((tips - tips.mean(axis=0)) ** 2, axis=1))))


def record_run(
    result: RunResult,
    path: Path,
    manip: Manipulator,
    scenario: Scenario,
    channels: Mapping[str, Any],
) -> Path:
    """Write a headless run as a session, with the console's writer and ``channels`` (the
    console's channel table, ``server.channels.CHANNELS``: given by the caller, so that the
    lab depends on no server code).

    The timeline is the console's: ``log_time`` in ns since the epoch, anchored at the run's
    start (wall clock), each message at its simulated time after it; ``stamp_ns`` inside the
    messages is the simulated time. ``/loop/tick`` carries what the run kept per tick
    (reference, FBG-measured tip as the last ``measured_xz`` point, obstacle distance, joint
    targets); the simulated backbone is in ``/scene`` at the run's snapshots, the tip in
    ``/tip`` at ≤ 30 Hz, the run's start and end in ``/events`` and ``/log``. Loop timing
    fields are the nominal period and zero execution times (a headless run has no wall-clock
    loop); ``/fbg/raw`` and ``/commands`` are present and empty."""
    import uuid

    from drivers.config import DeviceSettings, config_toml
    from recordings.foxglove import Scene
    from recordings.software import software_metadata
    from recordings.writer import SessionRecorder

    dt = 1.0 / manip.control.rate_hz
    meta = {
        "uid": f"experiment-{uuid.uuid4().hex[:8]}",
        "operator": "headless",
        "scenario": scenario.name,
        "mode": result.mode,
        "seed": str(result.seed),
        "rate_hz": str(manip.control.rate_hz),
        **software_metadata(),
    }
    toml = config_toml(
        manip,
        DeviceSettings(),
        f"Tendril headless experiment: {scenario.name} {result.mode} seed {result.seed}\n"
        "(simulated testbed; the devices table is the default, not used by a headless run)",
    )
    rec = SessionRecorder(
        path,
        channels,
        meta,
        [("config.toml", "application/toml", toml.encode())],
        epoch_offset_ns=result.started_wall_ns,
    )
    a = result.arrays()
    obstacles = [((o.center_mm[0], o.center_mm[2]), o.radius_mm) for o in scenario.obstacles]
    shapes = {round(t, 9): s for t, s in result.shapes.items()}
    tip_every = max(1, math.ceil(manip.control.rate_hz / 30.0))
    start = {"kind": "state", "message": f"running {scenario.name} ({result.mode})"}
    rec.put("/events", 0, {**start, "severity": "info", "stamp_ns": 0})
    rec.put("/log", 0, start)
    stamp = 0
    for k, t in enumerate(a["t_s"]):
        stamp = round(t * 1e9)
        ref, tip = a["reference_mm"][k], a["measured_tip_mm"][k]
        d = float(a["obstacle_distance_mm"][k]) if len(a["obstacle_distance_mm"]) else math.nan
        q = a["q"][k]
        snap = {
            "tick": k,
            "stamp_ns": stamp,
            "state": "running",
            "reason": "",
            "mode": result.mode if result.mode in ("ol", "cl", "cl-noa") else "ol",
            "t_run_s": float(t),
            "period_ms": dt * 1000.0,
            "exec_ms": {"read": 0.0, "sense": 0.0, "control": 0.0, "write": 0.0},
            "overruns": 0,
            "fbg_age_ms": 0.0,
            "pull_in_mm": [],
            "insertion_mm": float(q[0]),
            "feedback_mm": [],
            "tension_feedback_N": [],
            "measured_xz": [xz(tip)],
            "reference_mm": xz(ref),
            "tip_mm": xz(tip),
            "error_mm": [float(ref[0] - tip[0]), float(ref[2] - tip[2])],
            "bend_deg": np.degrees(q[1:]).tolist(),
            "obstacle_distance_mm": d if math.isfinite(d) else None,
            "duration_s": float(a["t_s"][-1]),
        }
        rec.put("/loop/tick", stamp, snap)
        rec.put("/loop/stats", stamp, snap)
        if k % tip_every == 0:
            rec.put("/tip", stamp, snap["tip_mm"])
        shape = shapes.get(round(float(t), 9))
        if shape is not None:
            pts = xz_points(shape)
            rec.put("/scene", stamp, Scene(pts, None, obstacles, snap["reference_mm"]))
            rec.put("/backbone/measured", stamp, pts)
    reason = f"{scenario.name} {result.mode} seed {result.seed}"
    end = {"kind": "completed", "message": f"run completed: {reason}", "severity": "info"}
    rec.put("/events", stamp, {**end, "stamp_ns": stamp})
    rec.put("/log", stamp, end)
    rec.finish("completed", reason)
    return path
