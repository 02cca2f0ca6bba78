"""Every state has a way out by reset, none needs a server restart: the simulated devices'
process killed mid-run, the loop's worker killed, each recovered by reset within its bound."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.server_client import operated_console


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


@pytest.fixture
def client(tmp_path: Path) -> Iterator[Any]:
    yield from operated_console(tmp_path)


def _put_config_failing(c: Any, patch: dict[str, Any], fail_first: int, why: str) -> Any:
    """``PUT /api/config`` with the first ``fail_first`` loop starts failing with ``why``
    (the devices' port taken meanwhile, as CI once saw); the answer."""
    real = c.console._start_loop
    calls = {"n": 0}

    def start() -> Any:
        calls["n"] += 1
        if calls["n"] <= fail_first:
            raise RuntimeError(why)
        return real()

    c.console._start_loop = start
    try:
        return c.put("/api/config", json=patch, headers=c.op)
    finally:
        c.console._start_loop = real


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
    # says why, by its code: the drives' or the interrogator's silence, not a failed tick
    faults = [e for e in c.get("/api/events").json() if e["kind"] == "fault"]
    assert faults and faults[-1]["cause"] in ("device", "stale_fbg"), faults[-1:]
    assert faults[-1]["message"] and s["reason"]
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
    assert not s["loop_alive"] and s["state"] == "fault" and s["cause"] == "loop_exit", s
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
def test_a_configuration_whose_loop_does_not_start_is_rolled_back(client: Any) -> None:
    """PUT /api/config restarts the loop; when the new one does not start (CI once: the
    simulated devices' port taken meanwhile) the answer is a 409 naming why, and the last good
    configuration runs again: idle, the loop alive, the old gain."""
    c = client
    gain = c.get("/api/config").json()["manipulator"]["control"]["gain_per_s"]
    why = "devices did not open: sim-testbed: ended before it was ready"
    r = _put_config_failing(c, {"control": {"gain_per_s": 25.0}}, 1, why)
    assert r.status_code == 409, r.text
    body = r.json()["detail"]
    assert "did not start with the new configuration: devices did not open" in body
    assert "the last good configuration runs again" in body
    s = _wait(c, "idle", 10)
    assert s["loop_alive"] and s["reason"] == ""
    assert c.get("/api/config").json()["manipulator"]["control"]["gain_per_s"] == gain


@pytest.mark.timeout(120)
def test_a_loop_that_starts_with_neither_configuration_is_a_fault_with_a_way_out(
    client: Any,
) -> None:
    """Neither the new configuration's loop nor the old one's starts: fault with that reason,
    ``reset`` among the allowed operations, and reset starts a loop."""
    c = client
    why = "devices did not open: sim-testbed: ended before it was ready"
    r = _put_config_failing(c, {"control": {"gain_per_s": 25.0}}, 2, why)
    assert r.status_code == 409, r.text
    assert "nor with the last good one" in r.json()["detail"]
    s = _state(c)
    assert s["state"] == "fault" and not s["loop_alive"] and "reset" in s["allowed_ops"]
    assert "sim-testbed: ended before it was ready" in s["reason"]
    t0 = time.monotonic()
    r = c.post("/api/reset", headers=c.op)
    assert r.status_code == 200, r.text
    s = _wait(c, "idle", 10)
    assert s["loop_alive"] and time.monotonic() - t0 <= 10.0


@pytest.mark.timeout(120)
def test_a_configuration_the_loop_cannot_run_is_refused_whole(client: Any) -> None:
    """The start-up checks, before anything is applied: a rate the loop does not run, one the
    bus budget does not carry → 422 naming the field; the loop untouched (it was applied, and
    the state was fault with nothing allowed, needing another PUT)."""
    c = client
    before = c.get("/api/config").json()
    for rate, field in ((1e308, "control.rate_hz"), (2000.0, "can")):
        r = c.put("/api/config", json={"control": {"rate_hz": rate}}, headers=c.op)
        assert r.status_code == 422, r.text
        assert r.json()["detail"].startswith(f"{field}:"), r.text
    # a spatial layout (4 tendons at 90° in each segment): it loads, but the loop steers planar
    # ones only (it was tried: "the real-time loop process ended (exit code 1)", rolled back)
    segs = before["manipulator"]["segments"]
    spatial = [
        {
            **seg,
            "tendons": [
                {**t, "angle_deg": t["angle_deg"] + a} for t in seg["tendons"] for a in (0, 90)
            ],
        }
        for seg in segs
    ]
    r = c.put("/api/config", json={"segments": spatial}, headers=c.op)
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith("segments[0].tendons: 4 tendons"), r.text
    assert "planar" in r.json()["detail"], r.text
    assert c.get("/api/config").json() == before
    s = _state(c)
    assert s["state"] == "idle" and s["loop_alive"] and "arm" not in s["allowed_ops"]


@pytest.mark.timeout(120)
def test_the_state_reason_is_the_present_cause(client: Any) -> None:
    """A failed configuration, then a good one, then the worker killed: the state's reason is
    the worker's end, not the configuration's old text."""
    c = client
    _put_config_failing(c, {"control": {"gain_per_s": 25.0}}, 2, "OLD REASON")
    assert c.post("/api/reset", headers=c.op).status_code == 200
    _wait(c, "idle", 10)
    r = c.put("/api/config", json={"control": {"gain_per_s": 30.0}}, headers=c.op)
    assert r.status_code == 200, r.text
    os.kill(c.console.loop.proc.pid, signal.SIGKILL)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 5 and _state(c)["loop_alive"]:
        time.sleep(0.05)
    s = _state(c)
    assert s["state"] == "fault" and s["cause"] == "loop_exit", s
    assert "OLD REASON" not in s["reason"]
