"""The loop's telemetry: the snapshot of one tick (:class:`~server.rt.protocol.Snapshot`),
the full-rate FBG samples, the proximity, overlap, contact and dropped-station warnings.

:class:`LoopTelemetry` is a part the loop holds (``loop.telemetry``), not a base class: it
reads the loop through :class:`LoopView` (what it may read, typed; ``RealtimeLoop`` is one)
and keeps its own state (the last snapshot, the decimation, the warnings said)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from core.controller import Controller, Mode
from core.fbg import LoopSensor
from core.fbg.stations import REASON_TEXT
from core.force import ForceEstimate
from core.obstacles import CriticalPoint, Obstacle, critical_point_xz, obstacle_name
from core.params import Manipulator
from core.planar import xz, xz_points
from core.trajectory import TimedPath
from drivers.devices import Devices
from server.rt.checks import run_phase
from server.rt.envelope import FbgOut, LoopMessage, StatsOut, TickOut
from server.rt.protocol import (
    SNAPSHOT_HZ_MAX,
    EventKind,
    InterlockCause,
    LoopState,
    PhaseTimes,
    Snapshot,
    StatsRow,
)

__all__ = ["FBG_RAW_BYTES", "LoopTelemetry"]

#: the samples' bytes per ``fbg`` message (float64 wavelengths + 2 int64 each; 25 samples of 13
#: gratings): with the pickle's overhead a frame stays under PIPE_BUF (4096 bytes), so it is
#: written whole or dropped and counted, never blocking
FBG_RAW_BYTES = 3000
#: the arm ramp is at the start pose once every set-point is within this of it (mm)
AT_START_MM = 1e-3


def _ms(phase_ns: dict[str, int]) -> PhaseTimes:
    return {
        "read": phase_ns["read"] / 1e6,
        "sense": phase_ns["sense"] / 1e6,
        "control": phase_ns["control"] / 1e6,
        "write": phase_ns["write"] / 1e6,
    }


class LoopView(Protocol):
    """What the telemetry reads of the loop (and the two things it asks of it)."""

    manip: Manipulator
    dev: Devices
    sensor: LoopSensor
    state: LoopState
    reason: str
    mode: Mode
    ctl: Controller | None
    path: TimedPath | None
    obstacles: tuple[Obstacle, ...]
    t_run_s: float
    rate_hz: float
    period_ns: int
    phase_ns: dict[str, int]
    overruns: int
    tick_count: int
    pull_in_mm: np.ndarray
    insertion_mm: float
    force: ForceEstimate | None
    cause: InterlockCause | None

    @property
    def straightening(self) -> bool: ...
    @property
    def manual_kind(self) -> str | None: ...

    def ramp_gap_mm(self) -> float: ...

    def event(
        self, kind: EventKind | LoopState, message: str, severity: str = "info", cause: str = ""
    ) -> None: ...


class LoopTelemetry:
    """What the loop reports: built with the loop it reports on (``view``) and the pipe's
    ``emit``."""

    def __init__(self, view: LoopView, emit: Callable[[LoopMessage], None]) -> None:
        self.loop = view
        self.emit = emit
        #: the last snapshot published (the lifecycle a failed tick publishes again)
        self.last_snap: Snapshot | None = None
        #: the model backbone every this many ticks (≤ 100 Hz)
        self.model_every = max(1, round(view.rate_hz / 100.0))
        #: the whole snapshot every this many ticks (SNAPSHOT_HZ_MAX); each tick's StatsRow
        self.snap_every = max(1, round(view.rate_hz / SNAPSHOT_HZ_MAX))
        self._rows: list[StatsRow] = []
        self._near: set[str] = set()  # obstacles within ε (proximity warned once per approach)
        #: station → reason, dropped within this second (the loop adds, a second's end says)
        self.dropped: dict[int, int] = {}
        self._dropped_said: dict[int, int] = {}  # what the last ``sensing`` event said
        self._contact_said = False

    def publish(self, snap: Snapshot) -> None:
        """This tick to the server: its :class:`StatsRow` always; the whole snapshot every
        tick up to :data:`SNAPSHOT_HZ_MAX`, above every n-th tick and at every change of state,
        reason, mode or phase (so the lifecycle the server sees is complete). Above, the
        rows go in columns every n ticks, before the snapshot that follows them."""
        every = self.snap_every
        last = self.last_snap
        changed = last is None or any(
            snap.get(k) != last.get(k) for k in ("state", "reason", "mode", "phase")
        )
        if every == 1:
            self.emit(TickOut(snap))
        else:
            self._rows.append(self._stats_row(snap))
            whole = changed or self.loop.tick_count % every == 0
            if whole or len(self._rows) >= every:
                rows, self._rows = self._rows, []
                self.emit(StatsOut(rows))
            if whole:
                snap["decimation"] = every
                self.emit(TickOut(snap))
        self.last_snap = snap

    def _stats_row(self, snap: Snapshot) -> StatsRow:
        row: StatsRow = {
            "tick": snap["tick"],
            "stamp_ns": snap["stamp_ns"],
            "period_ms": snap["period_ms"],
            "exec_ms": snap["exec_ms"],
            "overruns": snap["overruns"],
            "fbg_age_ms": snap["fbg_age_ms"],
            "state": snap["state"],
            "mode": snap["mode"],
            "t_run_s": snap["t_run_s"],
            "dropped_messages": int(getattr(self.emit, "drops", 0)),
        }
        if "busy_ms" in snap:
            row["busy_ms"] = snap["busy_ms"]
        if "reference_mm" in snap:
            row["reference_mm"] = snap["reference_mm"]
        xz = snap.get("measured_xz")
        if xz:
            row["measured_tip_mm"] = xz[-1]
        if "obstacle_distance_mm" in snap:
            row["obstacle_distance_mm"] = snap["obstacle_distance_mm"]
        return row

    def emit_state(self, now_ns: int) -> None:
        """A snapshot of the lifecycle alone (the last whole one with the state, reason and
        stamp of now): what the worker sends when a tick itself failed, so that the server
        never shows a state the loop has left."""
        base = self.last_snap or self._required(now_ns, self.loop.period_ns, 0.0, [], [])
        snap = base.copy()
        snap["tick"], snap["stamp_ns"] = self.loop.tick_count, now_ns
        snap["state"], snap["reason"] = self.loop.state, self.loop.reason
        snap.pop("cause", None)
        if self.loop.cause is not None:
            snap["cause"] = self.loop.cause
        self.publish(snap)  # its row too (above 100 Hz): no gap in /loop/stats

    def emit_raw(self, now_ns: int) -> None:
        """Every sample received since the last tick, for the full-rate ``/fbg/raw`` channel,
        in chunks whose frames stay under the pipe's atomic write (``FBG_RAW_BYTES``). A few
        samples go as lists (3.5 µs to pickle one, against 39 µs as numpy); many as numpy
        columns, which pickle as flat buffers and unpickle in the server in half the time
        (17 against 38 µs for 50), where a 5 kHz interrogator's samples competed with the
        telemetry for the server's core. orjson writes both as the same JSON."""
        loop = self.loop
        raw = loop.dev.strain.drain()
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
                FbgOut(loop.tick_count, now_ns, seq[k : k + n], stamps[k : k + n], lam[k : k + n])
            )

    def _required(
        self,
        now_ns: int,
        period_ns: int,
        stale_ms: float,
        feedback_mm: list[float],
        tension_fb: list[float],
    ) -> Snapshot:
        """The snapshot's required fields: the lifecycle, the timing, the set-points."""
        return {
            "tick": self.loop.tick_count,
            "stamp_ns": now_ns,
            "state": self.loop.state,
            "reason": self.loop.reason,
            "mode": self.loop.mode,
            "t_run_s": self.loop.t_run_s,
            "period_ms": period_ns / 1e6,
            "exec_ms": _ms(self.loop.phase_ns),
            "overruns": self.loop.overruns,
            "fbg_age_ms": stale_ms,
            "pull_in_mm": [float(x) for x in self.loop.pull_in_mm],
            "insertion_mm": self.loop.insertion_mm,
            "feedback_mm": feedback_mm,
            "tension_feedback_N": tension_fb,
        }

    def snapshot(
        self,
        now_ns: int,
        meas: Any,
        step: Any,
        feedback_mm: list[float],
        tension_fb: list[float],
        period_ns: int,
        stale_ms: float,
    ) -> Snapshot:
        """The tick's snapshot (the fields and their units: :class:`Snapshot`)."""
        loop = self.loop
        ctl = loop.ctl
        out = self._required(now_ns, period_ns, stale_ms, feedback_mm, tension_fb)
        if loop.cause is not None:
            out["cause"] = loop.cause
        if meas is not None:
            out["measured_xz"] = xz_points(meas)
            force = loop.sensor.axial_force_N()  # E·A·ε₀ at the distal station (§VI-D)
            out["axial_force_N"] = force if math.isfinite(force) else None
        fe = loop.force
        if fe is not None:
            c = fe.covariance_N2
            out["tip_force_N"] = xz(fe.force_N)
            out["tip_force_cov_N2"] = [float(c[0, 0]), float(c[0, 2]), float(c[2, 2])]
            out["tip_force_axial_N"] = fe.axial_N
            out["tip_force_axial_sigma_N"] = fe.axial_sigma_N
            out["tip_force_lateral_N"] = fe.lateral_N
            out["tip_force_lateral_sigma_N"] = fe.lateral_sigma_N
            if math.isfinite(fe.tendon_compression_N):
                out["tendon_compression_N"] = fe.tendon_compression_N
            out["contact"] = fe.in_contact
            out["contact_s_mm"] = fe.load_s_mm
            self._say_contact(fe)
        if ctl is not None:
            out["bend_deg"] = np.degrees(ctl.q[1:]).tolist()
            # the model backbone at ≤ 100 Hz (one more forward kinematics per tick otherwise)
            if loop.tick_count % self.model_every == 0:
                Z = ctl.model.planar_xz(ctl.q)
                out["model_xz"] = xz_points(Z)
        if loop.path is not None:
            out["duration_s"] = loop.path.duration_s
        if loop.manual_kind is not None:
            out["phase"] = "relax" if loop.manual_kind == "relax" else "jog"
        elif loop.state == LoopState.ARMED:
            if loop.straightening:
                out["phase"] = "straighten"
            elif loop.ctl is None:  # the arm ramp: how far the set-points are from the start pose
                out["ramp_mm_to_go"] = togo = loop.ramp_gap_mm()
                out["phase"] = "ramp" if togo > AT_START_MM else "ready"
            else:
                out["paused"] = True
                out["phase"] = "paused"
        elif loop.state == LoopState.RUNNING and loop.path is not None:
            out["phase"] = run_phase(loop.path, loop.t_run_s)
        elif loop.state == LoopState.DONE:
            out["phase"] = "done"
        if loop.tick_count % max(1, round(loop.rate_hz)) == 0:
            out["trust"] = loop.dev.trust_counters()  # once a second: the receivers' drops
        if step is not None and step.q_measured is not None and loop.mode != "ol":
            out["bend_measured_deg"] = np.degrees(step.q_measured[1:]).tolist()
        if step is not None:
            out["reference_mm"] = xz(step.reference_mm)
            out["tip_mm"] = xz(step.tip_mm)
            out["error_mm"] = xz(step.error_mm)
            out["tension_N"] = [float(t) for t in step.tendons.tension_N]
            out["avoidance"] = bool(step.avoidance_active)
        cp = None
        if step is not None and step.critical is not None and loop.mode != "ol":
            cp = step.critical  # on the measured backbone
        elif meas is not None and loop.obstacles:
            cp = critical_point_xz(meas, loop.sensor.s_nodes_mm, loop.obstacles, loop.t_run_s)
        if cp is not None:
            self._warn_proximity(cp)
            out["obstacle_distance_mm"] = float(cp.distance_mm)
            out["critical_mm"] = xz(cp.point_mm)
            out["d0_mm"] = xz(cp.d0_mm)  # surface → backbone
        return out

    def say_dropped(self) -> None:
        """Once a second: an event when the FBG stations dropped within it (a grating held
        back, out of range, a misfit) differ from what the last one said."""
        now, self.dropped = self.dropped, {}
        if now == self._dropped_said:
            return
        self._dropped_said = now
        if not now:
            self.loop.event(EventKind.SENSING, "every FBG station reads again")
            return
        st = self.loop.manip.fbg.stations_mm
        text = "; ".join(
            f"station {k + 1} ({st[k]:g} mm): {REASON_TEXT.get(r, 'dropped')}"
            for k, r in sorted(now.items())
        )
        self.loop.event(
            EventKind.SENSING, f"FBG stations dropped (shape from the others): {text}", "warning"
        )

    def _say_contact(self, fe: ForceEstimate) -> None:
        """An event when the tip-force estimate's contact alarm rises or clears."""
        if fe.in_contact == self._contact_said:
            return
        self._contact_said = fe.in_contact
        if not fe.in_contact:
            self.loop.event(
                EventKind.CONTACT, "contact released: the tip-force estimate reads free space"
            )
            return
        at_tip = fe.load_s_mm >= self.loop.manip.length_mm - 1e-6
        where = "at the tip" if at_tip else f"{fe.load_s_mm:.0f} mm along the shaft"
        two_sigma = 2.0 * max(fe.axial_sigma_N, fe.lateral_sigma_N)
        self.loop.event(
            EventKind.CONTACT,
            f"contact: {fe.magnitude_N:.2f} N {where} (±{two_sigma:.2f} N at 2σ)",
            "warning",
        )

    def _warn_proximity(self, cp: CriticalPoint) -> None:
        """A warning once per approach closer than ε (armed, running, done), and once per
        obstacle lying over the shaft while idle."""
        eps = self.loop.manip.control.avoidance_distance_mm
        name = obstacle_name(self.loop.obstacles, cp)
        d = float(cp.distance_mm)
        if self.loop.state == LoopState.IDLE:
            key = f"overlap {name}"
            if d < 0.0 and key not in self._near:
                self._near.add(key)
                self.loop.event(
                    EventKind.OVERLAP,
                    f"obstacle {name} lies over the shaft ({-d:.1f} mm deep): move it before "
                    "arming",
                    "warning",
                )
            elif d > 1.0:
                self._near.discard(key)
            return
        if d < eps and name not in self._near:
            self._near.add(name)
            self.loop.event(
                EventKind.PROXIMITY,
                f"backbone {d:.1f} mm from obstacle {name} (ε {eps:g} mm)",
                "warning",
            )
        elif d > eps + 1.0:
            self._near.discard(name)
