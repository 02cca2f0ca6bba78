"""The API the browser console uses beyond the loop's commands: the workspace, trajectory
preview, scenario files (upload and export), controller settings, replay of a recorded session
at display rate, and what the telemetry carries for the plots (strains, critical point, d₀)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from core.params import testbed
from core.workspace import workspace_xz
from recordings.reader import read_session
from recordings.replay import replay_frames
from tests.server_client import OBS, OP, console_client
from tests.test_steering import JOLTING


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """A console without the 3-D view, ``op`` holding control for the module's tests."""
    yield from console_client(tmp_path_factory, viser=False, keep_control=True)


def wait(c: Any, pred: Any, timeout: Any = 15.0) -> Any:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        s = c.get("/api/state").json()
        if pred(s):
            return s
        c.post("/api/heartbeat", headers=OP)
        time.sleep(0.05)
    raise AssertionError(f"timed out in state {s['state']} ({s['reason']})")


def test_workspace_reaches_the_straight_and_fully_bent_poses() -> None:
    m = testbed()
    P = workspace_xz(m, bends=9, insertions=2)
    L, q_max = m.length_mm, m.insertion.max_mm
    assert P.shape == (2 * 9 * 9, 2)
    # straight at either end of the stage: (0, L) and (0, L + q_max)
    for z in (L, L + q_max):
        assert np.min(np.hypot(P[:, 0], P[:, 1] - z)) < 1e-9
    # nothing farther from the base than the length plus the stage; mirror-symmetric in x
    assert np.max(np.hypot(P[:, 0], P[:, 1])) <= L + q_max + 1e-9
    assert np.allclose(np.sort(P[:, 0]), np.sort(-P[:, 0]))
    with pytest.raises(ValueError, match="bends"):
        workspace_xz(m, bends=1)


def test_workspace_endpoint(client: Any) -> None:
    ws = client.get("/api/workspace").json()
    assert len(ws["points_mm"]) == 3 * 17 * 17
    assert ws["segments"] == 2 and ws["gratings"] == 12 and len(ws["strain_order"]) == 12
    assert ws["avoidance_distance_mm"] == 5.0


def test_preview_is_feasibility_without_applying(client: Any) -> None:
    before = client.get("/api/trajectory").json()
    ok = client.post(
        "/api/trajectory/preview", json={"waypoints_mm": [[0, 160], [-15, 170]], "kind": "spline"}
    ).json()
    assert ok["ok"] and ok["error"] is None and 14 < ok["length_mm"] < 25
    assert ok["points_mm"][0] == pytest.approx([0, 160]) and len(ok["points_mm"]) <= 400
    bad = client.post(
        "/api/trajectory/preview",
        json={"waypoints_mm": [[0, 160], [-40, 20]], "kind": "polyline"},
        headers=OBS,  # any client may preview
    ).json()
    assert not bad["ok"] and bad["code"] == "unreachable", bad
    assert bad["error"].startswith("waypoint 2 at (-40, 20) mm")  # numbered as the canvas does
    assert len(bad["points_mm"]) >= 2  # the path is still drawn
    assert client.get("/api/trajectory").json() == before  # nothing applied
    r = client.post("/api/trajectory/preview", json={"waypoints_mm": [[0, 1]]})
    assert r.status_code == 422 and "waypoints_mm" in r.text


def test_scenario_upload_and_export_round_trip(client: Any) -> None:
    assert client.post("/api/scenarios/case1/load", headers=OP).status_code == 200
    sc = client.get("/api/scenario").json()
    assert sc["kind"] == "tracking" and len(sc["obstacles"]) == 1
    assert sc["controller"]["gain_per_s"] == 30
    sc["obstacles"][0]["radius_mm"] = 20
    r = client.post("/api/scenarios/upload", json=sc, headers=OP)
    assert r.status_code == 200, r.text
    (ob,) = client.get("/api/obstacles").json()["obstacles"].values()
    assert ob["radius_mm"] == 20
    assert client.get("/api/trajectory").json()["trajectory"]["waypoints_mm"][0] == [0, 160]
    # a bad file names the field; an observer may not load
    bad = dict(sc, obstacles=[{"shape": "circle", "center_mm": [0, 10], "radius_mm": 30}])
    r = client.post("/api/scenarios/upload", json=bad, headers=OP)
    assert r.status_code == 422 and "obstacles[0]" in r.json()["detail"]
    r = client.post("/api/scenarios/upload", json={"kind": "tracking"}, headers=OP)
    assert r.status_code == 422 and "name" in r.json()["detail"]
    assert client.post("/api/scenarios/upload", json=sc, headers=OBS).status_code == 403


def test_controller_settings(client: Any) -> None:
    r = client.put("/api/controller", json={"gain_per_s": 12.5}, headers=OP)
    assert r.status_code == 200, r.text
    assert client.get("/api/controller").json()["gain_per_s"] == 12.5
    assert client.put("/api/controller", json={"gain_per_s": -1}, headers=OP).status_code == 422
    r = client.put("/api/controller", json={"gain_per_s": 5, "bogus": 1}, headers=OP)
    assert r.status_code == 422
    assert client.put("/api/controller", json={"gain_per_s": 5}, headers=OBS).status_code == 403
    ev = client.get("/api/events").json()
    assert any(e["message"] == "control applied" for e in ev)


def test_a_run_replays_at_display_rate_with_its_plan(client: Any) -> None:
    c = client
    assert c.post("/api/scenarios/case1/load", headers=OP).status_code == 200
    assert c.post("/api/mode", json={"mode": "cl"}, headers=OP).status_code == 200
    uid = c.post("/api/arm", headers=OP).json()["data"]["session"]
    wait(c, lambda st: st["state"] == "armed")
    assert c.post("/api/start", headers=OP).status_code == 200
    snaps = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        snaps.append(c.get("/api/state").json()["telemetry"])
        c.post("/api/heartbeat", headers=OP)
        time.sleep(0.1)
    # the plots' data: strains per grating, the critical point and d₀ beside the distance
    s = snaps[-1]
    assert len(s["strain_ue"]) == 12 and s["state"] == "running"
    assert s["critical_mm"] is not None and s["d0_mm"] is not None
    assert np.hypot(*s["d0_mm"]) == pytest.approx(s["obstacle_distance_mm"], rel=1e-6, abs=1e-6)
    c.post("/api/stop", headers=OP)
    wait(c, lambda st: st["state"] == "stopped")
    time.sleep(0.5)  # recorded while stopped
    assert c.post("/api/reset", headers=OP).status_code == 200
    r = c.get(f"/api/sessions/{uid}/replay", params={"hz": 20})
    assert r.status_code == 200, r.text
    rep = r.json()
    assert rep["complete"] and rep["plan"]["trajectory"]["type"] == "spline"
    frames = rep["frames"]
    t = np.array([f["stamp_ns"] for f in frames]) / 1e9
    # ≤ 20 frames a second, but for the frames kept because the lifecycle state changed
    states = [f["state"] for f in frames]
    close = np.flatnonzero(np.diff(t) < 0.05 - 1e-3) + 1
    assert all(states[i] != states[i - 1] for i in close)
    assert rep["ticks"] >= 100 * (t[-1] - t[0])  # every tick was counted, few decoded
    assert 20 * (t[-1] - t[0]) * 0.8 <= len(frames) <= 20 * (t[-1] - t[0]) + 1 + len(close)
    # the model backbone in every frame of the run (from its first frame on, stopped too);
    # none while armed before it, nor in the idle tick the reset may leave in the session.
    # (This read "the last three quarters of the frames": it failed on CI when that idle
    # tick after the reset was recorded before the session closed.)
    first_run = states.index("running")
    run = [f for f in frames[first_run + 1 :] if f["state"] in ("running", "stopped")]
    assert len(run) >= 0.5 * (len(frames) - first_run) and all(f["model_xz"] for f in run)
    assert not any(f["model_xz"] for f in frames if f["state"] in ("armed", "idle"))
    # the same frames as the recording's library reader
    f = c.app.state.console.store.file(uid)
    direct = replay_frames(f, hz=20)
    assert [f["tick"] for f in direct.frames] == [f["tick"] for f in frames]
    # raw wavelengths of every new interrogator sample the loop took, beside its strains
    ticks = read_session(f, topics={"/loop/tick"}).topic("/loop/tick")

    # no state is thinned away, however short (armed lasted a few ticks here)
    def runs(xs: Any) -> Any:
        return [x for i, x in enumerate(xs) if i == 0 or x != xs[i - 1]]

    assert runs(states) == runs([t["state"] for t in ticks])
    assert {"armed", "running", "stopped"} <= set(states)
    raw = [t for t in ticks if t.get("wavelengths_nm")]
    assert len(raw) >= 0.9 * len(ticks) and all(len(t["wavelengths_nm"]) >= 12 for t in raw)
    assert all(1500 < x < 1600 for x in raw[-1]["wavelengths_nm"])
    # the 3-D view shows a frame, then goes back to live
    page = {"X-Tendril-Client": "page-1"}  # the page whose own 3-D view shows it
    r = c.put("/api/replay/frame", json={"uid": uid, "index": 3, "hz": 20}, headers=page)
    console = c.app.state.console
    shown = console.shown_replay_frame("page-1")
    assert (
        r.status_code == 200 and shown is not None and shown["frame"]["tick"] == frames[3]["tick"]
    )
    # the session's own obstacles (its recorded plan), at the session's time of the frame
    assert shown["obstacles"] == (rep["plan"] or {}).get("obstacles", {})
    assert shown["session_t_s"] == (frames[3]["stamp_ns"] - frames[0]["stamp_ns"]) / 1e9
    # a page that went away lets go
    assert console.shown_replay_frame("page-1", max_age_s=0.0) is None
    r = c.put("/api/replay/frame", json={"uid": uid, "index": 10**6, "hz": 20}, headers=page)
    assert r.status_code == 422 and "index" in r.text
    r = c.put("/api/replay/frame", json={"uid": uid, "index": None}, headers=page)
    assert r.status_code == 200
    assert c.app.state.console.shown_replay_frame("page-1") is None
    assert c.get("/api/sessions/nope/replay").status_code == 404
    assert c.get(f"/api/sessions/{uid}/replay", params={"hz": 0}).status_code == 422


def test_ui_settings(client: Any) -> None:
    ui = client.get("/api/ui").json()
    states = ui.pop("op_states")
    assert ui == {"viser_port": None, "viser_path": None, "telemetry_hz": 60.0}
    # the loop's own table of the states each command is taken in, for the page's buttons
    from server.rt.protocol import OP_STATES

    assert states == {op: list(s) for op, s in OP_STATES.items()}
    assert states["arm"] == ["idle"] and states["start"] == ["armed"]


def test_preview_predicts_the_run_and_names_where_a_path_breaks(client: Any) -> None:
    """The preview simulates the controller on the model: predicted tip path, joint margins,
    predicted max error, fast enough to follow a dragged waypoint; a path that no continuous
    motion follows is red from where it breaks."""
    body = {"waypoints_mm": [[0, 160], [-15, 168], [-30, 165], [-20, 150]], "kind": "spline"}
    t0 = time.perf_counter()
    ok = client.post("/api/trajectory/preview", json=body).json()
    took_s = time.perf_counter() - t0
    assert ok["ok"], ok["error"]
    assert len(ok["predicted_xz_mm"]) > 100 and ok["predicted_max_error_mm"] < 0.5
    assert set(ok["joint_margin"]) == {"insertion", "proximal bend", "distal bend"}
    assert len(ok["s_mm"]) == len(ok["points_mm"]) and ok["s_mm"][-1] == pytest.approx(
        ok["length_mm"], abs=0.01
    )
    assert (
        took_s < 5.0
    )  # interactive (docs/measurements.md's figure is from tendril bench steering)
    down = {"waypoints_mm": [[0, 160], [0, 156], [0, 152]], "kind": "polyline"}
    bad = client.post("/api/trajectory/preview", json=down).json()
    assert not bad["ok"] and bad["code"] == "joint_limit", bad
    assert "no continuous motion" in bad["error"]  # for people
    assert bad["fail_s_mm"] is not None and bad["fail_s_mm"] < 5.0


def test_a_completed_run_closes_its_session_as_completed(client: Any, tmp_path: Path) -> None:
    r = client.put(
        "/api/trajectory",
        json={
            "waypoints_mm": [[0, 160], [-5, 161]],
            "kind": "polyline",
            "speed_mm_per_s": 5,
            "dwell_s": [0.2, 0.2],
        },
        headers=OP,
    )
    assert r.status_code == 200, r.text
    predicted = r.json()["data"]["predicted_max_error_mm"]
    assert predicted < 0.5
    assert client.post("/api/arm", headers=OP).status_code == 200
    wait(client, lambda s: s["state"] == "armed")
    assert client.post("/api/start", headers=OP).status_code == 200
    errors: list[float] = []  # the run's tracking error, as a client samples it
    t0 = time.monotonic()
    while (s := client.get("/api/state").json())["state"] in ("armed", "running"):
        if s["state"] == "running" and "error_mm" in s["telemetry"]:
            errors.append(float(np.linalg.norm(s["telemetry"]["error_mm"])))
        client.post("/api/heartbeat", headers=OP)
        assert time.monotonic() - t0 < 15.0, s["state"]
        time.sleep(0.02)
    s = wait(client, lambda s: s["state"] == "done")
    assert s["telemetry"]["t_run_s"] == pytest.approx(s["telemetry"]["duration_s"], abs=0.02)
    t0 = time.monotonic()
    while client.get("/api/sessions").json()[0]["active"] and time.monotonic() - t0 < 5:
        time.sleep(0.05)
    newest = client.get("/api/sessions").json()[0]
    assert newest["exit_status"] == "completed" and newest["reason"].startswith("run completed")
    events = [e["kind"] for e in client.get("/api/events").json()]
    assert "completed" in events and "summary" in events
    # the run's summary (issue 29's item 3): beside Apply's prediction, in the sessions table,
    # the recording's metadata and `tendril replay --json`
    rs = newest["run_summary"]
    assert rs["end"] == "done" and rs["predicted_max_error_mm"] == predicted, rs
    assert rs["duration_s"] == pytest.approx(s["telemetry"]["duration_s"], abs=0.1)
    assert rs["samples"] > 20 and len(errors) > 5
    assert rs["mean_error_mm"] <= rs["max_error_mm"]
    # it saw at least what a client saw (the summary rounds to 0.1 µm: 0.21674 reads 0.2167)
    assert rs["max_error_mm"] >= max(errors) - 0.5e-4 - 1e-9
    assert rs["mean_error_mm"] == pytest.approx(float(np.mean(errors)), abs=0.1)
    assert rs["alarm_count"] == 0
    # each of the plan's obstacles (an earlier test's may be there), and how close it came
    obstacles = client.get("/api/obstacles").json()["obstacles"]
    assert set(rs["closest_mm"]) == {o.get("name") or oid for oid, o in obstacles.items()}
    assert all(d > 0.0 for d in rs["closest_mm"].values()), rs["closest_mm"]
    mcap = tmp_path / "run.mcap"
    mcap.write_bytes(client.get(f"/api/sessions/{newest['uid']}/download").content)
    meta = read_session(mcap).metadata["session"]
    assert json.loads(meta["run_summary"]) == rs
    out = subprocess.run(
        [sys.executable, "-m", "cli", "replay", str(mcap), "--json"],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    assert json.loads(out.stdout)["run_summary"] == rs
    assert client.post("/api/reset", headers=OP).status_code == 200
    wait(client, lambda s: s["state"] == "idle")


def body_length_mm(client: Any, body: Any) -> float:
    return float(client.post("/api/trajectory/preview", json=body).json()["length_mm"])


def test_apply_refuses_a_path_the_testbed_preview_sees_jolt(client: Any) -> None:
    """The model preview passes it; the run on the testbed's friction model does not."""
    before = client.get("/api/trajectory").json()
    body = {"waypoints_mm": JOLTING, "kind": "spline", "speed_mm_per_s": 3.0}
    assert client.post("/api/trajectory/preview", json=body).json()["ok"]  # interactive: model
    r = client.put("/api/trajectory", json=body, headers=OP)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert "friction model" in detail and "mm along the path" in detail
    # and what the operator can change (issue 29's item 1): the friction's segment and what
    # would help, or the obstacle the shaft touches and to move it
    assert "would help" in detail or "move the obstacle" in detail, detail
    assert 0.0 < r.json()["fail_s_mm"] <= body_length_mm(client, body)  # the page draws it red
    assert client.get("/api/trajectory").json() == before  # nothing applied


def test_arm_previews_a_loaded_scenario_on_the_testbed(client: Any) -> None:
    """A scenario file is loaded without Apply's previews: arm makes the testbed's, and
    refuses a path it sees jolt; nothing moves."""
    sc = {
        "name": "jolting",
        "kind": "tracking",
        "trajectory": {"type": "spline", "waypoints_mm": JOLTING, "speed_mm_per_s": 3.0},
        "obstacles": [],
    }
    assert client.post("/api/scenarios/upload", json=sc, headers=OP).status_code == 200
    r = client.post("/api/arm", headers=OP)
    assert r.status_code == 409 and r.json()["kind"] == "friction", r.text
    assert r.json()["detail"].startswith("arm: trajectory: on the testbed's friction model")
    assert client.get("/api/state").json()["state"] == "idle"
    # the refusal is in the event log (and so the page's Events tab and a latched alarm)
    refused = [e for e in client.get("/api/events").json() if e["kind"] == "refused"]
    assert refused, "no refused event"
    ev = refused[-1]
    assert (ev["severity"], ev["message"]) == ("warning", r.json()["detail"])


def test_a_scenario_keeps_its_trajectory_type(client: Any) -> None:
    """Case II is a polyline and stays one (the kind was guessed from the sample density, and a
    polyline with long legs came back as a spline); Case I is a spline."""
    client.post("/api/control", headers=OP)
    for name, kind in (("case2", "polyline"), ("case1", "spline")):
        r = client.post(f"/api/scenarios/{name}/load", headers=OP)
        assert r.status_code == 200, r.text
        assert client.get("/api/trajectory").json()["trajectory"]["type"] == kind, name
