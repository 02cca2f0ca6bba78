"""A console server in its own process, as an operator starts it (shared by the process and
browser tests)."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

OP = {"X-Tendril-Client": "op"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Served:
    """``tendril serve`` in a process of its own on free loopback ports (viser off unless
    asked for), waited for until its API answers."""

    def __init__(self, data_dir: Path, viser: bool = False) -> None:
        self.port = free_port()
        self.viser_port = free_port() if viser else 0
        self.data_dir = data_dir
        # The server's output goes to a file, not to a pipe nobody reads: a full pipe would
        # block whichever of its processes (server, loop worker, simulated devices) logs next.
        self.log_path = data_dir / "serve.log"
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "cli",
                "serve",
                "--port",
                str(self.port),
                "--viser-port",
                str(self.viser_port),
                "--data-dir",
                str(data_dir),
            ],
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )
        self.url = f"http://127.0.0.1:{self.port}"
        self.http = httpx.Client(base_url=self.url, timeout=30.0, headers=OP)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"serve exited: {self.log_tail()}")
            try:
                if self.http.get("/api/state").status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.2)
        raise AssertionError("serve did not come up")

    def run_case1(self, seconds: float) -> str:
        h = self.http
        self.take_control()
        h.post("/api/scenarios/case1/load").raise_for_status()
        uid = h.post("/api/arm").json()["data"]["session"]
        h.post("/api/start").raise_for_status()
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            h.post("/api/heartbeat")
            time.sleep(0.2)
        assert h.get("/api/state").json()["state"] == "running"
        return str(uid)

    def take_control(self) -> None:
        """Control for this client (``X-Tendril-Client: op``), its secret kept for the rest."""
        r = self.http.post("/api/control")
        r.raise_for_status()
        if r.json().get("secret"):
            self.http.headers["X-Tendril-Secret"] = r.json()["secret"]

    def log_tail(self, lines: int = 40) -> str:
        """The last lines the server's processes printed."""
        self._log.flush()
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])

    def close(self) -> None:
        self.http.close()
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        self._log.close()
