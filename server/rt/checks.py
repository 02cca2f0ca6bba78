"""The loop's checks, apart from its lifecycle: the interlocks of a running tick, arm's
ramp against the obstacles, and the tare's admission of a sample window (docs/architecture.md
"Lifecycle", "Calibration"). Pure functions of what the loop passes in."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from core.obstacles import CriticalPoint, Obstacle, critical_point_xz, obstacle_name
from core.params import ControlSettings, FBGLayout, Manipulator
from core.reduced import ReducedModel
from core.trajectory import TimedPath
from server.errors import Refused
from server.rt.protocol import Interlock, LoopLimits, Phase, Refusal
from server.rt.protocol import InterlockCause as C

__all__ = [
    "TARE_MAX_DRIFT_NM",
    "TARE_MAX_SHIFT_NM",
    "TARE_MAX_SPREAD_NM",
    "interlock",
    "refuse_disagreeing_drives",
    "refuse_sweeping_ramp",
    "refuse_unless_straight",
    "run_phase",
    "tared_layout",
]

#: a tare may move a grating's λ₀ by at most this (nm; ≈ 1700 µε or 150 K), and only from
#: samples that scatter less than TARE_MAX_SPREAD_NM (nm, standard deviation)
TARE_MAX_SHIFT_NM = 2.0
TARE_MAX_SPREAD_NM = 0.05
#: … and that do not drift: a grating's least-squares trend over the window may move it by at
#: most this (nm, first to last sample). A tare over a drifting window keeps half the drift as
#: a bias: 10 pm ≈ 8 µε, about 0.2 mm at the tip of the testbed's 160 mm shaft. The trend's
#: own noise over the window (200 samples of 3 pm σ, the simulated FBG noise) is 0.7 pm; at
#: rest on the simulated testbed the largest of the 12 gratings' trends read 1.2–1.9 pm.
TARE_MAX_DRIFT_NM = 0.01
#: arm's ramp may pass an obstacle this much (mm) closer than where it starts, when it starts
#: within the clearance: the rigid-link shapes along the ramp wiggle by about this much
_RAMP_SLACK_MM = 0.25


def tared_layout(recent: Any, fbg0: FBGLayout) -> FBGLayout:
    """The layout with reference wavelengths λ₀ := the mean of the ``recent`` samples (the
    manipulator straight), or :class:`Refused` naming why the window cannot be trusted."""
    samples = np.array(recent)
    gone = np.flatnonzero(np.isnan(samples).any(axis=0))
    if gone.size:
        raise Refused(
            f"grating {int(gone[0])} has readings held back as implausible (outside its "
            "window around λ₀): a tare needs every grating",
            refusal=Refusal.FAR_FROM_REFERENCE,
        )
    lam = np.mean(samples, axis=0)
    fbg = fbg0
    # a tare moves λ₀ by what temperature and a residual bend shift: not by nanometres,
    # and not from a sample stream that scatters (the shaft moving, a spoofed sender)
    old = np.asarray(fbg.reference_wavelengths_nm, dtype=float)
    if len(old) == fbg.grating_count and len(lam) >= len(old):
        shift = np.abs(lam[: len(old)] - old)
        k = int(np.argmax(shift))
        if shift[k] > TARE_MAX_SHIFT_NM:
            raise Refused(
                f"grating {k} reads {lam[k]:.3f} nm, {shift[k]:.2f} nm from its λ₀ "
                f"{old[k]:.3f} (more than {TARE_MAX_SHIFT_NM:g} nm: not straight, or not "
                "this fibre)",
                refusal=Refusal.FAR_FROM_REFERENCE,
            )
    spread = float(np.max(np.std(samples, axis=0)))
    if spread > TARE_MAX_SPREAD_NM:
        raise Refused(
            f"the samples scatter by {spread * 1000:.0f} pm (more than "
            f"{TARE_MAX_SPREAD_NM * 1000:.0f} pm): the shaft is moving",
            refusal=Refusal.UNSTEADY,
        )
    drift = _trend_nm(samples)
    k = int(np.argmax(np.abs(drift)))
    if abs(drift[k]) > TARE_MAX_DRIFT_NM:
        raise Refused(
            f"grating {k} drifts by {drift[k] * 1000:+.0f} pm over the last "
            f"{len(samples)} samples (more than {TARE_MAX_DRIFT_NM * 1000:.0f} pm): the "
            "shaft is still settling; tare when it is at rest",
            refusal=Refusal.SETTLING,
        )
    n = fbg.grating_count
    new = fbg.with_reference(tuple(float(x) for x in lam[:n]))
    if len(lam) > n:
        new = replace(new, temperature_reference_nm=float(lam[n]))
    return new


def _degrees(bends_rad: Any) -> str:
    """``0.0°, -31.9°``: to 0.1°, a bend that rounds to zero without a sign (a drive homed
    at a bent pose read "-0.0°", which the operator would take for a direction)."""
    return ", ".join(f"{round(math.degrees(float(b)), 1) + 0.0:.1f}°" for b in bends_rad)


def refuse_unless_straight(what: str, measured_rad: Any, ctl: ControlSettings) -> None:
    """Refuse ``what`` (home) unless every bend read off the FBG is within
    ``straight_bound_deg`` of straight: a zero taken on a bent shaft is a lie every later
    command inherits (homed bent, the straight set-points pulled the old bend back in)."""
    worst = float(np.degrees(np.max(np.abs(measured_rad))))
    if worst > ctl.straight_bound_deg:
        raise Refused(
            # the op's name is the caller's to add (the supervisor: "home: …")
            f"the FBG reads the bends {_degrees(measured_rad)} (more than "
            f"±{ctl.straight_bound_deg:g}° from straight, control.straight_bound_deg): "
            f"straighten first, then {what}",
            refusal=Refusal.NOT_STRAIGHT,
        )


def refuse_disagreeing_drives(drives_rad: Any, measured_rad: Any, ctl: ControlSettings) -> None:
    """Refuse to arm when the bends the drives' positions give (through the tendon model)
    and the bends read off the FBG differ by more than the loop's friction allowance
    (``max_command_offset_deg``, the most the command may lead the shape) plus
    ``straight_bound_deg``: the drives' zero is not the shaft's (homed bent, a drive that lost
    its position), and the ramp to the start pose would pull to a pose the shaft is not at."""
    diff = np.degrees(np.abs(np.asarray(drives_rad) - np.asarray(measured_rad)))
    bound = ctl.max_command_offset_deg + ctl.straight_bound_deg
    if float(np.max(diff)) > bound:
        raise Refused(
            f"the drives' positions give the bends {_degrees(drives_rad)} and the FBG reads "
            f"{_degrees(measured_rad)} (more than {bound:g}° apart): the drives' zero is not "
            "the shaft's; straighten, then home",
            refusal=Refusal.ZERO_MISMATCH,
        )


def refuse_sweeping_ramp(
    model: ReducedModel,
    measured_xz: np.ndarray,
    s_nodes_mm: np.ndarray,
    start_insertion_mm: float,
    obstacles: tuple[Obstacle, ...],
    clearance_mm: float,
    what: str = "the ramp to the start pose",
) -> None:
    """Refuse to arm (or, ``what``, to relax: the same way back to straight with the
    insertion held) when the ramp to the start pose would sweep the backbone through an
    obstacle: the bends read off the measured backbone, interpolated to straight with the
    insertion to its start (as the ramp moves the set-points), checked at 21 points.

    A shaft left within the clearance (stopped beside an obstacle; or its rigid-link
    approximation, which is not the measured curve, reads it so) may arm when the ramp
    takes it away: refused is a ramp that comes closer than the clearance *and* closer
    than where it starts (by more than ``_RAMP_SLACK_MM``)."""
    bends = model.bends_from_xz(measured_xz, s_nodes_mm)
    q1_now = float(measured_xz[0].imag)

    def ramp_at(f: float) -> tuple[np.ndarray, np.ndarray]:
        q = np.array([q1_now + f * (start_insertion_mm - q1_now)] + [(1.0 - f) * b for b in bends])
        return model.planar_xz(q), model.s_joints

    hit = _sweep_hit(ramp_at, obstacles, clearance_mm)
    if hit is not None:
        cp, f = hit
        raise Refused(
            f"{what} would sweep the backbone through obstacle "
            f"{obstacle_name(obstacles, cp)} ({-cp.distance_mm:.1f} mm deep, {100 * f:.0f} % "
            "of the way): move the obstacle first",
            refusal=Refusal.COLLISION,
        )


def refuse_pushing_jog(
    measured_xz: np.ndarray,
    s_nodes_mm: np.ndarray,
    to_insertion_mm: float,
    obstacles: tuple[Obstacle, ...],
    clearance_mm: float,
) -> None:
    """Refuse a jog of the insertion stage that would push the measured backbone (translated
    along z with the stage, its bends held) into an obstacle: checked at 21 points of the way,
    refused as :func:`refuse_sweeping_ramp` refuses (closer than the clearance and than where
    it starts)."""
    q1_now = float(measured_xz[0].imag)

    def jog_at(f: float) -> tuple[np.ndarray, np.ndarray]:
        return measured_xz + 1j * f * (to_insertion_mm - q1_now), s_nodes_mm

    hit = _sweep_hit(jog_at, obstacles, clearance_mm)
    if hit is not None:
        cp, f = hit
        raise Refused(
            f"the jog to {to_insertion_mm:g} mm would push the backbone into obstacle "
            f"{obstacle_name(obstacles, cp)} ({-cp.distance_mm:.1f} mm deep, {100 * f:.0f} % "
            "of the way): move the obstacle first, or jog less",
            refusal=Refusal.COLLISION,
        )


def _sweep_hit(
    backbone_at: Callable[[float], tuple[np.ndarray, np.ndarray]],
    obstacles: tuple[Obstacle, ...],
    clearance_mm: float,
) -> tuple[CriticalPoint, float] | None:
    """The first of 21 points of a sweep (``backbone_at(f)``, f from 0 to 1: the backbone
    there, x + i z, mm, and its nodes' arc lengths) that comes closer to an obstacle than the
    clearance *and* than where the sweep starts (by more than ``_RAMP_SLACK_MM``): its critical
    point and f; None when no point does."""
    start_mm = math.inf
    for f in np.linspace(0.0, 1.0, 21):
        Z, s_mm = backbone_at(float(f))
        cp = critical_point_xz(Z, s_mm, obstacles, 0.0)
        if cp is None:
            continue
        if f == 0.0:
            start_mm = cp.distance_mm
        if cp.distance_mm < min(clearance_mm, start_mm - _RAMP_SLACK_MM):
            return cp, float(f)
    return None


def interlock(
    step: Any,
    limits: LoopLimits,
    manip: Manipulator,
    obstacles: tuple[Obstacle, ...],
    heartbeat_age_s: float | None,
    tip_force_N: float | None = None,
) -> Interlock | None:
    """The first interlock a running tick's control ``step`` trips, in the module's order
    (``heartbeat_age_s``: the operator's, while running; None otherwise; ``tip_force_N``: the
    magnitude of the filtered tip-force estimate, None when there is none)."""
    lim, ctl = limits, manip.control
    err = float(np.hypot(step.error_mm[0], step.error_mm[2]))
    if err > lim.max_error_mm:
        return Interlock(
            C.TRACKING_ERROR, f"tracking error {err:.1f} mm above {lim.max_error_mm:g} mm"
        )
    q_meas = step.q if step.q_measured is None else step.q_measured
    bends = np.degrees(np.abs(q_meas[1:]))
    if np.any(bends >= ctl.max_bend_deg - lim.bend_margin_deg):
        return Interlock(
            C.BEND_RANGE,
            f"bend angle {float(np.max(bends)):.1f}° at its range ±{ctl.max_bend_deg:g}°",
        )
    ins = manip.insertion
    if not ins.min_mm - 1e-6 <= step.q[0] <= ins.max_mm + 1e-6:
        return Interlock(
            C.INSERTION_RANGE,
            f"insertion {step.q[0]:.1f} mm outside {ins.min_mm:g} … {ins.max_mm:g} mm",
        )
    cp = step.critical
    if cp is not None and cp.distance_mm < ctl.min_clearance_mm:
        return Interlock(
            C.CONTACT,
            f"contact: the backbone is {-cp.distance_mm:.1f} mm inside obstacle "
            f"{obstacle_name(obstacles, cp)} (s = {cp.s_mm:.0f} mm; clearance "
            f"{ctl.min_clearance_mm:g} mm)",
        )
    if tip_force_N is not None and tip_force_N > ctl.max_tip_force_N:
        return Interlock(
            C.TIP_FORCE,
            f"tip force {tip_force_N:.2f} N above {ctl.max_tip_force_N:g} N "
            "(control.max_tip_force_N)",
        )
    if heartbeat_age_s is not None and heartbeat_age_s > lim.heartbeat_timeout_s:
        return Interlock(C.HEARTBEAT, f"operator heartbeat lost ({heartbeat_age_s:.1f} s)")
    return None


def run_phase(path: TimedPath, t_s: float) -> Phase:
    """Where a running path is at ``t_s``: its first dwell, the path itself, its last dwell."""
    start = getattr(path, "dwell_start_s", 0.0)
    end = path.duration_s - getattr(path, "dwell_end_s", 0.0)
    if t_s < start:
        return "dwell"
    return "path" if t_s < end else "dwell"


def _trend_nm(samples: np.ndarray) -> np.ndarray:
    """Each column's least-squares linear trend across the rows, first row to last (nm)."""
    n = samples.shape[0]
    x = np.arange(n, dtype=float) - (n - 1) / 2.0
    slope = x @ (samples - samples.mean(axis=0)) / float(x @ x)
    return np.asarray(slope * (n - 1), dtype=float)
