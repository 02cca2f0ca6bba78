"""``tendril bench loop``: the server's loop with clients and recording, as an operator runs
it (``tendril serve`` in its own process), against a baseline measured in the same run."""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from drivers.placement import leave_last_cpu_to_the_loop
from lab.served import BenchError, serve_process

__all__ = ["cmd_bench_loop"]


def _steal_ticks(cpu: str) -> int:
    """The ``steal`` count (USER_HZ ticks) of one CPU in /proc/stat; 0 where unknown."""
    try:
        for line in Path("/proc/stat").read_text().splitlines():
            f = line.split()
            if f[0] == f"cpu{cpu}" and len(f) > 8:
                return int(f[8])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def _bench_scenario(seconds: float) -> dict[str, Any]:
    """Case I (its gains and obstacle), its path there and back as often as ``seconds`` needs
    (at 5 mm/s the path is ~60 mm one way: 12 s; slower for a run of more than 66 legs),
    without Arm's testbed preview."""
    from core.params import testbed
    from core.planar import xz_points
    from core.scenario import load_scenario

    case1 = load_scenario("case1", testbed())
    assert case1.waypoints_mm is not None
    there = xz_points(case1.waypoints_mm)
    # a trajectory has at most 200 waypoints: a long run (a soak) goes slower rather than
    # more often (5 mm/s, 12 s a leg, up to 66 legs; 2.2 mm/s for 30 min)
    most = 1 + (200 - len(there)) // (len(there) - 1)
    legs = max(1, min(most, math.ceil((seconds + 3.0) / 12.0)))
    # (10 % slower than the legs' nominal 12 s need: a 30-minute soak at the exact speed ended
    # its path 94 s early, `done` instead of running at the end)
    speed = min(5.0, 0.9 * 5.0 * 12.0 * legs / (seconds + 3.0))
    way = list(there)
    for k in range(1, legs):
        way += (there[::-1] if k % 2 else there)[1:]
    return {
        "name": "bench-loop",
        "controller": {
            "gain_per_s": 30,
            "avoidance_speed_mm_per_s": 500,
            "avoidance_distance_mm": 5,
            # The bench measures the loop, not Arm's preview of the run on the testbed model
            # (it costs ~0.2 s a second of path at 100 Hz, 5× that at 500 Hz: 54 s to arm a
            # 300 s run); Case I's path there and back is what the steering tests preview.
            # Off, a soak arms as quickly as a short run.
            "preview_on_testbed": False,
        },
        "trajectory": {
            "type": "spline",
            "waypoints_mm": way,
            "speed_mm_per_s": round(speed, 3),
            "dwell_s": [2, 3],
        },
        "obstacles": [
            {"shape": "circle", "center_mm": [-47, 100], "radius_mm": 35, "name": "static"}
        ],
    }


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) the process ``pid`` has used, its threads included (not
    its child processes: the loop's worker and the simulated devices are counted apart)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mb(pid: int) -> float:
    """Resident memory of process ``pid`` (MiB); NaN when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return math.nan


def _children(pid: int) -> list[int]:
    """The child processes of ``pid`` (all its threads'), from /proc."""
    out: list[int] = []
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            text = (task / "children").read_text().split()
            out += [int(x) for x in text]
    except (OSError, ValueError):
        pass
    return out


def _processes(server_pid: int) -> dict[str, int]:
    """The server, its real-time worker, and the worker's simulated devices, by role."""
    out = {"server": server_pid}
    for c in _children(server_pid):
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if "multiprocessing" in cmd or "spawn_main" in cmd:
            out["worker"] = c
            for g in _children(c):
                out["sim"] = g
    return out


class _Run:
    """What the bench has seen so far (reported whatever ends the run)."""

    def __init__(self, clients: int) -> None:
        self.latencies: list[list[float]] = [[] for _ in range(clients)]
        self.last_state = ""
        self.last_reason = ""
        self.started_s: float | None = None
        self.rss: dict[str, list[tuple[float, float]]] = {}

    def note(self, msg: dict[str, Any]) -> None:
        if "state" in msg:
            self.last_state = str(msg["state"])
            self.last_reason = str(msg.get("reason") or "")

    def sample_memory(self, pids: dict[str, int], t_s: float) -> None:
        for role, pid in pids.items():
            self.rss.setdefault(role, []).append((t_s, _rss_mb(pid)))

    def memory(self) -> dict[str, dict[str, float]]:
        """Each process's RSS at 60 s (or the first sample) and at the end, and the growth."""
        out = {}
        for role, xs in self.rss.items():
            if not xs:
                continue
            after = [m for t, m in xs if t >= 60.0] or [xs[0][1]]
            first, last = after[0], xs[-1][1]
            out[role] = {
                "rss_at_60s_mb": first,
                "rss_end_mb": last,
                "growth_after_60s": (last - first) / first if first else math.nan,
            }
        return out


def cmd_bench_loop(args: argparse.Namespace) -> int:
    """``tendril serve`` in its own process (as an operator runs it) with the simulated testbed
    and recording, N WebSocket clients in this process, for ``seconds`` of a Case I run. A
    server that stops answering ends the bench with one line: the figures so far and the
    server's last state."""
    import httpx

    if not 10 <= args.rate <= 2000:
        raise BenchError(f"--rate: must be within 10 … 2000 Hz, got {args.rate}")
    if not 1 <= args.seconds <= 3600:
        raise BenchError(f"--seconds: must be within 1 … 3600, got {args.seconds}")
    if not 0 <= args.clients <= 16:
        raise BenchError(f"--clients: must be within 0 … 16, got {args.clients}")
    if args.config and not Path(args.config).is_file():
        raise BenchError(f"--config: {args.config} does not exist")
    run = _Run(args.clients)
    try:
        return _bench(args, run)
    except (httpx.HTTPError, OSError, KeyError, ValueError) as e:
        if isinstance(e, httpx.HTTPStatusError):
            r = e.response
            detail = r.text[:200]
            with contextlib.suppress(ValueError):
                detail = str(r.json().get("detail", detail))
            what = f"{r.request.method} {r.request.url.path} answered {r.status_code}: {detail}"
            verb = "refused the run"
        else:
            what = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            verb = "stopped answering"
        lat = [x for xs in run.latencies for x in xs]
        so_far = (
            f"telemetry p50 {np.median(lat):.1f} p99 {np.percentile(lat, 99):.1f} ms over "
            f"{len(lat)} messages"
            if lat
            else "no telemetry"
        )
        t = f" {run.started_s:.1f} s into the run" if run.started_s is not None else ""
        state = run.last_state or "unknown"
        reason = f" ({run.last_reason})" if run.last_reason else ""
        print(
            f"bench loop at {args.rate:g} Hz: the server {verb}{t} ({what}); "
            f"its last state {state}{reason}; {so_far}"
        )
        return 1


def _bench(args: argparse.Namespace, run: _Run) -> int:
    from websockets.sync.client import connect

    from recordings.reader import read_session

    leave_last_cpu_to_the_loop()  # the clients keep off the loop's CPU too
    rt_cpu = os.environ.get("TENDRIL_RT_CPU", "")
    data_dir = Path(tempfile.mkdtemp(prefix="tendril-bench-"))
    latencies = run.latencies
    stop = threading.Event()
    threads: list[threading.Thread] = []
    with serve_process(data_dir, args.rate, args.config) as (port, http):
        try:

            def client(k: int) -> None:
                with connect(f"ws://127.0.0.1:{port}/ws", max_size=2**22) as ws:
                    while not stop.is_set():
                        try:
                            raw = ws.recv(timeout=0.5)
                        except TimeoutError:
                            continue
                        except Exception:  # the server went away: the main thread says so
                            return
                        now = time.monotonic_ns()
                        msg = json.loads(raw)
                        if msg.get("type") == "telemetry":
                            latencies[k].append((now - msg["stamp_ns"]) / 1e6)
                            if k == 0:
                                run.note(msg)

            threads = [
                threading.Thread(target=client, args=(k,), daemon=True) for k in range(args.clients)
            ]
            for t in threads:
                t.start()
            r = http.post("/api/control")
            r.raise_for_status()
            http.headers["X-Tendril-Secret"] = r.json()["secret"]
            # a run ends with its path (done): Case I's path back and forth, long enough to
            # keep the loop running (controller and all) for the whole measurement
            http.post(
                "/api/scenarios/upload", json=_bench_scenario(args.seconds)
            ).raise_for_status()
            t_arm = time.monotonic()
            http.post("/api/arm").raise_for_status()
            arm_s = time.monotonic() - t_arm
            http.post("/api/start").raise_for_status()
            pids = _processes(http.server_pid)
            t0 = time.monotonic()
            t_end = t0 + args.seconds
            cpu0, wall0 = _cpu_s(http.server_pid), time.monotonic()
            steal = [(time.monotonic_ns(), _steal_ticks(rt_cpu))]
            next_mem = t0
            while time.monotonic() < t_end:
                run.started_s = time.monotonic() - t0
                http.post("/api/heartbeat")
                if time.monotonic() >= next_mem:
                    run.sample_memory(pids, time.monotonic() - t0)
                    next_mem += 5.0
                time.sleep(0.25)
                steal.append((time.monotonic_ns(), _steal_ticks(rt_cpu)))
            run.sample_memory(pids, time.monotonic() - t0)
            server_cpu = (_cpu_s(http.server_pid) - cpu0) / (time.monotonic() - wall0)
            stats = http.get("/api/stats").json()
            end = http.get("/api/state").json()
            run.note(end)
            http.post("/api/stop")
            http.post("/api/reset").raise_for_status()
            uid = http.get("/api/sessions").json()[0]["uid"]
        finally:
            stop.set()
            for t in threads:
                t.join(5)
    path = data_dir / "sessions" / f"{uid}.mcap"
    s = read_session(path, topics={"/loop/stats", "/loop/tick"})
    meta = _session_meta(path)
    nominal = 1000.0 / args.rate
    # every tick's row (its state with it): the snapshots on /loop/tick are decimated above
    # 100 Hz
    st = [m for m in s.topic("/loop/stats") if m.get("state") == "running"]
    per = np.array([m["period_ms"] for m in st[1:]])
    all_ticks = [m["tick"] for m in s.topic("/loop/stats")]
    missing = (all_ticks[-1] - all_ticks[0] + 1 - len(all_ticks)) if all_ticks else 0
    lat = np.concatenate([np.array(x) for x in latencies]) if any(latencies) else np.array([np.nan])
    # Time the hypervisor took from the loop's CPU (/proc/stat "steal", 10 ms units): an overrun
    # within 0.5 s of a steal increment is counted as coinciding with it.
    late = [m["stamp_ns"] for m in st[1:] if m["period_ms"] > 1.5 * nominal]
    steps = [t for (t, a), (_, b) in itertools.pairwise(steal) if b > a]
    with_steal = sum(any(abs(t - u) < 5e8 for u in steps) for t in late)
    out = {
        "rate_hz": args.rate,
        "seconds": args.seconds,
        "clients": args.clients,
        "arm_s": arm_s,
        "period_p50_ms": float(np.median(per)),
        "period_p99_ms": float(np.percentile(per, 99)),
        "period_max_ms": float(per.max()),
        "overrun_fraction": float(np.mean(per > 1.5 * nominal)),
        "exec_p99_ms": {
            k: float(np.percentile([m["exec_ms"][k] for m in st], 99))
            for k in ("read", "sense", "control", "write")
        },
        "telemetry_p50_ms": float(np.nanmedian(lat)),
        "telemetry_p99_ms": float(np.nanpercentile(lat, 99)),
        "recording_drops": int(stats.get("recording_drops", 0)) + int(missing),
        "recording_ticks_missing": int(missing),
        "recording_dropped_meta": {k: v for k, v in meta.items() if "drop" in k},
        "server_cpu_fraction": float(server_cpu),
        "overruns": len(late),
        "steal_ms_loop_cpu": 10.0 * (steal[-1][1] - steal[0][1]),
        "overruns_coinciding_with_steal": int(with_steal),
        "memory": run.memory(),
        "state_at_end": end["state"],
        "reason_at_end": end.get("reason") or "",
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"loop at {args.rate:g} Hz for {args.seconds:g} s, {args.clients} WebSocket clients, "
        f"recording on ({len(per)} running ticks; arm took {arm_s:.1f} s); state at the end: "
        f"{end['state']}" + (f" ({end['reason']})" if end.get("reason") else "")
    )
    print(
        f"period p50 {out['period_p50_ms']:.3f}  p99 {out['period_p99_ms']:.3f}  "
        f"max {out['period_max_ms']:.3f} ms (nominal {nominal:.3f}); "
        f"overruns (> 1.5×) {100 * out['overrun_fraction']:.3f} %"
    )
    print("exec p99 ms: " + ", ".join(f"{k} {v:.3f}" for k, v in out["exec_p99_ms"].items()))
    print(
        f"telemetry latency p50 {out['telemetry_p50_ms']:.1f}  "
        f"p99 {out['telemetry_p99_ms']:.1f} ms; recording drops {out['recording_drops']} "
        f"(ticks missing {missing}; metadata {out['recording_dropped_meta']}); "
        f"server process CPU {100 * server_cpu:.0f} % of a core"
    )
    print(
        f"overruns {out['overruns']}, of which {out['overruns_coinciding_with_steal']} within "
        f"0.5 s of hypervisor steal on the loop's CPU ({out['steal_ms_loop_cpu']:.0f} ms stolen "
        "in the run)"
    )
    mem = out["memory"]
    assert isinstance(mem, dict)
    print(
        "memory (RSS at 60 s → end): "
        + "; ".join(
            f"{k} {v['rss_at_60s_mb']:.0f} → {v['rss_end_mb']:.0f} MiB "
            f"({100 * v['growth_after_60s']:+.1f} %)"
            for k, v in mem.items()
        )
    )
    return 0


def _session_meta(path: Path) -> dict[str, str]:
    """The recording's closing ``session`` metadata."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        for rec in make_reader(f).iter_metadata():
            if rec.name == "session":
                return dict(rec.metadata)
    return {}
