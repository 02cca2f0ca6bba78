"""``tendril bench loop``: the server's loop with clients and recording, as an operator runs
it (``tendril serve`` in its own process), against a baseline measured in the same run."""

from __future__ import annotations

import argparse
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

from server.cli.serve import ServeError, leave_last_cpu_to_the_loop, serve_process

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
    (at 5 mm/s the path is ~60 mm one way: 12 s)."""
    from core.params import testbed
    from core.scenario import load_scenario

    case1 = load_scenario("case1", testbed())
    assert case1.waypoints_mm is not None
    there = [[float(p[0]), float(p[2])] for p in case1.waypoints_mm]
    legs = max(1, math.ceil((seconds + 3.0) / 12.0))
    way = list(there)
    for k in range(1, legs):
        way += (there[::-1] if k % 2 else there)[1:]
    return {
        "name": "bench-loop",
        "controller": {
            "gain_per_s": 30,
            "avoidance_speed_mm_per_s": 500,
            "avoidance_distance_mm": 5,
        },
        "trajectory": {
            "type": "spline",
            "waypoints_mm": way,
            "speed_mm_per_s": 5,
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


def cmd_bench_loop(args: argparse.Namespace) -> int:
    """``tendril serve`` in its own process (as an operator runs it) with the simulated testbed
    and recording, N WebSocket clients in this process, for ``seconds`` of a Case I run."""
    from websockets.sync.client import connect

    from recordings.reader import read_session

    if not 10 <= args.rate <= 2000:
        raise ServeError(f"--rate: must be within 10 … 2000 Hz, got {args.rate}")
    if not 1 <= args.seconds <= 3600:
        raise ServeError(f"--seconds: must be within 1 … 3600, got {args.seconds}")
    if not 0 <= args.clients <= 16:
        raise ServeError(f"--clients: must be within 0 … 16, got {args.clients}")
    if args.config and not Path(args.config).is_file():
        raise ServeError(f"--config: {args.config} does not exist")
    leave_last_cpu_to_the_loop()  # the clients keep off the loop's CPU too
    rt_cpu = os.environ.get("TENDRIL_RT_CPU", "")
    data_dir = Path(tempfile.mkdtemp(prefix="tendril-bench-"))
    latencies: list[list[float]] = [[] for _ in range(args.clients)]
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
                        now = time.monotonic_ns()
                        msg = json.loads(raw)
                        if msg.get("type") == "telemetry":
                            latencies[k].append((now - msg["stamp_ns"]) / 1e6)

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
            http.post("/api/arm").raise_for_status()
            http.post("/api/start").raise_for_status()
            t_end = time.monotonic() + args.seconds
            cpu0, wall0 = _cpu_s(http.server_pid), time.monotonic()
            steal = [(time.monotonic_ns(), _steal_ticks(rt_cpu))]
            while time.monotonic() < t_end:
                http.post("/api/heartbeat")
                time.sleep(0.25)
                steal.append((time.monotonic_ns(), _steal_ticks(rt_cpu)))
            server_cpu = (_cpu_s(http.server_pid) - cpu0) / (time.monotonic() - wall0)
            stats = http.get("/api/stats").json()
            end = http.get("/api/state").json()
            http.post("/api/stop")
            http.post("/api/reset").raise_for_status()
            uid = http.get("/api/sessions").json()[0]["uid"]
        finally:
            stop.set()
            for t in threads:
                t.join(5)
    s = read_session(data_dir / "sessions" / f"{uid}.mcap", topics={"/loop/stats", "/loop/tick"})
    nominal = 1000.0 / args.rate
    ticks = s.topic("/loop/tick")
    running = {t["tick"] for t in ticks if t["state"] == "running"}
    st = [m for m in s.topic("/loop/stats") if m["tick"] in running]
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
        "server_cpu_fraction": float(server_cpu),
        "overruns": len(late),
        "steal_ms_loop_cpu": 10.0 * (steal[-1][1] - steal[0][1]),
        "overruns_coinciding_with_steal": int(with_steal),
        "state_at_end": end["state"],
        "reason_at_end": end.get("reason") or "",
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"loop at {args.rate:g} Hz for {args.seconds:g} s, {args.clients} WebSocket clients, "
        f"recording on ({len(per)} running ticks); state at the end: {end['state']}"
        + (f" ({end['reason']})" if end.get("reason") else "")
    )
    print(
        f"period p50 {out['period_p50_ms']:.3f}  p99 {out['period_p99_ms']:.3f}  "
        f"max {out['period_max_ms']:.3f} ms (nominal {nominal:.3f}); "
        f"overruns (> 1.5×) {100 * out['overrun_fraction']:.3f} %"
    )
    print("exec p99 ms: " + ", ".join(f"{k} {v:.3f}" for k, v in out["exec_p99_ms"].items()))
    print(
        f"telemetry latency p50 {out['telemetry_p50_ms']:.1f}  "
        f"p99 {out['telemetry_p99_ms']:.1f} ms; recording drops {out['recording_drops']}; "
        f"server process CPU {100 * server_cpu:.0f} % of a core"
    )
    print(
        f"overruns {out['overruns']}, of which {out['overruns_coinciding_with_steal']} within "
        f"0.5 s of hypervisor steal on the loop's CPU ({out['steal_ms_loop_cpu']:.0f} ms stolen "
        "in the run)"
    )
    return 0
