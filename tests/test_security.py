"""Who may command, tried as an attacker would: a hostile web page (its Origin), DNS rebinding
(a foreign Host), a client id copied from the public state, a string where a boolean belongs.
Stop stays open to anyone, with no identity."""

from __future__ import annotations

import time
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.app import ServeSettings, create_app

BASE = "http://127.0.0.1:8000"
OWN = {"Origin": BASE}
EVIL = {"Origin": "http://evil.example"}


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Any:
    data = tmp_path_factory.mktemp("data")
    app = create_app(ServeSettings(viser_port=None, data_dir=data))
    with TestClient(app, base_url=BASE) as c:
        yield c


def _take(c: Any, cid: Any, **params: Any) -> Any:
    r = c.post("/api/control", headers={"X-Tendril-Client": cid}, params=params)
    assert r.status_code == 200, r.text
    return {"X-Tendril-Client": cid, "X-Tendril-Secret": r.json()["secret"]}


def test_a_socket_from_another_page_is_refused_before_it_can_do_anything(client: Any) -> None:
    with (
        pytest.raises(WebSocketDisconnect) as closed,
        client.websocket_connect("ws://127.0.0.1:8000/ws", headers=EVIL) as ws,
    ):
        ws.receive_json()
    assert closed.value.code == 4403
    with client.websocket_connect(
        "ws://127.0.0.1:8000/ws", headers=OWN
    ) as ws:  # the console's own page
        hello = ws.receive_json()
        assert hello["type"] == "hello" and len(hello["secret"]) >= 24


def test_state_changing_requests_from_another_origin_are_refused(client: Any) -> None:
    r = client.post("/api/control", headers={"X-Tendril-Client": "page", **EVIL})
    assert r.status_code == 403 and "evil.example" in r.json()["detail"]
    assert client.get("/api/state").json()["controller"] != "page"
    assert client.post("/api/stop", headers=EVIL).status_code == 403  # even stop: not its page
    assert client.get("/api/state", headers=EVIL).status_code == 200  # reading is not commanding
    ok = client.post("/api/control", headers={"X-Tendril-Client": "page", **OWN})
    assert ok.status_code == 200
    client.delete(
        "/api/control",
        headers={"X-Tendril-Client": "page", "X-Tendril-Secret": ok.json()["secret"]},
    )


def test_a_foreign_host_header_is_refused_dns_rebinding(client: Any) -> None:
    r = client.get("/api/state", headers={"Host": "evil.example:8000"})
    assert r.status_code == 400 and "evil.example" in r.json()["detail"]
    with (
        pytest.raises(WebSocketDisconnect),
        client.websocket_connect("ws://127.0.0.1:8000/ws", headers={"Host": "evil.example"}) as ws,
    ):
        ws.receive_json()
    assert client.get("/api/state", headers={"Host": "localhost:8000"}).status_code == 200


def test_a_copied_client_id_cannot_command(client: Any) -> None:
    op = _take(client, "op-a", name="Alice")
    st = client.get("/api/state").json()
    assert st["controller"] == "op-a" and st["controller_name"] == "Alice (op-a)"  # public
    events = client.get("/api/events").json()
    assert any(e["message"].startswith("Alice (op-a) holds control") for e in events)
    # every event while she holds control says so (the take, and a command's after it)
    client.post("/api/mode", json={"mode": "ol"}, headers={"X-Tendril-Client": "op-a", **op})
    after = client.get("/api/events").json()
    took = next(i for i, e in enumerate(after) if e["message"].startswith("Alice (op-a) holds"))
    assert all(e["operator"] == "Alice (op-a)" for e in after[took:]), after[took:]
    copied = {"X-Tendril-Client": "op-a"}
    assert client.post("/api/mode", json={"mode": "ol"}, headers=copied).status_code == 403
    wrong = {**copied, "X-Tendril-Secret": "guess"}
    r = client.post("/api/mode", json={"mode": "ol"}, headers=wrong)
    assert r.status_code == 403 and "secret" in r.json()["detail"]
    # taking over (force) or releasing with the copied id is refused too
    assert client.post("/api/control", headers=copied, params={"force": True}).status_code == 403
    assert client.delete("/api/control", headers=copied).json()["controller"] == "op-a"
    assert client.post("/api/mode", json={"mode": "cl"}, headers=op).status_code == 200
    client.delete("/api/control", headers=op)


def test_force_must_be_a_real_boolean(client: Any) -> None:
    op = _take(client, "op-b")
    with client.websocket_connect("ws://127.0.0.1:8000/ws", headers=OWN) as ws:
        ws.receive_json()
        ws.send_json({"type": "request_control", "force": "false", "id": 1})
        while (m := ws.receive_json())["type"] not in ("reply", "error"):
            pass
        assert m["type"] == "error" and m["code"] == 422 and "force" in m["error"]
        assert client.get("/api/state").json()["controller"] == "op-b"
        ws.send_json({"type": "request_control", "force": True, "id": 2})
        while (m := ws.receive_json())["type"] not in ("reply", "error"):
            pass
        assert m["type"] == "reply" and m["controller"].startswith("c-")
    # the socket closed: its control is kept for a reconnect (5 s), then released
    held = client.get("/api/state").json()["controller"]
    assert held is not None and held.startswith("c-")
    t0 = time.monotonic()
    while client.get("/api/state").json()["controller"] is not None and time.monotonic() - t0 < 8:
        time.sleep(0.2)
    assert client.get("/api/state").json()["controller"] is None
    client.delete("/api/control", headers=op)


def test_stop_needs_no_identity(client: Any) -> None:
    op = _take(client, "op-c")
    assert client.post("/api/scenarios/case1/load", headers=op).status_code == 200
    r = client.post("/api/arm", headers=op)
    assert r.status_code == 200 and r.json()["state"] == "armed", r.text
    r = client.post("/api/stop")  # no client id, no secret: a safety command
    assert r.status_code == 200 and r.json()["state"] == "stopped"
    assert client.post("/api/reset", headers=op).json()["state"] == "idle"
    client.delete("/api/control", headers=op)


def test_a_known_id_needs_its_secret_to_take_control_again(client: Any) -> None:
    op = _take(client, "op-d")
    client.delete("/api/control", headers=op)
    r = client.post("/api/control", headers={"X-Tendril-Client": "op-d"})
    assert r.status_code == 403
    assert client.post("/api/control", headers=op).status_code == 200
    client.delete("/api/control", headers=op)
    bad = client.post("/api/control", headers={"X-Tendril-Client": "<script>"})
    assert bad.status_code == 422  # ids by pattern


# --- input at the edge ---------------------------------------------------------------------------
def test_non_finite_numbers_are_refused_naming_the_field(client: Any) -> None:
    op = _take(client, "op-e")
    body = '{"waypoints_mm": [[0, 160], [NaN, 150]], "kind": "polyline"}'
    r = client.put(
        "/api/trajectory", content=body, headers={**op, "Content-Type": "application/json"}
    )
    assert r.status_code == 422 and "waypoints_mm" in r.text
    r = client.put(
        "/api/config",
        content='{"control": {"gain_per_s": Infinity}}',
        headers={**op, "Content-Type": "application/json"},
    )
    assert r.status_code == 422 and "gain_per_s" in r.json()["detail"]
    client.delete("/api/control", headers=op)


def test_ids_and_names_are_checked_before_use(client: Any) -> None:
    op = _take(client, "op-f")
    assert client.get("/api/sessions/" + "a" * 300 + "/download").status_code == 404
    assert client.get("/api/sessions/..%2F..%2Fetc/download").status_code == 404
    assert client.post("/api/scenarios/" + "x" * 100 + "/load", headers=op).status_code == 404
    r = client.post("/api/scenarios/nosuch/load", headers=op)
    assert r.status_code == 404 and "shipped" in r.json()["detail"]
    assert client.delete("/api/obstacles/" + "o" * 200, headers=op).status_code == 404
    # a name outside the declared pattern (ASCII: the schema's regex dialect reads it so)
    r = client.post("/api/control", params={"name": "à"}, headers={"X-Tendril-Client": "op-f2"})
    assert r.status_code == 422 and "name" in r.text
    client.delete("/api/control", headers=op)


def test_a_huge_body_is_refused_before_it_is_read(client: Any) -> None:
    op = _take(client, "op-g")
    wp = [[0.0, 150.0 + (k % 10)] for k in range(2_000_000 // 16)]
    import json
    import time

    blob = json.dumps({"trajectory": {"waypoints_mm": wp}})
    t0 = time.monotonic()
    r = client.post(
        "/api/scenarios/upload", content=blob, headers={**op, "Content-Type": "application/json"}
    )
    assert r.status_code == 413 and time.monotonic() - t0 < 2.0
    many = {"trajectory": {"type": "polyline", "waypoints_mm": wp[:500], "speed_mm_per_s": 5}}
    r = client.post("/api/scenarios/upload", json=many, headers=op)
    assert r.status_code == 422 and "at most 200" in r.json()["detail"]
    client.delete("/api/control", headers=op)


def test_bad_websocket_frames_get_a_reply_and_the_socket_stays(client: Any) -> None:
    with client.websocket_connect("ws://127.0.0.1:8000/ws", headers=OWN) as ws:
        assert ws.receive_json()["type"] == "hello"

        def answer() -> Any:
            while (m := ws.receive_json())["type"] not in ("reply", "error"):
                pass
            return m

        ws.send_bytes(b"\x00\x01binary")
        assert "binary" in answer()["error"]
        ws.send_text("x" * (70 * 1024))
        assert "KiB" in answer()["error"]
        ws.send_text("[" * 5000 + "]" * 5000)
        assert "nested" in answer()["error"]
        ws.send_json({"type": "request_control", "id": 9})  # and it still works
        m = answer()
        assert m["type"] == "reply" and m["controller"].startswith("c-")


def test_a_dropped_socket_is_resumed_with_its_secret_within_the_grace_only(client: Any) -> None:
    """Reconnecting, a socket takes up the client it was (id and secret from before the drop),
    control kept; not with a wrong secret, not while the old socket is still there, not after
    the grace (5 s): then control was released."""
    url = "ws://127.0.0.1:8000/ws"
    with client.websocket_connect(url, headers=OWN) as ws:
        old = ws.receive_json()
        ws.send_json({"type": "request_control", "force": True, "id": 1})
        while (m := ws.receive_json())["type"] not in ("reply", "error"):
            pass
        assert m["type"] == "reply" and m["controller"] == old["client_id"], m
        with client.websocket_connect(url, headers=OWN) as other:
            other.receive_json()
            resume = {"type": "resume", "client_id": old["client_id"], "secret": old["secret"]}
            other.send_json(resume)
            while (m := other.receive_json())["type"] not in ("error", "resumed"):
                pass
            assert m["type"] == "error" and m["code"] == 403  # the old socket is still connected
    # the old socket closed: within the grace, the right secret resumes it
    with client.websocket_connect(url, headers=OWN) as ws:
        fresh = ws.receive_json()
        ws.send_json({"type": "resume", "client_id": old["client_id"], "secret": "x" * 32})
        while (m := ws.receive_json())["type"] not in ("error", "resumed"):
            pass
        assert m["type"] == "error" and m["code"] == 403  # a wrong secret
        ws.send_json({"type": "resume", "client_id": old["client_id"], "secret": old["secret"]})
        while (m := ws.receive_json())["type"] not in ("error", "resumed"):
            pass
        assert m["type"] == "resumed" and m["client_id"] == old["client_id"]
        assert m["controller"] == old["client_id"]
        assert client.get("/api/state").json()["controller"] == old["client_id"]
        assert not client.app.state.console.lease.known(fresh["client_id"])  # forgotten
    # closed again, and nobody resumes it: after the grace control is released
    time.sleep(5.5)
    assert client.get("/api/state").json()["controller"] is None
    kinds = [e["message"] for e in client.get("/api/events").json() if e["kind"] == "control"]
    assert any("did not reconnect in time: control released" in k for k in kinds), kinds
