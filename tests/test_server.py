"""The server through its API (FastAPI TestClient with the lifespan): the real-time loop in its
worker process, the simulated testbed behind it, a whole closed-loop session from arm to stop,
the recording read back, control ownership, interlocks, WebSocket telemetry and errors."""

from __future__ import annotations

import itertools
import json
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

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
from tests.server_client import BASE, OBS, OP, _free_port, client, state, to_idle, wait_state  # noqa: F401
from tests.viewer_checks import node_check, official_decode


def test_a_closed_loop_session_from_arm_to_stop_is_recorded(client: Any) -> None:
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
    assert r.status_code == 409 and r.json()["refusal"] == "wrong_state", r.text
    assert "needs state armed" in r.json()["detail"]  # for people: which state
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


def test_observers_cannot_command_but_can_stop(client: Any) -> None:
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


def test_losing_the_operators_heartbeat_stops_motion(client: Any) -> None:
    c = client
    c.post("/api/control", headers=OP)
    c.post("/api/scenarios/case1/load", headers=OP)
    c.post("/api/arm", headers=OP)
    c.post("/api/start", headers=OP)
    s = wait_state(c, "stopped", timeout=6.0, beat=False)
    assert s["cause"] == "heartbeat", s
    to_idle(c)


def test_bad_input_is_refused_with_a_clear_message(client: Any) -> None:
    c = client
    c.post("/api/control", headers=OP)
    r = c.put("/api/trajectory", json={"waypoints_mm": [[0, 160], [300, 10]]}, headers=OP)
    assert r.status_code == 422 and r.json()["kind"] == "unreachable", r.text
    assert "is not reachable" in r.json()["detail"]  # for people
    r = c.post("/api/obstacles", json={"center_mm": [0, 40], "radius_mm": 10}, headers=OP)
    assert r.status_code == 422 and r.json()["kind"] == "collision", r.text
    r = c.post("/api/obstacles", json={"center_mm": [0, "a"], "radius_mm": 10}, headers=OP)
    assert r.status_code == 422
    r = c.post("/api/mode", json={"mode": "fast"}, headers=OP)
    assert r.status_code == 422
    r = c.post("/api/obstacles", json={"center_mm": [40, 100], "radius_mm": -1}, headers=OP)
    assert r.status_code == 422
    missing = c.post("/api/scenarios/nope/load", headers=OP)
    assert missing.status_code == 404 and missing.json()["refusal"] == "not_found", missing.text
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


def test_websocket_telemetry_control_and_malformed_messages(client: Any) -> None:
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
        errors: list[dict[str, Any]] = []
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


def _check_ws_message(m: dict[str, Any]) -> str:
    """``m`` is the message its ``type`` names in server/ws_messages.py: its keys (no more, the
    required ones all there) and their values (validated by the TypedDict)."""
    from pydantic import TypeAdapter

    from server.ws_messages import WS_BY_TYPE

    td: Any = WS_BY_TYPE[m["type"]]  # a TypedDict class
    keys = td.__required_keys__ | td.__optional_keys__
    assert set(m) <= keys, (m["type"], sorted(set(m) - keys))
    assert td.__required_keys__ <= set(m), (m["type"], sorted(td.__required_keys__ - set(m)))
    TypeAdapter(td).validate_python(m)
    return str(m["type"])


def test_every_websocket_message_is_its_typed_envelope(client: Any) -> None:
    """What /ws sends, message by message, is the TypedDict of its type (the page's generated
    ``ServerMessage``): hello, telemetry, an event, replies, errors of every kind, resumed."""
    c = client
    c.delete("/api/control", headers=OP)
    seen: set[str] = set()
    with c.websocket_connect("ws://127.0.0.1:8000/ws") as ws:
        hello = ws.receive_json()
        seen.add(_check_ws_message(hello))
        ws.send_text(json.dumps({"type": "request_control", "id": 1}))
        ws.send_text(json.dumps({"type": "command", "op": "mode", "mode": "ol", "id": 2}))
        ws.send_text(json.dumps({"type": "command", "op": "start", "id": 3}))  # 409
        ws.send_text(json.dumps({"type": "command", "op": "mode", "mode": "x", "id": 4}))  # 422
        ws.send_text(json.dumps({"type": "command", "op": "mode", "mode": "cl", "id": 5}))
        t0 = time.monotonic()
        while not {"reply", "error", "telemetry", "event"} <= seen and time.monotonic() - t0 < 10:
            seen.add(_check_ws_message(ws.receive_json()))
    with c.websocket_connect("ws://127.0.0.1:8000/ws") as ws2:
        _check_ws_message(ws2.receive_json())
        ws2.send_text(
            json.dumps(
                {"type": "resume", "client_id": hello["client_id"], "secret": hello["secret"]}
            )
        )
        # telemetry and events may come first (the first socket's control event): each checked
        while (kind := _check_ws_message(m := ws2.receive_json())) not in ("resumed", "error"):
            pass
        assert kind == "resumed", m
        seen.add(kind)
    assert seen == {"hello", "reply", "error", "telemetry", "event", "resumed"}, seen
    c.post("/api/control", headers=OP, params={"force": "true"})


def test_the_pages_socket_handlers_are_the_server_messages() -> None:
    """The page's Link handlers (main.js) name the server's message types, and every type but
    ``reply`` (the page sends commands over REST; on its socket only heartbeats and resume,
    which get no reply)."""
    import re

    from server.ws_messages import WS_BY_TYPE

    types = set(WS_BY_TYPE)
    js = (Path(__file__).resolve().parents[1] / "web" / "js" / "main.js").read_text()
    body = re.search(r"new Link\(\{(.*?)\n\}\);", js, re.S)
    assert body, "new Link({...}) not found in web/js/main.js"
    named = set(re.findall(r"^  ([a-z_]+):", body.group(1), re.M)) - {"open", "close"}
    assert named == types - {"reply"}, (sorted(named - types), sorted(types - named))


def test_a_token_is_required_off_loopback_and_checked(tmp_path: Path) -> None:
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
