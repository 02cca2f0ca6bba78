"""The server tests' console: the app with its lifespan in a FastAPI TestClient (the loop in
its worker process, the simulated testbed behind it), and the helpers that drive its state."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import ServeSettings, create_app

OP = {"X-Tendril-Client": "op"}
OBS = {"X-Tendril-Client": "observer"}
BASE = "http://127.0.0.1:8000"  # the Host a console on loopback is reached at


def console_client(
    tmp_path_factory: pytest.TempPathFactory, viser: bool = True, keep_control: bool = False
) -> Iterator[Any]:
    """A console (the 3-D view on a free port, or none) in a TestClient; ``op`` registered
    (its secret in :data:`OP`) and holding control if ``keep_control``."""
    data = tmp_path_factory.mktemp("data")
    app = create_app(ServeSettings(viser_port=_free_port() if viser else None, data_dir=data))
    OP.pop("X-Tendril-Secret", None)  # a new console: op is registered anew
    with TestClient(app, base_url=BASE) as c:
        r = c.post("/api/control", headers=OP)  # op's secret, kept for the module's tests
        assert r.status_code == 200, r.text
        OP["X-Tendril-Secret"] = r.json()["secret"]
        if not keep_control:
            c.delete("/api/control", headers=OP)
        c.data_dir = data
        c.scene = app.state.scene
        yield c


def operated_console(data_dir: Any) -> Iterator[Any]:
    """A console without the 3-D view, its own ``op`` holding control: ``c.op`` the headers
    to command with, ``c.console`` the console itself (for the tests that reach into it)."""
    app = create_app(ServeSettings(viser_port=None, data_dir=data_dir))
    with TestClient(app, base_url=BASE) as c:
        r = c.post("/api/control", headers={"X-Tendril-Client": "op"})
        assert r.status_code == 200, r.text
        c.op = {"X-Tendril-Client": "op", "X-Tendril-Secret": r.json()["secret"]}
        c.console = app.state.console
        yield c


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    yield from console_client(tmp_path_factory)


def _free_port() -> Any:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def state(c: Any) -> Any:
    return c.get("/api/state").json()


def wait_state(c: Any, want: Any, timeout: Any = 10.0, beat: Any = True) -> Any:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        s = state(c)
        if s["state"] == want:
            return s
        if beat:
            c.post("/api/heartbeat", headers=OP)
        time.sleep(0.1)
    raise AssertionError(f"state {state(c)['state']} ({state(c)['reason']}), wanted {want}")


def to_idle(c: Any) -> None:
    s = state(c)
    if s["state"] in ("armed", "running"):
        c.post("/api/stop", headers=OP)
    if state(c)["state"] in ("stopped", "fault"):
        assert c.post("/api/reset", headers=OP).status_code == 200
