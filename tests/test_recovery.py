"""Every state has a way out by reset, none needs a server restart: the simulated devices'
process killed mid-run, the loop's worker killed, each recovered by reset within its bound."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import ServeSettings, create_app

BASE = "http://127.0.0.1:8000"


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


@pytest.fixture
def client(tmp_path: Path) -> Any:
    app = create_app(ServeSettings(viser_port=None, data_dir=tmp_path))
    with TestClient(app, base_url=BASE) as c:
        r = c.post("/api/control", headers={"X-Tendril-Client": "op"})
        c.op = {"X-Tendril-Client": "op", "X-Tendril-Secret": r.json()["secret"]}
        c.console = app.state.console
        yield c


def _policies(pid: int) -> dict[int, int]:
    """Each thread of ``pid``: its scheduling policy."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):  # a thread that just ended
            out[int(task.name)] = os.sched_getscheduler(int(task.name))
    return out


def _state(c: Any) -> Any:
    return c.get("/api/state").json()


def _wait(c: Any, want: Any, timeout: Any) -> Any:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        s = _state(c)
        if s["state"] == want:
            return s
        c.post("/api/heartbeat", headers=c.op)
        time.sleep(0.05)
    raise AssertionError(f"state {_state(c)}, wanted {want}")


def _run(c: Any) -> None:
    assert c.post("/api/scenarios/case1/load", headers=c.op).status_code == 200
    assert c.post("/api/arm", headers=c.op).status_code == 200
    r = c.post("/api/start", headers=c.op)
    assert r.status_code == 200, r.text
    _wait(c, "running", 10)


@pytest.mark.timeout(120)
def test_device_death_is_a_fault_and_reset_brings_the_devices_back(client: Any) -> None:
    c = client
    _run(c)
    worker = c.console.loop.proc.pid
    sims = _children(worker)  # the simulated devices' process (the testbed, drives, FBG)
    assert sims
    for pid in sims:
        os.kill(pid, signal.SIGKILL)
    s = _wait(c, "fault", 5)
    assert s["reason"]  # says why (the drives' or the interrogator's silence)
    t0 = time.monotonic()
    r = c.post("/api/reset", headers=c.op)
    assert r.status_code == 200, r.text
    _wait(c, "idle", 5)
    assert time.monotonic() - t0 <= 5.0
    assert set(_children(worker)) - set(sims)  # a new simulated testbed
    # The new devices' threads (CAN notifier, bus sender, FBG receiver) are placed as the first
    # ones were: where the loop runs at FIFO, they do too (at normal priority on the loop's CPU
    # the loop starves them). The loop's own thread is the process's main thread.
    pol = _policies(worker)
    if pol.pop(worker) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO:
        normal = [tid for tid, p in pol.items() if p & ~os.SCHED_RESET_ON_FORK != os.SCHED_FIFO]
        assert not normal, f"threads left at normal priority after the reopen: {normal}"
    # and it works: arm and run again
    assert c.post("/api/arm", headers=c.op).status_code == 200
    assert c.post("/api/start", headers=c.op).status_code == 200
    _wait(c, "running", 10)
    c.post("/api/stop", headers=c.op)
    sessions = c.get("/api/sessions").json()
    assert any(x["exit_status"] == "fault" for x in sessions)


@pytest.mark.timeout(120)
def test_worker_death_is_a_fault_and_reset_starts_a_new_worker(client: Any) -> None:
    c = client
    _run(c)
    uid = _state(c)["session"]
    os.kill(c.console.loop.proc.pid, signal.SIGKILL)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 5 and _state(c)["loop_alive"]:
        time.sleep(0.05)
    s = _state(c)
    assert not s["loop_alive"] and s["state"] == "fault" and "process ended" in s["reason"]
    r = c.post("/api/arm", headers=c.op)
    assert r.status_code == 409  # nothing but reset
    t0 = time.monotonic()
    r = c.post("/api/reset", headers=c.op)
    assert r.status_code == 200, r.text
    s = _wait(c, "idle", 10)
    assert time.monotonic() - t0 <= 10.0 and s["loop_alive"]
    info = next(x for x in c.get("/api/sessions").json() if x["uid"] == uid)
    assert info["exit_status"] == "fault" and not info["active"]
    # the plan went with the old loop: loading it again runs
    _run(c)
    c.post("/api/stop", headers=c.op)


@pytest.mark.timeout(120)
def test_a_loop_that_does_not_restart_after_a_configuration_change_is_a_fault_with_a_way_out(
    client: Any,
) -> None:
    """PUT /api/config restarts the loop; when the new one does not start (CI once: the
    simulated devices' port taken meanwhile) the answer is a 409 naming why (it was a 500),
    the state is fault with that reason, and reset starts a loop."""
    c = client
    real = c.console._start_loop

    def fail() -> None:
        raise RuntimeError("devices did not open: sim-testbed: ended before it was ready")

    c.console._start_loop = fail
    try:
        r = c.put("/api/config", json={"control": {"gain_per_s": 25.0}}, headers=c.op)
    finally:
        c.console._start_loop = real
    assert r.status_code == 409, r.text
    assert "the real-time loop did not start: devices did not open" in r.json()["detail"]
    s = _state(c)
    assert s["state"] == "fault" and not s["loop_alive"]
    assert "sim-testbed: ended before it was ready" in s["reason"]
    assert c.get("/api/config").json()["manipulator"]["control"]["gain_per_s"] == 25.0
    t0 = time.monotonic()
    r = c.post("/api/reset", headers=c.op)
    assert r.status_code == 200, r.text
    s = _wait(c, "idle", 10)
    assert s["loop_alive"] and time.monotonic() - t0 <= 10.0
