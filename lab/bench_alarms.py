"""``tendril bench alarms``: false alarms of the tip-force estimate in free space, on the
served console (``tendril serve`` in its own process, the simulated testbed), with busy loops
beside it as a lab PC has: Case I and Case II ``--runs`` times each and ``--paths`` drawn
paths, counting the runs a tip-force stop or a contact alarm interrupted (in free space, every
one is false), and other ends. Then force-indent, where the contact is real: the delay from the
simulated probe's first load to the contact alarm."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from lab.served import BenchError, serve_process

__all__ = ["cmd_bench_alarms"]


def _busy(n: int) -> list[subprocess.Popen[bytes]]:
    """``n`` processes spinning on a core each (``python -c 'while True: pass'``)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def _drawn_path(rng: np.random.Generator) -> dict[str, Any]:
    """A hand-drawn-like path from the straight tip: 2–3 more waypoints within ±25 mm."""
    way = [[0.0, 160.0]]
    for _ in range(int(rng.integers(2, 4))):
        x, z = way[-1]
        way.append(
            [float(np.clip(x + rng.uniform(-15, 15), -25, 25)), float(z + rng.uniform(-6, 8))]
        )
    return {
        "waypoints_mm": way,
        "kind": str(rng.choice(["spline", "polyline"])),
        "speed_mm_per_s": float(rng.uniform(3.0, 8.0)),
        "dwell_s": [1.0, 1.0],
    }


def _since(http: Any, mark: str) -> list[dict[str, Any]]:
    """The console's events after the one stamped ``mark`` (its log keeps the last 500)."""
    evs: list[dict[str, Any]] = http.get("/api/events", params={"limit": 500}).json()
    return [e for e in evs if e.get("utc", "") > mark]


def _mark(http: Any) -> str:
    """The newest event's stamp (UTC, ms): what :func:`_since` counts from."""
    evs = http.get("/api/events", params={"limit": 1}).json()
    return str(evs[-1].get("utc", "")) if evs else ""


def _run(http: Any, timeout_s: float = 600.0) -> dict[str, Any]:
    """Arm, start, heartbeat until the run ends; what ended it and the alarms on the way."""
    mark = _mark(http)
    r = http.post("/api/arm")
    if r.status_code != 200:
        return {"end": "arm refused", "reason": r.json().get("detail", "")}
    t0 = time.monotonic()
    while True:
        r = http.post("/api/start")
        if r.status_code == 200 or time.monotonic() - t0 > 60:
            break
        time.sleep(0.1)
    while time.monotonic() - t0 < timeout_s:
        http.post("/api/heartbeat")
        s = http.get("/api/state").json()
        if s["state"] in ("done", "stopped", "fault", "idle"):
            break
        time.sleep(0.2)
    evs = _since(http, mark)
    contact = [e for e in evs if e["kind"] == "contact" and e["severity"] == "warning"]
    stops = [e for e in evs if e["kind"] in ("stopped", "fault")]
    end = s["state"]
    cause = stops[-1].get("cause", "") if stops and end in ("stopped", "fault") else ""
    http.post("/api/stop")
    http.post("/api/reset")
    return {
        "end": end,
        "cause": cause,
        "reason": s.get("reason", ""),
        "contact_alarms": len(contact),
        "contact_messages": [e["message"] for e in contact],
    }


def _touch_s(sc: Any) -> float | None:
    """When the straight tip, inserted along +z, first touches the scenario's plane facing it
    (its outer radius ahead of the backbone's tip), s after start; None for another layout."""
    from core.params import testbed

    m = testbed()
    envs = sc.loads.environments
    if sc.path is None or len(envs) != 1 or tuple(getattr(envs[0], "normal", ())) != (0.0, -1.0):
        return None
    radius = 0.5 * float(max(layer.outer_diameter_mm for layer in m.backbone))
    gap = float(envs[0].point_mm[1]) - radius - (m.length_mm + sc.insertion_mm)
    return float(sc.path.dwell_start_s + gap / float(sc.path.speed_mm_per_s))


def _indent_delay(http: Any) -> tuple[float | None, float | None]:
    """force-indent's run: (s from start to the contact alarm, s from the touch to it)."""
    from core.params import testbed
    from core.scenario import load_scenario

    sc = load_scenario("force-indent", testbed())
    if http.post("/api/scenarios/force-indent/load").status_code != 200:
        return None, None
    http.post("/api/arm").raise_for_status()
    while http.post("/api/start").status_code != 200:
        time.sleep(0.1)
    t_start = time.monotonic()
    mark = _mark(http)
    alarm = None
    limit = (sc.path.duration_s if sc.path else 30.0) + 5.0
    while time.monotonic() - t_start < limit:
        http.post("/api/heartbeat")
        evs = _since(http, mark)
        if any(e["kind"] == "contact" and e["severity"] == "warning" for e in evs):
            alarm = time.monotonic() - t_start
            break
        time.sleep(0.02)
    http.post("/api/stop")
    http.post("/api/reset")
    touch = _touch_s(sc)
    return alarm, (None if alarm is None or touch is None else alarm - touch)


def cmd_bench_alarms(args: argparse.Namespace) -> int:
    if not 1 <= args.runs <= 100:
        raise BenchError(f"--runs: must be within 1 … 100, got {args.runs}")
    if not 0 <= args.paths <= 100:
        raise BenchError(f"--paths: must be within 0 … 100, got {args.paths}")
    if not 0 <= args.busy <= 8:
        raise BenchError(f"--busy: must be within 0 … 8, got {args.busy}")
    rng = np.random.default_rng(args.seed)
    data_dir = Path(tempfile.mkdtemp(prefix="tendril-alarms-"))
    busy = _busy(args.busy)
    runs: list[dict[str, Any]] = []
    t0 = time.monotonic()
    try:
        with serve_process(data_dir, 100.0) as (_port, http):
            r = http.post("/api/control")
            r.raise_for_status()
            http.headers["X-Tendril-Secret"] = r.json()["secret"]
            for k in range(args.runs):
                for name in ("case1", "case2"):
                    http.post(f"/api/scenarios/{name}/load").raise_for_status()
                    runs.append({"what": name, "k": k, **_run(http)})
            drawn = 0
            tries = 0
            while drawn < args.paths and tries < 20 * max(1, args.paths):
                tries += 1
                http.post("/api/scenarios/case1/load").raise_for_status()  # gains, start
                for ob in http.get("/api/obstacles").json()["obstacles"]:
                    http.delete(f"/api/obstacles/{ob}")
                body = _drawn_path(rng)
                if http.put("/api/trajectory", json=body).status_code != 200:
                    continue  # refused before motion: not a run
                drawn += 1
                runs.append({"what": "drawn", "k": drawn, "path": body, **_run(http)})
            alarm_s, delay = _indent_delay(http) if args.indent else (None, None)
    finally:
        for p in busy:
            p.kill()
            p.wait(5)
    false_stops = [r for r in runs if r.get("cause") == "tip_force"]
    alarms = [r for r in runs if r.get("contact_alarms")]
    out = {
        "busy_loops": args.busy,
        "runs": len(runs),
        "completed": sum(r["end"] == "done" for r in runs),
        "tip_force_stops": len(false_stops),
        "runs_with_contact_alarms": len(alarms),
        "other_ends": [
            {k: r.get(k) for k in ("what", "k", "end", "cause", "reason")}
            for r in runs
            if r["end"] != "done" and r.get("cause") != "tip_force"
        ],
        "alarm_messages": [m for r in alarms for m in r["contact_messages"]][:20],
        "force_indent_alarm_after_start_s": alarm_s,
        "force_indent_detect_delay_s": delay,
        "elapsed_s": round(time.monotonic() - t0, 1),
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"{out['runs']} free-space runs beside {args.busy} busy loops: {out['completed']} "
        f"completed, {out['tip_force_stops']} tip-force stops, "
        f"{out['runs_with_contact_alarms']} with a contact alarm ({out['elapsed_s']:.0f} s)"
    )
    for r in out["other_ends"]:
        print(f"  {r['what']} #{r['k']}: {r['end']} {r['cause']} {r['reason']}")
    for m in out["alarm_messages"]:
        print(f"  alarm: {m}")
    if alarm_s is not None:
        after = (
            f", {1000 * delay:.0f} ms after the tip touched the spring" if delay is not None else ""
        )
        print(f"force-indent: contact alarm {alarm_s:.2f} s after start{after}")
    elif args.indent:
        print("force-indent: no contact alarm")
    return 0
