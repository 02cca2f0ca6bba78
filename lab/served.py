"""``tendril serve`` started by a bench as a user starts it: a process of its own, through its
command line (``python -m cli serve``). The benches import nothing of the server: they talk to
it over HTTP and WebSocket, as the page does."""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["BenchError", "free_port", "serve_process"]


class BenchError(Exception):
    """A bench's input is wrong, or the console it started failed; the CLI prints it as
    ``tendril: error: <what>`` (exit 2)."""


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def serve_process(
    data_dir: Path, rate_hz: float, config: str | None = None, viser_port: int = 0
) -> Iterator[tuple[int, Any]]:
    """``tendril serve`` in a process of its own on a free port, up and answering; yields
    ``(port, httpx client)`` and ends it with SIGTERM (recording finished, drives disabled).
    The client's ``server_pid`` attribute is the server's process id."""
    import subprocess
    import sys

    import httpx

    port = free_port()
    # through the command line, as a user starts it: the bench imports nothing of the server
    cmd = [sys.executable, "-m", "cli", "serve", "--port", str(port)]
    cmd += ["--viser-port", str(viser_port), "--data-dir", str(data_dir), "--rate", str(rate_hz)]
    cmd += ["--config", config] if config else []
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    http = httpx.Client(
        base_url=f"http://127.0.0.1:{port}", timeout=30.0, headers={"X-Tendril-Client": "bench"}
    )
    http.server_pid = proc.pid  # type: ignore[attr-defined]
    try:
        deadline = time.monotonic() + 90
        while True:
            if proc.poll() is not None:
                raise BenchError(f"the server exited: {proc.stderr.read() if proc.stderr else ''}")
            try:
                if http.get("/api/state").status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise BenchError("the server did not come up in 90 s")
            time.sleep(0.2)
        yield port, http
    finally:
        http.close()
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
