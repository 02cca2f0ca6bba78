"""The server through its API (FastAPI TestClient with the lifespan): the real-time loop in its
worker process, the simulated testbed behind it, a whole closed-loop session from arm to stop,
the recording read back, control ownership, interlocks, WebSocket telemetry and errors."""

from __future__ import annotations

import itertools
import json
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from recordings.metrics import table2_metrics
from recordings.reader import read_session
from recordings.recover import is_finished
from server.app import ServeSettings, create_app
from server.channels import CHANNELS
from server.messages import EventMessage, FbgRaw, LoopStats, Telemetry
from tests.viewer_checks import node_check, official_decode

OP = {"X-Tendril-Client": "op"}
OBS = {"X-Tendril-Client": "observer"}
BASE = "http://127.0.0.1:8000"  # the Host a console on loopback is reached at


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    data = tmp_path_factory.mktemp("data")
    app = create_app(ServeSettings(viser_port=_free_port(), data_dir=data))
    with TestClient(app, base_url=BASE) as c:
        r = c.post("/api/control", headers=OP)  # op's secret, kept for the module's tests
        OP["X-Tendril-Secret"] = r.json()["secret"]
        c.delete("/api/control", headers=OP)
        c.data_dir = data
        c.scene = app.state.scene
        yield c


def _free_port():
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def state(c):
    return c.get("/api/state").json()


def wait_state(c, want, timeout=10.0, beat=True):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        s = state(c)
        if s["state"] == want:
            return s
        if beat:
            c.post("/api/heartbeat", headers=OP)
        time.sleep(0.1)
    raise AssertionError(f"state {state(c)['state']} ({state(c)['reason']}), wanted {want}")


def to_idle(c):
    s = state(c)
    if s["state"] in ("armed", "running"):
        c.post("/api/stop", headers=OP)
    if state(c)["state"] in ("stopped", "fault"):
        assert c.post("/api/reset", headers=OP).status_code == 200


def test_a_closed_loop_session_from_arm_to_stop_is_recorded(client):
    c = client
    assert c.post("/api/control", headers=OP).json()["controller"] == "op"
    r = c.post("/api/scenarios/case1/load", headers=OP)
    assert r.status_code == 200, r.text
    assert r.json()["data"]["duration_s"] > 5.0 and r.json()["data"]["length_mm"] > 10.0
    assert c.post("/api/mode", json={"mode": "cl"}, headers=OP).status_code == 200
    r = c.post("/api/arm", headers=OP)
    assert r.status_code == 200 and r.json()["state"] == "armed"
    uid = r.json()["data"]["session"]
    assert c.post("/api/start", headers=OP).json()["state"] == "running"
    errors = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 8.0:
        c.post("/api/heartbeat", headers=OP)
        tel = state(c)["telemetry"]
        assert tel["state"] == "running", tel["reason"]
        if tel.get("error_mm") and tel["t_run_s"] > 1.0:
            errors.append(np.hypot(*tel["error_mm"]))
        time.sleep(0.1)
    assert errors and max(errors) < 1.0  # closed loop on the simulated testbed tracks
    # the session still recording downloads as a finished, indexed file
    live = c.get(f"/api/sessions/{uid}/download")
    assert live.status_code == 200
    c.post("/api/heartbeat", headers=OP)
    (Path(c.data_dir) / "live.mcap").write_bytes(live.content)
    # stop is latched: start is refused until reset
    assert c.post("/api/stop", headers=OP).json()["state"] == "stopped"
    r = c.post("/api/start", headers=OP)
    assert r.status_code == 409 and "needs state armed" in r.json()["detail"]
    assert r.json()["refusal"] == "wrong_state"  # the kind, for software
    time.sleep(0.3)
    assert state(c)["state"] == "stopped"
    assert c.post("/api/reset", headers=OP).json()["state"] == "idle"
    assert is_finished(Path(c.data_dir) / "live.mcap")
    partial = read_session(Path(c.data_dir) / "live.mcap", topics={"/loop/tick"})
    assert partial.metadata["session"]["exit_status"] == "recording"
    assert len(partial.messages["/loop/tick"]) > 300
    sessions = c.get("/api/sessions").json()
    info = next(s for s in sessions if s["uid"] == uid)
    assert info["exit_status"] == "stopped" and info["reason"] == "operator stop by op"
    assert not info["active"] and info["size_bytes"] > 10_000
    blob = c.get(f"/api/sessions/{uid}/download")
    assert blob.status_code == 200 and blob.content[:8] == b"\x89MCAP0\r\n"
    f = Path(c.data_dir) / "copy.mcap"
    f.write_bytes(blob.content)
    s = read_session(f)
    assert s.complete, s.error
    assert set(s.messages) == set(CHANNELS)  # every channel present
    for topic, spec in CHANNELS.items():
        body = json.loads(spec.schema_data) if spec.message_encoding == "json" else "protobuf"
        assert s.schemas[topic] == (spec.schema_name, body)
    # the recorded schema is the wire model's, every field of it (made viewer-plain)
    assert set(s.schemas["/loop/tick"][1]["properties"]) == set(Telemetry.model_fields)
    ticks = s.topic("/loop/tick")
    stats = s.topic("/loop/stats")
    numbers = [m["tick"] for m in stats]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # one per tick
    assert [m["tick"] for m in ticks] == numbers
    for m in stats[:50]:
        LoopStats.model_validate(m)
    for m in ticks[::97]:
        Telemetry.model_validate(m)
    for m in s.topic("/events"):
        EventMessage.model_validate(m)
    # every interrogator sample, at the interrogator's rate (1 kHz), not the loop's (100 Hz)
    raw = s.topic("/fbg/raw")
    for m in raw[::53]:
        FbgRaw.model_validate(m)
    seq = [q["sequence"] for m in raw for q in m["samples"]]
    stamps = [q["stamp_ns"] for m in raw for q in m["samples"]]
    assert all(b > a for a, b in itertools.pairwise(seq))  # in order, none twice
    assert seq[-1] - seq[0] + 1 - len(seq) <= len(seq) // 1000  # none lost (UDP on loopback)
    rate_hz = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)
    assert rate_hz == pytest.approx(1000.0, rel=0.05)
    assert len(seq) > 5 * len(numbers)
    assert {len(q["wavelengths_nm"]) for m in raw for q in m["samples"]} == {12}
    assert any(m["op"] == "start" for m in s.topic("/commands"))
    ids = {e["id"] for scene in s.topic("/scene") for e in scene["entities"]}
    assert ids >= {"measured", "model", "obstacles", "reference"}
    meta = s.metadata["session"]
    assert meta["uid"] == uid and meta["exit_status"] == "stopped" and "tendril" in meta
    assert json.loads(meta["interlock_limits"])["max_error_mm"] > 0
    # the viewers read every channel; the timeline is the epoch's
    report = node_check(f)
    assert report["ok"], report
    assert datetime.fromtimestamp(report["first_log_time_ns"] / 1e9, UTC).year >= 2026
    assert (
        abs(s.messages["/loop/tick"][0][0] - ticks[0]["stamp_ns"] - int(meta["epoch_offset_ns"]))
        == 0
    )
    assert set(official_decode(f)) >= {"/scene", "/tip", "/log", "/backbone/measured"}
    metrics = table2_metrics(ticks)
    assert metrics["running_ticks"] > 700 and metrics["mean_error_mm"] < 0.5
    assert metrics["min_obstacle_distance_mm"] > 0.0 and not metrics["collided"]


def test_observers_cannot_command_but_can_stop(client):
    c = client
    c.post("/api/control", headers=OP)
    for path, body in (
        ("/api/arm", None),
        ("/api/mode", {"mode": "ol"}),
        ("/api/scenarios/case2/load", None),
        ("/api/calibration/home", None),
    ):
        r = c.post(path, json=body, headers=OBS)
        assert r.status_code == 403, path
        assert "observers cannot command" in r.json()["detail"]
    r = c.put("/api/trajectory", json={"waypoints_mm": [[0, 160], [-5, 165]]}, headers=OBS)
    assert r.status_code == 403
    assert c.post("/api/control", headers=OBS).status_code == 409  # held by op
    c.post("/api/scenarios/case1/load", headers=OP)
    c.post("/api/arm", headers=OP)
    assert c.post("/api/stop", headers=OBS).json()["state"] == "stopped"  # safety: anyone
    to_idle(c)


def test_losing_the_operators_heartbeat_stops_motion(client):
    c = client
    c.post("/api/control", headers=OP)
    c.post("/api/scenarios/case1/load", headers=OP)
    c.post("/api/arm", headers=OP)
    c.post("/api/start", headers=OP)
    s = wait_state(c, "stopped", timeout=6.0, beat=False)
    assert "operator heartbeat lost" in s["reason"]
    to_idle(c)


def test_bad_input_is_refused_with_a_clear_message(client):
    c = client
    c.post("/api/control", headers=OP)
    r = c.put("/api/trajectory", json={"waypoints_mm": [[0, 160], [300, 10]]}, headers=OP)
    assert r.status_code == 422 and "is not reachable" in r.json()["detail"]
    r = c.post("/api/obstacles", json={"center_mm": [0, 40], "radius_mm": 10}, headers=OP)
    assert r.status_code == 422 and "overlaps the manipulator" in r.json()["detail"]
    r = c.post("/api/obstacles", json={"center_mm": [0, "a"], "radius_mm": 10}, headers=OP)
    assert r.status_code == 422
    r = c.post("/api/mode", json={"mode": "fast"}, headers=OP)
    assert r.status_code == 422
    r = c.post("/api/obstacles", json={"center_mm": [40, 100], "radius_mm": -1}, headers=OP)
    assert r.status_code == 422
    assert c.post("/api/scenarios/nope/load", headers=OP).status_code == 404
    assert c.post("/api/start", headers=OP).status_code == 409
    assert c.get("/api/sessions/../../etc/download").status_code == 404
    # obstacles: create, move, delete through the same validation
    r = c.post("/api/obstacles", json={"center_mm": [40, 100], "radius_mm": 10}, headers=OP)
    assert r.status_code == 201
    oid = r.json()["id"]
    r = c.put(f"/api/obstacles/{oid}", json={"center_mm": [0, 100], "radius_mm": 10}, headers=OP)
    assert r.status_code == 422  # moved onto the backbone
    assert (
        c.put(
            f"/api/obstacles/{oid}", json={"center_mm": [45, 100], "radius_mm": 10}, headers=OP
        ).status_code
        == 200
    )
    assert c.get("/api/obstacles").json()["obstacles"][oid]["center_mm"] == [45, 100]
    assert c.delete(f"/api/obstacles/{oid}", headers=OP).status_code == 200
    assert c.delete(f"/api/obstacles/{oid}", headers=OP).status_code == 404
    assert state(c)["loop_alive"]


def test_websocket_telemetry_control_and_malformed_messages(client):
    c = client
    c.delete("/api/control", headers=OP)
    with (
        c.websocket_connect("ws://127.0.0.1:8000/ws") as a,
        c.websocket_connect("ws://127.0.0.1:8000/ws") as b,
    ):
        ha, hb = a.receive_json(), b.receive_json()
        assert ha["type"] == hb["type"] == "hello" and ha["client_id"] != hb["client_id"]
        a.send_text("{not json")
        a.send_text(json.dumps([1, 2]))
        a.send_text(json.dumps({"type": "command", "op": "mode", "mode": "ol"}))
        errors = []
        while len(errors) < 3:
            m = a.receive_json()
            if m["type"] == "error":
                errors.append(m)
        assert [e["code"] for e in errors] == [422, 422, 403]  # b: not in control
        # the other client kept receiving telemetry
        got = [b.receive_json() for _ in range(5)]
        assert any(m["type"] == "telemetry" and "tick" in m for m in got)
        b.send_text(json.dumps({"type": "request_control", "id": 1}))
        while (m := b.receive_json())["type"] != "reply":
            pass
        assert m["ok"] and m["controller"] == hb["client_id"]
        b.send_text(json.dumps({"type": "command", "op": "mode", "mode": "cl-noa", "id": 2}))
        while (m := b.receive_json())["type"] != "reply":
            pass
        assert m["ok"] and state(c)["mode"] == "cl-noa"
        # a command the state does not allow: its kind for software, not only its text
        b.send_text(json.dumps({"type": "command", "op": "start", "id": 4}))
        while (m := b.receive_json())["type"] != "error":
            pass
        assert m["code"] == 409 and m["refusal"] == "wrong_state", m
        a.send_text(json.dumps({"type": "command", "op": "arm", "id": 3}))
        while (m := a.receive_json())["type"] != "error":
            pass
        assert m["code"] == 403
        # telemetry rate to a client is at most 60 Hz, latest value wins
        t0, n = time.monotonic(), 0
        while time.monotonic() - t0 < 1.0:
            if b.receive_json()["type"] == "telemetry":
                n += 1
        assert 20 <= n <= 62
    # kept 5 s for a reconnect to resume it, then released
    held = state(c)["controller"]
    assert held is not None and held.startswith("c-")
    t0 = time.monotonic()
    while state(c)["controller"] is not None and time.monotonic() - t0 < 8.0:
        time.sleep(0.2)
    assert state(c)["controller"] is None
    c.post("/api/control", headers=OP)
    c.post("/api/mode", json={"mode": "cl"}, headers=OP)


def test_a_token_is_required_off_loopback_and_checked(tmp_path):
    with pytest.raises(ValueError, match="without an access token"):
        create_app(ServeSettings(host="0.0.0.0", viser_port=None, data_dir=tmp_path))
    app = create_app(ServeSettings(viser_port=None, data_dir=tmp_path, token="s3cret"))
    with TestClient(app, base_url=BASE) as c:
        assert c.get("/api/state").status_code == 401
        assert c.get("/api/state", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        with (
            pytest.raises(WebSocketDisconnect) as closed,
            c.websocket_connect("ws://127.0.0.1:8000/ws") as ws,
        ):
            ws.receive_json()
        assert closed.value.code == 4401
        with c.websocket_connect("ws://127.0.0.1:8000/ws?token=s3cret") as ws:
            assert ws.receive_json()["type"] == "hello"


def straighten(c):
    """The operator's way to a straight shaft: arm (the drives ramp to the straight start
    pose), start (which waits for the ramp), stop and reset."""
    to_idle(c)
    c.post("/api/control", headers=OP)
    assert c.post("/api/scenarios/case1/load", headers=OP).status_code == 200
    r = c.post("/api/arm", headers=OP)
    assert r.status_code == 200, r.text
    assert c.post("/api/start", headers=OP).status_code == 200
    assert c.post("/api/stop", headers=OP).json()["state"] == "stopped"
    to_idle(c)


def settle_shape(c, tol_mm=0.05, timeout_s=8.0):
    """Wait until the measured tip's 0.5-s mean moves less than ``tol_mm``."""

    def mean_x():
        xs = []
        for _ in range(5):
            xs.append(state(c)["telemetry"]["measured_xz"][-1][0])
            time.sleep(0.1)
        return sum(xs) / len(xs)

    t0, last = time.monotonic(), mean_x()
    while time.monotonic() - t0 < timeout_s:
        now = mean_x()
        if abs(now - last) < tol_mm:
            return
        last = now


def test_calibration_is_applied_recorded_and_stored(client):
    c = client
    straighten(c)
    c.post("/api/control", headers=OP)
    r = c.post("/api/calibration/home", headers=OP)
    assert r.status_code == 200 and len(r.json()["data"]["positions_mm"]) == 4
    # tare a shaft at rest, as an operator does: after a run the simulated shaft's friction
    # relaxes for a while (its tip moved 0.2 mm in 0.2 s after reset), and a tare over moving
    # samples keeps part of the motion (0.56 mm on CI)
    settle_shape(c)
    # the console refuses a tare while the readings still drift (the shaft settling), and the
    # operator tries again a moment later
    for _ in range(30):
        r = c.post("/api/calibration/tare", headers=OP)
        if r.status_code != 409 or r.json().get("refusal") != "settling":
            break
        time.sleep(0.5)
    assert r.status_code == 200, r.text
    lam = r.json()["data"]["reference_wavelengths_nm"]
    assert len(lam) == 12 and all(1520 < x < 1600 for x in lam)
    stored = json.loads((Path(c.data_dir) / "calibration.json").read_text())
    assert stored["reference_wavelengths_nm"] == lam
    kinds = [e["kind"] for e in c.get("/api/events").json()]
    assert "calibration" in kinds
    # straight after the tare: the measured tip is on the axis (a mean over snapshots: one
    # sample's noise alone moved it 0.52 mm once)
    time.sleep(0.3)
    xs = []
    for _ in range(10):
        xs.append(state(c)["telemetry"]["measured_xz"][-1][0])
        time.sleep(0.05)
    assert abs(sum(xs) / len(xs)) < 0.5, xs
    # the tare survives a configuration change (the loop restarts with the console's copy)
    assert c.get("/api/config").json()["manipulator"]["fbg"]["reference_wavelengths_nm"] == lam
    r = c.put("/api/config", json={"control": {"gain_per_s": 25.0}}, headers=OP)
    assert r.status_code == 200, r.text
    assert c.get("/api/config").json()["manipulator"]["fbg"]["reference_wavelengths_nm"] == lam
    # … and each session records it: the next one's metadata
    assert c.post("/api/scenarios/case1/load", headers=OP).status_code == 200
    r = c.post("/api/arm", headers=OP)
    assert r.status_code == 200, r.text
    uid = r.json()["data"]["session"]
    live = Path(c.data_dir) / "tared.mcap"
    live.write_bytes(c.get(f"/api/sessions/{uid}/download").content)
    to_idle(c)
    meta = read_session(live, topics=set()).metadata["session"]
    assert json.loads(meta["config"])["manipulator"]["fbg"]["reference_wavelengths_nm"] == lam


def test_configuration_edits_are_validated_and_applied_only_when_idle(client):
    c = client
    c.post("/api/control", headers=OP)
    r = c.put("/api/config", json={"control": {"gain_per_s": "fast"}}, headers=OP)
    assert r.status_code == 422 and "control.gain_per_s" in r.json()["detail"]
    r = c.put("/api/config", json={"control": {"gain_per_s": 20.0}}, headers=OP)
    assert r.status_code == 200, r.text
    assert c.get("/api/config").json()["manipulator"]["control"]["gain_per_s"] == 20.0
    assert state(c)["loop_alive"]
    c.post("/api/scenarios/case1/load", headers=OP)
    c.post("/api/arm", headers=OP)
    r = c.put("/api/config", json={"control": {"gain_per_s": 10.0}}, headers=OP)
    assert r.status_code == 409 and "only when idle" in r.json()["detail"]
    to_idle(c)


def test_the_3d_view_follows_and_its_gizmos_go_through_the_api(client):
    from server.scene import Scene3D

    c, live = client, client.scene
    to_idle(c)
    c.post("/api/control", headers=OP)
    r = c.post("/api/obstacles", json={"center_mm": [40, 120], "radius_mm": 8}, headers=OP)
    oid = r.json()["id"]
    t0 = time.monotonic()
    while oid not in live.obstacles and time.monotonic() - t0 < 2:
        time.sleep(0.05)
    assert len(live.obstacles[oid]) == 1  # by default no gizmo: viser's port has no identity
    port = _free_port()
    bridged = [0]  # viser clients that came through the API's /viser/ws
    scene = Scene3D(live.console, "127.0.0.1", port, edits=True, bridged=lambda: bridged[0])
    t0 = time.monotonic()
    while oid not in scene.obstacles and time.monotonic() - t0 < 2:
        time.sleep(0.05)
    sphere, gizmo = scene.obstacles[oid]
    assert np.allclose(sphere.position, (0.040, 0.0, 0.120))
    tel = state(c)["telemetry"]
    pts = np.asarray(scene.measured.points)  # (N − 1, 2, 3) segments, metres
    assert pts.shape == (len(tel["measured_xz"]) - 1, 2, 3)
    assert abs(pts[-1, 1, 2] * 1000 - tel["measured_xz"][-1][1]) < 1.0

    class Drag:
        phase = "end"

    gizmo.position = (0.050, 0.0, 0.110)  # a drag to a free place: accepted, through the API
    for cb in gizmo._impl_aux.update_cb:
        cb(Drag())
    assert c.get("/api/obstacles").json()["obstacles"][oid]["center_mm"] == pytest.approx([50, 110])
    gizmo.position = (0.0, 0.0, 0.100)  # onto the backbone: refused, the gizmo snaps back
    for cb in gizmo._impl_aux.update_cb:
        cb(Drag())
    assert c.get("/api/obstacles").json()["obstacles"][oid]["center_mm"] == pytest.approx([50, 110])
    assert np.allclose(gizmo.position, (0.050, 0.0, 0.110))
    # a client on viser's port directly (a hostile page can reach loopback): no edits while
    # it is there; one that came through the bridge does not stop them
    import viser
    from websockets.sync.client import connect

    from tests.viser_helpers import camera_message

    def drag_from(client_id, x_m):
        class FromClient:
            phase = "end"

        FromClient.client_id = client_id
        gizmo.position = (x_m, 0.0, 0.110)
        for cb in gizmo._impl_aux.update_cb:
            cb(FromClient())
        return c.get("/api/obstacles").json()["obstacles"][oid]["center_mm"]

    assert drag_from(7, 0.060) == pytest.approx([50, 110])  # a client viser does not know
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"]) as ws:
        ws.send(camera_message())  # as viser's client does
        t0 = time.monotonic()
        while not scene.server.get_clients() and time.monotonic() - t0 < 5:
            time.sleep(0.05)
        (direct,) = scene.server.get_clients()
        assert drag_from(direct, 0.060) == pytest.approx([50, 110])  # not through the bridge
        assert np.allclose(gizmo.position, (0.050, 0.0, 0.110))  # snapped back
        bridged[0] = 1  # as if it had come through /viser/ws
        assert drag_from(direct, 0.060) == pytest.approx([60, 110])
    scene.close()
    c.delete(f"/api/obstacles/{oid}", headers=OP)


def test_the_run_phase_and_the_3d_view_follow_the_run_and_its_replay(client):
    """Telemetry names the phase (ramp or ready, then the first dwell, the path, the last dwell,
    done); the 3-D view draws the obstacles where they are at the run's time (a moving one
    moves), no model backbone before the run, and a replayed frame's recorded obstacles."""
    c, scene = client, client.scene
    to_idle(c)
    straighten(c)
    c.post("/api/control", headers=OP)
    assert c.post("/api/scenarios/case1/load", headers=OP).status_code == 200
    r = c.post("/api/obstacles", json={"center_mm": [80, 200], "radius_mm": 5}, headers=OP)
    assert r.status_code == 201, r.text
    oid = r.json()["id"]
    r = c.put(
        f"/api/obstacles/{oid}",
        json={"center_mm": [80, 200], "radius_mm": 5, "velocity_mm_per_s": [0, -2]},
        headers=OP,
    )
    assert r.status_code == 200, r.text
    uid = c.post("/api/arm", headers=OP).json()["data"]["session"]
    phases = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 20:
        tel = state(c)["telemetry"]
        phases.append(tel.get("phase"))
        if tel.get("phase") == "ready":
            assert not scene.model.visible  # armed before the run: no controller, no model
            break
        c.post("/api/heartbeat", headers=OP)
        time.sleep(0.05)
    assert c.post("/api/start", headers=OP).status_code == 200
    while time.monotonic() - t0 < 60:
        s = state(c)
        tel = s["telemetry"]
        phases.append(tel.get("phase"))
        if s["state"] != "running":
            break
        c.post("/api/heartbeat", headers=OP)
        time.sleep(0.05)
    assert s["state"] == "done", s["reason"]
    seen = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert seen[-4:] == ["dwell", "path", "dwell", "done"], seen
    assert seen[0] in ("ramp", "ready") and "ready" in seen
    # the moving obstacle, where the run left it: 2 mm/s down for the run's time
    t_run = state(c)["telemetry"]["t_run_s"]
    time.sleep(3 / scene.hz)
    x, _, z = scene.obstacles[oid][0].position
    assert x * 1000 == pytest.approx(80, abs=1e-6)
    assert z * 1000 == pytest.approx(200 - 2 * t_run, abs=0.05)
    assert scene.model.visible
    # a replayed frame (the session finished by reset): its obstacles at that frame's run time
    assert c.post("/api/reset", headers=OP).status_code == 200
    rep = c.get(f"/api/sessions/{uid}/replay").json()
    i = next(k for k, f in enumerate(rep["frames"]) if (f["t_run_s"] or 0) > 5)
    assert c.put("/api/replay/frame", json={"uid": uid, "index": i}).status_code == 200
    time.sleep(3 / scene.hz)
    x, _, z = scene.obstacles[oid][0].position
    assert z * 1000 == pytest.approx(200 - 2 * rep["frames"][i]["t_run_s"], abs=0.05)
    assert {e["kind"] for e in rep["events"]} >= {"session", "command", "completed"}
    c.put("/api/replay/frame", json={"uid": uid, "index": None})
    c.delete(f"/api/obstacles/{oid}", headers=OP)


def test_the_interrogators_stale_bound_is_the_loops(tmp_path):
    """``[devices.interrogator] stale_ms`` is the loop's FBG staleness interlock (it was
    validated and documented, and nothing read it): in the loop's setup and in the limits
    each session records."""
    cfg = tmp_path / "tendril.toml"
    cfg.write_text("[devices.interrogator]\nstale_ms = 120.0\n")
    app = create_app(ServeSettings(viser_port=None, data_dir=tmp_path / "data", config=cfg))
    with TestClient(app, base_url=BASE):
        console = app.state.console
        assert console.limits().stale_ms == 120.0
        assert console.interlock_limits()["stale_ms"] == 120.0
        assert console.loop.setup["limits"]["stale_ms"] == 120.0  # what the worker got


def test_a_scenario_is_loaded_whole_or_not_at_all(client):
    """Stopped, a scenario load is refused before anything is sent: it sets the controller
    (taken when stopped) and the start insertion (taken only when idle), and used to leave
    the controller changed and the rest refused."""
    c = client
    to_idle(c)
    c.post("/api/control", headers=OP)
    assert c.post("/api/scenarios/case1/load", headers=OP).status_code == 200
    assert c.post("/api/arm", headers=OP).status_code == 200
    assert c.post("/api/stop", headers=OP).json()["state"] == "stopped"
    before = c.get("/api/config").json()["manipulator"]["control"]
    other = {
        "name": "slow-gain",
        "controller": {"gain_per_s": before["gain_per_s"] / 2},
        "start": {"insertion_mm": 5.0},
        "trajectory": {"type": "polyline", "waypoints_mm": [[0, 165], [-10, 163]]},
    }
    r = c.post("/api/scenarios/upload", json=other, headers=OP)
    assert r.status_code == 409, r.text
    assert "loading a scenario needs state idle (now stopped)" in r.json()["detail"]
    assert c.get("/api/config").json()["manipulator"]["control"] == before  # nothing applied
    to_idle(c)
    r = c.post("/api/scenarios/upload", json=other, headers=OP)
    assert r.status_code == 200, r.text
    got = c.get("/api/config").json()["manipulator"]["control"]["gain_per_s"]
    assert got == before["gain_per_s"] / 2
    assert c.post("/api/scenarios/case1/load", headers=OP).status_code == 200
