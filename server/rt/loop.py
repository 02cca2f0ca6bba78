"""The real-time loop: read → sense → control → write at a fixed rate, with its lifecycle and
interlocks (README "Lifecycle"). Pure logic over the device roles; the worker process runs it.

Lifecycle (as ros2_control)::

    idle ──arm──► armed ──start──► running ──pause──► armed (trajectory time kept)
    running ──the path and its last dwell done──► done (the final pose held) ──reset──► idle

Armed, the set-points ramp from where the drives stand to the start pose (straight, at the
plan's insertion) at ``approach_mm_per_s``; start is refused until they are there.
    running / armed ──stop──► stopped (latched: set-points frozen, drives hold) ──reset──► idle
    any ──interlock or device fault──► fault (drives disabled) ──reset──► idle

Arm is refused when the ramp would sweep the backbone through an obstacle (the bends read off
the measured backbone, interpolated to straight), naming it.

Interlocks (checked every tick, in this order): a device fault; stale FBG data (no new sample
for ``stale_ms``, not counting time the loop itself was away: a tick more than two periods
after the last one means the loop's CPU was taken, the receiver's with it, and the samples sent
meanwhile are still unread) while armed or running; tracking error above ``max_error_mm``; a tendon
tension above ``max_tension_N``; a bend angle at its range (the *measured* bends in closed loop:
the command leads them by the friction offset); insertion outside its range; contact (the
fed-back backbone within ``control.min_clearance_mm`` of an obstacle, → stopped, naming the
obstacle and the depth); the operator's heartbeat older than ``heartbeat_timeout_s`` while
running. Each stops motion and says why (an ``event`` and the snapshot's ``reason``). Closer
than ε to an obstacle raises a ``proximity`` warning (once per approach), and an obstacle over
the shaft while idle an ``overlap`` warning.

Commands are queued and applied at the next tick boundary; a bad command is answered with an
error, never raised into the loop.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from core.controller import MODES, Controller
from core.errors import TendrilError
from core.fbg import LoopSensor
from core.fbg.stations import REASON_TEXT
from core.obstacles import CriticalPoint, Obstacle, critical_point_xz
from core.params import Manipulator
from core.planner import JointPlan
from core.reduced import ReducedModel
from core.tendons import TendonModel
from core.trajectory import TimedPath
from drivers.devices import Devices
from drivers.errors import DeviceFaultError

log = logging.getLogger(__name__)

__all__ = ["FBG_RAW_BYTES", "PHASES", "STATES", "LoopLimits", "RealtimeLoop"]

STATES = ("idle", "armed", "running", "done", "stopped", "fault")
# the samples' bytes per ``fbg`` message (float64 wavelengths + 2 int64 each; 25 samples of 13
# gratings): with the pickle's overhead a frame stays under PIPE_BUF (4096 bytes), so it is
# written whole or dropped and counted, never blocking
FBG_RAW_BYTES = 3000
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
PHASES = ("read", "sense", "control", "write")
#: the states each command is taken in (a command not listed is taken in every state: stop,
#: heartbeat, obstacles). The one copy of these rules: the loop enforces it, and ``GET
#: /api/ui`` gives it to the page (``op_states``), which enables its buttons by it.
_EDIT = ("idle", "armed", "stopped", "done")
OP_STATES: dict[str, tuple[str, ...]] = {
    "mode": _EDIT,
    "trajectory": _EDIT,
    "plan": _EDIT,
    "control": ("idle", "stopped"),
    "insertion": ("idle",),
    "arm": ("idle",),
    "start": ("armed",),
    "pause": ("running",),
    "reset": ("stopped", "fault", "done"),
    "home": ("idle",),
    "tare": ("idle",),
}
#: arm's ramp may pass an obstacle this much (mm) closer than where it starts, when it starts
#: within the clearance: the rigid-link shapes along the ramp wiggle by about this much
_RAMP_SLACK_MM = 0.25


@dataclass(frozen=True)
class LoopLimits:
    """The loop's interlock bounds (the manipulator's own limits come from its config)."""

    max_error_mm: float = 15.0
    stale_ms: float = 50.0
    heartbeat_timeout_s: float = 2.0
    bend_margin_deg: float = 0.5  # at max_bend_deg − margin a bend counts as at its range
    approach_mm_per_s: float = 5.0  # armed: tendon and stage set-points to the start pose


@dataclass(frozen=True)
class Interlock:
    """Why a run was stopped by the loop itself: ``cause`` (a code the software decides on),
    ``message`` (for people) and the state it leaves, ``stopped`` (set-points held, drives on:
    a lost operator, a contact to back out of) or ``fault`` (drives off)."""

    cause: str  # tracking_error | tension | bend_range | insertion_range | contact | heartbeat
    message: str

    @property
    def state(self) -> str:
        return "stopped" if self.cause in ("heartbeat", "contact") else "fault"


class RealtimeLoop:
    """One loop over ``devices``. ``emit(kind, payload)`` sends a snapshot (``"tick"``), an
    ``"event"`` or a command ``"reply"`` to the server side; it must not block."""

    def __init__(
        self,
        manip: Manipulator,
        devices: Devices,
        emit: Callable[[str, dict[str, Any]], None],
        limits: LoopLimits | None = None,
        reopen: Callable[[], Devices] | None = None,
    ) -> None:
        self.manip = manip
        self.dev = devices
        #: opens the devices anew (the worker's): a reset after a device died uses it
        self._reopen = reopen
        self._last_snap: dict[str, Any] | None = None
        self.emit = emit
        self.limits = limits or LoopLimits()
        self.rate_hz = manip.control.rate_hz
        self.period_ns = int(1e9 / self.rate_hz)
        self.sensor = LoopSensor(manip, planar=True)
        self.state = "idle"
        self.reason = ""
        self.mode = "cl"
        self.path: TimedPath | None = None
        self.obstacles: tuple[Obstacle, ...] = ()
        self.ctl: Controller | None = None
        self.plan: JointPlan | None = None  # planned joints (the console plans, off the loop)
        self.t_run_s = 0.0
        self._meas: Any = None  # the newest measured backbone (x + i z)
        self._near: set[str] = set()  # obstacles within ε (proximity warned once per approach)
        self.insertion_mm = self._start_insertion_mm = manip.insertion.min_mm
        self._tendon_model = TendonModel(manip)
        self._start_pull: tuple[TendonModel, np.ndarray] | None = None
        self.tick_count = 0
        self.overruns = 0
        #: the loop's clock: the time the running tick was given (``tick(now_ns)``); each
        #: decision of a tick, and of the commands it applies, reads this, not the wall clock
        self.now_ns = time.monotonic_ns()
        self.last_heartbeat_ns = self.now_ns
        self.pull_in_mm = np.zeros(sum(len(s.tendons) for s in manip.segments))
        self.commands: deque[dict[str, Any]] = deque()
        self.recent_wavelengths: deque[tuple[float, ...]] = deque(maxlen=200)
        self._last_sample_seq = -1
        self._last_sample_ns = self.now_ns
        self._last_start_ns = 0
        self.away_ns = 0  # total: each gap between ticks beyond 2 periods, less one period
        self._away_at_sample_ns = 0  # away_ns when the last new FBG sample was taken
        self.phase_ns = dict.fromkeys(PHASES, 0)
        self._busy_ns = 0
        self._model_every = max(1, round(self.rate_hz / 100.0))
        self._model: ReducedModel | None = None
        self._dropped: dict[int, int] = {}  # station → reason, dropped within this second
        self._dropped_said: dict[int, int] = {}  # what the last ``sensing`` event said

    # --- commands (applied at tick boundaries) -------------------------------------------------
    def submit(self, cmd: dict[str, Any]) -> None:
        self.commands.append(cmd)

    def _reply(self, cmd: dict[str, Any], error: str | None = None, **data: Any) -> None:
        self.emit(
            "reply",
            {"id": cmd.get("id"), "ok": error is None, "error": error, "state": self.state, **data},
        )

    def _event(self, kind: str, message: str, severity: str = "info") -> None:
        self.emit(
            "event",
            {
                "kind": kind,
                "message": message,
                "severity": severity,
                "stamp_ns": time.monotonic_ns(),
            },
        )

    def _need(self, *states: str) -> None:
        if self.state not in states:
            raise _Refused(f"needs state {' or '.join(states)} (now {self.state})", "wrong_state")

    def _apply(self, cmd: dict[str, Any]) -> None:
        op = cmd.get("op")
        try:
            handler = getattr(self, f"_cmd_{op}", None)
            if handler is None:
                raise _Refused(f"unknown command {op!r}", "unknown_command")
            if op in OP_STATES:
                self._need(*OP_STATES[op])
            data = handler(cmd) or {}
        except (_Refused, TendrilError, ValueError) as e:
            self._reply(cmd, str(e), code=e.code if isinstance(e, _Refused) else "refused")
            return
        self._reply(cmd, None, **data)
        if op != "heartbeat":
            self._event("command", f"{op} applied")

    def _cmd_heartbeat(self, cmd: dict[str, Any]) -> None:
        self.last_heartbeat_ns = self.now_ns

    def _cmd_mode(self, cmd: dict[str, Any]) -> None:
        mode = cmd["mode"]
        if mode not in MODES:
            raise _Refused(f"mode must be one of {', '.join(MODES)}")
        self.mode = mode
        self.ctl = None

    def _cmd_trajectory(self, cmd: dict[str, Any]) -> None:
        self.path = cmd["path"]
        self.plan = cmd.get("plan")
        self.t_run_s = 0.0
        self.ctl = None

    def _cmd_plan(self, cmd: dict[str, Any]) -> None:
        """The planned joints for the present path, obstacles and start (None: no plan)."""
        self.plan = cmd.get("plan")
        if self.ctl is not None:
            self.ctl.plan = self.plan

    def _cmd_obstacles(self, cmd: dict[str, Any]) -> None:
        self.obstacles = tuple(cmd["obstacles"])
        if self.ctl is not None:
            self.ctl.obstacles = self.obstacles

    def _cmd_control(self, cmd: dict[str, Any]) -> None:
        """New controller settings (a scenario's gain, avoidance, limits); not the rate."""
        new = cmd["control"]
        if new.rate_hz != self.manip.control.rate_hz:
            raise _Refused("the loop rate is fixed while the loop runs (edit the configuration)")
        self.manip = replace(self.manip, control=new)
        self._tendon_model = TendonModel(self.manip)
        self._model = None  # the links may have changed
        self.ctl = None

    def _cmd_insertion(self, cmd: dict[str, Any]) -> None:
        ins = self.manip.insertion
        q1 = float(cmd["insertion_mm"])
        if not ins.min_mm <= q1 <= ins.max_mm:
            raise _Refused(f"insertion_mm must be within {ins.min_mm} … {ins.max_mm}")
        self.insertion_mm = self._start_insertion_mm = q1

    def _cmd_arm(self, cmd: dict[str, Any]) -> None:
        if self.path is None:
            raise _Refused("no trajectory: send one before arming")
        self._fresh_or_refuse()
        self._ramp_or_refuse()
        self.dev.tendons.enable()
        self.dev.stage.enable()
        # the ramp to the start pose starts where the drives stand
        self.pull_in_mm = self.dev.tendons.positions_mm()
        self.insertion_mm = float(self.dev.stage.positions_mm()[0])
        self.last_heartbeat_ns = self.now_ns
        self.ctl = None
        self.state, self.reason = "armed", ""

    def _start_pose(self) -> tuple[np.ndarray, float]:
        """The straight start pose's tendon pull-ins (computed once per tendon model: the arm
        ramp and the armed snapshot ask every tick, ~13 µs each) and insertion."""
        cached = self._start_pull
        if cached is None or cached[0] is not self._tendon_model:
            n_seg = len(self.manip.segments)
            pull = self._tendon_model.for_planar_bends([0.0] * n_seg).pull_in_mm
            cached = self._start_pull = (self._tendon_model, np.asarray(pull, dtype=float))
        return cached[1], self._start_insertion_mm

    def _ramp_gap_mm(self) -> float:
        """The set-points' largest distance (mm) to the start pose (the arm ramp's to-go)."""
        pull, q1 = self._start_pose()
        return max(float(np.max(np.abs(self.pull_in_mm - pull))), abs(self.insertion_mm - q1))

    def _cmd_start(self, cmd: dict[str, Any]) -> None:
        if self.ctl is None:
            gap = self._ramp_gap_mm()
            if gap > _AT_START_MM:
                raise _Refused(
                    f"still moving to the start pose ({gap:.2f} mm to go)", "still_moving"
                )
            assert self.path is not None
            self.ctl = Controller(self.manip, self.mode, self.obstacles, plan=self.plan)
            q0 = np.zeros(self.ctl.model.n_q)
            q0[0] = self._start_insertion_mm
            self.ctl.reset(q0)
            self.t_run_s = 0.0
        self.last_heartbeat_ns = self.now_ns
        self.state = "running"

    def _cmd_pause(self, cmd: dict[str, Any]) -> None:
        self.state = "armed"

    def _cmd_stop(self, cmd: dict[str, Any]) -> None:
        if self.state in ("armed", "running", "done"):
            self._stop("stopped", str(cmd.get("reason") or "operator stop"))

    def _cmd_reset(self, cmd: dict[str, Any]) -> None:
        try:
            for role in (self.dev.tendons, self.dev.stage):
                role.disable()
                role.reset_faults()
            self.dev.strain.check()
        except DeviceFaultError as e:
            if self._reopen is None:
                raise
            # a device is gone (its process died, a bus broke): close them all and open them
            # anew (the simulated testbed restarts with them); motion is stopped meanwhile
            log.warning("reset: %s; opening the devices anew", e)
            with contextlib.suppress(Exception):
                self.dev.close()
            self.dev = self._reopen()
            self.dev.strain.layout = self.manip.fbg  # the tare's λ₀ stays
            self._last_sample_ns = self.now_ns
            self._event("devices", f"devices reopened after: {e}", "warning")
        self.ctl = None
        self.t_run_s = 0.0
        self.state, self.reason = "idle", ""

    def _cmd_home(self, cmd: dict[str, Any]) -> dict[str, Any]:
        self.dev.tendons.home()
        self.dev.stage.home()
        return {"positions_mm": self.dev.tendons.positions_mm().tolist()}

    def _cmd_tare(self, cmd: dict[str, Any]) -> dict[str, Any]:
        """Reference wavelengths λ₀ := the mean of the last samples (manipulator straight)."""
        if len(self.recent_wavelengths) < 10:
            raise _Refused("tare needs at least 10 recent FBG samples")
        self._fresh_or_refuse()
        samples = np.array(self.recent_wavelengths)
        gone = np.flatnonzero(np.isnan(samples).any(axis=0))
        if gone.size:
            raise _Refused(
                f"grating {int(gone[0])} has readings held back as implausible (outside its "
                "window around λ₀): a tare needs every grating"
            )
        lam = np.mean(samples, axis=0)
        fbg = self.manip.fbg
        # a tare moves λ₀ by what temperature and a residual bend shift: not by nanometres,
        # and not from a sample stream that scatters (the shaft moving, a spoofed sender)
        old = np.asarray(fbg.reference_wavelengths_nm, dtype=float)
        if len(old) == fbg.grating_count and len(lam) >= len(old):
            shift = np.abs(lam[: len(old)] - old)
            k = int(np.argmax(shift))
            if shift[k] > TARE_MAX_SHIFT_NM:
                raise _Refused(
                    f"grating {k} reads {lam[k]:.3f} nm, {shift[k]:.2f} nm from its λ₀ "
                    f"{old[k]:.3f} (more than {TARE_MAX_SHIFT_NM:g} nm: not straight, or not "
                    "this fibre)"
                )
        spread = float(np.max(np.std(samples, axis=0)))
        if spread > TARE_MAX_SPREAD_NM:
            raise _Refused(
                f"the samples scatter by {spread * 1000:.0f} pm (more than "
                f"{TARE_MAX_SPREAD_NM * 1000:.0f} pm): the shaft is moving"
            )
        drift = _trend_nm(samples)
        k = int(np.argmax(np.abs(drift)))
        if abs(drift[k]) > TARE_MAX_DRIFT_NM:
            raise _Refused(
                f"grating {k} drifts by {drift[k] * 1000:+.0f} pm over the last "
                f"{len(samples)} samples (more than {TARE_MAX_DRIFT_NM * 1000:.0f} pm): the "
                "shaft is still settling; tare when it is at rest",
                "settling",
            )
        n = fbg.grating_count
        new = replace(fbg, reference_wavelengths_nm=tuple(float(x) for x in lam[:n]))
        if len(lam) > n:
            new = replace(new, temperature_reference_nm=float(lam[n]))
        self.manip = replace(self.manip, fbg=new)
        self.dev.strain.layout = new
        self.sensor = LoopSensor(self.manip, planar=True)
        return {
            "reference_wavelengths_nm": list(new.reference_wavelengths_nm),
            "temperature_reference_nm": new.temperature_reference_nm if len(lam) > n else None,
        }

    def _say_dropped(self) -> None:
        """Once a second: an event when the FBG stations dropped within it (a grating held
        back, out of range, a misfit) differ from what the last one said."""
        now, self._dropped = self._dropped, {}
        if now == self._dropped_said:
            return
        self._dropped_said = now
        if not now:
            self._event("sensing", "every FBG station reads again")
            return
        st = self.manip.fbg.stations_mm
        text = "; ".join(
            f"station {k + 1} ({st[k]:g} mm): {REASON_TEXT.get(r, 'dropped')}"
            for k, r in sorted(now.items())
        )
        self._event("sensing", f"FBG stations dropped (shape from the others): {text}", "warning")

    def _ramp_or_refuse(self) -> None:
        """Refuse to arm when the ramp to the start pose would sweep the backbone through an
        obstacle: the bends read off the measured backbone, interpolated to straight with the
        insertion to its start (as the ramp moves the set-points), checked at 21 points.

        A shaft left within the clearance (stopped beside an obstacle; or its rigid-link
        approximation, which is not the measured curve, reads it so) may arm when the ramp
        takes it away: refused is a ramp that comes closer than the clearance *and* closer
        than where it starts (by more than ``_RAMP_SLACK_MM``)."""
        if not self.obstacles or self._meas is None:
            return
        model = self._check_model()
        Zb = self._meas
        bends = model.bends_from_xz(Zb, self.sensor.s_nodes_mm)
        q1_now = float(Zb[0].imag)
        clearance = self.manip.control.min_clearance_mm
        start_mm = math.inf
        for f in np.linspace(0.0, 1.0, 21):
            q = np.array(
                [q1_now + f * (self._start_insertion_mm - q1_now)] + [(1.0 - f) * b for b in bends]
            )
            Z = model.planar_xz(q)
            cp = critical_point_xz(Z, model.s_joints, self.obstacles, 0.0)
            if cp is None:
                continue
            if f == 0.0:
                start_mm = cp.distance_mm
            if cp.distance_mm < min(clearance, start_mm - _RAMP_SLACK_MM):
                raise _Refused(
                    f"the ramp to the start pose would sweep the backbone through obstacle "
                    f"{_name(self.obstacles, cp)} ({-cp.distance_mm:.1f} mm deep, {100 * f:.0f} % "
                    "of the way): move the obstacle first"
                )

    def _check_model(self) -> ReducedModel:
        """The controller's rigid-link model for checks outside a run (built when first asked)."""
        if self._model is None:
            self._model = ReducedModel(self.manip, self.manip.control.links)
        return self._model

    def _fresh_or_refuse(self) -> None:
        age_ms = (self.now_ns - self._last_sample_ns) / 1e6
        if age_ms > self.limits.stale_ms:
            raise _Refused(f"FBG data stale ({age_ms:.0f} ms old)")

    # --- lifecycle -----------------------------------------------------------------------------
    def _stop(self, state: str, reason: str) -> None:
        """Stop motion: ``stopped`` holds the last set-points; ``fault`` disables the drives."""
        self.state, self.reason = state, reason
        self._event(state, reason, "warning" if state == "stopped" else "error")
        if state == "fault":
            for role in (self.dev.tendons, self.dev.stage):
                with contextlib.suppress(DeviceFaultError):  # already off; the fault is reported
                    role.disable()

    def _interlocks(self, step: Any) -> Interlock | None:
        lim, ctl = self.limits, self.manip.control
        err = float(np.hypot(step.error_mm[0], step.error_mm[2]))
        if err > lim.max_error_mm:
            return Interlock(
                "tracking_error", f"tracking error {err:.1f} mm above {lim.max_error_mm:g} mm"
            )
        t_max = float(np.max(step.tendons.tension_N))
        if t_max > ctl.max_tension_N + 1e-9:
            return Interlock(
                "tension", f"tendon tension {t_max:.1f} N above {ctl.max_tension_N:g} N"
            )
        q_meas = step.q if step.q_measured is None else step.q_measured
        bends = np.degrees(np.abs(q_meas[1:]))
        if np.any(bends >= ctl.max_bend_deg - lim.bend_margin_deg):
            return Interlock(
                "bend_range",
                f"bend angle {float(np.max(bends)):.1f}° at its range ±{ctl.max_bend_deg:g}°",
            )
        ins = self.manip.insertion
        if not ins.min_mm - 1e-6 <= step.q[0] <= ins.max_mm + 1e-6:
            return Interlock(
                "insertion_range",
                f"insertion {step.q[0]:.1f} mm outside {ins.min_mm:g} … {ins.max_mm:g} mm",
            )
        cp = step.critical
        if cp is not None and cp.distance_mm < ctl.min_clearance_mm:
            return Interlock(
                "contact",
                f"contact: the backbone is {-cp.distance_mm:.1f} mm inside obstacle "
                f"{_name(self.obstacles, cp)} (s = {cp.s_mm:.0f} mm; clearance "
                f"{ctl.min_clearance_mm:g} mm)",
            )
        if self.state == "running":
            hb_s = (self.now_ns - self.last_heartbeat_ns) / 1e9
            if hb_s > lim.heartbeat_timeout_s:
                return Interlock("heartbeat", f"operator heartbeat lost ({hb_s:.1f} s)")
        return None

    def _approach(self) -> None:
        """Armed: one tick's step of the set-points toward the start pose."""
        pull, q1 = self._start_pose()
        step = self.limits.approach_mm_per_s / self.rate_hz
        self.pull_in_mm = self.pull_in_mm + np.clip(pull - self.pull_in_mm, -step, step)
        self.insertion_mm += float(np.clip(q1 - self.insertion_mm, -step, step))

    # --- one tick --------------------------------------------------------------------------------
    def tick(self, now_ns: int) -> None:
        self.now_ns = now_ns
        while self.commands:
            self._apply(self.commands.popleft())
        t0 = time.monotonic_ns()
        if self._last_start_ns and now_ns - self._last_start_ns > 2 * self.period_ns:
            self.away_ns += now_ns - self._last_start_ns - self.period_ns
        snap: dict[str, Any] = {"tick": self.tick_count, "stamp_ns": now_ns}
        strain = None
        feedback_mm: list[float] = []
        tension_fb: list[float] = []
        try:
            fb = self.dev.tendons.feedback() + self.dev.stage.feedback()
            feedback_mm = [f.position_mm for f in fb]
            tension_fb = [f.tension_N for f in fb[:-1]]
            self._emit_raw(now_ns)
            got = self.dev.strain.latest_strain_ue()
            if got is not None:
                sample, strain = got
                if sample.sequence != self._last_sample_seq:
                    self._last_sample_seq = sample.sequence
                    self._last_sample_ns = now_ns
                    self._away_at_sample_ns = self.away_ns
                    snap["fbg_stamp_ns"] = sample.stamp_ns
                    snap["wavelengths_nm"] = list(sample.wavelengths_nm)  # raw, this sample
                self.recent_wavelengths.append(sample.wavelengths_nm)
        except DeviceFaultError as e:
            if self.state != "fault":
                self._stop("fault", str(e))
        t1 = time.monotonic_ns()
        meas = None
        if strain is not None:
            meas = self.sensor.points_xz(
                strain, self.insertion_mm if self.ctl is None else float(self.ctl.q[0])
            )
            self._meas = meas
            sensor = self.sensor
            if sensor.last_dropped:
                self._dropped.update(zip(sensor.last_dropped, sensor.last_reasons, strict=True))
        if self.tick_count % max(1, round(self.rate_hz)) == 0:
            self._say_dropped()
        t2 = time.monotonic_ns()
        stale_ms = (now_ns - self._last_sample_ns) / 1e6
        away_ms = (self.away_ns - self._away_at_sample_ns) / 1e6  # of it, the loop away
        if self.state in ("armed", "running") and stale_ms - away_ms > self.limits.stale_ms:
            stale = f"FBG data stale ({stale_ms:.0f} ms without a new sample"
            stale += f", {away_ms:.0f} ms of it the loop away)" if away_ms else ")"
            self._stop("fault", stale)
        step = None
        if self.state == "running" and self.ctl is not None and self.path is not None:
            x, v = self.path.at(self.t_run_s)
            feed = None if self.mode == "ol" else meas
            step = self.ctl.step_xz(self.t_run_s, x, v, feed, self.sensor.s_nodes_mm)
            why = self._interlocks(step)
            if why is not None:
                self._stop(why.state, why.message)
            else:
                self.pull_in_mm = step.tendons.pull_in_mm
                self.insertion_mm = float(step.q[0])
                if self.t_run_s + 0.5 / self.rate_hz >= self.path.duration_s:
                    # the path and its last dwell are done: hold the pose (t, and with it
                    # the obstacles' timed motion, stops here)
                    self.state, self.reason = "done", ""
                    self._event(
                        "completed",
                        f"run completed: {self.path.length_mm:.0f} mm in {self.t_run_s:.1f} s",
                    )
                else:
                    self.t_run_s += 1.0 / self.rate_hz
        if self.state == "armed" and self.ctl is None:
            self._approach()
        t3 = time.monotonic_ns()
        # the drives' cycle (can.cycle_divider): set-points every cycle_every ticks
        if (
            self.state in ("armed", "running", "done", "stopped")
            and self.tick_count % self.dev.cycle_every == 0
        ):
            try:
                self.dev.tendons.command(self.pull_in_mm.tolist())
                self.dev.stage.command([self.insertion_mm])
            except DeviceFaultError as e:
                self._stop("fault", str(e))
        t4 = time.monotonic_ns()
        self.phase_ns = {"read": t1 - t0, "sense": t2 - t1, "control": t3 - t2, "write": t4 - t3}
        period = now_ns - self._last_start_ns if self._last_start_ns else self.period_ns
        self._last_start_ns = now_ns
        if period > 1.5 * self.period_ns:
            self.overruns += 1
        snap.update(self._snapshot(meas, step, feedback_mm, tension_fb, period, stale_ms))
        if strain is not None:
            snap["strain_ue"] = strain.tolist()  # per grating, µε (tared λ₀)
        snap["busy_ms"] = self._busy_ns / 1e6  # the previous tick, start to after its emit
        self.tick_count += 1
        self.emit("tick", snap)
        self._last_snap = snap
        self._busy_ns = time.monotonic_ns() - now_ns

    def emit_state(self, now_ns: int) -> None:
        """A snapshot of the lifecycle alone (the last whole one with the state, reason and
        stamp of now): what the worker sends when a tick itself failed, so that the server
        never shows a state the loop has left."""
        base = self._last_snap or {
            "mode": self.mode,
            "t_run_s": self.t_run_s,
            "period_ms": self.period_ns / 1e6,
            "exec_ms": dict(self.phase_ns),
            "overruns": self.overruns,
            "fbg_age_ms": 0.0,
            "pull_in_mm": [float(x) for x in self.pull_in_mm],
            "insertion_mm": self.insertion_mm,
            "feedback_mm": [],
            "tension_feedback_N": [],
        }
        self.tick_count += 1
        snap = {
            **base,
            "tick": self.tick_count,
            "stamp_ns": now_ns,
            "state": self.state,
            "reason": self.reason,
        }
        self.emit("tick", snap)
        self._last_snap = snap

    def _emit_raw(self, now_ns: int) -> None:
        """Every sample received since the last tick, for the full-rate ``/fbg/raw`` channel,
        in chunks whose frames stay under the pipe's atomic write (``FBG_RAW_BYTES``). A few
        samples go as lists (3.5 µs to pickle one, against 39 µs as numpy); many as numpy
        columns, which pickle as flat buffers and unpickle in the server in half the time
        (17 against 38 µs for 50), where a 5 kHz interrogator's samples competed with the
        telemetry for the server's core. orjson writes both as the same JSON."""
        raw = self.dev.strain.drain()
        if not raw:
            return
        seq: Any = [x.sequence for x in raw]
        stamps: Any = [x.stamp_ns for x in raw]
        lam: Any = [x.wavelengths_nm for x in raw]
        if len(raw) > 10:
            # uint64, as on the wire: any sequence number or stamp a sender can put there fits
            seq, stamps = np.array(seq, dtype=np.uint64), np.array(stamps, dtype=np.uint64)
            lam = np.array(lam, dtype=np.float64)
        n = max(1, FBG_RAW_BYTES // (8 * (len(raw[0].wavelengths_nm) + 2)))  # per message
        for k in range(0, len(raw), n):
            self.emit(
                "fbg",
                {
                    "tick": self.tick_count,
                    "stamp_ns": now_ns,
                    "sequence": seq[k : k + n],
                    "sample_stamp_ns": stamps[k : k + n],
                    "wavelengths_nm": lam[k : k + n],
                },
            )

    def _snapshot(
        self,
        meas: Any,
        step: Any,
        feedback_mm: list[float],
        tension_fb: list[float],
        period_ns: int,
        stale_ms: float,
    ) -> dict[str, Any]:
        ctl = self.ctl
        out: dict[str, Any] = {
            "state": self.state,
            "reason": self.reason,
            "mode": self.mode,
            "t_run_s": self.t_run_s,
            "period_ms": period_ns / 1e6,
            "exec_ms": {k: v / 1e6 for k, v in self.phase_ns.items()},
            "overruns": self.overruns,
            "fbg_age_ms": stale_ms,
            "pull_in_mm": [float(x) for x in self.pull_in_mm],
            "insertion_mm": self.insertion_mm,
            "feedback_mm": feedback_mm,
            "tension_feedback_N": tension_fb,
        }
        if meas is not None:
            out["measured_xz"] = np.column_stack([meas.real, meas.imag]).tolist()
            force = self.sensor.axial_force_N()  # E·A·ε₀ at the distal station (§VI-D)
            out["axial_force_N"] = force if math.isfinite(force) else None
        if ctl is not None:
            out["bend_deg"] = np.degrees(ctl.q[1:]).tolist()
            # the model backbone at ≤ 100 Hz (one more forward kinematics per tick otherwise)
            if self.tick_count % self._model_every == 0:
                Z = ctl.model.planar_xz(ctl.q)
                out["model_xz"] = np.column_stack([Z.real, Z.imag]).tolist()
        if self.path is not None:
            out["duration_s"] = self.path.duration_s
        if self.state == "armed":
            if self.ctl is None:  # the arm ramp: how far the set-points are from the start pose
                out["ramp_mm_to_go"] = togo = self._ramp_gap_mm()
                out["phase"] = "ramp" if togo > _AT_START_MM else "ready"
            else:
                out["paused"] = True
                out["phase"] = "paused"
        elif self.state == "running" and self.path is not None:
            out["phase"] = _run_phase(self.path, self.t_run_s)
        elif self.state == "done":
            out["phase"] = "done"
        if self.tick_count % max(1, round(self.rate_hz)) == 0:
            out["trust"] = self.dev.trust_counters()  # once a second: the receivers' drops
        if step is not None and step.q_measured is not None and self.mode != "ol":
            out["bend_measured_deg"] = np.degrees(step.q_measured[1:]).tolist()
        if step is not None:
            out.update(
                reference_mm=[float(step.reference_mm[0]), float(step.reference_mm[2])],
                tip_mm=[float(step.tip_mm[0]), float(step.tip_mm[2])],
                error_mm=[float(step.error_mm[0]), float(step.error_mm[2])],
                tension_N=[float(t) for t in step.tendons.tension_N],
                avoidance=bool(step.avoidance_active),
            )
        cp = None
        if step is not None and step.critical is not None and self.mode != "ol":
            cp = step.critical  # on the measured backbone
        elif meas is not None and self.obstacles:
            cp = critical_point_xz(meas, self.sensor.s_nodes_mm, self.obstacles, self.t_run_s)
        if cp is not None:
            self._warn_proximity(cp)
            out["obstacle_distance_mm"] = float(cp.distance_mm)
            out["critical_mm"] = [float(cp.point_mm[0]), float(cp.point_mm[2])]
            out["d0_mm"] = [float(cp.d0_mm[0]), float(cp.d0_mm[2])]  # surface → backbone
        return out

    def _warn_proximity(self, cp: CriticalPoint) -> None:
        """A warning once per approach closer than ε (armed, running, done), and once per
        obstacle lying over the shaft while idle."""
        eps = self.manip.control.avoidance_distance_mm
        name = _name(self.obstacles, cp)
        d = float(cp.distance_mm)
        if self.state == "idle":
            key = f"overlap {name}"
            if d < 0.0 and key not in self._near:
                self._near.add(key)
                self._event(
                    "overlap",
                    f"obstacle {name} lies over the shaft ({-d:.1f} mm deep): move it before "
                    "arming",
                    "warning",
                )
            elif d > 1.0:
                self._near.discard(key)
            return
        if d < eps and name not in self._near:
            self._near.add(name)
            self._event(
                "proximity", f"backbone {d:.1f} mm from obstacle {name} (ε {eps:g} mm)", "warning"
            )
        elif d > eps + 1.0:
            self._near.discard(name)


#: the arm ramp is at the start pose once every set-point is within this of it (mm)
_AT_START_MM = 1e-3


def _run_phase(path: Any, t_s: float) -> str:
    """Where a running path is at ``t_s``: its first dwell, the path itself, its last dwell."""
    start = getattr(path, "dwell_start_s", 0.0)
    end = path.duration_s - getattr(path, "dwell_end_s", 0.0)
    if t_s < start:
        return "dwell"
    return "path" if t_s < end else "dwell"


def _name(obstacles: tuple[Obstacle, ...], cp: CriticalPoint) -> str:
    """An obstacle's name for a message (its index when it has none)."""
    ob = obstacles[cp.index] if 0 <= cp.index < len(obstacles) else None
    return repr(ob.name) if ob is not None and ob.name else f"#{cp.index}"


def _trend_nm(samples: np.ndarray) -> np.ndarray:
    """Each column's least-squares linear trend across the rows, first row to last (nm)."""
    n = samples.shape[0]
    x = np.arange(n, dtype=float) - (n - 1) / 2.0
    slope = x @ (samples - samples.mean(axis=0)) / float(x @ x)
    return np.asarray(slope * (n - 1), dtype=float)


#: what a refused command's reply says in ``code`` (the server decides on it, never on text)
REFUSAL_CODES = ("wrong_state", "still_moving", "settling", "refused", "unknown_command")


class _Refused(Exception):  # noqa: N818 - internal: a command refused in this state
    def __init__(self, message: str, code: str = "refused") -> None:
        super().__init__(message)
        if code not in REFUSAL_CODES:
            raise ValueError(f"refusal code {code!r} is not one of REFUSAL_CODES")
        self.code = code
