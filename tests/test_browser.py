"""The operator's console in Debian's Chromium, driven by Playwright, against `tendril serve` in a
process of its own on the simulated testbed. One session of flows in order, as an operator works:
load, draw a path by clicks and an obstacle by drag, see rejected input explained, run closed
loop and watch the error plot, stop with Space (latched until reset), download the recording,
observe from a second browser, replay with the scrubber (the layout, the 3-D view, the plot
rate with three clients, a dropped socket: ``test_browser_views.py``). Screenshots of each
step: ``out/browser/``.

The 3-D view renders in software here (no GPU), which on two cores starves the page; the flows
use ``?view3d=0`` and one test loads the embedded viser view on its own.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx

from recordings.reader import read_session
from tests.browser_page import SHOTS, Page, api, browser, operator, served  # noqa: F401


def test_01_page_loads_connected_and_observing(operator: Any) -> None:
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


def test_02_draw_a_trajectory_by_clicks(served: Any, operator: Any) -> None:
    p = operator
    # Take control asks for a name (issue 29's item 10: operators were "c-087143d1" unless a
    # ?name= was typed into the URL); cancelled, nothing is taken
    p.page.click("#take")
    p.page.locator("#name-dlg").wait_for(state="visible")
    p.shot("02a-name-asked")
    p.page.click("#name-cancel")
    p.page.wait_for_timeout(300)
    assert p.js("window.tendril.ui.controller") is None
    p.take_control("Ana Operator")
    me = p.js("window.tendril.ui.me")
    p.page.wait_for_function(  # the status bar, at its next redraw
        "(t) => document.querySelector('#conn').textContent === t",
        arg=f"connected as Ana Operator ({me})",
        timeout=3000,
    )
    # every event says who held control: the take itself, and what follows
    p.page.locator("#events li", has_text="holds control").first.wait_for(state="attached")
    li = p.page.locator("#events li", has_text="holds control").first.inner_text()
    assert f"Ana Operator ({me}) holds control · Ana Operator ({me})" in li, li
    assert p.js("sessionStorage.getItem('tendril.name')") == "Ana Operator"  # remembered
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


def test_03_draw_an_obstacle_by_drag(served: Any, operator: Any) -> None:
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


def test_03b_an_obstacle_closer_than_eps_is_cued_on_the_canvas(served: Any, operator: Any) -> None:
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


def test_04_rejected_input_is_explained_not_silent(served: Any, operator: Any) -> None:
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
    # numbered as the canvas numbers (from 1), with what would do: the nearest reachable point
    assert "waypoint 4 at (-40, 20) mm is not reachable" in text, text
    assert "the nearest point the tip reaches is (" in text, text
    p.page.click("#apply")
    # Apply's refusal: whole (not cut) on the panel, and in the Events tab
    p.page.locator("#refusal").wait_for(state="visible")
    kept = p.page.locator("#refusal").inner_text()
    assert kept.startswith("apply refused:") and "mm away" in kept, kept
    box = p.page.locator("#refusal-text").evaluate("(el) => [el.scrollHeight, el.clientHeight]")
    assert box[0] <= box[1] + 1, box  # nothing hidden
    # over the canvas, as wide as it (it once sat beside it, one letter wide)
    over, xz = (p.page.locator(s).bounding_box() for s in ("#refusal", "#xz"))
    assert over["width"] > 0.8 * xz["width"] and xz["x"] <= over["x"] < xz["x"] + 20, (over, xz)
    assert over["y"] > xz["y"] and over["y"] + over["height"] <= xz["y"] + xz["height"], (over, xz)
    ev = p.page.locator("#events li", has_text="apply: waypoint 4 at (-40, 20) mm")
    ev.first.wait_for(state="attached", timeout=5000)
    assert "refused" in ev.first.inner_text()
    assert len(api(served, "/trajectory")["trajectory"]["waypoints_mm"]) == 3  # unchanged
    p.shot("04b-unreachable-waypoint")
    p.click_mm(-40, 20, button="right")  # right-click deletes the waypoint
    p.page.wait_for_function("window.tendril.canvas.waypoints.length === 3")
    # the refusal stays while the draft changes (until the next Apply or a run)
    assert p.page.locator("#refusal").is_visible()


def test_05_closed_loop_run_updates_the_error_plot(served: Any, operator: Any) -> None:
    p = operator
    p.page.fill("#gain", "30")  # the paper's unit gain lags 5 mm at 5 mm/s; K = 30 as Case I
    p.page.click("#set-ctl")
    # the draft's prediction is made again with the new K, the confirmation kept in front of it
    # (a preview asked for before the Set once answered after it and hid the confirmation)
    p.page.wait_for_function(
        "(() => { const t = document.querySelector('#draw-msg').textContent;"
        " return t.startsWith('controller set: K 30') && t.includes('Apply to send'); })()"
    )
    p.shot("05a-controller-set")
    assert httpx.get(served.url + "/api/controller").json()["gain_per_s"] == 30
    p.page.click("[data-mode=cl]")
    p.click_mm(-40, 150)  # a draft waypoint, not applied
    assert p.js("window.tendril.canvas.waypoints.length") == 4
    p.page.click("#arm")
    p.wait_state("armed")
    # armed: the run's path is on the canvas; the stale draft and the refusal are gone (issue
    # 29's item 7: a refused path's message and draft stayed while another path ran)
    p.page.wait_for_function("document.querySelector('#refusal').hidden === true")
    p.page.wait_for_function("window.tendril.canvas.waypoints.length === 3", timeout=5000)
    p.page.wait_for_function("document.querySelector('#rec').classList.contains('on')")
    p.page.click("#start")
    p.wait_state("running", 40)
    count = "window.tendril.plots.error.ring.view()[1].filter((v) => v !== null).length"
    draws = "window.tendril.stats.draws"
    n0, d0 = p.js(count), p.js(draws)
    live = "#sessions tr.active td:nth-child(4)"
    size0 = p.page.locator(live).inner_text()
    p.page.wait_for_timeout(8000)
    assert p.state() == "running", p.js("window.tendril.ui.latest.reason")
    n1, d1 = p.js(count), p.js(draws)
    # > 30 samples a second reach the plot, and it redraws all along (its rate against the
    # telemetry's is measured by `tendril bench page`, not here)
    assert n1 > n0 + 240 and d1 > d0 + 40, (n0, n1, d0, d1)
    assert p.page.locator(live).inner_text() != size0  # the recording's size, live
    # every plot's y axis has a value scale (issue 29's item 8: the tracking error's had one
    # tick, "0"): two round ticks at least, labelled, distinct, in order
    scales = p.js(
        """Object.fromEntries(Object.entries(window.tendril.plots).filter(([, q]) => q?.u)
            .map(([k, q]) => [k, [q.u.axes[1]._splits, q.u.axes[1]._values]]))"""
    )
    assert "error" in scales and len(scales) >= 6, scales.keys()
    for name, (splits, labels) in scales.items():
        assert len(splits) >= 2 and len(labels) == len(splits), (name, splits, labels)
        values = [float(v) for v in labels]
        assert values == sorted(values) and len(set(labels)) == len(labels), (name, labels)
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


def test_05b_readouts_while_running_and_plots_held_scrolled_hovered(
    served: Any, operator: Any
) -> None:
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
    # every tendon's row (issue 29's item 4: only the largest was shown), with its segment
    tendons = [f"T{k + 1} · s{s}" for k, s in enumerate(ws["tendon_segments"])]
    assert rows[0] == "insertion" and rows[-1] == "tip force", rows
    assert rows[-1 - len(tendons) : -1] == tendons, rows
    assert len([r for r in rows if r.startswith("θ")]) == ws["segments"]
    vals = p.page.locator("#readouts .val").all_inner_texts()
    assert f"±{ws['max_bend_deg']:g}°" in vals[1] and "FBG" in vals[1], vals  # closed loop
    for v in vals[-1 - len(tendons) : -1]:  # commanded, measured, the limit
        assert "(meas. " in v and v.endswith(f"/ {ws['max_tension_N']:g} N"), vals
    # free space: the tip-force estimate, well under its bound, and no contact
    assert vals[-1].endswith(f" N / {ws['max_tip_force_N']:g} N"), vals
    assert "CONTACT" not in vals[-1] and float(vals[-1].split(" N")[0]) < 0.05, vals
    force = p.js("window.tendril.plots.force.last")  # axial, lateral and their ±2σ
    assert len(force) == 6 and all(v is not None for v in force), force
    assert force[2] > force[0] > force[3] and force[4] > force[1] > force[5], force
    assert p.js("window.tendril.plots.force.spec.limits()") == [
        ws["max_tip_force_N"],
        -ws["max_tip_force_N"],
    ]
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


def test_06_space_stops_and_stop_stays_latched_until_reset(served: Any, operator: Any) -> None:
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
    # the run's summary (issue 29's item 3): on the panel, against Apply's prediction, and in
    # the sessions table's run column
    p.page.locator("#run-summary").wait_for(state="visible", timeout=5000)
    summary = p.page.locator("#run-summary").inner_text()
    assert "tracking error mean" in summary and "Apply predicted max" in summary, summary
    assert "closest approach" in summary, summary  # the obstacle drawn in test 03
    p.page.wait_for_function(
        "document.querySelector('#sessions tbody tr td.run')?.textContent.includes(' mm')",
        timeout=5000,
    )
    assert p.page.locator(".alarm.warning").count() >= 1  # the stop is an alarm until acked
    p.shot("06-stopped")
    p.page.locator(".alarm.warning button").first.click()
    p.page.click("#reset")
    p.wait_state("idle", 10)
    assert p.page.locator("#arm").is_enabled()
    # Arm's refusal stays on the panel and is in the Events tab (issue 29's item 2: a toast
    # that vanished). The shaft is still bent from the stopped run: an obstacle between it and
    # the straight start pose, which the ramp back to straight would sweep through
    # a path to the other side (+x): its planned motion keeps clear of the sweep back
    p.page.click("#clear")
    for x, z in ((0, 160), (14, 167), (28, 161)):  # wider apart than the 1× spacing
        p.click_mm(x, z)
    assert p.js("window.tendril.canvas.waypoints.length") == 3
    p.page.wait_for_function("window.tendril.canvas.preview?.ok === true", timeout=20_000)
    p.page.click("#apply")
    p.wait_applied()
    back = p.js("window.tendril.ui.latest.measured_xz")
    k = max(range(len(back)), key=lambda i: abs(back[i][0]) if back[i][1] < 150 else 0)
    bx, bz = back[k]
    assert abs(bx) >= 4.0, back[k]
    hdr = p.js("window.tendril.api.headers(false)")
    r = httpx.post(
        served.url + "/api/obstacles",
        json={"center_mm": [bx / 2, bz], "radius_mm": round(abs(bx) / 2 - 1.2, 2), "name": "sweep"},
        headers=hdr,
        timeout=10,
    )
    assert r.status_code == 201, r.text
    p.page.wait_for_function("!document.querySelector('#arm').disabled", timeout=10_000)
    p.page.click("#arm")
    p.page.wait_for_function(
        "document.querySelector('#refusal-op').textContent === 'arm refused:'", timeout=10_000
    )
    text = p.page.locator("#refusal-text").inner_text()
    assert "would sweep the backbone through obstacle 'sweep'" in text, text
    p.page.wait_for_timeout(4000)  # longer than a toast lives
    assert p.page.locator("#refusal").is_visible()
    p.page.click("[data-tab=events]")
    p.page.locator("#events li.warning", has_text="refused: arm:").first.wait_for(timeout=5000)
    p.shot("06b-arm-refused")
    p.page.click("[data-tab=sessions]")
    r = httpx.delete(served.url + f"/api/obstacles/{r.json()['id']}", headers=hdr, timeout=10)
    assert r.is_success, r.text
    p.page.click("#refusal-close")
    assert p.page.locator("#refusal").is_hidden()


def test_07_download_the_session_as_mcap(served: Any, operator: Any, tmp_path: Path) -> None:
    p = operator
    row = p.page.locator("#sessions tbody tr").first
    # the stopped run's session closes at Reset, on a thread of its own: on a busy machine the
    # table may still show it recording (a download of a recording session is its file so far)
    p.page.wait_for_function(
        "(() => { const r = document.querySelector('#sessions tbody tr');"
        " return r && !r.classList.contains('active'); })()",
        timeout=30_000,
    )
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
    said = [(e.get("kind"), e.get("message")) for e in s.topic("/events")]
    assert "running" in states and "stopped" in states, (sorted(set(states)), said)
    # it ends stopped, then the reset's first idle ticks if they came before the file closed
    end = len(states) - states[::-1].index("stopped")
    after = set(states[end:])
    assert after <= {"idle"} and states.index("stopped") > states.index("running"), (after, said)
    ops = [c["op"] for c in s.topic("/commands")]
    assert "start" in ops and "stop" in ops, (ops, said)


def test_07b_a_run_completes_holds_its_pose_and_closes_its_session(
    served: Any, operator: Any
) -> None:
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
    # the sessions table fits its panel at 1280 px (it scrolled sideways, the uids cut, once
    # the run column came), every row's uid and its three actions in view
    row = p.page.locator(f"#sessions tr[data-uid='{sessions[0]['uid']}']")
    row.wait_for()
    fits = "(e => e.scrollWidth <= e.clientWidth + 1)(document.querySelector('#tab-sessions'))"
    assert p.js(fits)
    assert row.locator("td.uid").inner_text().replace("\n", "") == sessions[0]["uid"]
    panel = p.page.locator("#tab-sessions").bounding_box()
    for b in row.locator("button").all():
        box = b.bounding_box()
        assert panel and box and box["x"] + box["width"] <= panel["x"] + panel["width"] + 1
        assert b.get_attribute("title")  # an icon says what it does
    p.shot("07b-completed")
    p.page.click("#reset")
    p.wait_state("idle", 10)


def test_08_an_observer_sees_everything_and_cannot_command(
    served: Any, browser: Any, operator: Any
) -> None:
    obs = Page(browser, served.url)
    try:
        obs.page.wait_for_function("window.tendril.ui.latest !== null")
        me = obs.js("window.tendril.ui.me")
        op = operator.js("window.tendril.ui.me")
        assert me != op and obs.js("window.tendril.ui.controller") == op
        for sel in ("#arm", "#apply", "#tare", "[data-mode=ol]", "#presets button"):
            assert obs.page.locator(sel).first.is_disabled(), sel
        # nor can it type into the fields of what it cannot send (K, v_m, ε; the path's speed)
        for sel in ("#gain", "#vm", "#eps", "#speed", "#kind"):
            assert obs.page.locator(sel).is_disabled(), sel
        assert operator.page.locator("#gain").is_enabled()  # the operator's are live
        assert f"control is held by Ana Operator ({op})" in obs.page.locator("#why").inner_text()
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


def test_09_replay_scrubs_plots_canvas_and_3d_view(served: Any, operator: Any) -> None:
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


def test_09b_a_replay_takes_over_only_its_own_pages_3d_view(served: Any, browser: Any) -> None:
    """Issue 29's item 5: one page's replay showed in everyone's 3-D view ("REPLAY t = 14.16
    s" on a live page). Two pages with the 3-D view on: while A replays, A's view follows the
    frames it seeks (an early one, a late one: the backbone moves), and B's stays as it was
    (live, idle: nothing moves); A back to live shows what B shows."""
    import io

    import numpy as np
    from PIL import Image

    a = Page(browser, served.url, size=(1280, 800), query="?view3d_suspend=0")
    b = Page(browser, served.url, size=(1280, 800), query="?view3d_suspend=0")
    try:
        for p in (a, b):
            p.page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=30_000)
        a.page.wait_for_timeout(4000)  # the scene loaded and drawn in both

        def shot(p: Any) -> Any:
            # the page's pixels in the view's box (an element's screenshot waits for it to be
            # "stable" over two animation frames: beside busy loops, longer than its timeout)
            box = p.page.locator("#viser").bounding_box()
            png = p.page.screenshot(clip=box, timeout=60_000)
            return np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)

        def diff(x: Any, y: Any) -> float:
            assert x.shape == y.shape, (x.shape, y.shape)
            return float(np.mean(np.abs(x - y)))

        b0 = shot(b)
        # (a script's click: beside busy loops Chromium's input path once took > 30 s to deliver
        # a pointer click to a page drawing two software-GL views)
        a.page.locator("#sessions tbody tr").first.locator("button.replay").dispatch_event("click")
        a.page.locator("#replay-bar").wait_for(state="visible", timeout=60_000)
        n = int(a.page.locator("#scrub").get_attribute("max"))
        seen: list[tuple[Any, Any]] = []
        for frac in (0.03, 0.97):
            a.page.locator("#scrub").evaluate(
                "(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }", int(n * frac)
            )
            a.page.wait_for_timeout(3000)  # the scene's rate, and a few of each view's frames
            # on a busy machine the late frame may take longer to reach A's view: up to 20 s
            for _ in range(8):
                if not seen or diff(seen[0][0], shot(a)) > 0.3:
                    break
                a.page.wait_for_timeout(2500)
            seen.append((shot(a), shot(b)))
        a.shot("09b-replay-page")
        b.shot("09b-live-page")
        (a1, b1), (a2, b2) = seen
        moved_a = diff(a1, a2)  # A follows its replay
        moved_b = max(diff(b0, b1), diff(b1, b2))  # B stays live
        ids = "[window.tendril.ui.me, document.querySelector('#viser').dataset.page]"
        why = (moved_a, moved_b, a.js(ids), b.js(ids), b.js("window.tendril.view3d.suspended"))
        assert moved_a > 0.3 and moved_a > 4 * moved_b, why
        a.page.click("#replay-exit")
        a.page.locator("#replay-bar").wait_for(state="hidden")
        a.page.wait_for_timeout(3000)
        back = diff(shot(a), shot(b))  # live again: as B's
        assert back < moved_a / 3, (back, moved_a, a.js(ids), b.js(ids))
    finally:
        a.close()
        b.close()


def test_09c_the_3d_views_socket_follows_the_pages_id(served: Any, browser: Any) -> None:
    """The 3-D view's socket carries its page's id (a replay shows in that page's view only),
    and is opened again when the page's id changes: loaded before a late hello (a busy
    machine) or kept after a resume that failed, the view stayed live while its page replayed
    (test_09b beside busy loops, 25 December)."""
    a = Page(browser, served.url, size=(1280, 800), query="?view3d_suspend=0")
    try:
        a.page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=30_000)
        ids = "[window.tendril.ui.me, document.querySelector('#viser').dataset.page]"
        old, shown = a.js(ids)
        assert old and shown == old, (old, shown)
        # the socket drops and the tab's identity is forgotten: the next hello's id is new
        a.js("sessionStorage.removeItem('tendril.identity'); window.tendril.link.ws.close()")
        a.page.wait_for_function(
            "(old) => window.tendril.ui.me && window.tendril.ui.me !== old", arg=old
        )
        new = a.js("window.tendril.ui.me")
        a.page.wait_for_function(
            "(id) => { const f = document.querySelector('#viser');"
            " return f.src.includes(encodeURIComponent('page=' + id)) && f.dataset.page === id; }",
            arg=new,
            timeout=10_000,
        )
        a.page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=30_000)
    finally:
        a.close()
