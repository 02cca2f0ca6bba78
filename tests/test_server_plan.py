"""The server through its API, beyond one session (``test_server.py``): the tare applied,
recorded and stored; configuration edits; the 3-D view and its gizmos; the run's phase; the
interrogator's stale bound; a scenario loaded whole or not at all."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from websockets.typing import Subprotocol

from recordings.reader import read_session
from server.app import ServeSettings, create_app
from tests.server_client import BASE, OBS, OP, _free_port, client, state, to_idle, wait_state  # noqa: F401


def straighten(c: Any) -> None:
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


def settle_shape(c: Any, tol_mm: Any = 0.05, timeout_s: Any = 8.0) -> Any:
    """Wait until the measured tip's 0.5-s mean moves less than ``tol_mm``."""

    def mean_x() -> Any:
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


def test_calibration_is_applied_recorded_and_stored(client: Any) -> None:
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
    # the tare zeroed ε₀ where the pretension compresses the shaft: the tip-force estimate
    # keeps that compression as its axial zero, stored with λ₀, and reads no force
    zero = stored["force_axial_zero_N"]
    assert len(zero) == 4 and all(2.0 < z < 20.0 for z in zero), zero

    def axial_after(seconds: float = 1.0) -> float:
        time.sleep(seconds)
        return float(state(c)["telemetry"]["tip_force_axial_N"])

    assert abs(axial_after()) < 0.05
    # the tare survives a configuration change (the loop restarts with the console's copy)
    assert c.get("/api/config").json()["manipulator"]["fbg"]["reference_wavelengths_nm"] == lam
    r = c.put("/api/config", json={"control": {"gain_per_s": 25.0}}, headers=OP)
    assert r.status_code == 200, r.text
    assert c.get("/api/config").json()["manipulator"]["fbg"]["reference_wavelengths_nm"] == lam
    sensing = c.get("/api/config").json()["manipulator"]["sensing"]
    assert sensing["force_axial_zero_N"] == zero
    assert abs(axial_after(2.0)) < 0.05  # a new loop: its estimate starts from the stored zero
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


def test_configuration_edits_are_validated_and_applied_only_when_idle(client: Any) -> None:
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
    assert r.status_code == 409 and r.json()["refusal"] == "wrong_state", r.text
    to_idle(c)


def test_the_3d_view_follows_and_its_gizmos_go_through_the_api(client: Any) -> None:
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

    def drag_from(client_id: Any, x_m: Any) -> Any:
        class FromClient:
            phase = "end"

        FromClient.client_id = client_id  # type: ignore[attr-defined]  # viser's event's
        gizmo.position = (x_m, 0.0, 0.110)
        for cb in gizmo._impl_aux.update_cb:
            cb(FromClient())
        return c.get("/api/obstacles").json()["obstacles"][oid]["center_mm"]

    assert drag_from(7, 0.060) == pytest.approx([50, 110])  # a client viser does not know
    with connect(
        f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol(f"viser-v{viser.__version__}")]
    ) as ws:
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


def test_the_run_phase_and_the_3d_view_follow_the_run_and_its_replay(client: Any) -> None:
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
    # a replayed frame (the session finished by reset), for one page: its recorded obstacles,
    # kept for that page's own 3-D view; the shared (live) scene stays live (issue 29's item
    # 5: one page's replay took over everyone's view)
    assert c.post("/api/reset", headers=OP).status_code == 200
    rep = c.get(f"/api/sessions/{uid}/replay").json()
    i = next(k for k, f in enumerate(rep["frames"]) if (f["t_run_s"] or 0) > 5)
    body = {"uid": uid, "index": i}
    assert c.put("/api/replay/frame", json=body).status_code == 422  # whose view?
    page = {"X-Tendril-Client": "page-a"}
    assert c.put("/api/replay/frame", json=body, headers=page).status_code == 200
    shown = c.app.state.console.shown_replay_frame("page-a")
    assert shown["frame"]["t_run_s"] == rep["frames"][i]["t_run_s"]
    assert oid in shown["obstacles"]
    assert c.app.state.console.shown_replay_frame("page-b") is None  # the others: live
    time.sleep(3 / scene.hz)
    x, _, z = scene.obstacles[oid][0].position  # live: the plan's (idle: its centre)
    assert z * 1000 == pytest.approx(200, abs=0.05)
    assert {e["kind"] for e in rep["events"]} >= {"session", "command", "completed"}
    c.put("/api/replay/frame", json={"uid": uid, "index": None}, headers=page)
    assert c.app.state.console.shown_replay_frame("page-a") is None
    c.delete(f"/api/obstacles/{oid}", headers=OP)


def test_the_interrogators_stale_bound_is_the_loops(tmp_path: Path) -> None:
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
        assert console.loop.setup["limits"].stale_ms == 120.0  # what the worker got


def test_a_scenario_is_loaded_whole_or_not_at_all(client: Any) -> None:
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
    assert r.status_code == 409 and r.json()["refusal"] == "wrong_state", r.text
    assert "(now stopped)" in r.json()["detail"]  # for people
    assert c.get("/api/config").json()["manipulator"]["control"] == before  # nothing applied
    to_idle(c)
    r = c.post("/api/scenarios/upload", json=other, headers=OP)
    assert r.status_code == 200, r.text
    got = c.get("/api/config").json()["manipulator"]["control"]["gain_per_s"]
    assert got == before["gain_per_s"] / 2
    assert c.post("/api/scenarios/case1/load", headers=OP).status_code == 200
