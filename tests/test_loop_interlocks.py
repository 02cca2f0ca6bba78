"""The real-time loop's interlocks, tick by tick at 100 Hz over the simulated devices (in
process: python-can's virtual bus, FBG datagrams over UDP on loopback): stale FBG data, a
drive's fault, tracking error over its bound. Each stops motion and says why. A stall of the
loop itself is not blamed on the sensor, and a sensor that died meanwhile is still found."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest

from core.params import testbed
from drivers.cia402.protocol import State
from drivers.cia402.roles import CanopenAxes
from drivers.config import DeviceSettings
from drivers.devices import open_devices
from drivers.sim.rig import SimRig
from server.rt.envelope import kind_of, payload_of
from server.rt.loop import RealtimeLoop
from server.rt.protocol import (
    Command,
    EventKind,
    Heartbeat,
    LoopLimits,
    LoopState,
    command_for,
)
from tests.loop_helpers import wave_path

RATE_HZ = 100.0
PERIOD_S = 1.0 / RATE_HZ


class Harness:
    """A :class:`RealtimeLoop` on the simulated devices, ticked by the test at its rate."""

    def __init__(
        self, limits: LoopLimits | None = None, settings: DeviceSettings | None = None
    ) -> None:
        self.manip = testbed()  # 100 Hz
        self.dev = open_devices(self.manip, settings or DeviceSettings(sim_process=False))
        self.dev.tendons.home()
        self.out: list[tuple[str, Any]] = []
        self.loop = RealtimeLoop(
            self.manip, self.dev, lambda m: self.out.append((kind_of(m), payload_of(m))), limits
        )
        self.t_next = time.monotonic_ns()
        self._cid = 0

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.loop.tick(time.monotonic_ns())
            self.t_next += int(PERIOD_S * 1e9)
            rest = self.t_next - time.monotonic_ns()
            if rest > 0:
                time.sleep(rest / 1e9)
            else:
                self.t_next = time.monotonic_ns()

    def command(self, op: str, **kw: Any) -> dict[str, Any]:
        """Command ``op``; its reply as a dict (``error``: the refusal's message or None)."""
        self._cid += 1
        self.loop.submit(command_for(op, **kw), self._cid)
        self.tick()
        r = next(p for k, p in reversed(self.out) if k == "reply" and p.id == self._cid)
        return {"ok": r.ok, "error": r.message or None, "code": r.code, "state": r.state, **r.data}

    def start(self, path: Any = None) -> None:
        """Idle → armed → (ramp to the start pose) → start on ``path`` (the wave path), as
        soon as the loop takes it (an interlock may stop the run from its first tick)."""
        self.tick(20)  # FBG samples arriving
        assert self.command("trajectory", path=path or wave_path(20.0))["ok"]
        assert self.command("arm")["ok"]
        for _ in range(500):
            if self.command("start")["ok"] or self.loop.state != "armed":
                break

    def run(self) -> None:
        """:meth:`start`, and running for 20 ticks."""
        self.start()
        assert self.loop.state == "running", self.loop.reason
        self.tick(20)

    def hold_fbg(self) -> Any:
        """Freeze what the loop reads from the interrogator, as when its receiver has not run
        (the samples wait unread); returns a function that lets it go."""
        strain = self.dev.strain
        frozen = strain.latest()
        strain.latest = lambda: frozen  # type: ignore[method-assign]  # the receiver held
        self.tick()  # the loop has read it: from here on, nothing new
        return lambda: vars(strain).pop("latest")

    def drives_enabled(self) -> list[bool]:
        assert isinstance(self.dev.rig, SimRig)
        return [d.state == State.OPERATION_ENABLED for d in self.dev.rig.drives]

    def close(self) -> None:
        self.dev.close()


@pytest.fixture
def rig() -> Any:
    h = Harness()
    yield h
    h.close()


def test_stale_fbg_data_is_a_fault_within_its_bound(rig: Any) -> None:
    """On the loop's own clock (``tick(now_ns)``, here a clock the test drives a period a tick,
    whatever the machine's load): the fault comes at the first tick past the bound."""
    rig.run()
    assert all(rig.drives_enabled())
    rig.dev.rig.interrogator.close()  # the interrogator falls silent
    period_ns = int(PERIOD_S * 1e9)
    now = time.monotonic_ns()
    ages = []  # (the newest sample's age at each tick, the state after it)
    for _ in range(200):
        now += period_ns
        rig.loop.tick(now)
        ages.append(((now - rig.loop._last_sample_ns) / 1e6, rig.loop.state))
        if rig.loop.state != "running":
            break
    assert rig.loop.state == "fault"
    assert rig.loop.reason.startswith("FBG data stale (")
    bound = rig.loop.limits.stale_ms
    assert ages[-1][0] > bound  # not before the bound …
    assert ages[-2][0] <= bound and ages[-2][1] == "running"  # … and the first tick past it
    time.sleep(0.05)
    assert not any(rig.drives_enabled())  # a fault disables the drives
    events = [p for k, p in rig.out if k == "event" and p["kind"] == "fault"]
    assert events and events[-1]["message"] == rig.loop.reason
    assert events[-1]["cause"] == "stale_fbg"  # for software: the cause, not the text


def test_a_stall_of_the_loop_is_not_blamed_on_the_sensor(rig: Any) -> None:
    """The loop's CPU taken for 3 stale bounds: the first tick back reads what the receiver
    had before (it has not run yet). The run goes on."""
    rig.run()
    let_go = rig.hold_fbg()
    time.sleep(3 * rig.loop.limits.stale_ms / 1e3)  # away: no tick
    rig.t_next = time.monotonic_ns()
    rig.tick()  # back, before the receiver
    let_go()
    rig.tick(30)
    assert rig.loop.state == "running", rig.loop.reason
    assert rig.loop.away_ns / 1e6 >= 3 * rig.loop.limits.stale_ms - PERIOD_S * 1e3


def test_a_sensor_that_died_while_the_loop_was_away_is_found_within_the_bound(rig: Any) -> None:
    rig.run()
    rig.hold_fbg()  # and never let go: no new sample after this
    time.sleep(3 * rig.loop.limits.stale_ms / 1e3)
    rig.t_next = time.monotonic_ns()
    back = time.monotonic()
    while rig.loop.state == "running" and time.monotonic() - back < 2.0:
        rig.tick()
    assert rig.loop.state == "fault"
    assert "ms of it the loop away)" in rig.loop.reason, rig.loop.reason
    assert (time.monotonic() - back) * 1e3 <= rig.loop.limits.stale_ms + 3 * PERIOD_S * 1e3


def test_a_drive_fault_stops_motion_and_names_the_drive(rig: Any) -> None:
    rig.run()
    rig.dev.rig.drive("tendon1").inject("emcy", 0x2310)
    for _ in range(20):
        rig.tick()
        if rig.loop.state != "running":
            break
    assert rig.loop.state == "fault"
    assert rig.loop.reason.startswith("tendon1: EMCY 0x2310"), rig.loop.reason
    fault = [p for k, p in rig.out if k == "event" and p["kind"] == "fault"][-1]
    assert fault["cause"] == "device" and fault["severity"] == "error"
    # reset clears it, the loop is idle again and the drives can be armed anew
    assert rig.command("reset")["ok"]
    assert rig.loop.state == "idle"


def test_tracking_error_over_its_bound_is_a_fault() -> None:
    h = Harness(LoopLimits(max_error_mm=0.02))
    try:
        h.start()
        for _ in range(500):
            if h.loop.state != "running":
                break
            h.tick()
        assert h.loop.state == "fault"
        err = float(h.loop.reason.split()[2])
        assert h.loop.reason == f"tracking error {err:.1f} mm above 0.02 mm"
        last = [p for k, p in h.out if k == "tick"][-1]
        assert last["state"] == "fault" and np.hypot(*last["error_mm"]) == pytest.approx(
            err, abs=0.05
        )
    finally:
        h.close()


def test_the_lifecycle_changes_only_along_its_transitions(rig: Any) -> None:
    """Every change of state goes through the table (``protocol.TRANSITIONS``): one it does not
    have is a bug, raised (the worker turns it into a fault); the runs of these tests take the
    table's own way (arm, start, pause, stop, reset, done, faults)."""
    from server.rt.protocol import TRANSITIONS, LoopState

    assert set(TRANSITIONS) == set(LoopState)
    assert LoopState.IDLE in TRANSITIONS[LoopState.FAULT]  # reset: every stop has a way out
    assert all(LoopState.FAULT in t for s, t in TRANSITIONS.items() if s != LoopState.FAULT)
    with pytest.raises(RuntimeError, match="no transition idle → running"):
        rig.loop._go(LoopState.RUNNING)
    assert rig.loop.state == "idle"


def test_a_refused_command_says_what_kind_of_refusal_in_a_code(rig: Any) -> None:
    """The server decides on a reply's ``code``, never on its text: a command in the wrong
    state, a start while the arm ramp still moves, an unknown command."""
    rig.tick(20)
    r = rig.command("start")
    assert not r["ok"] and r["code"] == "wrong_state", r
    # every command the state table keeps out of idle is refused there, by the table
    from server.rt.protocol import OP_STATES

    for op in (op for op, states in OP_STATES.items() if "idle" not in states):
        r = rig.command(op)
        assert not r["ok"] and r["code"] == "wrong_state", (op, r)
        assert r["error"] == f"needs state {' or '.join(OP_STATES[op])} (now idle)"

    # a command type the loop has no handler for (a newer server's, say) is refused, by code
    @dataclass(frozen=True)
    class Launch(Command):
        op: ClassVar[str] = "launch"

    rig.loop.submit(Launch(), 99)
    rig.tick()
    r = next(p for k, p in reversed(rig.out) if k == "reply" and p.id == 99)
    assert not r.ok and r.code == "unknown_command", r
    with pytest.raises(ValueError, match="unknown command 'launch'"):
        command_for("launch")
    # a start pose far from where the drives stand: the ramp takes a while
    assert rig.command("insertion", insertion_mm=30.0)["ok"]
    assert rig.command("trajectory", path=wave_path(20.0))["ok"]
    assert rig.command("arm")["ok"]
    r = rig.command("start")
    assert not r["ok"] and r["code"] == "still_moving", r
    assert "still moving to the start pose" in r["error"]


def _obstacle(x: float, z: float, r: float, vx: float = 0.0, name: str = "ob") -> Any:
    from core.obstacles import Obstacle

    return Obstacle("circle", (x, 0.0, z), r, velocity_mm_per_s=(vx, 0.0, 0.0), name=name)


def test_a_run_ends_in_done_holding_its_pose(rig: Any) -> None:
    """At the end of the path and its last dwell the run completes: ``done``, an event, the
    run's time (and the obstacles' timed motion) stops, the drives hold the pose."""
    from core.trajectory import timed_path

    path = timed_path("polyline", np.array([[0, 0, 160.0], [-6, 0, 161.0]]), 5.0, (0.2, 0.3))
    rig.start(path)
    for _ in range(int(path.duration_s * RATE_HZ) + 50):
        rig.tick()
        if rig.loop.state != "running":
            break
    assert rig.loop.state == "done", rig.loop.reason
    assert [p for k, p in rig.out if k == "event" and p["kind"] == EventKind.COMPLETED]
    # every event the loop sent is of a kind software can decide on (an EventKind, or a
    # state's name for a state change), never free text
    kinds = {p["kind"] for k, p in rig.out if k == "event"}
    assert kinds <= {str(e) for e in EventKind} | {str(s) for s in LoopState}, kinds
    t_end = rig.loop.t_run_s
    assert t_end == pytest.approx(path.duration_s, abs=1.5 / RATE_HZ)
    rig.tick(30)
    assert rig.loop.state == "done" and rig.loop.t_run_s == t_end
    assert all(rig.drives_enabled())  # the pose is held, not let go
    tick = [p for k, p in rig.out if k == "tick"][-1]
    assert tick["state"] == "done" and tick["duration_s"] == pytest.approx(path.duration_s)
    assert not rig.command("arm")["ok"]  # done is latched like stopped: reset first
    assert rig.command("reset")["ok"] and rig.loop.state == "idle"


def test_contact_with_a_moving_obstacle_stops_the_run_and_names_it(rig: Any) -> None:
    """Closed loop without avoidance, an obstacle driven into the shaft: a proximity warning
    within ε, then the contact interlock stops the run, naming the obstacle and the depth."""
    assert rig.command("mode", mode="cl-noa")["ok"]
    rig.start()
    rig.command("obstacles", obstacles=[_obstacle(30.0, 100.0, 10.0, vx=-15.0, name="pusher")])
    for _ in range(400):
        if rig.loop.state != "running":
            break
        rig.tick()
    assert rig.loop.state == "stopped", rig.loop.reason
    assert rig.loop.reason.startswith("contact: the backbone is "), rig.loop.reason
    assert "inside obstacle 'pusher'" in rig.loop.reason
    kinds = [(p["kind"], p["severity"]) for k, p in rig.out if k == "event"]
    assert ("proximity", "warning") in kinds
    assert kinds.index(("proximity", "warning")) < kinds.index(("stopped", "warning"))
    stop = next(p for k, p in rig.out if k == "event" and p["kind"] == "stopped")
    assert stop["cause"] == "contact" and stop["message"] == rig.loop.reason


def test_pushing_into_a_spring_raises_the_contact_alarm_and_the_tip_force_interlock(
    rig: Any,
) -> None:
    """A spring's face 1 mm beyond the shaft's reach put into the simulated world, the tip
    driven into it by insertion: the loop's tip-force estimate reads free space first, then
    a contact event, then the tip-force interlock stops the run with the set-points held."""
    from core.contact import Environment, ExternalLoads
    from core.trajectory import timed_path

    face = Environment("plane", (0.0, 162.0), 1.0, normal=(0.0, -1.0), name="spring")
    assert rig.command("environment", loads=ExternalLoads((face,)))["simulated"] is True
    path = timed_path("polyline", np.array([[0, 0, 160.0], [0, 0, 170.0]]), 2.0, (0.5, 0.5))
    rig.start(path)
    ticks: list[Any] = []
    for _ in range(600):
        if rig.loop.state != "running":
            break
        rig.tick()
        ticks.append(next(p for k, p in reversed(rig.out) if k == "tick"))
    assert rig.loop.state == "stopped", rig.loop.reason
    assert rig.loop.reason.startswith("tip force "), rig.loop.reason
    assert "control.max_tip_force_N" in rig.loop.reason
    stop = next(p for k, p in rig.out if k == "event" and p["kind"] == "stopped")
    assert stop["cause"] == "tip_force"
    assert all(rig.drives_enabled())  # held, to back out of the contact
    early = [t for t in ticks if t["t_run_s"] < 0.4]  # the dwell: free space
    assert early and all(not t["contact"] for t in early)
    assert all(abs(t["tip_force_axial_N"]) < 4 * t["tip_force_axial_sigma_N"] + 0.01 for t in early)
    events = [p for k, p in rig.out if k == "event" and p["kind"] == "contact"]
    assert (
        events
        and events[0]["message"].startswith("contact: ")
        and "at the tip" in events[0]["message"]
    )
    last = ticks[-1]
    assert last["contact"] and last["tip_force_axial_N"] > 0.4  # pushing on the tip
    truth = rig.dev.rig.status()["contacts"]  # the simulated force sensor
    assert truth and truth[0]["name"] == "spring" and truth[0]["s_mm"] == 160.0
    # the force rises at 2 N/s: the estimate at most 0.125 s behind the force sensor (0.21 N
    # measured with two busy loops beside the suite, the interlock taking the force only once
    # it is 3.3σ over its bound, for 3 estimates; quiet, ≤ 0.1 s)
    assert abs(-truth[0]["force_N"][1] - last["tip_force_axial_N"]) < 0.25
    assert abs(last["tip_force_lateral_N"]) < 0.05


def test_arm_refuses_a_ramp_that_would_sweep_through_an_obstacle(rig: Any) -> None:
    """Left bent after a stop, the shaft would sweep through an obstacle placed between it and
    the straight start pose: arm is refused, naming it; moved away, arm goes."""
    from core.trajectory import timed_path

    rig.start(timed_path("polyline", np.array([[0, 0, 160.0], [-35, 0, 152.0]]), 5.0, (0.2, 5.0)))
    for k in range(int(8.0 * RATE_HZ)):
        if k % 50 == 0:
            rig.loop.submit(Heartbeat())  # the operator's page, alive
        rig.tick()
    assert rig.loop.state == "running", rig.loop.reason
    assert rig.command("stop")["ok"] and rig.command("reset")["ok"]
    rig.tick(20)
    Z = rig.loop._meas
    k = int(np.argmin(np.abs(Z.imag - 120.0)))
    x_bent = float(Z[k].real)
    assert x_bent < -10.0  # bent toward −x at z = 120
    ob = _obstacle(x_bent / 2, 120.0, min(3.0, abs(x_bent) / 2 - 2.0), name="between")
    rig.command("obstacles", obstacles=[ob])
    reply = rig.command("arm")
    assert not reply["ok"] and reply["code"] == "collision", reply
    assert "obstacle 'between'" in reply["error"]  # for people: which one
    assert rig.loop.state == "idle"
    rig.command("obstacles", obstacles=[_obstacle(60.0, 60.0, 5.0, name="away")])
    assert rig.command("arm")["ok"]


def test_arm_takes_a_shaft_left_beside_an_obstacle_away_from_it(rig: Any) -> None:
    """Stopped within the clearance of an obstacle (here 1 mm into it), the shaft arms: the ramp
    to the straight start pose takes it away, which is the only way out. The ramp ends clear."""
    from core.trajectory import timed_path

    rig.start(timed_path("polyline", np.array([[0, 0, 160.0], [-35, 0, 152.0]]), 5.0, (0.2, 5.0)))
    for k in range(int(8.0 * RATE_HZ)):
        if k % 50 == 0:
            rig.loop.submit(Heartbeat())
        rig.tick()
    assert rig.command("stop")["ok"] and rig.command("reset")["ok"]
    rig.tick(20)
    Z = rig.loop._meas
    k = int(np.argmin(np.abs(Z.imag - 120.0)))
    x_bent = float(Z[k].real)
    assert x_bent < -10.0
    r = 4.0
    rig.command("obstacles", obstacles=[_obstacle(x_bent - r + 1.0, 120.0, r, name="beside")])
    reply = rig.command("arm")
    assert reply["ok"], reply
    for k in range(int(4.0 * RATE_HZ)):
        if k % 50 == 0:
            rig.loop.submit(Heartbeat())
        rig.tick()
    assert rig.loop.state == "armed", rig.loop.reason
    assert abs(float(rig.loop._meas[-1].real)) < 3.0  # straight again, away from it


def test_a_tare_refuses_stale_scattered_drifting_or_far_shifted_samples() -> None:
    h = Harness()
    try:
        h.tick(30)
        lam0 = h.loop.manip.fbg.reference_wavelengths_nm
        # stale: the receiver has had nothing new for longer than the bound
        h.loop._last_sample_ns = time.monotonic_ns() - int(1e9)
        h.loop.dev.strain.latest_strain_ue = lambda: None  # type: ignore[method-assign]
        r = h.command("tare")
        assert not r["ok"] and r["code"] == "no_fbg", r
        del h.loop.dev.strain.latest_strain_ue
        h.tick(30)
        # far shifted: a sample stream 3 nm off λ₀ (another fibre, a spoofed sender)
        h.loop.recent_wavelengths.clear()
        for _ in range(50):
            h.loop.recent_wavelengths.append(tuple(x + 3.0 for x in lam0))
        h.loop._last_sample_ns = time.monotonic_ns()
        r = h.command("tare")
        assert not r["ok"] and r["code"] == "far_from_reference", r
        # scattered: the shaft moving while the tare averages
        h.loop.recent_wavelengths.clear()
        for k in range(50):
            h.loop.recent_wavelengths.append(tuple(x + 0.2 * (k % 2) for x in lam0))
        h.loop._last_sample_ns = time.monotonic_ns()
        r = h.command("tare")
        assert not r["ok"] and r["code"] == "unsteady", r
        # drifting: a shaft still settling, 30 pm over the window, inside the scatter bound
        h.loop.recent_wavelengths.clear()
        for k in range(50):
            h.loop.recent_wavelengths.append(tuple(x + 0.03 * k / 49 for x in lam0))
        h.loop._last_sample_ns = time.monotonic_ns()
        r = h.command("tare")
        assert not r["ok"] and r["code"] == "settling", r
        assert "drifts by +30 pm" in r["error"]  # for people: by how much
        assert h.loop.manip.fbg.reference_wavelengths_nm == lam0  # nothing stored
        h.loop.recent_wavelengths.clear()
        h.tick(30)
        r = h.command("tare")
        assert r["ok"], r  # straight, still, fresh: taken
    finally:
        h.close()


def test_sequence_numbers_over_the_u64_range_reach_the_recording_unharmed() -> None:
    from drivers.interrogator.datagram import Sample

    h = Harness()
    try:
        big = [Sample(2**64 - 20 + k, 2**64 - 5, (1530.0,) * 12, 0) for k in range(15)]
        h.loop.dev.strain.drain = lambda: big  # type: ignore[method-assign]  # as received
        h.tick()  # more than 10: the numpy columns (were int64: OverflowError)
        raw = [p for k, p in h.out if k == "fbg"]
        assert [int(x) for m in raw for x in m["sequence"]] == [s.sequence for s in big]
    finally:
        del h.loop.dev.strain.drain
        h.close()


def test_a_tick_that_keeps_failing_publishes_the_fault_not_the_last_good_state() -> None:
    h = Harness()
    try:
        h.start()
        assert h.loop.state == "running"
        h.loop.fault("internal error in the loop: ValueError('x')")
        h.loop.emit_state(time.monotonic_ns())  # what the worker does when tick() raised
        last = [p for k, p in h.out if k == "tick"][-1]
        assert last["state"] == "fault" and last["cause"] == "internal", last
    finally:
        h.close()


def test_a_cycle_divider_sends_the_drives_every_nth_tick() -> None:
    """can.cycle_divider = 2: the loop senses and controls every tick, the RPDOs and SYNC go
    out every second one (what puts the testbed's 5 axes at 500 Hz under a 1 kHz loop)."""
    from drivers.config import CanSettings

    h = Harness(settings=DeviceSettings(sim_process=False, can=CanSettings(cycle_divider=2)))
    try:
        h.start()
        assert isinstance(h.dev.tendons, CanopenAxes)
        net = h.dev.tendons.network
        before, ticks = net.sync_count, 40
        h.tick(ticks)
        assert h.loop.state == "running", h.loop.reason
        assert net.sync_count - before == ticks // 2
    finally:
        h.close()


def test_a_grating_outside_its_window_drops_its_station_and_the_run_goes_on(rig: Any) -> None:
    """A grating that reads outside its window (here: the receiver's λ₀ for grating 4 moved
    30 nm, as a wrong channel would look) is held back: station 2 is dropped, the loop senses
    the shape from the other three and keeps tracking; an event says so, and when the grating
    reads again."""
    from dataclasses import replace

    from core.fbg import LoopSensor, wavelengths_to_strain_ue

    rig.run()
    layout = rig.dev.strain.layout
    lam0 = list(layout.reference_wavelengths_nm)
    lam0[4] += 30.0
    rig.dev.strain.layout = replace(layout, reference_wavelengths_nm=tuple(lam0))
    every = LoopSensor(rig.loop.manip, planar=True)  # all four stations, on the same samples
    tip_gap_mm = []
    for k in range(int(2.5 * RATE_HZ)):
        if k % 50 == 0:
            rig.loop.submit(Heartbeat())
        rig.tick()
        if k % 5:
            continue
        raw = rig.dev.strain.drain()  # as received (the loop drains the rest for recording)
        if raw and rig.loop.sensor.last_dropped:
            strain = wavelengths_to_strain_ue(np.array(raw[-1].wavelengths_nm), layout)[0]
            held = strain.copy()
            held[4] = np.nan
            q1 = float(rig.loop.ctl.q[0])
            Z3, Z4 = rig.loop.sensor.points_xz(held, q1), every.points_xz(strain, q1)
            tip_gap_mm.append(abs(Z3[-1] - Z4[-1]))
    assert rig.loop.state == "running", rig.loop.reason
    assert rig.loop.sensor.last_dropped == (1,)
    events = [p for kind, p in rig.out if kind == "event" and p["kind"] == "sensing"]
    assert events and events[0]["severity"] == "warning"
    assert "station 2 (" in events[0]["message"] and "outside its window" in events[0]["message"]
    # the shape from three stations: the tip within 1 mm of the four-station one
    assert len(tip_gap_mm) > 20 and max(tip_gap_mm) < 1.0, max(tip_gap_mm)
    assert rig.dev.trust_counters()["fbg_implausible"] > 100
    rig.dev.strain.layout = layout
    for k in range(int(2.5 * RATE_HZ)):
        if k % 50 == 0:
            rig.loop.submit(Heartbeat())
        rig.tick()
    events = [p for kind, p in rig.out if kind == "event" and p["kind"] == "sensing"]
    assert events[-1]["message"] == "every FBG station reads again"
    assert rig.loop.sensor.last_dropped == ()


def test_above_100_hz_every_tick_has_its_row_and_snapshots_are_decimated(rig: Any) -> None:
    """As at 500 Hz (SNAPSHOT_HZ_MAX 100: every 5th snapshot): each tick's StatsRow reaches
    the server once, in order, before the snapshot that follows it; the whole snapshot goes
    every 5th tick and at each change of state (the lifecycle the server sees is whole)."""
    rig.loop.telemetry.snap_every = 5
    rig.out.clear()
    rig.start()  # idle → armed → running: state changes in between
    rig.tick(37)
    rows = [r for k, p in rig.out if k == "stats" for r in p["rows"]]
    ticks = [p for k, p in rig.out if k == "tick"]
    numbers = [r["tick"] for r in rows]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # none lost, no twice
    assert len(ticks) < len(rows) / 3  # decimated
    assert all(p["decimation"] == 5 for p in ticks)
    states = [p["state"] for p in ticks]
    assert "armed" in states and "running" in states  # each change has its whole snapshot
    for k, (kind, p) in enumerate(rig.out):  # a snapshot comes after its own row
        if kind == "tick":
            before = [r["tick"] for kk, q in rig.out[:k] if kk == "stats" for r in q["rows"]]
            assert p["tick"] in before
    running = [r for r in rows if r["state"] == "running"]
    assert running and all("reference_mm" in r and "measured_tip_mm" in r for r in running)
