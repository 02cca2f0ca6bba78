// @ts-check
// The Tendril console page: wires the server (REST + one WebSocket) to the panels. No build step.
// Its parts: state.js (what the page knows, messages), controls.js (what is enabled, the status
// bar), liveplots.js, sheet.js (the x–z canvas) and plan.js (the plan on it), replay.js (sessions
// and replay), frames.js (the redraw scheduler). Imports point one way: no cycle, no registry.

import { ApiError, Link, viserUrl } from "./api.js";
import { command, refreshButtons, renderStatus, setMode, stop } from "./controls.js";
import { $, all, setClass, setText } from "./dom.js";
import { startFrames } from "./frames.js";
import { makeShapePlots, plots, pushFrame } from "./liveplots.js";
import { controllerChanged, syncPlan } from "./plan.js";
import { exitReplay, sessions, startReplay } from "./replay.js";
import { canvas } from "./sheet.js";
import { api, drawMsg, iControl, operatorNameKnown, raise, run, showSummary, stats, toast, ui, utcTime } from "./state.js";
import { throttle3d } from "./view3d.js";

// for tests and scripts: the page's parts and a mm → client-pixel mapping of the canvas
Object.assign(window.tendril, {
  canvas,
  plots,
  clientXY: (x, z) => {
    const r = $("xz").getBoundingClientRect();
    const [px, py] = canvas.toPx([x, z]);
    return [r.left + px, r.top + py];
  },
});

// The controller as the server says (telemetry, a control event): a page that held control and
// lost it (taken over, released when its connection dropped) raises an alarm saying who has it.
function setController(id, name) {
  const had = iControl();
  ui.controller = id;
  if (name !== undefined) ui.controllerName = name; // the operator's name with the id, if given
  if (had && !iControl() && !ui.releasing && ui.connected) {
    const now = ui.controllerName || ui.controller;
    raise("warning", now ? `you lost control: ${now} holds it now` : "you lost control: nobody holds it now");
  }
}

// --- telemetry --------------------------------------------------------------------------------------
function onTelemetry(m) {
  stats.telemetry++;
  setController(m.controller ?? null, m.controller_name ?? null);
  const prev = ui.latest;
  ui.latest = m;
  const was = ui.allowed;
  ui.allowed = m.allowed_ops ?? null;
  if (String(was) !== String(ui.allowed) && !(prev && prev.state !== m.state)) refreshButtons();
  if (prev && prev.state !== m.state) {
    if (m.state === "fault") raise("error", `fault: ${m.reason}`);
    if (m.state === "done") drawMsg(`run completed in ${(m.t_run_s || 0).toFixed(1)} s; the pose is held — Reset to run again`, "ok");
    refreshButtons();
    if (m.state === "armed" || m.state === "idle") sessions.refresh();
    if (m.state === "armed") showSummary(null); // a new run: the last one's summary goes
  }
  if (ui.replay) return;
  if (ui.t0_ns === null) ui.t0_ns = m.stamp_ns;
  pushFrame(m, (m.stamp_ns - ui.t0_ns) / 1e9);
  canvas.frame = m;
  canvas.dirty = true;
}

// This tab's identity (id and secret) outlives a dropped socket: the next socket's hello gets a
// new one, and the page asks to resume the old (the server keeps it, with control, for 5 s).
const IDENTITY = "tendril.identity";
function adopt(m) {
  ui.me = m.client_id;
  api.clientId = m.client_id;
  api.secret = m.secret; // issued to this socket: REST commands carry it
  ui.controller = m.controller;
  sessionStorage.setItem(IDENTITY, JSON.stringify({ client_id: m.client_id, secret: m.secret }));
  refreshButtons();
  renderStatus();
}
// The 3-D view's socket carries this page's id (a replay shows in this page's view only): loaded
// with the id the page has then, and loaded again when the page's id changes (the hello came
// after the view was loaded, on a busy machine; a resume that failed gave a new one), else the
// view would stay live while the page replays.
let viserPath = null;
function load3d() {
  const frame = /** @type {HTMLIFrameElement} */ (document.getElementById("viser"));
  if (!viserPath) return;
  frame.hidden = false;
  frame.dataset.page = ui.me || "";
  frame.src = viserUrl(viserPath, ui.me);
}
function follow3d() {
  const frame = $("viser");
  if (frame.getAttribute("src") && ui.me && frame.dataset.page !== ui.me) load3d();
}
const link = new Link({
  hello: (m) => {
    const old = JSON.parse(sessionStorage.getItem(IDENTITY) || "null");
    adopt(m);
    if (old && old.client_id !== m.client_id) {
      ui.resuming = old;
      link.send({ type: "resume", client_id: old.client_id, secret: old.secret });
    } else {
      follow3d();
      backfill();
    }
  },
  resumed: (m) => {
    ui.resuming = null;
    ui.heldBeforeDrop = false;
    adopt(m);
    follow3d();
    backfill();
  },
  telemetry: onTelemetry,
  event: (ev) => {
    if (!addEvent(ev)) return;
    if (ev.severity === "warning" || ev.severity === "error") raise(ev.severity, `${ev.kind}: ${ev.message}`, ev.utc ? new Date(ev.utc) : new Date());
    if (ev.kind === "session") {
      sessions.refresh();
      setRecording();
    }
    if (ev.kind === "summary") {
      // the run's summary at done or stopped: on the panel until the next Arm, in the table
      showSummary(ev.message.replace(/^run summary: /, ""));
      sessions.refresh();
    }
    if (ev.kind === "control") {
      api.get("/state").then((s) => {
        setController(s.controller, s.controller_name ?? null);
        refreshButtons();
      }).catch(() => {});
    }
    if (ev.kind === "command") {
      syncPlan();
      if (!iControl()) loadController(); // an observer's K, v_m, ε follow the controller's
    }
  },
  error: (m) => {
    if (m.request === "resume" && ui.resuming) {
      // too late (or the server restarted): this socket's new identity stays
      if (ui.heldBeforeDrop) raise("warning", `control lost: the connection dropped and ${ui.resuming.client_id} could not be resumed (${m.error})`);
      ui.resuming = null;
      ui.heldBeforeDrop = false;
      follow3d();
      backfill();
      return;
    }
    toast(m.error);
  },
  open: () => {
    ui.connected = true;
    refreshButtons();
  },
  close: () => {
    if (ui.connected) ui.heldBeforeDrop = iControl();
    ui.connected = false;
    ui.me = null;
    api.clientId = null;
    api.secret = null;
    refreshButtons();
    renderStatus();
  },
});

window.tendril.link = link;

// the controlling client's heartbeat (the loop stops motion when it is lost for 2 s)
setInterval(() => {
  if (iControl()) link.send({ type: "heartbeat" });
}, 400);

async function setRecording() {
  const s = await api.get("/state").catch(() => null);
  if (!s) return;
  $("rec").classList.toggle("on", !!s.session);
  $("rec-text").textContent = s.session ? `REC ${s.session}` : "not recording";
}

// the server's events (kept by their stamp: a reconnect's backfill adds only what was missed)
const seenEvents = new Set();
const eventKey = (ev) => `${ev.stamp_ns}|${ev.kind}|${ev.message}`;
function addEvent(ev) {
  const key = eventKey(ev);
  if (seenEvents.has(key)) return false;
  seenEvents.add(key);
  const li = document.createElement("li");
  li.className = ev.severity;
  const at = ev.utc ? new Date(ev.utc) : new Date();
  li.textContent = `${utcTime(at)}  ${ev.kind}: ${ev.message}`;
  if (ev.operator) {
    const who = document.createElement("span");
    who.className = "who";
    who.textContent = ` · ${ev.operator}`;
    li.append(who);
  }
  const ol = $("events");
  ol.prepend(li);
  while (ol.children.length > 200) ol.lastChild.remove();
  return true;
}
// what happened while this page was disconnected: the events it missed (alarms for the warnings
// and errors among them), the recording and the controller as the server has them now
async function backfill() {
  const evs = await api.get("/events?limit=200").catch(() => null);
  for (const ev of evs ?? []) {
    if (addEvent(ev) && ui.backfilled && (ev.severity === "warning" || ev.severity === "error")) {
      raise(ev.severity, `${ev.kind}: ${ev.message} (while disconnected)`, ev.utc ? new Date(ev.utc) : new Date());
    }
  }
  ui.backfilled = true;
  setRecording();
  sessions.refresh();
}

// --- wiring ------------------------------------------------------------------------------------------
for (const op of ["arm", "start", "pause", "reset"]) $(op).onclick = () => command(op);
$("tare").onclick = () => command("calibration/tare");
$("home").onclick = () => command("calibration/home");
$("straighten").onclick = () => command("straighten");
$("relax").onclick = () => command("relax");
// the insertion jog: from where the stage is (telemetry), by the step, within the stage's range
const jog = (sign) => {
  const [lo, hi] = ui.workspace?.insertion_mm ?? [0, 100];
  const at = ui.latest?.insertion_mm ?? 0;
  const to = Math.min(Math.max(at + sign * Number($("jog-step").value || 0), lo), hi);
  run(() => api.post("/jog", { insertion_mm: Math.round(to * 100) / 100 }));
};
$("jog-minus").onclick = () => jog(-1);
$("jog-plus").onclick = () => jog(1);
$("stop").onclick = stop;
for (const b of all("[data-mode]")) b.onclick = () => setMode(b.dataset.mode);
// Take control asks for the operator's name (shown with every event; remembered in the tab, or
// given as ?name=): a page is never just "c-087143d1" to the others.
const NAME_KEY = "tendril.name";
/** @returns {Promise<string | null>} the name, asked for when this tab has none */
function operatorName() {
  const known = operatorNameKnown();
  if (known) return Promise.resolve(known);
  const dlg = /** @type {HTMLDialogElement} */ (document.getElementById("name-dlg"));
  const input = $("opname");
  return new Promise((resolve) => {
    dlg.onclose = () => {
      const name = dlg.returnValue === "ok" ? input.value.trim() : "";
      if (name) sessionStorage.setItem(NAME_KEY, name);
      resolve(name || null);
    };
    dlg.returnValue = "";
    dlg.showModal();
    input.focus();
  });
}
$("take").onclick = () =>
  run(async () => {
    const force = !!ui.controller && ui.controller !== ui.me;
    if (force && !confirm(`${ui.controllerName || ui.controller} holds control. Take it over?`)) return;
    const name = await operatorName();
    if (name === null) return; // cancelled: nothing taken
    const q = new URLSearchParams({ name });
    if (force) q.set("force", "true");
    await api.post(`/control?${q}`);
    ui.controller = ui.me;
    ui.myName = name;
    refreshButtons();
  });
$("release").onclick = () =>
  run(async () => {
    ui.releasing = true; // given up on purpose: no alarm
    try {
      await api.del("/control");
      ui.controller = null;
    } finally {
      setTimeout(() => (ui.releasing = false), 1000);
    }
    refreshButtons();
  });
async function loadController() {
  const c = await api.get("/controller").catch(() => null);
  if (!c) return;
  $("gain").value = c.gain_per_s;
  $("vm").value = c.avoidance_speed_mm_per_s;
  $("eps").value = c.avoidance_distance_mm;
  if (ui.workspace) ui.workspace.avoidance_distance_mm = c.avoidance_distance_mm;
  canvas.eps = c.avoidance_distance_mm;
  canvas.dirty = true;
}
$("set-ctl").onclick = () =>
  run(async () => {
    await api.put("/controller", {
      gain_per_s: Number($("gain").value),
      avoidance_speed_mm_per_s: Number($("vm").value),
      avoidance_distance_mm: Number($("eps").value),
    });
    await loadController();
    controllerChanged(`controller set: K ${$("gain").value} 1/s, v_m ${$("vm").value} mm/s, ε ${$("eps").value} mm`);
  });
$("save").onclick = () =>
  run(async () => {
    const sc = await api.get("/scenario");
    const url = URL.createObjectURL(new Blob([JSON.stringify(sc, null, 2)], { type: "application/json" }));
    const a = document.createElement("a");
    a.href = url;
    a.download = "tendril-scenario.json";
    a.click();
    setTimeout(() => URL.revokeObjectURL(url), 10_000);
  });
$("load-file").onchange = async (e) => {
  const input = /** @type {HTMLInputElement} */ (e.target);
  const file = input.files[0];
  input.value = "";
  if (!file) return;
  let data;
  try {
    data = JSON.parse(await file.text());
  } catch (err) {
    return drawMsg(`${file.name} is not JSON: ${err.message}`, "error");
  }
  const res = await run(() => api.post("/scenarios/upload", data), drawMsg);
  if (res) {
    drawMsg(`loaded ${file.name}`, "ok");
    loadController();
    canvas.waypoints = [];
    syncPlan(true);
  }
};
for (const b of all("[data-tab]")) {
  b.onclick = () => {
    for (const o of all("[data-tab]")) o.classList.toggle("on", o === b);
    $("tab-sessions").hidden = b.dataset.tab !== "sessions";
    $("tab-events").hidden = b.dataset.tab !== "events";
  };
}
// Space stops, from anywhere but a text field (a latched stop: Reset resumes); the 3-D view's
// frame forwards it (throttle3d.attach).
function spaceStops(e) {
  if (e.code !== "Space") return;
  const t = e.target;
  if (t?.tagName === "INPUT" && t.type !== "range" && t.type !== "checkbox") return;
  if (t?.tagName === "TEXTAREA" || t?.tagName === "SELECT") return;
  e.preventDefault();
  stop();
}
document.addEventListener("keydown", spaceStops);

throttle3d.page = { stats, spaceStops, addEvent };
window.tendril.view3d = throttle3d; // for tests

// --- presets and start-up -------------------------------------------------------------------------------
async function init() {
  // the hint first: a refusal or a message from a click during start-up must not be overwritten
  drawMsg("click to add waypoints · Obstacles: click-drag for the radius");
  const [ws, scen, state] = await Promise.all([api.get("/workspace"), api.get("/scenarios"), api.get("/state")]);
  ui.workspace = { ...ws, period_ms: 1000 / state.rate_hz };
  canvas.setWorkspace(ws);
  makeShapePlots(ws);
  const box = $("presets");
  // the paper's runs: Case I and II (§VI-C), Case I with its obstacle given a stiffness, and the
  // two force runs of Fig. 14 (§VI-D)
  const PRESETS = { case1: "Case I", "case1-stiff": "Case I, stiff", case2: "Case II", "force-indent": "Fig. 14a", "force-steer": "Fig. 14b" };
  for (const name of scen.scenarios.filter((n) => n in PRESETS)) {
    const b = document.createElement("button");
    b.textContent = PRESETS[name];
    b.dataset.scenario = name;
    b.onclick = async () => {
      const res = await run(() => api.post(`/scenarios/${name}/load`), drawMsg);
      if (res) {
        drawMsg(`${b.textContent} loaded: ${res.data.description || ""}`, "ok"); // whole: it wraps
        loadController();
        canvas.waypoints = [];
        syncPlan(true);
      }
    };
    box.append(b);
  }
  const ui3d = await api.get("/ui").catch(() => ({ viser_path: null }));
  refreshButtons();
  // ?view3d=0 or the page's toggle (remembered) turn the embedded viser view off. viser's
  // client comes through this port (/viser/) and connects to the bridged socket /viser/ws,
  // which has the API's checks (Origin, Host, the token); viser's own port is loopback only.
  // this page's id in the view's socket: a replay shows in this page's 3-D view only (the hello
  // gives the id; the view waits for it)
  // (and the resume of this tab's old id, if it asked: the id the view keeps)
  for (let i = 0; i < 50 && (!ui.me || ui.resuming); i++) await new Promise((r) => setTimeout(r, 100));
  viserPath = ui3d.viser_path;
  const has3d = !!viserPath;
  const query3d = new URLSearchParams(location.search).get("view3d");
  let show3d = query3d !== null ? query3d !== "0" : localStorage.getItem("tendril.view3d") !== "off";
  $("viser").addEventListener("load", () => throttle3d.attach(/** @type {HTMLIFrameElement} */ (document.getElementById("viser")).contentWindow));
  const apply3d = () => {
    if (throttle3d.suspended) {
      if (!show3d) throttle3d.resume(null); // hidden: no longer paused either
      else return;
    }
    $("viser").hidden = !(has3d && show3d);
    if (has3d && show3d) {
      if (!$("viser").getAttribute("src")) load3d();
    } else {
      $("viser").removeAttribute("src");
    }
    $("no3d").hidden = !!(has3d && show3d);
    $("no3d").textContent = !has3d ? "The 3-D view is off (the server runs without viser)." : "The 3-D view is hidden.";
    $("toggle3d").hidden = !has3d;
    $("toggle3d").textContent = show3d ? "Hide 3-D" : "Show 3-D";
  };
  // viser lays itself out for phones below 576 px (its panel becomes a bottom sheet that
  // starts open over half the scene). A narrower pane gets the iframe at 600 px, scaled down.
  const VISER_MIN_PX = 600;
  const fit3d = () => {
    const pane = $("view3d"), frame = $("viser");
    const w = pane.clientWidth, h = pane.clientHeight;
    const k = w > 0 && w < VISER_MIN_PX ? w / VISER_MIN_PX : 1;
    frame.style.width = k < 1 ? `${VISER_MIN_PX}px` : "";
    frame.style.height = k < 1 ? `${h / k}px` : "";
    frame.style.transform = k < 1 ? `scale(${k})` : "";
    frame.style.transformOrigin = k < 1 ? "0 0" : "";
  };
  new ResizeObserver(fit3d).observe($("view3d"));
  fit3d();
  $("resume3d").onclick = () => {
    throttle3d.resume(null);
    load3d();
  };
  $("toggle3d").onclick = () => {
    show3d = !show3d;
    localStorage.setItem("tendril.view3d", show3d ? "on" : "off");
    apply3d();
  };
  apply3d();
  await syncPlan(true);
  await loadController();
  sessions.refresh();
  setRecording();
  refreshButtons();
  ui.ready = true;
}
init().catch((e) => toast(`start-up failed: ${e.message}`));
startFrames();
setInterval(() => syncPlan(), 1500);
setInterval(() => sessions.refreshSizes(), 2000); // a recording session's size, live

