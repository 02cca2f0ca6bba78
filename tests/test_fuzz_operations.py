"""Every state has a way out: a stateful fuzz (hypothesis) over the operator's commands on the
served console (the real worker, the simulated testbed in its own process), with the devices'
process and the worker killed among them (docs/architecture.md "Lifecycle").

After every step: a documented state with a way out in ``allowed_ops`` (reset wherever the
state needs one), no 5xx, the tension invariant (running, no tendon measured over
``max_tension_N + tension_margin_N``), nothing armed or moving after a stop, not even an arm
that was in flight when it came. At the end of every example: reset reaches idle, and a
shipped scenario arms and runs.

Bounded here (``TENDRIL_FUZZ_EXAMPLES`` × ``TENDRIL_FUZZ_STEPS``, 5 × 25 by default); the long
run of the acceptance::

    TENDRIL_FUZZ_EXAMPLES=40 TENDRIL_FUZZ_STEPS=50 .venv/bin/python -m pytest -p no:cacheprovider \\
        tests/test_fuzz_operations.py --hypothesis-seed=26 -s

prints its step count, kills and time at the end (``-s``).
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st
from hypothesis.stateful import (
    RuleBasedStateMachine,
    initialize,
    invariant,
    rule,
    run_state_machine_as_test,
)

from core.params import testbed
from server.app import ServeSettings, create_app
from server.rt.protocol import LoopState

BASE = "http://127.0.0.1:8000"
EXAMPLES = int(os.environ.get("TENDRIL_FUZZ_EXAMPLES", "5"))
STEPS = int(os.environ.get("TENDRIL_FUZZ_STEPS", "25"))
STATES = {str(s) for s in LoopState}
CTL = testbed().control
#: what every example did, for the long run's figures
TALLY: Counter[str] = Counter()


def _children(pid: int) -> list[int]:
    out: list[int] = []
    tasks = Path(f"/proc/{pid}/task")
    if not tasks.is_dir():  # the worker is gone already
        return out
    for task in tasks.iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


class Rig:
    """The console under test and its operator's identity."""

    def __init__(self, c: TestClient, console: Any) -> None:
        self.c, self.console = c, console
        self.op: dict[str, str] = {"X-Tendril-Client": "fuzz-op"}
        r = c.post("/api/control", headers=self.op)
        assert r.status_code == 200, r.text
        self.op["X-Tendril-Secret"] = r.json()["secret"]

    def call(self, method: str, path: str, **kw: Any) -> Any:
        """A request; never a 5xx (the server side's exceptions raise in the TestClient)."""
        kw.setdefault("headers", self.op)
        r = self.c.request(method, path, **kw)
        TALLY["requests"] += 1
        assert r.status_code < 500, (method, path, r.status_code, r.text)
        return r

    def state(self) -> dict[str, Any]:
        r = self.call("GET", "/api/state")
        assert r.status_code == 200, r.text
        s: dict[str, Any] = r.json()
        return s

    def wait(self, want: set[str], timeout_s: float, beat: bool = True) -> dict[str, Any]:
        t0 = time.monotonic()
        while True:
            s = self.state()
            if s["state"] in want and s["loop_alive"]:
                return s
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError(f"state {s['state']} ({s['reason']}), wanted {want}")
            if beat:
                self.call("POST", "/api/heartbeat")
            time.sleep(0.05)

    def to_idle(self) -> None:
        """The operator's way back to idle from anywhere: stop, reset (a new loop when it is
        gone), within 20 s."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < 20.0:
            s = self.state()
            if s["state"] == "idle" and s["loop_alive"]:
                return
            if s["state"] in ("armed", "running"):
                self.call("POST", "/api/stop")
            elif s["state"] in ("stopped", "fault", "done") or not s["loop_alive"]:
                assert "reset" in s["allowed_ops"], s
                self.call("POST", "/api/reset")
            time.sleep(0.1)
        raise AssertionError(f"no way back to idle: {self.state()}")


_RIG: Rig | None = None


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    global _RIG
    data = tmp_path_factory.mktemp("fuzz")
    app = create_app(ServeSettings(viser_port=None, data_dir=data))
    with TestClient(app, base_url=BASE) as c:
        _RIG = Rig(c, app.state.console)
        yield _RIG
    _RIG = None


coord = st.floats(-25.0, 25.0, allow_nan=False)
paths = st.lists(st.tuples(coord, st.floats(150.0, 175.0)), min_size=1, max_size=3)


class Operator(RuleBasedStateMachine):
    """An operator (and the rig) doing anything in any order."""

    def __init__(self) -> None:
        super().__init__()
        assert _RIG is not None
        self.r = _RIG
        self.obstacles: list[str] = []

    @initialize()
    def at_idle(self) -> None:
        self.r.to_idle()
        self.r.call("POST", "/api/control", params={"force": "true"})
        TALLY["examples"] += 1

    # --- the plan ------------------------------------------------------------------------------
    @rule(mode=st.sampled_from(["ol", "cl", "cl-noa", "bogus"]))
    def mode(self, mode: str) -> None:
        self.r.call("POST", "/api/mode", json={"mode": mode})

    @rule(tail=paths, speed=st.floats(3.0, 15.0), kind=st.sampled_from(["spline", "polyline"]))
    def apply(self, tail: list[tuple[float, float]], speed: float, kind: str) -> None:
        body = {
            "waypoints_mm": [[0.0, 160.0], *[[x, z] for x, z in tail]],
            "kind": kind,
            "speed_mm_per_s": speed,
            "dwell_s": [0.5, 0.5],
        }
        self.r.call("PUT", "/api/trajectory", json=body)

    @rule(x=st.floats(-60.0, 60.0), z=st.floats(60.0, 220.0), radius=st.floats(2.0, 30.0))
    def add_obstacle(self, x: float, z: float, radius: float) -> None:
        r = self.r.call("POST", "/api/obstacles", json={"center_mm": [x, z], "radius_mm": radius})
        if r.status_code == 201:
            self.obstacles.append(r.json()["id"])

    @rule()
    def delete_obstacle(self) -> None:
        if self.obstacles:
            self.r.call("DELETE", f"/api/obstacles/{self.obstacles.pop()}")

    @rule(q=st.floats(-5.0, 70.0))
    def insertion(self, q: float) -> None:
        self.r.call("PUT", "/api/insertion", json={"insertion_mm": q})

    @rule(name=st.sampled_from(["case1", "case2", "validation-single", "nope"]))
    def scenario(self, name: str) -> None:
        self.r.call("POST", f"/api/scenarios/{name}/load")

    @rule(gain=st.floats(10.0, 60.0), bad=st.booleans())
    def config(self, gain: float, bad: bool) -> None:
        idle = self.r.state()["state"] == "idle"
        patch = {"control": {"rate_hz": 1e308}} if bad else {"control": {"gain_per_s": gain}}
        r = self.r.call("PUT", "/api/config", json=patch)
        if bad:  # refused whole: by its field when idle (else by the state, first)
            assert r.status_code == (422 if idle else 409), r.text
        TALLY["config"] += 1

    # --- the lifecycle -------------------------------------------------------------------------
    @rule(op=st.sampled_from(["arm", "start", "pause", "reset", "straighten"]))
    def lifecycle(self, op: str) -> None:
        self.r.call("POST", f"/api/{op}")

    @rule(op=st.sampled_from(["tare", "home"]))
    def calibration(self, op: str) -> None:
        self.r.call("POST", f"/api/calibration/{op}")

    @rule()
    def stop(self) -> None:
        assert self.r.call("POST", "/api/stop", headers={}).status_code == 200
        s = self.r.state()
        assert s["state"] not in ("armed", "running"), s  # nothing moves after a stop
        TALLY["stops"] += 1

    @rule(delay=st.floats(0.0, 0.6))
    def arm_then_stop(self, delay: float) -> None:
        """A stop while an arm is in flight (its preview): the stop wins."""
        done = threading.Event()

        def arm() -> None:
            try:
                self.r.call("POST", "/api/arm")
            finally:
                done.set()

        t = threading.Thread(target=arm)
        t.start()
        time.sleep(delay)
        self.r.call("POST", "/api/stop", headers={})
        t.join(120)
        assert done.is_set()
        s = self.r.state()
        if s["state"] in ("armed", "running"):
            # only when the stop reached the loop first (the two requests race: then the arm
            # is a command after the stop, and is the operator's to make)
            evs = self.r.call("GET", "/api/events", params={"limit": 50}).json()
            order = [e["message"] for e in evs if e["kind"] == "command"]
            assert "arm applied" in order and "stop applied" in order, (s, order)
            last_stop = max(i for i, m in enumerate(order) if m == "stop applied")
            last_arm = max(i for i, m in enumerate(order) if m == "arm applied")
            assert last_stop < last_arm, (s, order)
            TALLY["stop_before_arm"] += 1
        TALLY["arm_then_stop"] += 1

    @rule(seconds=st.floats(0.1, 1.5))
    def wait(self, seconds: float) -> None:
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            self.r.call("POST", "/api/heartbeat")
            time.sleep(0.1)

    @rule()
    def no_heartbeat(self) -> None:
        time.sleep(CTL_HEARTBEAT_S + 0.3)  # the loop's heartbeat stop, if it ran
        TALLY["no_heartbeat"] += 1

    @rule(force=st.booleans())
    def control(self, force: bool) -> None:
        """The operator lets control go and takes it back (another client in between)."""
        self.r.call("DELETE", "/api/control")
        other = {"X-Tendril-Client": "fuzz-other"}
        self.r.call("POST", "/api/control", headers=other)
        self.r.call("POST", "/api/arm", headers=other)  # no secret: 403
        self.r.call("POST", "/api/control", params={"force": str(force).lower()})
        self.r.call("POST", "/api/control", params={"force": "true"})

    # --- the rig -------------------------------------------------------------------------------
    @rule()
    def kill_devices(self) -> None:
        worker = self.r.console.loop.proc.pid
        for pid in _children(worker):
            os.kill(pid, signal.SIGKILL)
        TALLY["device_kills"] += 1
        time.sleep(0.5)

    @rule()
    def kill_worker(self) -> None:
        proc = self.r.console.loop.proc
        if proc.is_alive():
            os.kill(proc.pid, signal.SIGKILL)
            TALLY["worker_kills"] += 1
        time.sleep(0.5)

    # --- after every step ----------------------------------------------------------------------
    @invariant()
    def a_documented_state_with_a_way_out(self) -> None:
        s = self.r.state()
        TALLY["steps"] += 1
        TALLY[f"state:{s['state']}"] += 1
        assert s["state"] in STATES, s
        ops = s["allowed_ops"]
        assert ops and "stop" in ops, s
        if s["state"] in ("stopped", "fault", "done") or not s["loop_alive"]:
            assert "reset" in ops, s
        tele = s.get("telemetry") or {}
        if s["state"] == "running" and tele.get("tension_feedback_N"):
            assert max(tele["tension_feedback_N"]) <= CTL.max_tension_N + CTL.tension_margin_N, s

    def teardown(self) -> None:
        """Reset reaches idle, and a shipped scenario arms and runs."""
        r = self.r
        r.to_idle()
        r.call("POST", "/api/control", params={"force": "true"})
        assert r.call("POST", "/api/scenarios/case1/load").status_code == 200
        a = r.call("POST", "/api/arm")
        assert a.status_code == 200, a.text
        s = r.call("POST", "/api/start")
        assert s.status_code == 200, s.text
        r.wait({"running", "done"}, 10.0)
        r.call("POST", "/api/stop", headers={})
        r.to_idle()
        TALLY["teardowns_ran"] += 1


CTL_HEARTBEAT_S = 2.0


@pytest.mark.timeout(3600 + 60 * EXAMPLES * STEPS)
def test_every_state_has_a_way_out(rig: Rig) -> None:
    t0 = time.monotonic()
    TALLY.clear()
    run_state_machine_as_test(
        Operator,
        settings=settings(
            max_examples=EXAMPLES,
            stateful_step_count=STEPS,
            deadline=None,
            database=None,
            suppress_health_check=list(HealthCheck),
            # no shrinking: each step takes real time on a real console (one shrink of a
            # failure ran past five minutes); the failing sequence is printed as found
            phases=[Phase.explicit, Phase.generate],
            print_blob=True,
        ),
    )
    print(f"\nfuzz: {dict(TALLY)} in {time.monotonic() - t0:.0f} s")
    assert TALLY["teardowns_ran"] == TALLY["examples"] >= 1
