"""The console as an operator at a rig and a lab network meet it (issue 26's findings, each a
test that failed before its fix): a stop during Arm's long preview cancels the arm, the console
served to other computers by the machine's own names, query numbers range-checked, the
download's media type as the OpenAPI says."""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import ServeSettings, create_app
from tests.server_client import BASE, operated_console, state


@pytest.fixture
def client(tmp_path: Path) -> Iterator[Any]:
    yield from operated_console(tmp_path)


def _long_case1() -> dict[str, Any]:
    """Case I with a 200 s last dwell: Arm's testbed preview of it takes seconds."""
    sc = json.loads((Path(__file__).parents[1] / "core/scenarios/case1.json").read_text())
    sc["name"] = "case1-long"
    sc["trajectory"]["dwell_s"] = [2, 200]
    return dict(sc)


@pytest.mark.timeout(180)
def test_a_stop_during_arms_preview_cancels_the_arm(client: Any) -> None:
    """STOP answered "idle" during Arm's 54 s preview, and when the preview finished the
    console armed anyway. Now the stop cancels it: Arm answers 409 ``cancelled`` soon after,
    nothing is armed, no session is opened."""
    c = client
    r = c.post("/api/scenarios/upload", json=_long_case1(), headers=c.op)
    assert r.status_code == 200, r.text
    answer: dict[str, Any] = {}

    def arm() -> None:
        t0 = time.monotonic()
        resp = c.post("/api/arm", headers=c.op)
        answer.update(status=resp.status_code, body=resp.json(), s=time.monotonic() - t0)

    t = threading.Thread(target=arm)
    t.start()
    time.sleep(1.0)  # the preview is under way
    assert "status" not in answer, answer  # (it is: a 214 s path takes seconds)
    t_stop = time.monotonic()
    assert c.post("/api/stop").status_code == 200  # from anyone, no identity
    t.join(60)
    assert answer["status"] == 409, answer
    assert answer["body"]["refusal"] == "cancelled", answer
    assert time.monotonic() - t_stop < 5.0  # the preview gave up, it did not run out
    time.sleep(0.5)
    s = state(c)
    assert s["state"] == "idle" and s["session"] is None, s
    # and arm afterwards is the operator's to ask again
    assert "arm" in s["allowed_ops"]


@pytest.mark.timeout(120)
def test_a_stop_during_apply_cancels_it(client: Any) -> None:
    c = client
    body = {
        "waypoints_mm": [[0, 160], [-15, 170], [-30, 165], [-10, 162]],
        "kind": "spline",
        "speed_mm_per_s": 1.0,
        "dwell_s": [2, 60],
    }
    answer: dict[str, Any] = {}

    def apply() -> None:
        resp = c.put("/api/trajectory", json=body, headers=c.op)
        answer.update(status=resp.status_code, body=resp.json())

    t = threading.Thread(target=apply)
    t.start()
    time.sleep(1.5)
    assert c.post("/api/stop").status_code == 200
    t.join(60)
    if answer["status"] == 200:  # the previews were done before the stop: nothing to cancel
        pytest.fail(f"Apply finished within 1.5 s; the test needs a longer path: {answer}")
    assert answer["status"] == 409 and answer["body"]["refusal"] == "cancelled", answer
    assert c.get("/api/trajectory").json()["trajectory"] is None  # nothing applied


def _own_name() -> str:
    return socket.gethostname().lower()


@pytest.mark.timeout(120)
def test_off_loopback_the_machines_own_names_are_served_and_foreign_ones_refused(
    tmp_path: Path,
) -> None:
    """``--host 0.0.0.0 --token T``: every request by the machine's own address got 400
    "not a name this console serves". Now its names and addresses are served (with the
    token), ``--allow-host`` adds a proxy's, and a foreign Host still gets 400."""
    settings = ServeSettings(
        host="0.0.0.0", token="T", viser_port=None, data_dir=tmp_path, hosts=("proxy.lab",)
    )
    names = settings.host_names()
    assert _own_name() in names
    addresses = [n for n in names if n.replace(".", "").isdigit() and not n.startswith("127.")]
    auth = {"Authorization": "Bearer T"}
    with TestClient(create_app(settings), base_url=BASE) as c:
        for host in [_own_name(), *addresses]:
            r = c.get("/api/state", headers={"Host": f"{host}:8000", **auth})
            assert r.status_code == 200, (host, r.text)
            assert c.get("/api/state", headers={"Host": f"{host}:8000"}).status_code == 401
        r = c.get("/api/state", headers={"Host": "proxy.lab", **auth})
        assert r.status_code == 200
        # a page served through the proxy may command (its origin has the scheme's port)
        r = c.post(
            "/api/stop",
            headers={"Host": "proxy.lab", "Origin": "https://proxy.lab", **auth},
        )
        assert r.status_code == 200, r.text
        r = c.get("/api/state", headers={"Host": "evil.example:8000", **auth})
        assert r.status_code == 400 and "not a name this console serves" in r.text
        r = c.post(
            "/api/stop",
            headers={"Host": f"{_own_name()}:8000", "Origin": "http://evil.example", **auth},
        )
        assert r.status_code == 403


def test_allow_host_takes_names_only() -> None:
    for bad in ("http://x", "a/b", "", "x y", "h:8000/"):
        with pytest.raises(ValueError, match="--allow-host"):
            ServeSettings(hosts=(bad,)).check()
    ServeSettings(hosts=("proxy.lab", "10.0.0.7", "fd00::2")).check()


def test_a_loopback_console_serves_no_other_name() -> None:
    assert ServeSettings().host_names() == {"127.0.0.1", "localhost", "::1"}


@pytest.mark.timeout(120)
def test_query_numbers_are_range_checked_and_the_download_says_its_type(client: Any) -> None:
    c = client
    for hz in ("5e-324", "0", "-1", "1e308", "nan", "inf"):
        r = c.get(f"/api/sessions/none/replay?hz={hz}")
        assert r.status_code == 422, (hz, r.status_code, r.text)
        assert "hz" in r.text
    r = c.put("/api/replay/frame", json={"uid": "x", "index": 0, "hz": 5e-324})
    assert r.status_code == 422 and "hz" in r.text
    spec = c.get("/openapi.json").json()
    ok = spec["paths"]["/api/sessions/{uid}/download"]["get"]["responses"]["200"]
    assert list(ok["content"]) == ["application/octet-stream"], ok


@pytest.mark.timeout(120)
def test_home_on_a_bent_shaft_is_refused_through_the_api(client: Any) -> None:
    """Reset → Home after a run that ended bent answered "drives homed: positions zeroed";
    now 409 with the measured bends, and Straighten then Home is the way."""
    c = client
    assert c.post("/api/scenarios/case1/load", headers=c.op).status_code == 200
    assert c.post("/api/arm", headers=c.op).status_code == 200
    r = c.post("/api/start", headers=c.op)
    assert r.status_code == 200, r.text
    _beat_until(c, "done", 60)
    assert c.post("/api/reset", headers=c.op).status_code == 200
    r = c.post("/api/calibration/home", headers=c.op)
    assert r.status_code == 409 and "straighten first" in r.json()["detail"], r.text
    # the op named once (the loop's text had it too: "home: home: the FBG reads …")
    assert r.json()["detail"].startswith("home: the FBG reads the bends"), r.text
    assert r.json()["refusal"] == "not_straight"
    assert "straighten" in state(c)["allowed_ops"]
    r = c.post("/api/straighten", headers=c.op)
    assert r.status_code == 200, r.text
    _beat_until(c, "idle", 30)
    r = c.post("/api/calibration/home", headers=c.op)
    assert r.status_code == 200, r.text


def _beat_until(c: Any, want: str, timeout_s: float) -> dict[str, Any]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        s: dict[str, Any] = state(c)
        if s["state"] == want:
            return s
        assert s["state"] not in ("fault", "stopped") or want in ("fault", "stopped"), s
        c.post("/api/heartbeat", headers=c.op)
        time.sleep(0.1)
    raise AssertionError(f"state {state(c)}, wanted {want}")
