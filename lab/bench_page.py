"""``tendril bench page``: the console page in N headless Chromium clients against ``tendril
serve`` (its own process, simulated testbed, a Case I run, recording on), measured in the pages.

Per client: plot redraws per second (median and lowest of 1-s samples) against the telemetry
rate the same page received (the baseline: a page cannot redraw new data faster); the x–z
canvas's and the status bar's redraws, the page's frames and the 3-D view's frames; and the JS
heap after the first window fill against the heap at the end (the sliding window must bound
it). Needs Playwright (the test dependencies) and Debian's chromium (``./dev browser``).

Case I is run again each time its path has been run (stop, reset, arm, start), so the
pages see a moving manipulator for the whole time. Chromium runs where the OS puts it, the
loop's CPU included (its SCHED_FIFO thread preempts the browser there), as an operator's
browser on the same machine does; the loop's overruns over the same time are printed beside
the plot rates, so a browser that disturbed the loop would show. ``--pin-browser`` keeps
Chromium off the loop's CPU (then the pages, the server and the simulated devices share the
other CPUs).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from drivers.placement import leave_last_cpu_to_the_loop
from lab.served import BenchError, serve_process

__all__ = ["cmd_bench_page"]

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
ARGS += ["--enable-precise-memory-info"]


def cmd_bench_page(args: argparse.Namespace) -> int:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        raise BenchError("bench page needs Playwright (the test dependency group)") from e
    if not 1 <= args.clients <= 8:
        raise BenchError(f"--clients: must be within 1 … 8, got {args.clients}")
    if not 15 <= args.seconds <= 3600:
        raise BenchError(f"--seconds: must be within 15 … 3600, got {args.seconds}")
    if not Path(CHROMIUM).exists():
        raise BenchError(f"{CHROMIUM} is missing: ./dev browser installs Debian's chromium")
    if args.pin_browser:
        leave_last_cpu_to_the_loop()
    query = "" if args.view3d else "?view3d=0"
    data_dir = Path(tempfile.mkdtemp(prefix="tendril-bench-page-"))
    keys = ("plot", "canvas", "status", "frame", "view3d", "telemetry", "heap", "window", "paused")
    samples: list[dict[str, list[float]]] = [{k: [] for k in keys} for _ in range(args.clients)]
    viser_port = 0
    if args.view3d:
        from lab.served import free_port

        viser_port = free_port()
    with (
        serve_process(data_dir, args.rate, None, viser_port) as (port, http),
        sync_playwright() as p,
    ):
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        pages = []
        for _ in range(args.clients):
            ctx = browser.new_context(viewport={"width": 1280, "height": 800})
            page = ctx.new_page()
            page.goto(f"http://127.0.0.1:{port}/{query}")
            page.wait_for_function("window.tendril && window.tendril.ui.ready === true")
            pages.append(page)
        r = http.post("/api/control")
        r.raise_for_status()
        http.headers["X-Tendril-Secret"] = r.json()["secret"]
        r = http.post("/api/scenarios/case1/load")
        if r.status_code != 200:
            st = http.get("/api/state").json()
            raise BenchError(f"loading Case I: {r.status_code} {r.text}; reason: {st['reason']}")
        runs = 0
        run_s = float(r.json()["data"]["duration_s"]) + 1.0  # the path run, and held for 1 s
        overruns0 = http.get("/api/stats").json().get("overruns") or 0
        t0 = time.monotonic()
        next_sample = t0 + 2.0
        while time.monotonic() - t0 < args.seconds:
            http.post("/api/heartbeat")
            state = http.get("/api/state").json()
            st = state["state"]
            if st == "running" and (state["telemetry"] or {}).get("t_run_s", 0.0) > run_s:
                http.post("/api/stop")
            elif st in ("stopped", "fault"):
                http.post("/api/reset").raise_for_status()
            elif st == "idle":
                http.post("/api/arm").raise_for_status()
            elif st == "armed" and http.post("/api/start").status_code == 200:
                runs += 1
            if time.monotonic() >= next_sample:
                next_sample += 1.0
                for k, page in enumerate(pages):
                    st = page.evaluate("window.tendril.stats")
                    samples[k]["plot"].append(st["plotHz"])
                    samples[k]["canvas"].append(st.get("canvasHz") or 0.0)
                    samples[k]["status"].append(st.get("statusHz") or 0.0)
                    samples[k]["frame"].append(st.get("frameHz") or 0.0)
                    samples[k]["view3d"].append(st.get("view3dHz") or 0.0)
                    samples[k]["telemetry"].append(st["telemetryHz"])
                    samples[k]["heap"].append(st["heapMB"] or float("nan"))
                    samples[k]["window"].append(st["windowSamples"])
                    samples[k]["paused"].append(float(bool(st.get("view3dSuspended"))))
            time.sleep(0.25)
        state = http.get("/api/state").json()["state"]
        stats = http.get("/api/stats").json()
        http.post("/api/stop")
        browser.close()
    window_fill = 12  # s: the 10 s window has filled
    out: dict[str, Any] = {"clients": args.clients, "seconds": args.seconds, "rate_hz": args.rate}
    out["view3d"] = bool(args.view3d)
    out["state_at_end"] = state
    out["case1_runs"] = runs
    out["pin_browser"] = bool(args.pin_browser)
    out["loop_overruns"] = int((stats.get("overruns") or 0) - overruns0)
    out["loop_ticks"] = int(args.seconds * args.rate)
    per: list[dict[str, Any]] = []
    for sm in samples:
        plot, tel = np.array(sm["plot"]), np.array(sm["telemetry"])
        heap = np.array(sm["heap"])
        filled = heap[window_fill:] if len(heap) > window_fill + 1 else heap
        region = {
            f"{name}_hz_{f}": float(fn(np.array(sm[name])))
            for name in ("canvas", "status", "frame", "view3d")
            for f, fn in (("median", np.median), ("min", np.min))
        }
        # the 3-D view pauses itself on a starved page: when (s after sampling began), and the
        # rates from 2 s after it (None: it never paused)
        paused = [i for i, v in enumerate(sm["paused"]) if v]
        after: dict[str, float] | None = None
        if paused and paused[0] + 2 < len(sm["plot"]):
            a = paused[0] + 2
            after = {
                f"{name}_hz_median": float(np.median(np.array(sm[name][a:])))
                for name in ("plot", "canvas", "status", "frame")
            }
        per.append(
            {
                **region,
                "view3d_paused_at_s": float(paused[0] + 2) if paused else None,
                "after_pause": after,
                "plot_hz_median": float(np.median(plot)),
                "plot_hz_min": float(plot.min()),
                "telemetry_hz_median": float(np.median(tel)),
                "plot_over_telemetry": float(np.median(plot) / max(np.median(tel), 1e-9)),
                "heap_mb_after_fill": float(filled[0]),
                "heap_mb_end": float(filled[-1]),
                "heap_mb_max": float(np.nanmax(filled)),
                "window_samples_max": int(max(sm["window"])),
            }
        )
    out["per_client"] = per
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"console page in {args.clients} Chromium clients for {args.seconds:g} s "
        f"({'with' if args.view3d else 'without'} the 3-D view), loop {args.rate:g} Hz; "
        f"{runs} Case I runs; Chromium {'off' if args.pin_browser else 'free to use'} the "
        f"loop's CPU; loop overruns meanwhile: {out['loop_overruns']} of ~{out['loop_ticks']} ticks"
    )
    for k, c in enumerate(per):
        print(
            f"client {k}: median (lowest) redraws/s: plots {c['plot_hz_median']:.1f} "
            f"({c['plot_hz_min']:.1f}), canvas {c['canvas_hz_median']:.1f} "
            f"({c['canvas_hz_min']:.1f}), status {c['status_hz_median']:.1f} "
            f"({c['status_hz_min']:.1f}); page frames {c['frame_hz_median']:.1f}/s, 3-D view "
            f"frames {c['view3d_hz_median']:.1f}/s"
        )
        print(
            f"client {k}: plots {c['plot_hz_median']:.1f} Hz median (lowest {c['plot_hz_min']:.1f})"
            f" vs telemetry {c['telemetry_hz_median']:.1f} Hz: ratio "
            f"{c['plot_over_telemetry']:.2f}; heap {c['heap_mb_after_fill']:.1f} → "
            f"{c['heap_mb_end']:.1f} MB (max {c['heap_mb_max']:.1f}), ratio "
            f"{c['heap_mb_end'] / c['heap_mb_after_fill']:.2f}; window ≤ "
            f"{c['window_samples_max']} samples"
        )
        if c["view3d_paused_at_s"] is not None:
            a = c["after_pause"]
            rates = (
                f": after it, plots {a['plot_hz_median']:.1f}, canvas {a['canvas_hz_median']:.1f},"
                f" status {a['status_hz_median']:.1f} Hz, page frames {a['frame_hz_median']:.1f}/s"
                if a
                else ""
            )
            print(f"client {k}: 3-D view paused itself at {c['view3d_paused_at_s']:.0f} s{rates}")
    return 0
