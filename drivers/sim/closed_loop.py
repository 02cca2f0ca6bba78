"""The closed loop on the simulated testbed's physics, headless and faster than real time.

Each tick, as the console's loop does it: the simulated manipulator's strains → the loop's FBG
reconstruction (``LoopSensor``) → the controller (eq. 20, core/controller.py) → tendon
set-points → the simulated manipulator moves (tendon friction, elasticity). :func:`track` is
that loop as a generator (``lab.experiment`` records a run from it); :func:`testbed_preview`
runs it once before a path is applied, noise-free, to predict what the run will do through
the tendon friction the model-only preview (core/preview.py) does not have.

Why a second preview: on the simulated testbed the friction turning over on a reversal of a
strongly bent segment jolts the shape by 4–20 mm at the tip (docs/measurements.md, "What still
fails"); the friction-free model predicts none of it. Run on the testbed's friction model (the
``sim.*`` calibration), the preview predicts those runs, and the console refuses them before
motion. On hardware the same model stands for the real friction only as far as its calibration
does (it was fitted to the paper's §VI-B open-loop errors).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from core.contact import ExternalLoads
from core.controller import Controller, ControlStep
from core.errors import PlanFailure
from core.fbg import LoopSensor
from core.force import ForceEstimate, TipForceEstimator
from core.obstacles import CriticalPoint, Obstacle, critical_point, obstacle_name
from core.params import Manipulator
from core.planner import JointPlan, bend_reversal
from core.preview import PreviewCancelled, TestbedPreview
from core.so3 import Array
from core.trajectory import TimedPath
from drivers.sim.tension_kernel import lumped_solve
from drivers.sim.testbed import SimTestbed, TrueShape

__all__ = ["Tick", "preview_step_ticks", "testbed_preview", "track"]


#: how often (ticks) a preview asks whether it was cancelled
_CANCEL_EVERY = 50

#: the testbed preview's step (s; a whole number of the loop's periods, at most 1/K: K·Δt ≤ 1)
#: and its tension solve's tolerance (mm of pull-in; the runs' is 1e-8: a prediction to within
#: 1 mm needs no more), each solve started from the last two answers' extrapolation, by the
#: compiled solve (drivers/sim/tension_kernel.py). Measured on the first 40 accepted drawn paths
#: of `tendril bench steering` (seed 0, 22 December 2026): 20 ms (2 periods at 100 Hz) against
#: the loop's 10 ms, the predicted max error within 0.13 mm at p95, every accept/refuse decision
#: the same; at 1 kHz (20 periods, 12 paths, 25 December) the predictions within 0.10 mm of the
#: 1 kHz runs at p95 (docs/measurements.md, "Apply's testbed preview, faster")
PREVIEW_STEP_S = 0.02
PREVIEW_SOLVE_TOL_MM: float | None = 1e-5


@dataclass(frozen=True)
class Tick:
    """One tick of :func:`track`: what the loop saw and decided, and the truth before the move."""

    t_s: float
    reference_mm: Array  # (3,)
    measured_tip_xz: complex  # the FBG-reconstructed tip, x + i z, mm
    shape: TrueShape  # the simulated manipulator's true shape the tick sensed
    step: ControlStep
    #: the true backbone's critical point (its distance signed: < 0 inside the obstacle)
    critical: CriticalPoint | None
    #: the loop's tip-force estimate this tick (``track(force=True)``)
    force: ForceEstimate | None = None


def track(
    manip: Manipulator,
    path: TimedPath,
    insertion_mm: float,
    obstacles: Sequence[Obstacle] = (),
    mode: str = "cl",
    plan: JointPlan | None = None,
    seed: int = 0,
    loads: ExternalLoads | None = None,
    force: bool = False,
    cancelled: Callable[[], bool] | None = None,
    progress: Callable[[float, float], None] | None = None,
    solve_tol_mm: float | None = None,
) -> Iterator[Tick]:
    """The closed (or open) loop over the whole path and its dwells, tick by tick.

    ``loads``: what the simulated shaft touches (core/contact.py); ``force``: run the loop's
    tip-force estimate (core/force.py) on the drives' tension feedback as the console's loop
    does (rounded to a torque count of the shipped drives); ``cancelled``: asked every
    ``_CANCEL_EVERY`` ticks, :class:`PreviewCancelled` when it answers true; ``progress``,
    told the run time so far and the whole (s) as often."""
    dt = 1.0 / manip.control.rate_hz
    sim = SimTestbed(manip, seed=seed, loads=loads)
    if solve_tol_mm is not None:  # the preview's looser solve, from an extrapolated start
        sim.tol_mm = solve_tol_mm
        sim.extrapolate = True
        sim.kernel = lumped_solve(sim)  # compiled (drivers/sim/tension_kernel.py)
    sensor = LoopSensor(manip, planar=True)  # the loop's sense phase
    estimator = TipForceEstimator(manip) if force else None
    if estimator is not None:
        from drivers.config import AxisSettings

        axis = AxisSettings("tendon", 1)  # the shipped drives' torque scale
        lag_ticks = round(manip.sensing.force_tension_lag_s * manip.control.rate_hz)
        late: list[list[float]] = []
    ctl = Controller(manip, mode, obstacles, plan=plan)
    q0 = np.zeros(ctl.model.n_q)
    q0[0] = insertion_mm
    ctl.reset(q0)
    shape = sim.apply(np.zeros(sim.p), insertion_mm, 0.0)
    n = round(path.duration_s / dt) + 1
    for k in range(n):
        if k % _CANCEL_EVERY == 0:
            if cancelled is not None and cancelled():
                raise PreviewCancelled(f"at t = {k * dt:.1f} s of {path.duration_s:.1f} s")
            if progress is not None:
                progress(k * dt, path.duration_s)
        t = k * dt
        x_ref, v_ref = path.at(t)
        meas_xz = sensor.points_xz(sim.strains_ue(), shape.q1_mm)
        fe = None
        if estimator is not None:
            # the drives' torque feedback as the console gets it: in torque counts, and late
            # by sensing.force_tension_lag_s (the next SYNCs' answers)
            late.append(
                [axis.torque_to_tension_N(axis.tension_to_torque(x)) for x in shape.tension_motor_N]
            )
            tension = late.pop(0) if len(late) > lag_ticks else late[0]
            fe = estimator.update(
                sensor.last_kappa_y,
                sensor.last_station_axial_ue,
                sensor.last_valid,
                meas_xz,
                sensor.s_nodes_mm,
                np.array(tension),
                sim.u,
            )
        # the drives' tension feedback: a tendon measured at its limit is pulled no further
        ctl.measured_tension_N = shape.tension_motor_N.tolist()
        step = ctl.step_xz(t, x_ref, v_ref, meas_xz, sensor.s_nodes_mm)
        cp = critical_point(shape.points_mm, obstacles, t)
        yield Tick(t, x_ref, complex(meas_xz[-1]), shape, step, cp, fe)
        shape = sim.apply(step.tendons.pull_in_mm, float(step.q[0]), t + dt)


def testbed_preview(
    manip: Manipulator,
    path: TimedPath,
    insertion_mm: float,
    obstacles: Sequence[Obstacle] = (),
    mode: str = "cl",
    plan: JointPlan | None = None,
    max_error_mm: float | None = None,
    cancelled: Callable[[], bool] | None = None,
    progress: Callable[[float, float], None] | None = None,
) -> TestbedPreview:
    """The run of ``path`` predicted on the testbed's friction model, without FBG noise.

    Not ok when, in closed loop, the predicted max tracking error exceeds ``max_error_mm``
    (default ``control.preview_max_error_mm``), or, with avoidance (``cl``, ``ol``), when the
    true backbone is predicted to touch an obstacle; the reason names where along the path.
    Open loop's error is the friction's by definition (Table II): predicted, not refused."""
    t0 = time.perf_counter()
    bound = manip.control.preview_max_error_mm if max_error_mm is None else max_error_mm
    ctl = manip.control
    # a coarser step than the loop's, as the gain allows it (K·Δt ≤ 1): half the ticks at
    # 100 Hz, a twentieth at 1 kHz; its predictions against the runs at the loop's own rate are
    # `tendril bench steering`'s (|testbed preview − run| max p95), the step is in the answer
    k = preview_step_ticks(ctl.rate_hz, ctl.gain_per_s)
    quiet = dataclasses.replace(
        manip,
        sim=dataclasses.replace(manip.sim, fbg_noise_ue=0.0, fbg_bias_ue=0.0),
        control=dataclasses.replace(ctl, rate_hz=ctl.rate_hz / k) if k > 1 else ctl,
    )
    err_max, err_sum, n = 0.0, 0.0, 0
    s_at_max = 0.0
    d_min = math.inf
    touch_s: float | None = None
    touched = ""
    ticks = track(
        quiet,
        path,
        insertion_mm,
        obstacles,
        mode,
        plan,
        cancelled=cancelled,
        progress=progress,
        solve_tol_mm=PREVIEW_SOLVE_TOL_MM,
    )
    for tick in ticks:
        e = math.hypot(
            tick.reference_mm[0] - tick.measured_tip_xz.real,
            tick.reference_mm[2] - tick.measured_tip_xz.imag,
        )
        err_sum += e
        n += 1
        if e > err_max:
            err_max, s_at_max = e, path.s_at(tick.t_s)
        cp = tick.critical
        if cp is not None:
            if cp.distance_mm < 0.0 and touch_s is None:
                touch_s, touched = path.s_at(tick.t_s), obstacle_name(obstacles, cp)
            d_min = min(d_min, cp.distance_mm)
    collided = touch_s is not None
    out = TestbedPreview(
        True,
        None,
        err_max,
        err_sum / max(n, 1),
        None,
        d_min if math.isfinite(d_min) else None,
        collided,
        1000.0 * (time.perf_counter() - t0),
        step_ms=1000.0 * k / ctl.rate_hz,
    )
    if collided and mode != "cl-noa":
        out.ok, out.fail_s_mm, out.code = False, touch_s, PlanFailure.CONTACT
        out.error = (
            f"trajectory: on the testbed's friction model the shaft touches the obstacle "
            f"{touched} {touch_s:.0f} mm along the path: move the obstacle, or the path away "
            "from it"
        )
    elif err_max > bound and mode != "ol":
        out.ok, out.fail_s_mm, out.code = False, s_at_max, PlanFailure.FRICTION
        out.error = (
            f"trajectory: on the testbed's friction model the tracking error reaches "
            f"{err_max:.1f} mm {s_at_max:.0f} mm along the path (at most {bound:g} mm: "
            f"control.preview_max_error_mm){_friction_advice(plan, s_at_max)}"
        )
    return out


def preview_step_ticks(rate_hz: float, gain_per_s: float) -> int:
    """The testbed preview's step in the loop's periods: ``PREVIEW_STEP_S`` rounded to whole
    periods, at most as many as keep K·Δt ≤ 1 (the loop's discrete gain, eq. 16), at least 1."""
    most = math.floor(rate_hz / gain_per_s + 1e-9)
    return max(1, min(round(PREVIEW_STEP_S * rate_hz), most))


def _friction_advice(plan: JointPlan | None, s_mm: float) -> str:
    """What an operator can change about a path the friction model refuses: the segment whose
    bend reverses there (its tendons stick, then slip) and what would help."""
    if plan is None:
        return ": a slower path would help"
    seg, back_deg = bend_reversal(plan, s_mm)
    if back_deg < 1.0:
        return ": a slower path would help (no segment's bend reverses there)"
    return (
        f", where segment {seg}'s bend turns back by {back_deg:.0f}° (its tendons' friction "
        f"sticks, then slips): a slower path, or one that reverses segment {seg} less there, "
        "would help"
    )
