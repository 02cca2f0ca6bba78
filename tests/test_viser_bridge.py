"""The 3-D view through the API's port (``/viser/``, ``/viser/ws``): behind the same checks as
``/ws`` (Origin, Host, the token), while viser itself listens on loopback only."""

from __future__ import annotations

import socket
import time
from typing import Any

import pytest
import viser
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.app import ServeSettings, create_app
from tests.viser_helpers import camera_message

BASE = "http://127.0.0.1:8000"
WS = "ws://127.0.0.1:8000/viser/ws"
PROTO = [f"viser-v{viser.__version__}"]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Any:
    port = _free_port()
    app = create_app(
        ServeSettings(viser_port=port, data_dir=tmp_path_factory.mktemp("d"), token="s3cret")
    )
    with TestClient(app, base_url=BASE) as c:
        c.viser_port = port
        yield c


def test_the_page_is_told_to_use_the_bridge_and_its_client_page_comes_through_it(
    client: Any,
) -> None:
    ui = client.get("/api/ui", headers={"Authorization": "Bearer s3cret"}).json()
    assert ui["viser_path"] == "/viser/"
    r = client.get("/viser/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert b"<html" in r.content.lower()
    assert client.get("/viser/../api/state").status_code in (401, 404)  # no walking out


def test_the_bridged_socket_needs_the_pages_origin_and_the_token(client: Any) -> None:
    for url, headers, code in (
        (WS + "?token=s3cret", {"Origin": "http://evil.example"}, 4403),
        (WS, {"Origin": BASE}, 4401),
        (WS + "?token=wrong", {"Origin": BASE}, 4401),
    ):
        with (
            pytest.raises(WebSocketDisconnect) as closed,
            client.websocket_connect(url, headers=headers, subprotocols=PROTO) as ws,
        ):
            ws.receive_bytes()
        assert closed.value.code == code, (url, headers)
    with (
        pytest.raises(WebSocketDisconnect) as closed,
        client.websocket_connect(WS + "?token=s3cret", subprotocols=["chat"]) as ws,
    ):
        ws.receive_bytes()
    assert closed.value.code == 4400


def test_with_the_token_the_scene_streams_through_the_bridge(client: Any) -> None:
    with client.websocket_connect(
        WS + "?token=s3cret", headers={"Origin": BASE}, subprotocols=PROTO
    ) as ws:
        first = ws.receive_bytes()  # viser's scene messages (msgpack), as on its own port
        assert len(first) > 0
        ws.send_bytes(camera_message())  # the page's camera
        scene = client.app.state.scene
        t0 = time.monotonic()
        while not scene.server.get_clients() and time.monotonic() - t0 < 5:
            time.sleep(0.05)
        assert len(scene.server.get_clients()) == scene.bridged() == 1  # edits possible


def test_viser_itself_listens_on_loopback_only(client: Any) -> None:
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", client.viser_port)) == 0
    addr = client.app.state.scene.server.get_host()
    assert addr in ("127.0.0.1", "localhost")


def test_a_replay_shows_in_its_own_pages_view_only(client: Any) -> None:
    """Issue 29's item 5: each bridged viser client is known by the page it came from (its
    socket's ``?page=``, found through the bridge's local port: viser's connection table); a
    page's replay frame gets that page's viser client its own replay view (the live nodes
    shadowed there), the other page's stays live; back to live, the view goes."""
    scene = client.app.state.scene
    console = client.app.state.console
    frame = {
        "frame": {"t_run_s": 2.0, "measured_xz": [[0.0, 0.0], [1.0, 80.0], [3.0, 160.0]]},
        "session_t_s": 3.5,
        "obstacles": {"ob1": {"center_mm": [20.0, 100.0], "radius_mm": 5.0}},
    }
    with (
        client.websocket_connect(
            WS + "?token=s3cret&page=page-a", headers={"Origin": BASE}, subprotocols=PROTO
        ) as a,
        client.websocket_connect(
            WS + "?token=s3cret&page=page-b", headers={"Origin": BASE}, subprotocols=PROTO
        ) as b,
    ):
        for ws in (a, b):
            ws.receive_bytes()
            ws.send_bytes(camera_message())

        def pages() -> dict[str, int]:  # a previous test's client may still be leaving
            return {pg: c for c in scene.server.get_clients() if (pg := scene.page_of(c))}

        t0 = time.monotonic()
        while len(pages()) < 2 and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        by_page = pages()
        assert set(by_page) == {"page-a", "page-b"}, by_page
        console.show_replay_frame("page-a", frame)

        def shown() -> bool:  # the scene's thread makes the view, then draws the frame in it
            views = list(scene.replays.values())
            return bool(views) and "ob1" in views[0].obstacles

        t0 = time.monotonic()
        while not shown() and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        time.sleep(0.2)  # and the frame's last node set (its obstacle's position)
        assert set(scene.replays) == {by_page["page-a"]}  # page b's view stays live
        view = scene.replays[by_page["page-a"]]
        assert view.label.text == "REPLAY t = 3.50 s (run t 2.00 s)"
        assert set(view.obstacles) == {"ob1"}
        x, _, z = view.obstacles["ob1"][0].position
        assert (x, z) == pytest.approx((0.020, 0.100))
        console.show_replay_frame("page-a", None)
        t0 = time.monotonic()
        while scene.replays and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        assert scene.replays == {}
