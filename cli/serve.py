"""``tendril serve``, ``replay`` and ``recover``: the console and its recordings (FastAPI and
viser are imported only when a command runs: they cost start-up time)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
from pathlib import Path
from typing import Any

from cli.common import CliError
from drivers.placement import leave_last_cpu_to_the_loop

__all__ = ["ServeError", "add_commands", "cmd_recover", "cmd_replay", "cmd_serve"]


class ServeError(CliError):
    """The console could not start, or a recording could not be read."""


def _settings(args: argparse.Namespace) -> Any:
    from server.app import ServeSettings

    return ServeSettings(
        host=args.host,
        port=args.port,
        viser_port=None if args.viser_port == 0 else args.viser_port,
        config=Path(args.config) if args.config else None,
        data_dir=Path(args.data_dir),
        token=args.token or os.environ.get("TENDRIL_TOKEN") or None,
        operator=args.operator,
        rate_hz=getattr(args, "rate", None),
        hosts=tuple(getattr(args, "allow_host", None) or ()),
    )


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import create_app

    settings = _settings(args)
    for f, what in ((args.ssl_certfile, "--ssl-certfile"), (args.ssl_keyfile, "--ssl-keyfile")):
        if f is not None and not Path(f).is_file():
            raise ServeError(f"{what}: {f} is not a file")
    if (args.ssl_certfile is None) != (args.ssl_keyfile is None):
        raise ServeError("--ssl-certfile and --ssl-keyfile go together")
    for port, what in ((settings.port, "--port"), (settings.viser_port, "--viser-port")):
        if port is not None and not _port_free(settings.host, port):
            raise ServeError(f"{what}: {settings.host}:{port} is in use")
    try:
        app = create_app(settings)
    except ValueError as e:
        raise ServeError(str(e)) from e
    scheme = "https" if args.ssl_certfile else "http"
    print(
        f"Tendril console: {scheme}://{settings.host}:{settings.port}/  (API docs: /docs)",
        flush=True,
    )
    if settings.viser_port:
        print(
            f"3-D view (viser): http://{settings.host}:{settings.port}/viser/ "
            f"(viser itself on 127.0.0.1:{settings.viser_port})",
            flush=True,
        )

    # uvicorn shuts down gracefully on SIGINT/SIGTERM, then re-raises the signal to the handler
    # it found: make that a clean exit (status 0) instead of death by the signal.
    def _exit(sig: int, frame: Any) -> None:
        raise SystemExit(0)

    leave_last_cpu_to_the_loop()
    signal.signal(signal.SIGTERM, _exit)
    signal.signal(signal.SIGINT, _exit)
    # No per-message deflate on the socket: compressing ~4 kB of telemetry 60 times a second
    # per client took a tenth of the server's core (py-spy, 3 clients at 100 Hz) on the core
    # it shares with the simulated devices; on loopback or a lab network it buys nothing.
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level="warning",
        ws_per_message_deflate=False,
        ssl_certfile=args.ssl_certfile,
        ssl_keyfile=args.ssl_keyfile,
    )
    return 0


def _port_free(host: str, port: int) -> bool:
    """Whether a server could listen there now. SO_REUSEADDR as uvicorn and viser set it: the
    TIME_WAIT connections of a console just stopped do not make the port busy."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def cmd_recover(args: argparse.Namespace) -> int:
    """Rewrite an unfinished session file as a complete indexed one (``recordings.recover``);
    a finished file is left alone. The side file ``<uid>.json`` beside it is made to agree."""
    from recordings.recover import RecoverError, is_finished, recover

    path = Path(args.file)
    if not path.is_file():
        raise ServeError(f"FILE: {path} does not exist")
    if is_finished(path):
        out: dict[str, Any] = {"file": str(path), "recovered": False, "reason": "already finished"}
    else:
        try:
            res = recover(path)
        except RecoverError as e:
            raise ServeError(f"FILE: {e}") from e
        side = path.with_suffix(".json")
        if side.is_file():
            try:
                meta = json.loads(side.read_text())
            except json.JSONDecodeError:
                meta = {}
            keys = ("stop_time", "exit_status", "reason")
            meta.update({k: res.metadata[k] for k in keys} | {"active": False})
            side.write_text(json.dumps(meta))
        out = {
            "file": str(path),
            "recovered": True,
            "messages": res.messages,
            "torn_end": res.torn,
            "stop_time": res.metadata["stop_time"],
        }
    if args.json:
        print(json.dumps(out))
    elif out["recovered"]:
        print(f"{path}: recovered, {out['messages']} messages up to {out['stop_time']}")
    else:
        print(f"{path}: already finished; left as it is")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from recordings.metrics import table2_metrics
    from recordings.reader import read_session

    path = Path(args.file)
    if not path.is_file():
        raise ServeError(f"FILE: {path} does not exist")
    s = read_session(path, topics={"/loop/tick", "/loop/stats"})
    if "/loop/tick" not in s.messages:
        raise ServeError(
            f"FILE: {path} is not a Tendril session (no /loop/tick channel; {s.error or 'empty'})"
        )
    # every tick's row where the recording has them (this version's), else the snapshots
    stats = s.topic("/loop/stats") if "/loop/stats" in s.messages else []
    full = bool(stats) and any("reference_mm" in r for r in stats)
    m = table2_metrics(stats if full else s.topic("/loop/tick"))
    m["complete"] = s.complete
    meta = s.metadata.get("session") or s.metadata.get("session_start", {})
    m["session"] = meta.get("uid")
    m["exit_status"] = meta.get("exit_status", "unfinished" if not s.complete else None)
    # the console's run summary (at done or stopped): the prediction Apply made beside it
    try:
        m["run_summary"] = json.loads(meta["run_summary"]) if meta.get("run_summary") else None
    except json.JSONDecodeError:
        m["run_summary"] = None
    if args.json:
        print(json.dumps(m))
        return 0

    def f(v: Any) -> str:
        return "—" if v is None else f"{v:.2f}" if isinstance(v, float) else str(v)

    print(
        f"session {m['session']} ({'complete' if s.complete else 'recovered: ' + str(s.error)}), "
        f"exit {m['exit_status']}, modes {', '.join(m['modes']) or '—'}"
    )
    print(f"{'ticks':<28} {m['ticks']} ({m['running_ticks']} running)")
    for k in (
        "mean_error_mm",
        "max_error_mm",
        "min_obstacle_distance_mm",
        "collided",
        "duration_s",
        "period_p50_ms",
        "period_p99_ms",
        "overruns",
    ):
        if k in m:
            print(f"{k:<28} {f(m[k])}")
    rs = m["run_summary"]
    if isinstance(rs, dict):
        pred = rs.get("predicted_max_error_mm")
        print(f"{'predicted_max_error_mm':<28} {f(pred)} (Apply's, for this run)")
        for name, d in sorted((rs.get("closest_mm") or {}).items()):
            print(f"{'closest ' + name + ' mm':<28} {f(d)}")
        print(f"{'alarms':<28} {rs.get('alarm_count', 0)}")
    return 0


def add_commands(sub: Any) -> None:
    """This area's subcommands, on the ``tendril`` parser's ``sub``."""
    sv = sub.add_parser(
        "serve", help="start the console (FastAPI + viser) on the simulated testbed"
    )
    sv.add_argument("--host", default="127.0.0.1")
    sv.add_argument("--port", type=int, default=8000)
    sv.add_argument("--viser-port", type=int, default=8080, help="0: no 3-D view")
    sv.add_argument("--config", metavar="FILE", help="TOML (manipulator and [devices])")
    sv.add_argument("--data-dir", default="recordings/data", help="sessions are recorded here")
    sv.add_argument("--token", default=None, help="access token (needed off loopback)")
    sv.add_argument("--operator", default=os.environ.get("USER", "operator"))
    sv.add_argument("--rate", type=float, default=None, help="loop rate, Hz (overrides the config)")
    sv.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="another name the Host header may carry (a reverse proxy's, a DNS alias); "
        "repeatable. Off loopback this machine's own names and addresses are served already",
    )
    sv.add_argument("--ssl-certfile", default=None, metavar="PEM", help="serve HTTPS (uvicorn)")
    sv.add_argument("--ssl-keyfile", default=None, metavar="PEM", help="its private key")
    sv.set_defaults(func=cmd_serve)
    rp = sub.add_parser("replay", help="Table II metrics of a recorded session (.mcap)")
    rp.add_argument("file", metavar="FILE")
    rp.add_argument("--json", action="store_true")
    rp.set_defaults(func=cmd_replay)
    rc = sub.add_parser(
        "recover", help="finish a session file a crash left open (complete, indexed, in place)"
    )
    rc.add_argument("file", metavar="FILE")
    rc.add_argument("--json", action="store_true")
    rc.set_defaults(func=cmd_recover)
