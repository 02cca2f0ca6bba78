"""What an operator does at a rig, tick by tick at 100 Hz over the simulated devices (in
process): a run that ends with a tendon over its limit, Home on a bent shaft, Straighten, arm
with drives whose zero is not the shaft's, a reset that reopens the devices, a heartbeat that
waited in the queue. Each was a finding of issue 26 that failed before its fix."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from core.scenario import load_scenario
from drivers.config import DeviceSettings
from drivers.devices import open_devices
from server.rt.protocol import LoopLimits
from tests.loop_helpers import wave_path
from tests.test_loop_interlocks import Harness


@pytest.fixture
def rig() -> Any:
    # the FBG staleness bound the worker uses with simulated devices (their stall allowance:
    # the in-process simulator shares the loop's CPU and GIL; a busy machine took 71 ms)
    settings = DeviceSettings(sim_process=False)
    h = Harness(LoopLimits(stale_ms=50.0 + settings.stall_allowance_ms()))
    h.loop._reopen = lambda: open_devices(h.manip, DeviceSettings(sim_process=False))
    yield h
    h.loop.dev.close()


def _events(h: Any, kind: str) -> list[dict[str, Any]]:
    return [p for k, p in h.out if k == "event" and p["kind"] == kind]


def _run_case1_to_done(h: Any) -> float:
    """Case I to ``done``; the largest tension the drives measured on the way (N)."""
    sc = load_scenario("case1", h.manip)
    h.tick(20)
    for op, kw in (
        ("control", {"control": sc.control}),
        ("insertion", {"insertion_mm": sc.insertion_mm}),
        ("obstacles", {"obstacles": list(sc.obstacles)}),
        ("trajectory", {"path": sc.path}),
        ("arm", {}),
    ):
        r = h.command(op, **kw)
        assert r["ok"], (op, r)
    for _ in range(2000):
        if h.command("start")["ok"]:
            break
    t_max = 0.0
    while h.loop.state == "running":
        h.command("heartbeat")
        h.tick(5)
        t_max = max(t_max, max(h.loop.telemetry.last_snap["tension_feedback_N"]))
    assert h.loop.state == "done", h.loop.reason
    return t_max


@pytest.mark.timeout(120)
def test_case1_keeps_its_measured_tensions_within_the_limit_and_ends_bent(rig: Any) -> None:
    """Case I's distal tendon read 32.6 N measured against the 30 N limit at done, held there
    silently. Now the law pulls no further a tendon measured at its limit: within the limit
    and its margin all the way, and a held pose over the limit is relaxed, with an alarm."""
    h, ctl = rig, rig.manip.control
    t_max = _run_case1_to_done(h)
    assert t_max <= ctl.max_tension_N + ctl.tension_margin_N
    h.tick(100)  # held at done: nothing above the limit stays there
    assert (
        max(h.loop.telemetry.last_snap["tension_feedback_N"])
        <= ctl.max_tension_N + ctl.tension_margin_N
    )
    for ev in _events(h, "tension"):
        assert ev["severity"] in ("warning", "info") and "T" in ev["message"]


@pytest.mark.timeout(120)
def test_a_held_pose_over_the_limit_is_relaxed_toward_pretension_in_every_held_state(
    rig: Any,
) -> None:
    """Done, stopped, paused: a tendon measured over the limit has its set-point moved toward
    the straight pose's until it reads the margin below; an alarm names it; the other tendons'
    set-points stay where they were."""
    h, ctl = rig, rig.manip.control
    for held in ("stopped", "armed"):
        h.tick(20)
        assert h.command("trajectory", path=wave_path(20.0))["ok"]
        h.start()
        h.command("heartbeat")
        h.tick(100)
        assert h.loop.state == "running", h.loop.reason
        assert h.command("stop" if held == "stopped" else "pause")["ok"]
        assert h.loop.state == held
        # the drives read the most pulled tendon over the limit while the pose is held
        real = h.dev.tendons.feedback
        over = ctl.max_tension_N + 4.0
        pull0 = h.loop.pull_in_mm.copy()
        k = int(np.argmax(pull0 - h.loop._start_pose()[0]))
        assert pull0[k] - h.loop._start_pose()[0][k] > 0.2

        def heavy(real: Any = real, k: int = k, over: float = over, pull0: Any = pull0) -> Any:
            fb = real()
            # Tk reads over the limit, and 50 N less for each mm its set-point comes back
            t = over - 50.0 * (pull0[k] - h.loop.pull_in_mm[k])
            return [*fb[:k], replace(fb[k], tension_N=t), *fb[k + 1 :]]

        h.dev.tendons.feedback = heavy
        try:
            h.tick(100)
        finally:
            vars(h.dev.tendons).pop("feedback")
        u = h.loop.pull_in_mm
        assert u[k] < pull0[k] - 0.05  # Tk moved toward pretension …
        # just as far as it took: 4 N over the limit, 50 N/mm → 0.08 mm
        assert abs(u[k] - pull0[k]) <= 0.08 + h.loop.limits.approach_mm_per_s / 100.0 + 1e-9
        assert np.allclose(np.delete(u, k), np.delete(pull0, k))  # … alone
        msgs = [e["message"] for e in _events(h, "tension")]
        name = f"T{k + 1}"
        assert any(name in m and f"({held})" in m and "relaxing" in m for m in msgs), msgs
        assert any(m.startswith(f"tendons relaxed: {name}") for m in msgs), msgs
        h.out.clear()
        if held == "armed":
            assert h.command("stop")["ok"]
        assert h.command("reset")["ok"]


@pytest.mark.timeout(60)
def test_a_measured_tension_over_limit_and_margin_stops_a_run_held(rig: Any) -> None:
    h, ctl = rig, rig.manip.control
    h.run()
    real = h.dev.tendons.feedback
    bad = ctl.max_tension_N + ctl.tension_margin_N + 0.5

    def heavy() -> Any:
        fb = real()
        return [*fb[:3], replace(fb[3], tension_N=bad), *fb[4:]]

    h.dev.tendons.feedback = heavy
    h.tick(2)
    vars(h.dev.tendons).pop("feedback")
    assert h.loop.state == "stopped"  # held: drives on, so that it can be relaxed
    assert h.loop.reason.startswith(f"tendon T4 measured {bad:.1f} N above")
    ev = _events(h, "stopped")[-1]
    assert ev["cause"] == "tension"
    assert all(h.drives_enabled())


@pytest.mark.timeout(120)
def test_home_on_a_bent_shaft_is_refused_and_straighten_then_home_works(rig: Any) -> None:
    """Home zeroed the drives at a bent pose ("drives homed"), and every run after it faulted
    on tracking error until a server restart. Now Home is refused with the measured bends;
    Straighten drives the FBG bends to straight and returns to idle; then Home is taken."""
    h, ctl = rig, rig.manip.control
    _run_case1_to_done(h)
    assert h.command("reset")["ok"]
    h.tick(20)
    r = h.command("home")
    assert not r["ok"] and r["code"] == "not_straight", r
    assert "straighten first" in r["error"]  # for people: what to do
    assert h.loop.dev.tendons.positions_mm().max() > 1.0  # not zeroed
    assert h.command("straighten")["ok"] and h.loop.state == "armed"
    assert not h.command("start")["ok"]  # straighten is not a run
    t0 = time.monotonic()
    while h.loop.state == "armed" and time.monotonic() - t0 < 30:
        h.tick(10)
        assert h.loop.telemetry.last_snap.get("phase") in ("straighten", None)
    assert h.loop.state == "idle", h.loop.reason
    bends = np.degrees(h.loop._measured_bends())
    assert np.abs(bends).max() <= ctl.straight_bound_deg / 2 + 0.1
    assert not any(h.drives_enabled())
    assert _events(h, "straightened")
    assert h.command("home")["ok"]
    # and a run after it tracks (the zero is the shaft's)
    h.out.clear()
    assert h.command("trajectory", path=wave_path(20.0))["ok"]
    h.start()
    h.command("heartbeat")
    h.tick(150)
    assert h.loop.state == "running", h.loop.reason


@pytest.mark.timeout(120)
def test_a_stop_during_straighten_holds_and_reset_leaves(rig: Any) -> None:
    h = rig
    _run_case1_to_done(h)
    assert h.command("reset")["ok"]
    assert h.command("straighten")["ok"]
    h.tick(20)
    assert h.command("stop")["ok"] and h.loop.state == "stopped"
    assert h.command("reset")["ok"] and h.loop.state == "idle"
    assert h.command("straighten")["ok"]  # it can be taken again


@pytest.mark.timeout(120)
def test_arm_refuses_drives_whose_zero_is_not_the_shafts(rig: Any) -> None:
    """The drives homed at a bent pose by someone else (a drive's own panel, a lost
    position): the bends their positions give and the FBG's differ by more than the
    friction allowance, and arm says so with both."""
    h = rig
    sc = load_scenario("case1", h.manip)
    h.tick(20)
    h.command("insertion", insertion_mm=sc.insertion_mm)
    path = wave_path(20.0)
    assert h.command("trajectory", path=path)["ok"]
    # bent far on the FBG, then the drives zeroed there behind the loop's back
    tm = h.loop._tendon_model
    u = tm.for_planar_bends([np.radians(80.0), -np.radians(80.0)]).pull_in_mm
    h.dev.tendons.enable()
    h.dev.stage.enable()
    q1 = float(h.dev.stage.positions_mm()[0])
    for f in np.linspace(0.0, 1.0, 400):  # at ≤ 5 mm/s, as the arm ramp moves them
        h.dev.command(list(f * u), q1)
        h.tick()
    h.tick(50)
    h.dev.tendons.disable()
    h.dev.stage.disable()
    h.dev.tendons.home()  # (disabled, as homing needs)
    h.tick(20)
    r = h.command("arm")
    assert not r["ok"] and r["code"] == "zero_mismatch", r
    assert "straighten, then home" in r["error"]  # for people: what to do
    assert h.loop.state == "idle" and not any(h.drives_enabled())


@pytest.mark.timeout(120)
def test_the_tip_force_zero_survives_a_reset_that_reopens_the_devices(rig: Any) -> None:
    """After a tare, a run, the devices dying mid-run and a reset that opened them anew, the
    estimate read −1.9 N (the old friction state) or −3.9 N (the tare's zero lost) at rest,
    and the next run stopped on the tip-force interlock. Now it reads zero within its σ."""
    h = rig
    h.tick(250)
    assert h.command("tare")["ok"]
    h.run()
    h.command("heartbeat")
    h.tick(100)
    h.loop.dev.close()  # the devices die mid-run
    h.tick(3)
    assert h.loop.state == "fault"
    assert h.command("reset")["ok"]
    h.dev = h.loop.dev
    h.tick(200)
    s = h.loop.telemetry.last_snap
    assert abs(s["tip_force_axial_N"]) <= 3 * s["tip_force_axial_sigma_N"] + 0.02, s
    assert not s["contact"]
    assert h.command("trajectory", path=wave_path(20.0))["ok"]
    h.start()
    for _ in range(20):
        h.command("heartbeat")
        h.tick(10)
    assert h.loop.state == "running", h.loop.reason


def test_a_heartbeat_counts_from_when_the_server_took_it(rig: Any) -> None:
    """A heartbeat that waited in the queue does not lengthen the timeout: the stop came 3.4 s
    after the last beat with "2.0 s" in its reason."""
    h = rig
    h.run()
    now = h.loop.now_ns
    h.loop.last_heartbeat_ns = now - int(3e9)  # (as if the last one applied were older)
    h.command("heartbeat", stamp_ns=now - int(1.5e9))  # taken 1.5 s ago, applied now
    assert h.loop.last_heartbeat_ns == now - int(1.5e9)
    h.command("heartbeat", stamp_ns=now + int(60e9))  # from the future: now
    assert h.loop.last_heartbeat_ns <= h.loop.now_ns


def test_the_heartbeat_stop_comes_at_the_first_tick_past_its_timeout(rig: Any) -> None:
    """The stop at 2 s plus at most a tick after the last beat the server took: the tick
    before the stop was within the timeout, the stop's tick past it."""
    h = rig
    h.run()
    h.command("heartbeat", stamp_ns=h.loop.now_ns)
    beat = h.loop.last_heartbeat_ns
    seen = []
    while h.loop.state == "running" and h.loop.now_ns - beat < int(5e9):
        h.tick()
        seen.append((h.loop.now_ns, h.loop.state))
    assert h.loop.state == "stopped", h.loop.reason
    assert h.loop.reason.startswith("operator heartbeat lost")
    timeout_ns = int(h.loop.limits.heartbeat_timeout_s * 1e9)
    assert seen[-1][0] - beat > timeout_ns  # the stop's tick: past the timeout …
    assert seen[-2][0] - beat <= timeout_ns and seen[-2][1] == "running"  # … the one before not


def _until_idle_or(h: Any, state: str, seconds: float = 30.0) -> None:
    """Tick until the Relax or jog in progress is done (the loop's ``manual_kind`` None)."""
    t0 = time.monotonic()
    while h.loop.manual_kind is not None and time.monotonic() - t0 < seconds:
        h.tick(10)
    assert h.loop.manual_kind is None and h.loop.state == state, (h.loop.state, h.loop.reason)


@pytest.mark.timeout(180)
def test_relax_takes_every_tendon_to_pretension_from_done_and_from_idle(rig: Any) -> None:
    """Issue 29's item 4: Relax from a held pose. From done the drives keep holding, at
    pretension; from idle the drives come on for it and go off again. Refused while running,
    and when the way back to straight would sweep the backbone through an obstacle."""
    from core.obstacles import Obstacle

    h, ctl = rig, rig.manip.control
    _run_case1_to_done(h)
    assert h.command("obstacles", obstacles=[])["ok"]
    pull0, _ = h.loop._start_pose()
    assert np.abs(h.loop.pull_in_mm - pull0).max() > 1.0  # bent: far from pretension
    # an obstacle on the straight line the shaft would spring back through, clear of it now
    meas = h.loop._meas
    q1, L = float(meas[0].imag), h.manip.length_mm
    tip_x = float(meas[-1].real)
    assert abs(tip_x) > 8.0, tip_x
    across = Obstacle("circle", (0.6 * tip_x, 0.0, q1 + 0.97 * L), 2.0, name="across")
    assert h.command("obstacles", obstacles=[across])["ok"]
    r = h.command("relax")
    assert not r["ok"] and r["code"] == "collision", r
    assert "relaxing the tendons would sweep the backbone through obstacle 'across'" in r["error"]
    assert h.command("obstacles", obstacles=[])["ok"]
    r = h.command("relax")
    assert r["ok"] and r["state"] == "done", r
    assert h.loop.telemetry.last_snap.get("phase") in ("relax", "done")
    _until_idle_or(h, "done")
    assert np.abs(h.loop.pull_in_mm - pull0).max() < 1e-6  # every set-point at pretension
    assert all(h.drives_enabled())  # held there
    h.tick(50)
    fb = h.loop.telemetry.last_snap["tension_feedback_N"]
    assert max(fb) < ctl.max_tension_N / 2, fb
    assert any(
        e["message"].startswith("relaxed: every tendon at pretension") for e in _events(h, "manual")
    )
    # from idle: the drives on for it, off again after
    assert h.command("reset")["ok"] and h.loop.state == "idle"
    h.tick(20)
    r = h.command("relax")
    assert r["ok"] and r["state"] == "armed", r
    assert not h.command("start")["ok"]  # a Relax is not a run
    _until_idle_or(h, "idle")
    assert not any(h.drives_enabled())
    # not while running
    h.out.clear()
    assert h.command("trajectory", path=wave_path(20.0))["ok"]
    h.start()
    h.command("heartbeat")
    r = h.command("relax")
    assert not r["ok"] and r["code"] == "wrong_state", r


@pytest.mark.timeout(120)
def test_jog_moves_the_stage_while_idle_within_its_range_and_clear_of_obstacles(rig: Any) -> None:
    """Issue 29's item 4: an insertion jog while idle: the stage moves to the target (the
    tendons held), then idle with the drives off; out of range, or pushing the shaft into an
    obstacle, refused with nothing moved."""
    from core.obstacles import Obstacle

    h = rig
    h.tick(20)
    ins = h.manip.insertion
    r = h.command("jog", insertion_mm=ins.max_mm + 1.0)
    assert not r["ok"] and r["code"] == "out_of_range", r
    r = h.command("jog", insertion_mm=20.0)
    assert r["ok"] and r["state"] == "armed", r
    h.tick(2)
    assert h.loop.telemetry.last_snap.get("phase") == "jog"
    _until_idle_or(h, "idle")
    assert abs(float(h.loop.dev.stage.positions_mm()[0]) - 20.0) < 0.5
    assert not any(h.drives_enabled())
    assert any(e["message"] == "jogged: insertion at 20.0 mm" for e in _events(h, "manual"))
    # an obstacle just past the tip: a jog further in is refused, nothing moves
    h.tick(20)
    tip_z = float(h.loop._meas[-1].imag)
    ahead = Obstacle("circle", (0.0, 0.0, tip_z + 8.0), 3.0, name="ahead")
    assert h.command("obstacles", obstacles=[ahead])["ok"]
    r = h.command("jog", insertion_mm=40.0)
    assert not r["ok"] and r["code"] == "collision", r
    assert "into obstacle 'ahead'" in r["error"]
    assert h.loop.state == "idle"
    assert h.command("jog", insertion_mm=10.0)["ok"]  # back out is fine
    _until_idle_or(h, "idle")
