"""The console page in Chromium beyond one operator's session (``test_browser.py``): the plot
rate with three clients, the layout at two sizes with the 3-D view, no growth beyond the plots'
window, a scenario file saved and loaded, the embedded 3-D view drawing, paused when it starves
the page and brought back, and a dropped socket resuming control.

The 3-D view renders in software here (no GPU), which on two cores starves the page.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import websockets

from tests.browser_page import SHOTS, Page, api, browser, operator, served  # noqa: F401
from tests.test_steering import JOLTING


def test_10_plots_keep_their_floor_with_three_clients(served: Any, operator: Any) -> None:
    """The page plus two more WebSocket clients taking every telemetry message: the page's plots
    redraw at least at their floor (15 a second; the target is 40) and the other clients get
    ≥ 30 telemetry messages a second. (The rates themselves, and three *rendering* browsers on
    this 2-core, GPU-less machine, are measured by ``tendril bench page``: docs/measurements.md.)"""
    stop = threading.Event()
    counts = [0, 0]

    def client(k: int) -> None:
        async def main() -> None:
            async with websockets.connect(served.url.replace("http", "ws") + "/ws") as ws:
                while not stop.is_set():
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
                    counts[k] += msg["type"] == "telemetry"

        asyncio.run(main())

    threads = [threading.Thread(target=client, args=(k,), daemon=True) for k in (0, 1)]
    for t in threads:
        t.start()
    try:
        p = operator
        p.page.wait_for_timeout(2000)
        c0 = list(counts)
        rates = []
        for _ in range(3):
            p.page.wait_for_timeout(1100)
            rates.append(p.js("window.tendril.stats.plotHz"))
        ws_hz = [(c - c_0) / 3.3 for c, c_0 in zip(counts, c0, strict=True)]
        print(f"\npage plot redraws/s: {rates}; other clients' telemetry/s: {ws_hz}")
        assert min(rates) >= 15, rates
        assert min(ws_hz) >= 30, ws_hz  # the other two clients are served meanwhile
        shown = p.page.locator("#plot-rate").inner_text()
        assert shown.startswith("plots ") and "telemetry" in shown
    finally:
        stop.set()
        for t in threads:
            t.join(10)


@pytest.mark.parametrize("size", [(1280, 800), (1920, 1080)])
def test_11_layout_with_the_3d_view(served: Any, browser: Any, size: Any) -> None:
    p = Page(browser, served.url, size=size, query="")
    try:
        frame = p.page.frame_locator("#viser")
        frame.locator("canvas").first.wait_for(timeout=30_000)
        p.page.wait_for_timeout(2500)
        # every panel fits in the window: nothing is cut off or scrolled away
        for sel in ("#run", "#xz", "#view3d", "#bottom", "#p-error", "#p-loop"):
            box = p.page.locator(sel).bounding_box()
            assert box and box["x"] >= 0 and box["y"] >= 0, sel
            assert (
                box["x"] + box["width"] <= size[0] + 1 and box["y"] + box["height"] <= size[1] + 1
            )
            assert box["width"] > 150 and box["height"] > 60, (sel, box)
        p.shot(f"11-layout-{size[0]}x{size[1]}")
    finally:
        p.close()


def test_12_no_growth_beyond_the_window(served: Any, operator: Any) -> None:
    """The ring holds at most its capacity; after it fills, the sample count stays."""
    p = operator
    cap = p.js("window.tendril.plots.loop.capacity")
    assert cap == 2 * 620  # two 10 s windows (one to scroll back through) at 62 samples a second
    hz = max(p.js("window.tendril.stats.telemetryHz"), 20)
    deadline = time.monotonic() + cap / hz + 15
    while p.js("window.tendril.plots.loop.size") < cap and time.monotonic() < deadline:
        p.page.wait_for_timeout(1000)
    a = p.js("window.tendril.plots.loop.size")
    p.page.wait_for_timeout(3000)
    b = p.js("window.tendril.plots.loop.size")
    assert a == b == cap
    # a longer window makes a larger ring, of that window's size
    p.page.select_option("#window", "60")
    assert p.js("window.tendril.plots.loop.capacity") == 2 * 60 * 62
    p.page.select_option("#window", "10")


def test_13_save_and_load_a_scenario_file(served: Any, operator: Any, tmp_path: Path) -> None:
    p = operator
    if p.js("window.tendril.ui.controller !== window.tendril.ui.me"):
        p.take_control()
    for x, z in ((0, 160), (-12, 168), (-25, 165)):  # a path of three waypoints, applied
        p.click_mm(x, z)
    p.page.wait_for_function("window.tendril.canvas.preview?.ok === true")
    p.page.click("#apply")
    p.wait_applied()
    with p.page.expect_download() as dl:
        p.page.click("#save")
    f = tmp_path / "plan.json"
    dl.value.save_as(f)
    plan = json.loads(f.read_text())
    assert plan["kind"] == "tracking" and len(plan["trajectory"]["waypoints_mm"]) == 3
    # edit the file as a user would, load it back: the page shows the loaded plan
    plan["trajectory"]["waypoints_mm"].append([-35, 158])
    f.write_text(json.dumps(plan))
    p.page.set_input_files("#load-file", str(f))
    p.page.wait_for_function(
        "window.tendril.canvas.waypoints.length === 4"
        " || document.querySelector('#draw-msg').classList.contains('error')"
    )
    why = p.js(
        "[document.querySelector('#draw-msg').textContent, window.tendril.ui.latest?.state,"
        " window.tendril.ui.latest?.reason]"
    )
    assert p.js("window.tendril.canvas.waypoints.length") == 4, why
    assert "loaded plan.json" in p.page.locator("#draw-msg").inner_text()
    assert len(api(served, "/trajectory")["trajectory"]["waypoints_mm"]) == 4
    # a file that is not JSON is refused in the page, nothing changes
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    p.page.set_input_files("#load-file", str(bad))
    p.page.wait_for_function("document.querySelector('#draw-msg').textContent.includes('not JSON')")
    assert len(api(served, "/trajectory")["trajectory"]["waypoints_mm"]) == 4
    p.shot("13-loaded-file")


def test_13b_the_canvas_zooms_pans_and_its_tools_act_on_what_they_name(
    served: Any, operator: Any
) -> None:
    """Issue 29's item 7: at the fit scale (about 1 px/mm) a waypoint 4 mm from another cannot
    be placed (the click grabs the first: the page says how close they can be); zoomed in with
    the wheel, it can. A drag on empty canvas pans (it adds nothing), Fit goes back. A
    right-click with the Obstacles tool deletes the obstacle under it, not the waypoint over it."""
    p = operator
    if p.js("window.tendril.ui.controller !== window.tendril.ui.me"):
        p.take_control()
    p.page.click("[data-tool=trajectory]")
    p.page.click("#clear")
    spacing = "parseFloat(document.querySelector('#zoom').textContent.split('≥ ')[1])"
    p.page.wait_for_function("document.querySelector('#zoom').textContent.startsWith('1.0×')")
    assert p.js(spacing) > 4.0  # at 1×: two waypoints 4 mm apart cannot both be placed
    p.click_mm(-20, 150)
    p.click_mm(-16, 150)  # grabs the first
    assert p.js("window.tendril.canvas.waypoints.length") == 1
    # zoom in about the waypoint with the wheel: it stays under the cursor
    cx, cy = (round(v) for v in p.js("([x, z]) => window.tendril.clientXY(x, z)", [-20, 150]))
    under = p.js(  # the point under the cursor (the wheel's position is in whole pixels)
        """([cx, cy]) => { const r = document.querySelector('#xz').getBoundingClientRect();
            return window.tendril.canvas.toMm(cx - r.left, cy - r.top); }""",
        [cx, cy],
    )
    p.page.mouse.move(cx, cy)
    # the pointer's position, whole, over the canvas (in the tool row it was cut to "x -2…")
    p.page.wait_for_function("document.querySelector('#cursor').textContent.endsWith(' mm')")
    xy = p.page.locator("#cursor")
    x_mm, z_mm = (float(v) for v in xy.inner_text().removesuffix(" mm").split()[1::2])
    assert abs(x_mm - under[0]) < 0.05 and abs(z_mm - under[1]) < 0.05  # the mm under it
    box, canvas_box = xy.bounding_box(), p.page.locator("#xz").bounding_box()
    assert box and canvas_box and box["x"] >= canvas_box["x"] and box["y"] >= canvas_box["y"]
    assert p.js("(e => e.scrollWidth <= e.clientWidth)(document.querySelector('#cursor'))")
    for _ in range(6):
        p.page.mouse.wheel(0, -300)
    p.page.wait_for_function("window.tendril.canvas.zoom > 3")
    cx2, cy2 = p.js("([x, z]) => window.tendril.clientXY(x, z)", under)
    assert abs(cx2 - cx) < 1.0 and abs(cy2 - cy) < 1.0, (cx, cy, cx2, cy2)
    assert p.js(spacing) < 4.0
    p.click_mm(-16, 150)
    p.page.wait_for_function("window.tendril.canvas.waypoints.length === 2")
    p.shot("13b-zoomed-canvas")
    # a drag on empty canvas pans: the same mm point moves with the drag, nothing is added
    before = p.js("([x, z]) => window.tendril.clientXY(x, z)", [-18, 140])
    p.drag_mm((-18, 140), (-10, 136))
    after = p.js("([x, z]) => window.tendril.clientXY(x, z)", [-18, 140])
    assert p.js("window.tendril.canvas.waypoints.length") == 2
    assert abs(after[0] - before[0]) > 10, (before, after)
    p.page.click("#fit")
    p.page.wait_for_function("window.tendril.canvas.zoom === 1")
    # a waypoint over an obstacle: the Obstacles tool's right-click deletes the obstacle
    hdr = p.js("window.tendril.api.headers(false)")
    r = httpx.post(
        served.url + "/api/obstacles",
        json={"center_mm": [-20, 150], "radius_mm": 6},
        headers=hdr,
        timeout=10,
    )
    assert r.status_code == 201, r.text
    n_ob = len(api(served, "/obstacles")["obstacles"])
    p.page.wait_for_function(f"Object.keys(window.tendril.canvas.obstacles).length === {n_ob}")
    p.page.click("[data-tool=obstacle]")
    p.click_mm(-20, 150, button="right")
    p.page.wait_for_function(f"Object.keys(window.tendril.canvas.obstacles).length === {n_ob - 1}")
    assert p.js("window.tendril.canvas.waypoints.length") == 2  # the waypoint stays
    p.page.click("[data-tool=trajectory]")
    p.page.click("#clear")


def test_13c_every_tendons_tension_relax_and_the_insertion_jog(served: Any, operator: Any) -> None:
    """Issue 29's item 4: each tendon's commanded and measured tension against the limit (not
    only the largest); Relax and the insertion jog, enabled by the server's allowed_ops, each
    ending in an event in the log."""
    p = operator
    if p.js("window.tendril.ui.controller !== window.tendril.ui.me"):
        p.take_control()
    p.wait_state("idle", 10)
    n = len(api(served, "/workspace")["tendon_segments"])
    labels = p.page.locator("#readouts .k").all_inner_texts()
    assert [t for t in labels if t.startswith("T")] == [
        f"T{k + 1} · s{s}" for k, s in enumerate(api(served, "/workspace")["tendon_segments"])
    ], labels
    assert n == 4
    vals = p.page.locator("#readouts .val").all_inner_texts()
    assert sum(v.endswith(" / 30 N") for v in vals) == n, vals
    for sel in ("#relax", "#jog-plus", "#jog-minus"):
        p.page.wait_for_function(f"!document.querySelector('{sel}').disabled", timeout=5000)
    ins0 = p.js("window.tendril.ui.latest.insertion_mm")
    p.page.fill("#jog-step", "4")
    p.page.click("#jog-plus")
    p.page.locator("#events li", has_text="jogged: insertion at").first.wait_for(
        state="attached", timeout=20_000
    )
    p.wait_state("idle", 10)
    assert abs(p.js("window.tendril.ui.latest.insertion_mm") - (ins0 + 4)) < 0.3
    p.page.click("#relax")
    p.page.locator("#events li", has_text="relaxed: every tendon at pretension").first.wait_for(
        state="attached", timeout=20_000
    )
    p.wait_state("idle", 10)
    p.shot("13c-tensions-relax-jog")
    p.page.click("#jog-minus")
    p.page.locator("#events li", has_text=f"jogged: insertion at {ins0:.1f} mm").first.wait_for(
        state="attached", timeout=20_000
    )
    p.wait_state("idle", 10)


def _apply_timed(p: Any, waypoints: Any, speed: float) -> tuple[float, str]:
    """Draw ``waypoints`` at ``speed``, press Apply; the wall time (s) to the page's answer
    (applied or refused) and the answer."""
    p.page.click("[data-tool=trajectory]")
    p.page.click("#clear")
    for x, z in waypoints:
        p.click_mm(x, z)
    p.page.fill("#speed", str(speed))
    p.page.dispatch_event("#speed", "change")
    # the preview of this path at this speed shown (as an operator sees it before Apply)
    p.page.wait_for_function(
        "(v) => document.querySelector('#draw-msg').textContent.includes(`at ${v} mm/s`)",
        arg=str(speed),
        timeout=20_000,
    )
    t0 = time.perf_counter()
    p.page.click("#apply")
    p.page.wait_for_function(
        "(() => { const t = document.querySelector('#draw-msg').textContent;"
        " return t.startsWith('path applied') || !document.querySelector('#refusal').hidden; })()",
        timeout=60_000,
    )
    took = time.perf_counter() - t0
    return took, p.page.locator("#draw-msg").inner_text()


def test_13d_apply_answers_quickly_shows_its_progress_cancels_and_draws_a_late_refusal(
    served: Any, operator: Any
) -> None:
    """Issue 29's item 6, with the console running and this page open: Apply's wall time over
    drawn paths (printed; the 3-D view off, as the flows run); the testbed preview's progress
    shown while it runs and Cancel stopping it (nothing applied); a refusal that comes after a
    newer preview request still drawn red on the path it was for."""
    p = operator
    if p.js("window.tendril.ui.controller !== window.tendril.ui.me"):
        p.take_control()
    p.wait_state("idle", 10)
    paths: list[tuple[list[list[float]], float]] = [
        ([[0, 160], [-12, 168], [-25, 165]], 5.0),
        ([[0, 160], [12, 166], [24, 167], [36, 163]], 1.5),  # 27 s
        ([[0, 160], [-10, 166], [-20, 168], [-30, 166]], 1.5),  # 23 s
        ([[0, 160], [-14, 167], [-28, 164]], 2.0),
        ([[0, 160], [15, 167], [5, 170], [-10, 166]], 4.0),
    ]
    times = []
    for wp, v in paths:
        took, msg = _apply_timed(p, wp, v)
        times.append(took)
        assert msg.startswith("path applied"), msg
    p95 = float(np.percentile(times, 95))
    print(
        f"\nApply wall time in the page over {len(times)} paths: "
        + ", ".join(f"{t:.2f}" for t in times)
        + f" s; p95 {p95:.2f} s"
    )
    # the progress while the testbed preview runs, and Cancel: nothing applied
    before = api(served, "/trajectory")["trajectory"]
    p.page.click("#clear")
    for x, z in ((0, 160), (-15, 168), (-30, 165), (-20, 150), (-5, 158)):
        p.click_mm(x, z)
    p.page.fill("#speed", "0.5")  # a 150 s path: a preview long enough to watch and cancel
    p.page.dispatch_event("#speed", "change")
    p.page.wait_for_function("window.tendril.canvas.preview?.ok === true", timeout=20_000)
    p.page.click("#apply")
    p.page.locator("#apply-check").wait_for(state="visible", timeout=5000)
    p.page.wait_for_function("document.querySelector('#apply-progress').value > 0", timeout=20_000)
    assert "s simulated" in p.page.locator("#apply-progress-text").inner_text()
    p.shot("13d-apply-progress")
    p.page.click("#apply-cancel")
    p.page.locator("#refusal").wait_for(state="visible", timeout=10_000)
    assert "cancelled" in p.page.locator("#refusal").inner_text()
    assert p.page.locator("#apply-check").is_hidden()
    assert api(served, "/trajectory")["trajectory"] == before  # nothing applied
    # a refusal answered after a newer preview request: still drawn red on its path
    p.page.click("#clear")
    for xj, zj in JOLTING:
        p.click_mm(xj, zj)
    p.page.fill("#speed", "3")
    p.page.dispatch_event("#speed", "change")
    p.page.wait_for_function("window.tendril.canvas.preview?.ok === true", timeout=20_000)
    p.page.click("#apply")
    p.page.dispatch_event("#kind", "change")  # a preview asked for while Apply waits
    p.page.locator("#refusal").wait_for(state="visible", timeout=30_000)
    assert "friction model" in p.page.locator("#refusal").inner_text()
    p.page.wait_for_function(
        "window.tendril.canvas.preview && window.tendril.canvas.preview.ok === false"
        " && window.tendril.canvas.preview.fail_s_mm != null",
        timeout=5000,
    )


def test_14_with_the_3d_view_on_every_region_draws_and_space_in_it_stops(
    served: Any, browser: Any
) -> None:
    """The 3-D view on (the default): the x–z canvas, the plots and the status bar all redraw
    (the canvas got no turn at 11 page frames a second), the view's frames go through the page's
    cap, viser's software-rendering toast is hidden, and Space pressed inside the view's frame
    stops like anywhere else on the page."""
    p = Page(browser, served.url, size=(1440, 900), query="?view3d_suspend=0")
    try:
        p.page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=30_000)
        p.page.wait_for_function("window.tendril.stats.view3dCapHz != null", timeout=15_000)
        p.page.wait_for_timeout(2500)
        st = p.js("window.tendril.stats")
        assert st["canvasHz"] > 0 and st["plotHz"] > 0 and st["statusHz"] > 0, st
        assert st["view3dHz"] > 0 and 4 <= st["view3dCapHz"] <= 30, st
        toast_hidden = """[...document.querySelector('#viser').contentDocument
            .querySelectorAll('style')]
            .some((s) => s.textContent.includes('.mantine-Notifications-root { display: none'))"""
        assert p.js(toast_hidden)  # same origin (through /viser/): the page reaches into it
        with p.page.expect_request(
            lambda r: r.url.endswith("/api/stop") and r.method == "POST", timeout=5000
        ):
            p.page.locator("#viser").click(position={"x": 120, "y": 120})
            p.page.keyboard.press("Space")
        p.shot("14-3d-view-on")
        assert not p.errors, p.errors
    finally:
        p.close()


def test_14b_a_starved_page_pauses_its_3d_view_and_a_click_brings_it_back(
    served: Any, browser: Any
) -> None:
    """The page starved over a whole 8 s window (below 28 frames a second on average, a region
    below its floor) with the view's cap at its 4 Hz floor: the view is unloaded (its viser
    client gone), its last frame stays as a still (a readable one, not the black of a cleared
    buffer), the page says what it measured; Resume 3-D loads it again. A stall (a hidden or
    frozen tab: a "second" of 9 s) is not starvation and resets the window (issue 29's item 9:
    a tab back from the background paused the view, saying "0 frames a second for 8 s")."""
    p = Page(browser, served.url, size=(1440, 900), query="")
    try:
        p.page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=30_000)
        p.page.wait_for_function("window.tendril.view3d.win !== null", timeout=15_000)
        p.page.wait_for_timeout(1500)  # a few frames drawn
        # the trigger, fed measured rates as regionRates() does each second; the page's own
        # measurement is held meanwhile (its adapt() a no-op): it raced the fed rates
        p.js(
            "(() => { const v = window.tendril.view3d; window.__adapt3d = v.adapt.bind(v);"
            " v.adapt = () => {}; v.graceUntil = 0; v.capHz = 30; v.judge.reset(); })()"
        )
        fine = "{plots: 30, canvas: 20, status: 6}"
        starved = "{plots: 6, canvas: 4, status: 2}"
        for _ in range(12):
            p.js(f"window.__adapt3d(60, 1, {fine})")  # not starved
        assert not p.js("window.tendril.stats.view3dSuspended")
        p.js("window.tendril.view3d.capHz = 4")
        for _ in range(5):
            p.js(f"window.__adapt3d(12, 1, {starved})")
        p.js(f"window.__adapt3d(0, 9, {starved})")  # frozen 9 s, then back
        for _ in range(7):
            p.js(f"window.__adapt3d(12, 1, {starved})")  # starved 7 s since: not yet
        assert not p.js("window.tendril.stats.view3dSuspended")
        p.js(f"window.__adapt3d(12, 1, {starved})")  # 8 s
        p.page.wait_for_function("window.tendril.stats.view3dSuspended === true", timeout=5000)
        p.js("window.tendril.view3d.adapt = window.__adapt3d")  # the page measures again
        assert p.js("document.querySelector('#viser').getAttribute('src')") is None
        assert p.page.locator("#paused3d").is_visible()
        # why: the window's average, the regions below their floors, the cap
        why = p.page.locator("#paused3d-why").inner_text()
        assert "over the last 8 s the page averaged 12 frames a second" in why, why
        assert "plots 6/s (floor 15)" in why and "lowest cap, 4 Hz" in why, why
        still = p.js("document.querySelector('#still3d').src")
        assert still.startswith("data:image/jpeg"), still[:40]
        # the still is the scene (its grid and shaft drawn light on the dark background), not
        # a cleared buffer's uniform black
        lit = p.js(
            """(async () => { const img = document.querySelector('#still3d');
                await img.decode(); const c = document.createElement('canvas');
                c.width = img.naturalWidth; c.height = img.naturalHeight;
                const g = c.getContext('2d'); g.drawImage(img, 0, 0);
                const d = g.getImageData(0, 0, c.width, c.height).data;
                let n = 0; for (let i = 0; i < d.length; i += 4)
                  if (d[i] + d[i + 1] + d[i + 2] > 240) n++;
                return n / (d.length / 4); })()"""
        )
        assert lit > 0.005, f"the still is black ({lit:.2%} of its pixels lit)"
        p.shot("14b-3d-view-paused")
        p.page.click("#resume3d")
        p.page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=30_000)
        assert not p.js("window.tendril.stats.view3dSuspended")
        assert not p.page.locator("#paused3d").is_visible()
        assert not p.errors, p.errors
    finally:
        p.close()


def test_15_a_dropped_socket_resumes_control_and_a_lost_one_raises_an_alarm(
    served: Any, browser: Any
) -> None:
    """The page's socket closed under it: the next socket resumes the same client, control
    kept (the server holds it 5 s for that). An outage longer than that: control is released,
    and the page that lost it raises an alarm saying so."""
    p = Page(browser, served.url)
    try:
        p.page.on("dialog", lambda d: d.accept())  # "… holds control. Take it over?"
        p.take_control("Ben")
        me = p.js("window.tendril.ui.me")
        p.js("window.tendril.link.ws.close()")
        p.page.wait_for_function(
            f"window.tendril.ui.connected && window.tendril.ui.me === {json.dumps(me)}"
            " && window.tendril.ui.controller === window.tendril.ui.me",
            timeout=10_000,
        )
        assert api(served, "/state")["controller"] == me
        p.page.wait_for_function(  # the events it missed, fetched after the resume
            "window.tendril.ui.alarms.some((a) => a.message.includes('connection dropped'))"
        )
        alarms = p.js("window.tendril.ui.alarms.map((a) => a.message)")
        assert any("connection dropped" in a for a in alarms), alarms  # backfilled, said
        assert not any("lost control" in a or "control lost" in a for a in alarms), alarms
        # an outage past the grace: the page reconnects as a new client, and says what it lost
        p.js(
            """(() => { const l = window.tendril.link, again = l.connect.bind(l);
                l.connect = () => setTimeout(() => { l.connect = again; again(); }, 6500);
                l.ws.close(); })()"""
        )
        p.page.wait_for_function(
            f"window.tendril.ui.connected && window.tendril.ui.me !== {json.dumps(me)}",
            timeout=20_000,
        )
        p.page.wait_for_function(
            "window.tendril.ui.alarms.some((a) => a.message.includes('control lost'))",
            timeout=5_000,
        )
        assert api(served, "/state")["controller"] is None
        p.shot("15-control-lost-alarm")
    finally:
        p.close()
