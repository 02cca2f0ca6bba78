"""The one command router (``server/routes.py``): every operation is reachable on REST and on
the WebSocket with the same answer, and ``allowed_ops`` names what the console takes now."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import ServeSettings, create_app
from server.routes import OPERATIONS

BASE = "http://127.0.0.1:8000"


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Any:
    app = create_app(ServeSettings(viser_port=None, data_dir=tmp_path_factory.mktemp("data")))
    with TestClient(app, base_url=BASE) as c:
        yield c


def _ws_reply(ws: Any, msg: Any) -> Any:
    ws.send_json(msg)
    while (m := ws.receive_json())["type"] not in ("reply", "error"):
        pass
    return m


def test_every_operation_has_its_rest_route_and_nothing_else_commands(client: Any) -> None:
    routes = {
        (m.upper(), path)
        for path, ops in client.app.openapi()["paths"].items()
        for m in ops
        if m not in ("get", "head")
    }
    table = {(o.method, "/api" + o.path) for o in OPERATIONS.values()}
    assert table <= routes, table - routes
    # the state-changing routes outside the table: control, heartbeat, configuration, the
    # scenario upload, a session's deletion, the replay's frame and the preview
    rest = {p for _, p in routes - table}
    assert rest == {
        "/api/control",
        "/api/heartbeat",
        "/api/config",
        "/api/scenarios/upload",
        "/api/sessions/{uid}",
        "/api/replay/frame",
        "/api/trajectory/preview",
    }, rest


def test_rest_and_websocket_answer_an_operation_alike(client: Any) -> None:
    """The same refusal on both ways in (409, the loop's code), the same validation (422)."""
    with client.websocket_connect("ws://127.0.0.1:8000/ws") as ws:
        hello = ws.receive_json()
        m = _ws_reply(ws, {"type": "request_control"})
        assert m["ok"], m
        me = {"X-Tendril-Client": hello["client_id"], "X-Tendril-Secret": hello["secret"]}
        # start in idle: refused by the loop's table on both
        r = client.post("/api/start", headers=me)
        w = _ws_reply(ws, {"type": "command", "op": "start", "id": 1})
        assert r.status_code == 409 and w["code"] == 409, (r.text, w)
        assert r.json()["refusal"] == w["refusal"] == "wrong_state"
        assert r.json()["detail"] == w["error"]
        # a body the model refuses: 422 on both, naming the field
        r = client.post("/api/mode", headers=me, json={"mode": "fast"})
        w = _ws_reply(ws, {"type": "command", "op": "mode", "mode": "fast", "id": 2})
        assert r.status_code == 422 and w["code"] == 422
        assert "mode" in r.text and "mode" in w["error"]
        # an operation both take: the mode, applied through the same table
        w = _ws_reply(ws, {"type": "command", "op": "mode", "mode": "ol", "id": 3})
        assert w["ok"] and w["data"]["state"] == "idle", w
        assert client.get("/api/state").json()["mode"] == "ol"
        r = client.post("/api/mode", headers=me, json={"mode": "cl"})
        assert r.status_code == 200 and r.json()["state"] == "idle"
        # an obstacle added, moved and deleted through the socket, seen on REST
        ob = {"center_mm": [30.0, 100.0], "radius_mm": 4.0}
        w = _ws_reply(ws, {"type": "command", "op": "add_obstacle", "id": 4, **ob})
        assert w["ok"], w
        oid = w["data"]["id"]
        moved = {"center_mm": [35.0, 100.0], "radius_mm": 4.0}
        w = _ws_reply(ws, {"type": "command", "op": "move_obstacle", "oid": oid, **moved})
        assert w["ok"], w
        assert client.get("/api/obstacles").json()["obstacles"][oid]["center_mm"] == [35.0, 100.0]
        w = _ws_reply(ws, {"type": "command", "op": "delete_obstacle", "oid": oid, "id": 5})
        assert w["ok"] and oid not in client.get("/api/obstacles").json()["obstacles"]
        # fields an operation does not take, and an unknown one
        w = _ws_reply(ws, {"type": "command", "op": "arm", "speed": 3})
        assert w["code"] == 422 and "takes no fields" in w["error"], w
        w = _ws_reply(ws, {"type": "command", "op": "launch"})
        assert w["code"] == 409 and w["refusal"] == "unknown_command", w
        assert "'launch'" in w["error"], w
        w = _ws_reply(ws, {"type": "command", "op": "scenario", "name": 7})
        assert w["code"] == 422 and "name must be a string" in w["error"], w


def test_allowed_ops_follow_the_state_and_the_plan(client: Any) -> None:
    s = client.get("/api/state").json()
    assert s["state"] == "idle"
    allowed = set(s["allowed_ops"])
    # idle: the edits, tare, home and obstacles; no start, pause or reset; arm needs a path
    assert {"mode", "trajectory", "controller", "insertion", "scenario", "tare"} <= allowed
    assert {"add_obstacle", "stop"} <= allowed
    assert not {"start", "pause", "reset", "arm"} & allowed, allowed
    with client.websocket_connect("ws://127.0.0.1:8000/ws") as ws:
        hello = ws.receive_json()
        _ws_reply(ws, {"type": "request_control", "force": True})
        me = {"X-Tendril-Client": hello["client_id"], "X-Tendril-Secret": hello["secret"]}
        r = client.post("/api/scenarios/case1/load", headers=me)
        assert r.status_code == 200, r.text
        assert "arm" in r.json()["allowed_ops"]  # a reply carries them too
        # the telemetry the page enables its buttons by carries the same list (the first
        # frames may have been queued before the load)
        seen: list[list[str]] = []
        while len(seen) < 60 and not (seen and "arm" in seen[-1]):
            if (m := ws.receive_json())["type"] == "telemetry":
                seen.append(m["allowed_ops"])
        assert "arm" in seen[-1] and "start" not in seen[-1], seen[-1]
