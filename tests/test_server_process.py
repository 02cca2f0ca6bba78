"""`tendril serve` as an operator starts it: a process on loopback ports. A clean SIGTERM
finishes the session; a kill -9 mid-session leaves a file from which all but the last few
seconds are recovered; schemathesis fuzzes every endpoint (no 5xx)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from recordings.reader import read_session
from tests.served import Served
from tests.viewer_checks import node_check


def descendants(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            out += [int(child), *descendants(int(child))]
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def test_sigterm_finishes_the_session_and_stops(tmp_path: Path) -> None:
    srv = Served(tmp_path)
    try:
        uid = srv.run_case1(2.0)
        srv.proc.send_signal(signal.SIGTERM)
        assert srv.proc.wait(30) == 0
    finally:
        srv.close()
    s = read_session(tmp_path / "sessions" / f"{uid}.mcap")
    assert s.complete, s.error
    assert s.metadata["session"]["exit_status"] == "shutdown"
    assert "while running" in s.metadata["session"]["reason"]


def test_kill_9_mid_session_leaves_a_recoverable_file(tmp_path: Path) -> None:
    srv = Served(tmp_path)
    try:
        uid = srv.run_case1(8.0)
        family = descendants(srv.proc.pid)  # the loop's worker and the simulated devices
        assert len(family) >= 2
        killed_ns = time.monotonic_ns()
        os.kill(srv.proc.pid, signal.SIGKILL)
        srv.proc.wait(10)
    finally:
        srv.close()
    # the orphans notice and stop (drives disabled) within a few seconds
    deadline = time.monotonic() + 15
    while any(alive(p) for p in family) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in family if alive(p)]
    s = read_session(tmp_path / "sessions" / f"{uid}.mcap")
    assert not s.complete  # no summary: the writer never finished
    ticks = s.topic("/loop/tick")
    assert len(ticks) > 300
    lost_s = (killed_ns - ticks[-1]["stamp_ns"]) / 1e9
    assert 0 <= lost_s <= 5.0
    numbers = [t["tick"] for t in ticks]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # nothing missing before
    assert not node_check(tmp_path / "sessions" / f"{uid}.mcap")["ok"]  # not indexed yet
    # the next start finishes it: complete, indexed, exit status crashed, side file agreeing
    srv = Served(tmp_path)
    try:
        info = next(x for x in srv.http.get("/api/sessions").json() if x["uid"] == uid)
        assert info["exit_status"] == "crashed" and not info["active"]
        side = json.loads((tmp_path / "sessions" / f"{uid}.json").read_text())
        assert side["exit_status"] == "crashed" and side["active"] is False
        blob = srv.http.get(f"/api/sessions/{uid}/download")
        assert blob.status_code == 200
        got = tmp_path / "downloaded.mcap"
        got.write_bytes(blob.content)
        report = node_check(got)
        assert report["ok"], report
        again = read_session(got)
        assert again.complete and again.metadata["session"]["exit_status"] == "crashed"
        assert again.topic("/loop/tick") == ticks  # every whole message kept
        rep = srv.http.get(f"/api/sessions/{uid}/replay").json()
        assert rep["plan"]["trajectory"] is not None  # the plan, from the session's start
    finally:
        srv.close()


@pytest.mark.timeout(600)
def test_schemathesis_all_checks_pass_on_every_endpoint(tmp_path: Path) -> None:
    """Fuzz every operation of the OpenAPI schema with every check schemathesis has (as the
    controlling client, so commands reach the loop; one stated exception in
    tests/schemathesis.toml): no 5xx, every status, content type, header and response body
    as the schema declares, invalid data rejected; the server still up, its loop alive."""
    srv = Served(tmp_path)
    try:
        r = srv.http.post("/api/control", headers={"X-Tendril-Client": "fuzz"})
        r.raise_for_status()
        secret = r.json()["secret"]
        p = subprocess.run(
            [
                str(Path(sys.executable).with_name("schemathesis")),
                "--config-file",
                str(Path(__file__).with_name("schemathesis.toml")),
                "run",
                f"{srv.url}/openapi.json",
                "--checks",
                "all",
                "--max-examples",
                "25",
                "--seed",
                "1",
                "-H",
                "X-Tendril-Client: fuzz",
                "-H",
                f"X-Tendril-Secret: {secret}",
            ],
            capture_output=True,
            text=True,
            timeout=500,
        )
        assert p.returncode == 0, p.stdout[-4000:]
        assert "passed" in p.stdout and " failures" not in p.stdout, p.stdout[-4000:]
        assert srv.proc.poll() is None
        assert srv.http.get("/api/state").json()["loop_alive"]
    finally:
        srv.proc.send_signal(signal.SIGTERM)
        srv.proc.wait(30)
        srv.close()


def test_a_spring_in_an_uploaded_scenario_is_felt_stops_the_run_and_is_recorded(
    tmp_path: Path,
) -> None:
    """The simulated devices in their own process take a scenario's environment: the tip
    driven into a spring raises the contact alarm and the tip-force interlock; the session
    carries the estimate in ``/loop/tick`` and its arrow in ``/scene``, and reads as
    Lichtblick reads it."""
    srv = Served(tmp_path)
    try:
        srv.take_control()
        h = srv.http
        scenario = {
            "name": "spring-ahead",
            "trajectory": {
                "type": "polyline",
                "waypoints_mm": [[0, 160], [0, 170]],
                "speed_mm_per_s": 2,
                "dwell_s": [0.5, 0.5],
            },
            "environment": [
                {
                    "shape": "plane",
                    "point_mm": [0, 162],
                    "normal": [0, -1],
                    "stiffness_N_per_mm": 1.0,
                    "name": "spring",
                }
            ],
        }
        r = h.post("/api/scenarios/upload", json=scenario)
        assert r.status_code == 200, r.text
        bad = {**scenario, "environment": [{"shape": "plane", "point_mm": [0, 162]}]}
        r = h.post("/api/scenarios/upload", json=bad)
        assert r.status_code == 422 and "environment[0].normal" in r.text, r.text
        uid = h.post("/api/arm").json()["data"]["session"]
        for _ in range(100):
            if h.post("/api/start").status_code == 200:
                break
            time.sleep(0.1)
        state: dict[str, Any] = {}
        for _ in range(150):
            h.post("/api/heartbeat")
            state = h.get("/api/state").json()
            if state["state"] != "running":
                break
            time.sleep(0.1)
        assert state["state"] == "stopped", state
        assert state["cause"] == "tip_force", state
        assert h.post("/api/reset").status_code == 200  # the session is finished
        blob = h.get(f"/api/sessions/{uid}/download")
        got = tmp_path / "spring.mcap"
        got.write_bytes(blob.content)
        assert node_check(got)["ok"]
        ses = read_session(got)
        ticks = [m for m in ses.topic("/loop/tick") if m.get("tip_force_N") is not None]
        assert ticks and any(m["contact"] for m in ticks)
        assert max(m["tip_force_axial_N"] for m in ticks) > 0.4
        events = [m for m in ses.topic("/events") if m.get("kind") == "contact"]
        assert events, "no contact event recorded"
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        from mcap.reader import make_reader

        arrows = []
        with got.open("rb") as fh:
            for _, _, msg in make_reader(fh).iter_messages(topics=["/scene"]):
                for e in SceneUpdate.FromString(msg.data).entities:
                    if e.id == "tip_force":
                        arrows += list(e.arrows)
        # 50 mm per N: an arrow of a push over 0.2 N
        assert arrows and max(a.shaft_length + a.head_length for a in arrows) > 0.01  # m
    finally:
        srv.close()


_ORACLE_HOST = """
import sys, time
from drivers.sim.closed_loop import testbed_preview
from server.preview_worker import ProcessOracle
if __name__ == "__main__":
    po = ProcessOracle(testbed_preview)
    t0 = time.monotonic()
    while not po._pool._processes and time.monotonic() - t0 < 30:
        time.sleep(0.05)
    print(*po._pool._processes, flush=True)
    time.sleep(600)
"""


def test_a_killed_console_leaves_no_preview_worker(tmp_path: Path) -> None:
    """Apply's preview worker (server/preview_worker.py) ends when the console that started it
    is killed (kill -9: its pool never closes): it was left behind, one per killed console."""
    host = tmp_path / "host.py"
    host.write_text(_ORACLE_HOST)
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen(
        [sys.executable, str(host)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=root,
        env={**os.environ, "PYTHONPATH": str(root)},
    )
    try:
        assert proc.stdout is not None
        (worker,) = (int(p) for p in proc.stdout.readline().split())
        os.kill(worker, 0)  # alive
        proc.kill()
        proc.wait(10)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 10:
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                break
            with open(f"/proc/{worker}/stat") as f:  # a zombie is gone too
                if f.read().split(") ")[1].startswith("Z"):
                    break
            time.sleep(0.2)
        else:
            raise AssertionError(f"the preview worker {worker} outlived its console")
    finally:
        proc.kill()
