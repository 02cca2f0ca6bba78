"""The operator's console in Debian's Chromium, driven by Playwright, against `tendril serve` in a
process of its own on the simulated testbed. One session of flows in order, as an operator works:
load, draw a path by clicks and an obstacle by drag, see rejected input explained, run closed
loop and watch the error plot, stop with Space (latched until reset), download the recording,
observe from a second browser, replay with the scrubber; plus the layout at two sizes with the
3-D view, and the plot rate with three clients. Screenshots of each step: ``out/browser/``.

The 3-D view renders in software here (no GPU), which on two cores starves the page; the flows
use ``?view3d=0`` and one test loads the embedded viser view on its own.
"""

from __future__ import annotations

import asyncio
import json
import re
import threading
import time
from pathlib import Path

import httpx
import playwright.sync_api as playwright_api
import pytest
import websockets

from recordings.reader import read_session
from tests.served import Served

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
SHOTS = Path(__file__).resolve().parent.parent / "out" / "browser"


@pytest.fixture(scope="module")
def served(browser, tmp_path_factory):
    srv = Served(tmp_path_factory.mktemp("console"), viser=True)
    yield srv
    srv.close()


@pytest.fixture(scope="module")
def browser():
    assert CHROMIUM.exists(), "Debian's chromium is missing: ./dev test installs it (apt-get)"
    SHOTS.mkdir(parents=True, exist_ok=True)
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


class Page:
    """One browser context on the console, with the page's errors collected."""

    def __init__(self, browser, url: str, size=(1280, 800), query: str = "?view3d=0") -> None:
        self.ctx = browser.new_context(viewport={"width": size[0], "height": size[1]})
        self.page = self.ctx.new_page()
        self.errors: list[str] = []
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(url + "/" + query)
        self.page.wait_for_function("window.tendril && window.tendril.ui.me !== null")
        self.page.wait_for_function("window.tendril.ui.ready === true")

    def js(self, expr: str, arg=None):
        return self.page.evaluate(expr, arg)

    def shot(self, name: str) -> None:
        self.page.screenshot(path=str(SHOTS / f"{name}.png"))

    def click_mm(self, x: float, z: float, button: str = "left") -> None:
        cx, cy = self.js("([x, z]) => window.tendril.clientXY(x, z)", [x, z])
        self.page.mouse.click(cx, cy, button=button)

    def drag_mm(self, a: tuple[float, float], b: tuple[float, float]) -> None:
        ax, ay = self.js("([x, z]) => window.tendril.clientXY(x, z)", list(a))
        bx, by = self.js("([x, z]) => window.tendril.clientXY(x, z)", list(b))
        m = self.page.mouse
        m.move(ax, ay)
        m.down()
        for k in range(1, 9):
            m.move(ax + (bx - ax) * k / 8, ay + (by - ay) * k / 8)
        m.up()

    def state(self) -> str:
        return str(self.js("window.tendril.ui.latest?.state"))

    def wait_applied(self) -> None:
        """Apply's answer: 'path applied', or the page's own words for the refusal."""
        try:
            self.page.wait_for_function(
                "document.querySelector('#draw-msg').textContent.includes('applied')"
            )
        except Exception as e:
            msg = self.page.locator("#draw-msg").inner_text()
            raise AssertionError(f"not applied: the page says {msg!r}") from e

    def wait_state(self, state: str, timeout_s: float = 30) -> None:
        self.page.wait_for_function(
            f"window.tendril.ui.latest?.state === {json.dumps(state)}", timeout=timeout_s * 1000
        )

    def close(self) -> None:
        assert not self.errors, f"page errors: {self.errors}"
        self.ctx.close()


@pytest.fixture(scope="module")
def operator(browser, served):  # Chromium starts first: its start-up is the heaviest load
    p = Page(browser, served.url)
    yield p
    p.close()


def api(served: Served, path: str):
    return httpx.get(served.url + "/api" + path, timeout=10).json()


def test_01_page_loads_connected_and_observing(operator):
    p = operator
    assert p.page.title() == "Tendril console"
    p.page.wait_for_function("window.tendril.ui.latest !== null")
    assert p.page.locator("#conn").inner_text().startswith("connected as c-")
    assert p.page.locator("#state").inner_text().lower() == "idle", p.js(
        "window.tendril.ui.latest.reason"
    )
    # nobody holds control yet: every command is disabled, the reason is shown
    for sel in ("#arm", "#start", "#apply", "[data-mode=cl]"):
        assert p.page.locator(sel).is_disabled(), sel
    assert "nobody holds control" in p.page.locator("#why").inner_text()
    assert p.page.locator("#stop").is_enabled()  # stop is for everyone
    p.shot("01-loaded")


def test_02_draw_a_trajectory_by_clicks(served, operator):
    p = operator
    p.page.click("#take")
    p.page.wait_for_function("window.tendril.ui.controller === window.tendril.ui.me")
    assert p.page.locator("#arm").is_disabled()  # no path yet
    for x, z in ((0, 160), (-12, 168), (-25, 165)):  # from the tip's start pose
        p.click_mm(x, z)
    p.page.wait_for_function("window.tendril.canvas.preview?.ok === true")
    msg = p.page.locator("#draw-msg").inner_text()
    assert msg.startswith("path ") and "Apply" in msg
    # a waypoint dragged moves, and the preview follows
    p.drag_mm((-25, 165), (-28, 163))
    p.page.wait_for_timeout(600)
    wp = p.js("window.tendril.canvas.waypoints")
    assert len(wp) == 3 and abs(wp[2][0] + 28) < 1.0 and abs(wp[2][1] - 163) < 1.0
    # 2 mm/s: the run lasts ~18 s, longer than test 05 watches it (a run ends by itself)
    p.page.fill("#speed", "2")
    p.page.dispatch_event("#speed", "change")
    p.page.wait_for_function("window.tendril.canvas.preview?.ok === true")
    p.page.click("#apply")
    p.wait_applied()
    traj = api(served, "/trajectory")["trajectory"]
    assert traj["type"] == "spline" and len(traj["waypoints_mm"]) == 3
    assert traj["speed_mm_per_s"] == 2
    assert abs(traj["waypoints_mm"][0][1] - 160) < 1.0
    assert p.page.locator("#arm").is_enabled()
    p.shot("02-trajectory")


def test_03_draw_an_obstacle_by_drag(served, operator):
    p = operator
    p.page.click("[data-tool=obstacle]")
    p.drag_mm((35, 120), (35, 108))  # centre, then out to the radius: 12 mm
    p.page.wait_for_function("Object.keys(window.tendril.canvas.obstacles).length === 1")
    obs = api(served, "/obstacles")["obstacles"]
    (ob,) = obs.values()
    assert abs(ob["center_mm"][0] - 35) < 1.0 and abs(ob["center_mm"][1] - 120) < 1.0
    assert abs(ob["radius_mm"] - 12) < 1.0
    # selected: its velocity can be set (drawn as an arrow), then back to static; the editor
    # takes a row kept for it (the canvas does not move or shrink)
    xz0 = p.page.locator("#xz").bounding_box()
    p.click_mm(35, 120)
    assert p.page.locator("#obstacle-edit").is_visible()
    assert p.page.locator("#xz").bounding_box() == xz0
    p.page.fill("#ob-vx", "-1.5")
    p.page.click("#ob-apply")
    p.page.wait_for_function(
        "Object.values(window.tendril.canvas.obstacles)[0].velocity_mm_per_s[0] === -1.5"
    )
    (ob,) = api(served, "/obstacles")["obstacles"].values()
    assert ob["velocity_mm_per_s"] == [-1.5, 0.0]
    p.shot("03-obstacle")
    p.page.fill("#ob-vx", "0")
    p.page.click("#ob-apply")
    p.page.wait_for_function(
        "Object.values(window.tendril.canvas.obstacles)[0].velocity_mm_per_s[0] === 0"
    )


def test_03b_an_obstacle_closer_than_eps_is_cued_on_the_canvas(served, operator):
    """Closer than ε to the shaft (idle, straight along z): a banner and a ring at the critical
    point, the distance in it; the cue goes with the obstacle."""
    p = operator
    eps = api(served, "/workspace")["avoidance_distance_mm"]
    r = httpx.post(
        served.url + "/api/obstacles",
        json={"center_mm": [-(6 + eps / 2), 60], "radius_mm": 6},
        headers=p.js("window.tendril.api.headers(false)"),
        timeout=10,
    )
    assert r.status_code == 201, r.text
    oid = r.json()["id"]
    p.page.wait_for_function("(window.tendril.canvas.cue || '').startsWith('proximity')")
    cue = p.js("window.tendril.canvas.cue")
    d = float(cue.split("d ")[1].split(" mm")[0])
    assert 0 < d < eps, cue  # the shaft's radius and the reconstruction's noise aside
    p.shot("03b-proximity")
    r = httpx.delete(
        served.url + f"/api/obstacles/{oid}", headers=p.js("window.tendril.api.headers(false)")
    )
    assert r.status_code == 200, r.text
    p.page.wait_for_function("window.tendril.canvas.cue === null")


def test_04_rejected_input_is_explained_not_silent(served, operator):
    p = operator
    # an obstacle over the manipulator's base
    p.drag_mm((0, 5), (0, 20))
    p.page.wait_for_function(
        "document.querySelector('#draw-msg').classList.contains('error')", timeout=10_000
    )
    assert "overlaps the manipulator" in p.page.locator("#draw-msg").inner_text()
    assert len(api(served, "/obstacles")["obstacles"]) == 1  # nothing was added
    p.shot("04a-obstacle-over-base")
    # an unreachable waypoint: the preview says which one, and Apply is refused by the server
    p.page.click("[data-tool=trajectory]")
    p.click_mm(-40, 20)  # beside the base: outside the workspace (no bend reaches it)
    p.page.wait_for_function("window.tendril.canvas.preview && !window.tendril.canvas.preview.ok")
    text = p.page.locator("#draw-msg").inner_text()
    assert "waypoints_mm[3]" in text and "not reachable" in text
    p.page.click("#apply")
    p.page.wait_for_timeout(500)
    assert "not reachable" in p.page.locator("#draw-msg").inner_text()
    assert len(api(served, "/trajectory")["trajectory"]["waypoints_mm"]) == 3  # unchanged
    p.shot("04b-unreachable-waypoint")
    p.click_mm(-40, 20, button="right")  # right-click deletes the waypoint
    p.page.wait_for_function("window.tendril.canvas.waypoints.length === 3")


def test_05_closed_loop_run_updates_the_error_plot(served, operator):
    p = operator
    p.page.fill("#gain", "30")  # the paper's unit gain lags 5 mm at 5 mm/s; K = 30 as Case I
    p.page.click("#set-ctl")
    p.page.wait_for_function("document.querySelector('#draw-msg').textContent.includes('K 30')")
    assert httpx.get(served.url + "/api/controller").json()["gain_per_s"] == 30
    p.page.click("[data-mode=cl]")
    p.page.click("#arm")
    p.wait_state("armed")
    p.page.wait_for_function("document.querySelector('#rec').classList.contains('on')")
    p.page.click("#start")
    p.wait_state("running", 40)
    count = "window.tendril.plots.error.ring.view()[1].filter((v) => v !== null).length"
    draws = "window.tendril.stats.draws"
    n0, d0 = p.js(count), p.js(draws)
    live = "#sessions tr.active td:nth-child(3)"
    size0 = p.page.locator(live).inner_text()
    p.page.wait_for_timeout(8000)
    assert p.state() == "running", p.js("window.tendril.ui.latest.reason")
    n1, d1 = p.js(count), p.js(draws)
    # > 30 samples a second reach the plot, and it redraws all along (its rate against the
    # telemetry's is measured by `tendril bench page`, not here)
    assert n1 > n0 + 240 and d1 > d0 + 40, (n0, n1, d0, d1)
    assert p.page.locator(live).inner_text() != size0  # the recording's size, live
    err = p.js(
        """(() => { const v = window.tendril.plots.error.ring.view();
            const n = v[0].length, t1 = v[0][n - 1];
            let worst = 0;
            for (let i = 0; i < n; i++) if (v[0][i] > t1 - 4 && v[1][i] !== null)
              worst = Math.max(worst, Math.hypot(v[1][i], v[2][i]));
            return worst; })()"""
    )
    assert 0 < err < 1.0, err  # closed loop holds the tip within 1 mm (interlock: 15 mm)
    p.shot("05-running")


def test_05b_readouts_while_running_and_plots_held_scrolled_hovered(served, operator):
    """Running (left so by test 05): the run's phase beside its time; insertion, bends and the
    top tension against their ranges; the tension plot with its limit. Pause holds every plot
    while the rings fill; the wheel scrolls back; hovering shows a sample's values; Live
    follows again."""
    p = operator
    assert p.state() == "running"
    ws = api(served, "/workspace")
    progress = p.page.locator("#progress").inner_text()
    assert " / " in progress and ("on the path" in progress or "dwell" in progress), progress
    rows = p.page.locator("#readouts .k").all_inner_texts()
    assert rows[0] == "insertion" and rows[-1] == "tension", rows
    assert len([r for r in rows if r.startswith("θ")]) == ws["segments"]
    vals = p.page.locator("#readouts .val").all_inner_texts()
    assert f"±{ws['max_bend_deg']:g}°" in vals[1] and "FBG" in vals[1], vals  # closed loop
    assert vals[-1].startswith("max ") and f"/ {ws['max_tension_N']:g} N" in vals[-1], vals
    tension = p.js("window.tendril.plots.tension.last")
    assert len(tension) == 2 * len(ws["tendon_segments"]) and all(v is not None for v in tension)
    assert p.js("window.tendril.plots.tension.spec.limits()") == [ws["max_tension_N"]]
    p.page.click("#plot-pause")
    t1 = p.js("window.tendril.plots.error.t1")
    n0 = p.js("window.tendril.plots.error.ring.total")
    p.page.wait_for_timeout(1500)
    assert p.js("window.tendril.plots.error.t1") == t1  # held
    assert p.js("window.tendril.plots.error.ring.total") > n0 + 20  # still filling
    box = p.page.locator("#p-error .area").bounding_box()
    p.page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    p.page.mouse.wheel(0, -200)  # back
    p.page.wait_for_function(f"window.tendril.plots.error.t1 < {t1} - 1")
    p.page.wait_for_function(
        "document.querySelector('#p-error .hover-t').textContent.startsWith('@ ')"
    )
    p.shot("05b-held-scrolled-hover")
    assert p.js("window.tendril.plots.bend.t1") == p.js("window.tendril.plots.error.t1")  # all
    p.page.mouse.move(5, 5)
    p.page.click("#plot-pause")  # Live
    p.page.wait_for_function(f"window.tendril.plots.error.t1 > {t1} + 1")


def test_06_space_stops_and_stop_stays_latched_until_reset(served, operator):
    p = operator
    xz0 = p.page.locator("#xz").bounding_box()
    p.page.locator("#xz").focus()
    p.page.keyboard.press("Space")
    p.wait_state("stopped", 5)
    p.page.wait_for_function("window.tendril.ui.alarms.length > 0")
    assert p.page.locator("#xz").bounding_box() == xz0  # the alarm's strip is kept for it
    tip0 = p.js("window.tendril.ui.latest.measured_xz.at(-1)")
    p.page.wait_for_timeout(2000)
    assert p.state() == "stopped"
    tip1 = p.js("window.tendril.ui.latest.measured_xz.at(-1)")
    assert abs(tip1[0] - tip0[0]) < 0.3 and abs(tip1[1] - tip0[1]) < 0.3  # motion stopped
    assert p.page.locator("#start").is_disabled() and p.page.locator("#arm").is_disabled()
    assert "Reset" in p.page.locator("#why").inner_text()
    assert p.page.locator(".alarm.warning").count() >= 1  # the stop is an alarm until acked
    p.shot("06-stopped")
    p.page.locator(".alarm.warning button").first.click()
    p.page.click("#reset")
    p.wait_state("idle", 10)
    assert p.page.locator("#arm").is_enabled()


def test_07_download_the_session_as_mcap(served, operator, tmp_path):
    p = operator
    row = p.page.locator("#sessions tbody tr").first
    row.locator("button.download").wait_for()
    with p.page.expect_download() as dl:
        row.locator("button.download").click()
    f = tmp_path / dl.value.suggested_filename
    dl.value.save_as(f)
    assert f.suffix == ".mcap" and f.read_bytes()[:8] == b"\x89MCAP0\r\n"
    s = read_session(f)
    assert s.complete, s.error
    for topic in ("/loop/tick", "/loop/stats", "/events", "/commands", "/scene", "/tip"):
        assert topic in s.messages, topic
    ticks = s.topic("/loop/tick")
    states = [t["state"] for t in ticks]
    assert "running" in states and "stopped" in states
    # it ends stopped, then the reset's first idle ticks if they came before the file closed
    end = len(states) - states[::-1].index("stopped")
    assert set(states[end:]) <= {"idle"} and states.index("stopped") > states.index("running")
    ops = [c["op"] for c in s.topic("/commands")]
    assert "start" in ops and "stop" in ops


def test_07b_a_run_completes_holds_its_pose_and_closes_its_session(served, operator):
    """At the end of the path and its last dwell the run is done: the pose is held, the page
    says so, and the session closes as completed (not left recording)."""
    p = operator
    p.page.fill("#speed", "10")
    p.page.dispatch_event("#speed", "change")
    p.page.wait_for_function("window.tendril.canvas.preview?.ok === true")
    msg = p.page.locator("#draw-msg").inner_text()
    assert "predicted max error" in msg, msg
    p.page.click("#apply")
    p.wait_applied()
    p.page.click("#arm")
    p.wait_state("armed")
    p.page.click("#start")
    p.wait_state("running", 40)
    p.page.wait_for_function(
        "document.querySelector('#progress').textContent.includes('/')", timeout=5000
    )
    p.wait_state("done", 30)
    p.page.wait_for_function(
        "document.querySelector('#progress').textContent.includes('completed')", timeout=3000
    )
    done_at, total = (float(v) for v in p.page.locator("#progress").inner_text().split()[0:3:2])
    assert abs(done_at - total) <= 0.11, (done_at, total)  # the path and its dwells (0.1 s shown)
    assert "Reset" in p.page.locator("#why").inner_text()
    tip0 = p.js("window.tendril.ui.latest.measured_xz.at(-1)")
    t0 = p.js("window.tendril.ui.latest.t_run_s")
    p.page.wait_for_timeout(1500)
    assert p.state() == "done" and p.js("window.tendril.ui.latest.t_run_s") == t0
    tip1 = p.js("window.tendril.ui.latest.measured_xz.at(-1)")
    assert abs(tip1[0] - tip0[0]) < 0.3 and abs(tip1[1] - tip0[1]) < 0.3  # the pose is held
    sessions = httpx.get(served.url + "/api/sessions").json()
    assert sessions[0]["exit_status"] == "completed" and not sessions[0]["active"], sessions[0]
    p.shot("07b-completed")
    p.page.click("#reset")
    p.wait_state("idle", 10)


def test_08_an_observer_sees_everything_and_cannot_command(served, browser, operator):
    obs = Page(browser, served.url)
    try:
        obs.page.wait_for_function("window.tendril.ui.latest !== null")
        me = obs.js("window.tendril.ui.me")
        op = operator.js("window.tendril.ui.me")
        assert me != op and obs.js("window.tendril.ui.controller") == op
        for sel in ("#arm", "#apply", "#tare", "[data-mode=ol]", "#presets button"):
            assert obs.page.locator(sel).first.is_disabled(), sel
        assert f"control is held by {op}" in obs.page.locator("#why").inner_text()
        # the plan is shown to the observer too
        obs.page.wait_for_function("window.tendril.canvas.applied !== null")
        assert len(obs.js("window.tendril.canvas.waypoints")) == 3
        # drawing is refused with the reason; the server refuses a forced request (403)
        obs.click_mm(-30, 150)
        assert "observing" in obs.page.locator("#draw-msg").inner_text()
        assert len(obs.js("window.tendril.canvas.waypoints")) == 3
        status = obs.js(
            "fetch('/api/arm', {method: 'POST', headers: {'X-Tendril-Client': "
            "window.tendril.ui.me}}).then(r => r.status)"
        )
        assert status == 403
        obs.shot("08-observer")
    finally:
        obs.close()


def test_09_replay_scrubs_plots_canvas_and_3d_view(served, operator):
    p = operator
    row = p.page.locator("#sessions tbody tr").first
    row.locator("button.replay").click()
    p.page.locator("#replay-bar").wait_for(state="visible")
    n = int(p.page.locator("#scrub").get_attribute("max"))
    assert n > 100  # ≥ 30 frames a second over the run
    assert p.page.locator("#arm").is_disabled()  # no commands while replaying
    frames = []
    for frac in (0.2, 0.6):
        with p.page.expect_response("**/api/replay/frame") as resp:
            p.page.locator("#scrub").evaluate(
                "(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }",
                int(n * frac),
            )
        assert resp.value.status == 200
        frames.append(
            p.js("[window.tendril.canvas.frame.t_run_s, window.tendril.plots.error.size]")
        )
        label = p.page.locator("#replay-time").inner_text()
        assert label.startswith("t ") and " · run " in label  # session time, and the run's
    assert frames[1][0] > frames[0][0]  # the canvas shows the later frame
    assert frames[1][1] > 0 and frames[0][1] > 0  # the plots hold the window before it
    bar, scrub = (p.page.locator(s).bounding_box() for s in ("#replay-bar", "#scrub"))
    assert scrub["width"] > 0.9 * bar["width"]  # as wide as its panel (it was 147 px)
    assert p.page.locator("#replay-speed option").count() == 4  # 0.5 … 4×
    # the session's events on the scrubber; a click on one seeks to it
    marks = p.page.locator("#scrub-marks i.state")  # recording (arm), commands, the run's end
    titles = marks.evaluate_all("(els) => els.map((e) => e.title)")
    assert any("recording session" in t for t in titles), titles
    assert any("start applied" in t for t in titles), titles
    with p.page.expect_response("**/api/replay/frame"):
        marks.first.click()
    i = int(p.page.locator("#scrub").input_value())
    assert p.js(f"window.tendril.ui.replay.events.some((e) => e.frame === {i})")
    # the readouts show the replayed frame (the status bar stays live)
    ins = p.js(f"window.tendril.ui.replay.frames[{i}].insertion_mm")
    p.page.wait_for_function(
        "(t) => document.querySelector('#readouts .val').textContent.startsWith(t)",
        arg=f"{ins:.1f} mm",
    )
    p.shot("09-replay")
    p.page.click("#replay-exit")
    p.page.locator("#replay-bar").wait_for(state="hidden")


def test_10_plots_keep_their_floor_with_three_clients(served, operator):
    """The page plus two more WebSocket clients taking every telemetry message: the page's plots
    redraw at least at their floor (15 a second; the target is 40) and the other clients get
    ≥ 30 telemetry messages a second. (The rates themselves, and three *rendering* browsers on
    this 2-core, GPU-less machine, are measured by ``tendril bench page``; see the README.)"""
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
def test_11_layout_with_the_3d_view(served, browser, size):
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


def test_12_no_growth_beyond_the_window(served, operator):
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


def test_13_save_and_load_a_scenario_file(served, operator, tmp_path):
    p = operator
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


def test_14_with_the_3d_view_on_every_region_draws_and_space_in_it_stops(served, browser):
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


def test_14b_a_starved_page_pauses_its_3d_view_and_a_click_brings_it_back(served, browser):
    """The page starved (below 28 frames a second) with the view's cap at its 4 Hz floor for
    8 s: the view is unloaded (its viser client gone), its last frame stays as a still, the
    page says why; Resume 3-D loads it again. Not starved, or starved with the cap above its
    floor, it stays."""
    p = Page(browser, served.url, size=(1440, 900), query="")
    try:
        p.page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=30_000)
        p.page.wait_for_function("window.tendril.view3d.win !== null", timeout=15_000)
        p.page.wait_for_timeout(1500)  # a few frames drawn
        # the trigger, fed measured rates as regionRates() does each second
        p.js(
            "(() => { const v = window.tendril.view3d;"
            " v.graceUntil = 0; v.capHz = 30; v.starvedS = 0; })()"
        )
        for _ in range(12):
            p.js("window.tendril.view3d.adapt(60, 1)")  # not starved
        assert not p.js("window.tendril.stats.view3dSuspended")
        p.js("window.tendril.view3d.capHz = 4")
        for _ in range(7):
            p.js("window.tendril.view3d.adapt(12, 1)")  # starved 7 s: not yet
        assert not p.js("window.tendril.stats.view3dSuspended")
        p.js("window.tendril.view3d.adapt(12, 1)")  # 8 s
        p.page.wait_for_function("window.tendril.stats.view3dSuspended === true", timeout=5000)
        assert p.js("document.querySelector('#viser').getAttribute('src')") is None
        assert p.page.locator("#paused3d").is_visible()
        # why, with the rate that tripped it: the 12 fed here, or the page's own measured
        # rate (regionRates() feeds it every second too, and on CI it got there first, at 16)
        why = p.page.locator("#paused3d-why").inner_text()
        m = re.search(r"the page had (\d+) frames a second for 8 s with the 3-D view at 4 Hz", why)
        assert m and int(m.group(1)) < 28, why  # below the starvation threshold
        still = p.js("document.querySelector('#still3d').src")
        assert still.startswith("data:image/jpeg"), still[:40]
        p.shot("14b-3d-view-paused")
        p.page.click("#resume3d")
        p.page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=30_000)
        assert not p.js("window.tendril.stats.view3dSuspended")
        assert not p.page.locator("#paused3d").is_visible()
        assert not p.errors, p.errors
    finally:
        p.close()


def test_15_a_dropped_socket_resumes_control_and_a_lost_one_raises_an_alarm(served, browser):
    """The page's socket closed under it: the next socket resumes the same client, control
    kept (the server holds it 5 s for that). An outage longer than that: control is released,
    and the page that lost it raises an alarm saying so."""
    p = Page(browser, served.url)
    try:
        p.page.on("dialog", lambda d: d.accept())  # "… holds control. Take it over?"
        p.page.click("#take")
        p.page.wait_for_function("window.tendril.ui.controller === window.tendril.ui.me")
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
