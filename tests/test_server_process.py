"""`tendril serve` as an operator starts it: a process on loopback ports. A clean SIGTERM
finishes the session; a kill -9 mid-session leaves a file from which all but the last few
seconds are recovered; schemathesis fuzzes every endpoint (no 5xx)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from recordings.reader import read_session

OP = {"X-Tendril-Client": "op"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Served:
    def __init__(self, data_dir: Path) -> None:
        self.port = free_port()
        self.data_dir = data_dir
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "server.cli",
                "serve",
                "--port",
                str(self.port),
                "--viser-port",
                "0",
                "--data-dir",
                str(data_dir),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.url = f"http://127.0.0.1:{self.port}"
        self.http = httpx.Client(base_url=self.url, timeout=30.0, headers=OP)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"serve exited: {self.proc.stdout.read()}")
            try:
                if self.http.get("/api/state").status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.2)
        raise AssertionError("serve did not come up")

    def run_case1(self, seconds: float) -> str:
        h = self.http
        h.post("/api/control").raise_for_status()
        h.post("/api/scenarios/case1/load").raise_for_status()
        uid = h.post("/api/arm").json()["data"]["session"]
        h.post("/api/start").raise_for_status()
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            h.post("/api/heartbeat")
            time.sleep(0.2)
        assert h.get("/api/state").json()["state"] == "running"
        return uid

    def close(self) -> None:
        self.http.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        if self.proc.stdout:
            self.proc.stdout.close()


def test_sigterm_finishes_the_session_and_stops(tmp_path):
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


def test_kill_9_mid_session_leaves_a_recoverable_file(tmp_path):
    srv = Served(tmp_path)
    try:
        uid = srv.run_case1(8.0)
        killed_ns = time.monotonic_ns()
        os.kill(srv.proc.pid, signal.SIGKILL)
        srv.proc.wait(10)
    finally:
        srv.close()
    s = read_session(tmp_path / "sessions" / f"{uid}.mcap")
    assert not s.complete  # no summary: the writer never finished
    ticks = s.topic("/loop/tick")
    assert len(ticks) > 300
    lost_s = (killed_ns - ticks[-1]["stamp_ns"]) / 1e9
    assert 0 <= lost_s <= 5.0
    numbers = [t["tick"] for t in ticks]
    assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))  # nothing missing before


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    srv = Served(tmp_path_factory.mktemp("fuzz"))
    yield srv
    srv.proc.send_signal(signal.SIGTERM)
    srv.proc.wait(30)
    srv.close()


@pytest.fixture(scope="module")
def api_schema(served):
    return schemathesis.openapi.from_url(f"{served.url}/openapi.json")


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_endpoint_answers_5xx(case, served):
    case.call_and_validate(base_url=served.url, checks=[not_a_server_error])
    assert served.proc.poll() is None
