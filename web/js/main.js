// The Tendril console page: wires the server (REST + one WebSocket) to the panels. No build step.

import { Api, ApiError, Link, viserUrl } from "./api.js";
import { XZCanvas } from "./canvas.js";
import { $, setClass, setText } from "./dom.js";
import { COLORS, LivePlot, setView, view, windowSetting } from "./plots.js";
import { Sessions } from "./sessions.js";
import { PHASES, renderReadouts } from "./readouts.js";
import { throttle3d } from "./view3d.js";

const api = new Api();

const ui = {
  me: null,
  controller: null,
  controllerName: null,
  connected: false,
  latest: null,
  lastState: null,
  t0_ns: null,
  workspace: null,
  ready: false, // init() done: plan, controller and sessions loaded (tests wait for it)
  planKey: "",
  replay: null, // {frames, index} while replaying
  alarms: [],
  nextAlarm: 1,
  allowed: null, // the commands the server takes now (allowed_ops of telemetry and replies)
};

// --- numbers the tests read (measured in the page) --------------------------------------------
const stats = { telemetry: 0, draws: 0, telemetryHz: 0, plotHz: 0, canvasHz: 0, statusHz: 0, frameHz: 0, view3dHz: null, view3dSuspended: false, heapMB: null, windowSamples: 0 };
window.tendril = { stats, ui, api };

// --- messages -----------------------------------------------------------------------------------
let toastTimer = null;
function toast(text) {
  const t = $("toast");
  t.textContent = text;
  t.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => (t.hidden = true), 7000);
}
function toastOk(text) {
  drawMsg(text, "ok");
}
function drawMsg(text, kind = "") {
  const m = $("draw-msg");
  m.textContent = text;
  m.title = text; // the whole of it (the box holds two lines)
  m.className = `msg ${kind}`;
}
async function run(fn, where = toast) {
  try {
    const res = await fn();
    if (Array.isArray(res?.allowed_ops)) ui.allowed = res.allowed_ops;
    return res;
  } catch (e) {
    const text = e instanceof ApiError ? e.message : String(e);
    if (where === toast) toast(text);
    else where(text, "error");
    return undefined;
  }
}

// --- alarms: one per occurrence, latched until acknowledged (each on its own) --------------------
// Times are UTC everywhere on the page (as the session ids): hh:mm:ss Z.
const utcTime = (d) => `${d.toISOString().slice(11, 19)} Z`;
function raise(severity, message, at = new Date()) {
  ui.alarms.push({ id: ui.nextAlarm++, severity, message, at });
  renderAlarms();
}
function renderAlarms() {
  const box = $("alarms");
  box.innerHTML = ui.alarms.length ? "" : '<span class="muted none">no alarms</span>';
  for (const a of ui.alarms.slice(-3)) {
    const el = document.createElement("span");
    el.className = `alarm ${a.severity}`;
    el.title = a.message;
    el.innerHTML = `<b>${a.severity}</b><span></span><button title="acknowledge">ack</button>`;
    el.children[1].textContent = `${utcTime(a.at)} ${a.message}`;
    el.lastChild.onclick = () => {
      ui.alarms = ui.alarms.filter((x) => x.id !== a.id);
      renderAlarms();
    };
    box.append(el);
  }
  if (ui.alarms.length > 3) {
    const more = document.createElement("span");
    more.className = "muted";
    more.textContent = `+${ui.alarms.length - 3}`;
    box.prepend(more);
  }
}

// --- plots ----------------------------------------------------------------------------------------
const plots = {
  error: new LivePlot($("p-error"), {
    title: "tracking error", unit: "mm",
    series: [{ label: "x", color: COLORS.x }, { label: "z", color: COLORS.z }], minSpan: 0.5, decimals: 3,
  }),
  dist: new LivePlot($("p-dist"), {
    title: "obstacle distance", unit: "mm (ε band, collision shaded)",
    series: [{ label: "d", color: "#ff6b6b" }], minSpan: 10, band: () => ui.workspace?.avoidance_distance_mm ?? null,
  }),
  bend: null,
  tension: null,
  force: new LivePlot($("p-force"), {
    title: "tip force (axial, E·A·ε₀)", unit: "N", series: [{ label: "F", color: "#f2c94c" }], minSpan: 0.2, decimals: 3,
  }),
  strain: null,
  loop: new LivePlot($("p-loop"), {
    title: "loop", unit: "ms",
    series: [{ label: "period", color: "#4cc9f0" }, { label: "busy", color: "#c77dff" }], minSpan: 1, decimals: 3,
  }),
};
function makeShapePlots(ws) {
  const maxBend = ws.max_bend_deg;
  plots.bend = new LivePlot($("p-bend"), {
    title: "bend angle per segment", unit: `deg (range ±${maxBend}°)`,
    series: Array.from({ length: ws.segments }, (_, i) => ({ label: `θ${i + 1}`, color: COLORS.seg[i % 4] })), minSpan: 5, decimals: 1,
    limits: () => [-maxBend, maxBend],
  });
  // measured tensions (the drives' torque feedback), solid; the controller's, dashed; the limit
  // the loop enforces on the controller's, red dashed (always in view)
  const segOf = ws.tendon_segments || [];
  const perSeg = {};
  const names = segOf.map((sg) => `T${sg}${"abcd"[(perSeg[sg] = (perSeg[sg] ?? -1) + 1)]}`);
  const tone = (i) => COLORS.fibre[(segOf[i] - 1) % 3][names[i].endsWith("a") ? 0 : 2];
  plots.tension = new LivePlot($("p-tension"), {
    title: "tendon tension", unit: `N (measured; dashed: commanded; limit ${ws.max_tension_N} N)`,
    series: [
      ...names.map((label, i) => ({ label, color: tone(i) })),
      ...names.map((label, i) => ({ label: `${label}*`, color: tone(i), dash: [4, 3] })),
    ],
    minSpan: 2, decimals: 1, hideValuesAfter: names.length,
    limits: () => [ws.max_tension_N], rangeWith: () => [0, ws.max_tension_N],
  });
  const n = ws.strain_order.length;
  plots.strain = new LivePlot($("p-strain"), {
    title: "FBG strains", unit: `µε (${n} gratings: ${ws.strain_order[0]} … ${ws.strain_order[n - 1]})`,
    series: ws.strain_order.map((label, i) => ({ label, color: COLORS.fibre[i % 3][Math.floor(i / 3) % 4] })),
    minSpan: 50, decimals: 0, hideValues: true,
  });
}
/** A frame's rows for each plot. @param {import("./telemetry.js").Telemetry} f */
function plotRows(f) {
  return {
    error: f.error_mm ? f.error_mm : [null, null],
    dist: [f.obstacle_distance_mm ?? null],
    bend: f.bend_deg || [],
    tension: [...(f.tension_feedback_N || []), ...(f.tension_N || [])],
    force: [f.axial_force_N ?? null],
    strain: f.strain_ue || [],
    loop: [f.period_ms ?? null, f.busy_ms ?? null],
  };
}
function pushFrame(f, t_s) {
  const rows = plotRows(f);
  for (const [k, p] of Object.entries(plots)) if (p) p.push(t_s, rows[k]);
}
function clearPlots() {
  for (const p of Object.values(plots)) p?.clear();
}

// --- canvas ---------------------------------------------------------------------------------------
let previewTimer = null;
const canvas = new XZCanvas($("xz"), {
  cursor: ([x, z]) => ($("cursor").textContent = `x ${x.toFixed(1)}  z ${z.toFixed(1)} mm`),
  refused: () => drawMsg(whyNot() || "drawing is disabled", "error"),
  message: (text, bad) => drawMsg(text, bad ? "error" : ""),
  draft: () => {
    clearTimeout(previewTimer);
    previewTimer = setTimeout(preview, 200);
  },
  addObstacle: (center, r) => addObstacle(center, r),
  moveObstacle: (id, ob) => moveObstacle(id, ob),
  deleteObstacle: (id) => deleteObstacle(id),
  select: (h) => showObstacleEditor(h),
});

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

function trajectoryBody() {
  return {
    waypoints_mm: canvas.waypoints.map(([x, z]) => [round(x), round(z)]),
    kind: $("kind").value,
    speed_mm_per_s: Number($("speed").value),
  };
}
const round = (v) => Math.round(v * 100) / 100;

// Previews and Apply answer out of order on a busy server: only the answer to the newest
// request speaks (a late preview must not say "Apply to send" over "path applied").
let drawSeq = 0;

async function preview() {
  const seq = ++drawSeq;
  if (canvas.waypoints.length < 2) {
    canvas.preview = null;
    canvas.dirty = true;
    drawMsg(canvas.waypoints.length ? "add a second waypoint for a path" : "click to add waypoints");
    return;
  }
  const res = await run(() => api.post("/trajectory/preview", trajectoryBody()), (text) => seq === drawSeq && drawMsg(text, "error"));
  if (!res || seq !== drawSeq) return;
  canvas.preview = res;
  canvas.dirty = true;
  const pred = res.predicted_max_error_mm;
  const predText = pred == null ? "" : `, predicted max error ${pred.toFixed(2)} mm`;
  if (res.ok) drawMsg(`path ${res.length_mm.toFixed(1)} mm, ${res.duration_s.toFixed(1)} s at ${$("speed").value} mm/s${predText} — Apply to send`, "ok");
  else drawMsg(res.error, "error");
}

async function applyPath() {
  if (canvas.waypoints.length < 2) return drawMsg("draw at least two waypoints first", "error");
  const seq = ++drawSeq;
  const res = await run(() => api.put("/trajectory", trajectoryBody()), (text) => seq === drawSeq && drawMsg(text, "error"));
  if (!res || seq !== drawSeq) return;
  canvas.applied = canvas.preview?.points_mm ?? canvas.waypoints.slice();
  refreshButtons(); // Arm is possible now
  drawMsg(`path applied: ${res.data.length_mm.toFixed(1)} mm, ${res.data.duration_s.toFixed(1)} s`, "ok");
  syncPlan(true);
}

async function addObstacle(center, r) {
  const body = { center_mm: center.map(round), radius_mm: round(r), velocity_mm_per_s: [0, 0] };
  const res = await run(() => api.post("/obstacles", body), drawMsg);
  if (res) drawMsg(`obstacle ${res.id} added (r = ${r.toFixed(1)} mm)`, "ok");
  syncPlan();
}
async function moveObstacle(id, ob, what = "moved") {
  const body = { ...ob, center_mm: ob.center_mm.map(round) };
  const res = await run(() => api.put(`/obstacles/${id}`, body), drawMsg);
  if (res && what === "moved") drawMsg(`obstacle ${id} moved to (${body.center_mm.join(", ")}) mm`, "ok");
  else if (res) drawMsg(`obstacle ${id}: velocity (${body.velocity_mm_per_s.join(", ")}) mm/s`, "ok");
  syncPlan();
}
async function deleteObstacle(id) {
  const res = await run(() => api.del(`/obstacles/${id}`), drawMsg);
  if (res) drawMsg(`obstacle ${id} deleted`, "ok");
  $("obstacle-edit").hidden = true;
  syncPlan();
}
function showObstacleEditor(h) {
  const box = $("obstacle-edit");
  if (!h || h.kind !== "ob" || !canvas.obstacles[h.id]) {
    box.hidden = true;
    return;
  }
  const ob = canvas.obstacles[h.id];
  box.hidden = false;
  box.dataset.id = h.id;
  $("ob-name").textContent = `${ob.name || h.id}: r ${ob.radius_mm.toFixed(1)} mm`;
  $("ob-name").title = $("ob-name").textContent;
  $("ob-vx").value = ob.velocity_mm_per_s[0];
  $("ob-vz").value = ob.velocity_mm_per_s[1];
}

// The plan as the server holds it (every client sees the controller's trajectory and obstacles).
async function syncPlan(force = false) {
  const [traj, obs] = await Promise.all([api.get("/trajectory").catch(() => null), api.get("/obstacles").catch(() => null)]);
  if (!traj || !obs) return;
  if (!canvas.drag) canvas.obstacles = structuredClone(obs.obstacles);
  const editing = $("obstacle-edit").dataset.id;
  if (!$("obstacle-edit").hidden && !(editing in obs.obstacles)) $("obstacle-edit").hidden = true; // its obstacle is gone
  const key = JSON.stringify(traj.trajectory);
  if (key !== ui.planKey || force) {
    ui.planKey = key;
    const t = traj.trajectory;
    if (t) {
      const res = await api
        .post("/trajectory/preview", { waypoints_mm: t.waypoints_mm, kind: t.type, speed_mm_per_s: t.speed_mm_per_s, dwell_s: t.dwell_s })
        .catch(() => null);
      canvas.applied = res ? res.points_mm : t.waypoints_mm;
      if (!iControl() || canvas.waypoints.length === 0) {
        canvas.waypoints = t.waypoints_mm.map((p) => p.slice());
        canvas.preview = null;
        $("kind").value = t.type;
        $("speed").value = t.speed_mm_per_s;
      }
    } else {
      canvas.applied = null;
    }
  }
  canvas.dirty = true;
}

// --- control and commands -------------------------------------------------------------------------
const iControl = () => ui.me !== null && ui.controller === ui.me;
function whyNot() {
  if (!ui.connected) return "not connected to the server";
  if (ui.replay) return "replaying a session: go back to live to command";
  if (!iControl()) {
    return ui.controller
      ? `observing: control is held by ${ui.controllerName || ui.controller} (Take control to hand it over to you)`
      : "observing: nobody holds control (Take control to command)";
  }
  return "";
}
async function command(op) {
  const res = await run(() => api.post(`/${op}`));
  if (res) refreshButtons(res.state);
}
async function setMode(mode) {
  await run(() => api.post("/mode", { mode }));
}
async function stop() {
  // a safety command: accepted from every client, even an observer
  await run(() => api.post("/stop"));
}

/** Whether the server takes command ``op`` now: its ``allowed_ops`` (the page keeps no copy
 * of the rules); none known yet (before the first telemetry), nothing is enabled. */
const allows = (op) => !!ui.allowed && ui.allowed.includes(op);

function refreshButtons(stateOverride) {
  const st = stateOverride || ui.latest?.state || "idle";
  const why = whyNot();
  const can = !why;
  const hasPath = !!canvas.applied;
  const enable = {
    arm: can && allows("arm") && hasPath,
    start: can && allows("start"),
    pause: can && allows("pause"),
    reset: can && allows("reset"),
    tare: can && allows("tare"),
    home: can && allows("home"),
    apply: can && allows("trajectory"),
    clear: can,
    "ob-apply": can,
    "ob-delete": can,
    // a scenario (file or preset) sets the start insertion too, and the controller
    "load-file": can && allows("scenario"),
    "set-ctl": can && allows("controller"),
  };
  for (const [id, on] of Object.entries(enable)) $(id).disabled = !on;
  document.querySelector(".cmd-label").classList.toggle("disabled", !enable["load-file"]);
  for (const b of document.querySelectorAll("[data-mode]")) {
    b.disabled = !(can && allows("mode"));
    b.classList.toggle("on", b.dataset.mode === (ui.latest?.mode || "cl"));
  }
  for (const b of document.querySelectorAll("#presets button")) b.disabled = !enable["load-file"];
  $("take").disabled = !ui.connected || iControl();
  $("release").disabled = !iControl();
  $("stop").disabled = !ui.connected;
  canvas.enabled = can;
  let hint = why;
  if (!why && !hasPath && st === "idle") hint = "draw a path and Apply it (or load a preset), then Arm";
  else if (!why && st === "armed") hint = armedHint(ui.latest);
  else if (!why && (st === "stopped" || st === "fault")) hint = `${st}: ${ui.latest?.reason || ""} — Reset to continue`;
  else if (!why && st === "done") hint = "done: the run completed and its session is closed; the pose is held — Reset to run again";
  setText($("why"), hint);
  if ($("why").title !== hint) $("why").title = hint; // the whole of it (the box is one line)
}

// armed: ramping to the start pose (how far to go), at it, or paused within the run
function armedHint(m) {
  if (m?.paused) return `paused at t = ${(m.t_run_s || 0).toFixed(1)} s: the pose is held — Start resumes the run`;
  const togo = m?.ramp_mm_to_go;
  if (m?.phase === "ramp") return `armed: the drives ramp to the start pose (${togo.toFixed(1)} mm to go); Start waits for it`;
  return "armed: at the start pose — Start when ready";
}

// --- status bar -------------------------------------------------------------------------------------
function renderStatus() {
  const m = ui.latest;
  setText($("conn"), ui.connected ? (ui.me ? `connected as ${ui.me}` : "connected") : "disconnected");
  setClass($("conn-dot"), `dot ${ui.connected ? "ok" : "bad"}`);
  if (m) {
    const st = $("state");
    setText(st, m.state);
    setClass(st, `pill ${m.state}`);
    setText($("mode-now"), { ol: "open loop", cl: "closed loop", "cl-noa": "closed loop, no avoidance" }[m.mode] ?? m.mode);
    setText($("rate"), `${(1000 / (ui.workspace?.period_ms || m.period_ms)).toFixed(0)} Hz · ${m.period_ms.toFixed(2)} ms · ${m.overruns} overruns`);
    const dur = m.duration_s;
    const runs = ["armed", "running", "done", "stopped"].includes(m.state);
    const phase = PHASES[m.phase] ?? "";
    setText($("progress"), dur && runs ? `${(m.t_run_s || 0).toFixed(1)} / ${dur.toFixed(1)} s${phase ? ` · ${phase}` : ""}` : "—");
    // the replayed frame's while replaying (the status bar itself stays live)
    renderReadouts(ui.replay ? ui.replay.frames[ui.replay.index] : m, ui.workspace);
  }
  setText(
    $("controller"),
    ui.controller ? (ui.controller === ui.me ? `you (${ui.me})` : ui.controllerName || ui.controller) : "nobody",
  );
}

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
const link = new Link({
  hello: (m) => {
    const old = JSON.parse(sessionStorage.getItem(IDENTITY) || "null");
    adopt(m);
    if (old && old.client_id !== m.client_id) {
      ui.resuming = old;
      link.send({ type: "resume", client_id: old.client_id, secret: old.secret });
    } else {
      backfill();
    }
  },
  resumed: (m) => {
    ui.resuming = null;
    ui.heldBeforeDrop = false;
    adopt(m);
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

// --- sessions and replay -------------------------------------------------------------------------------
const sessions = new Sessions($("sessions"), api, {
  canDelete: () => iControl(),
  error: toast,
  replay: (rep) => startReplay(rep),
});

function startReplay(rep) {
  if (!rep.frames.length) return toast(`session ${rep.uid} has no loop snapshots to replay`);
  setView(false); // the replay drives the plots' time
  ui.replay = { ...rep, index: rep.frames.length - 1, playing: false, sentAt: 0 };
  $("replay-bar").hidden = false;
  const s = $("scrub");
  s.max = rep.frames.length - 1;
  s.value = s.max;
  scrubMarks(rep);
  if (rep.plan) {
    canvas.obstacles = structuredClone(rep.plan.obstacles || {});
    canvas.applied = rep.plan.trajectory ? rep.plan.trajectory.waypoints_mm : null;
  }
  refreshButtons();
  seek(rep.frames.length - 1);
}
// The session's events on the scrubber: state changes (green), warnings (yellow), errors (red),
// commands and the rest (blue); a click seeks to it, the tooltip says what and when (UTC).
const MARK_KINDS = new Set(["session", "command", "completed", "stopped", "fault", "proximity", "overlap", "sensing", "devices"]);
// the session's start (at arm), start, pause, stop, reset applied, the run's end
const STATE_KINDS = new Set(["session", "command", "completed"]);
function scrubMarks(rep) {
  const box = $("scrub-marks");
  box.innerHTML = "";
  const n = Math.max(rep.frames.length - 1, 1);
  let evs = rep.events || [];
  if (evs.length > 300) evs = evs.filter((e) => e.severity !== "info" || MARK_KINDS.has(e.kind)); // the ones that matter
  for (const ev of evs.slice(0, 600)) {
    const el = document.createElement("i");
    el.className = ev.severity !== "info" ? ev.severity : STATE_KINDS.has(ev.kind) ? "state" : "";
    el.style.left = `${(100 * ev.frame) / n}%`;
    el.title = `${ev.utc ? `${ev.utc.slice(11, 19)} Z ` : ""}${ev.kind}: ${ev.message}`;
    el.onclick = () => {
      $("scrub").value = ev.frame;
      seek(ev.frame);
    };
    box.append(el);
  }
}
function seek(i) {
  const r = ui.replay;
  if (!r) return;
  r.index = i;
  const f = r.frames, t0 = f[0].stamp_ns;
  const tNow = (f[i].stamp_ns - t0) / 1e9;
  clearPlots();
  let j = i;
  while (j > 0 && (f[i].stamp_ns - f[j - 1].stamp_ns) / 1e9 <= windowSetting.s) j--;
  for (let k = j; k <= i; k++) pushFrame(f[k], (f[k].stamp_ns - t0) / 1e9);
  canvas.frame = f[i];
  canvas.dirty = true;
  // one clock: the session's time (the 3-D view's label says the same), and the run's within it
  const text = `t ${tNow.toFixed(2)}/${((f[f.length - 1].stamp_ns - t0) / 1e9).toFixed(1)} s · run ${(f[i].t_run_s || 0).toFixed(2)} s · ${f[i].state}`;
  $("replay-time").textContent = text;
  $("replay-time").title = `${r.uid}: ${text}`;
  const now = performance.now();
  if (now - r.sentAt > 120) {
    r.sentAt = now;
    api.put("/replay/frame", { uid: r.uid, index: i }).catch(() => {});
  } else {
    clearTimeout(r.timer);
    r.timer = setTimeout(() => api.put("/replay/frame", { uid: r.uid, index: r.index }).catch(() => {}), 150);
  }
}
// the 3-D view shows a replay frame only while a page keeps it fresh (the server lets go after 30 s)
setInterval(() => {
  const r = ui.replay;
  if (r) api.put("/replay/frame", { uid: r.uid, index: r.index }).catch(() => {});
}, 10_000);
function exitReplay() {
  const r = ui.replay;
  ui.replay = null;
  $("replay-bar").hidden = true;
  if (r) api.put("/replay/frame", { uid: r.uid, index: null }).catch(() => {});
  clearPlots();
  ui.planKey = "";
  syncPlan(true);
  refreshButtons();
}

// --- wiring ------------------------------------------------------------------------------------------
for (const op of ["arm", "start", "pause", "reset"]) $(op).onclick = () => command(op);
$("tare").onclick = () => command("calibration/tare");
$("home").onclick = () => command("calibration/home");
$("stop").onclick = stop;
for (const b of document.querySelectorAll("[data-mode]")) b.onclick = () => setMode(b.dataset.mode);
$("take").onclick = () =>
  run(async () => {
    const force = !!ui.controller && ui.controller !== ui.me;
    if (force && !confirm(`${ui.controllerName || ui.controller} holds control. Take it over?`)) return;
    await api.post(`/control${force ? "?force=true" : ""}`);
    ui.controller = ui.me;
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
for (const b of document.querySelectorAll("[data-tool]")) {
  b.onclick = () => {
    canvas.tool = b.dataset.tool;
    for (const o of document.querySelectorAll("[data-tool]")) o.classList.toggle("on", o === b);
  };
}
$("kind").onchange = $("speed").onchange = () => preview();
$("apply").onclick = applyPath;
$("clear").onclick = () => {
  canvas.waypoints = [];
  canvas.preview = null;
  canvas.dirty = true;
  drawMsg("click to add waypoints");
};
$("ob-apply").onclick = () => {
  const id = $("obstacle-edit").dataset.id;
  const ob = canvas.obstacles[id];
  if (ob) moveObstacle(id, { ...ob, velocity_mm_per_s: [Number($("ob-vx").value), Number($("ob-vz").value)] }, "velocity");
};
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
    toastOk(`controller set: K ${$("gain").value} 1/s, v_m ${$("vm").value} mm/s, ε ${$("eps").value} mm`);
  });
$("ob-delete").onclick = () => deleteObstacle($("obstacle-edit").dataset.id);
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
  const file = e.target.files[0];
  e.target.value = "";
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
for (const b of document.querySelectorAll("[data-tab]")) {
  b.onclick = () => {
    for (const o of document.querySelectorAll("[data-tab]")) o.classList.toggle("on", o === b);
    $("tab-sessions").hidden = b.dataset.tab !== "sessions";
    $("tab-events").hidden = b.dataset.tab !== "events";
  };
}
$("window").onchange = (e) => {
  windowSetting.s = Number(e.target.value);
  for (const p of Object.values(plots)) p?.setWindow(windowSetting.s);
  if (ui.replay) seek(ui.replay.index);
};
$("scrub").oninput = (e) => seek(Number(e.target.value));
// Pause holds every plot where it is (the rings keep filling); the wheel over a plot scrolls back;
// Live follows the newest samples again.
function renderPlotPause() {
  const b = $("plot-pause");
  setText(b, view.paused ? "Live" : "Pause");
  b.classList.toggle("on", view.paused);
  b.title = view.paused
    ? "the plots are held (wheel: scroll back or forward): Live follows the newest samples"
    : "hold the plots (the wheel over a plot scrolls back one window)";
}
view.listeners.push(renderPlotPause);
$("plot-pause").onclick = () => {
  const t1 = Math.max(...Object.values(plots).filter(Boolean).map((p) => p.t1));
  setView(!view.paused, t1);
};
$("replay-exit").onclick = exitReplay;
$("replay-play").onclick = () => {
  const r = ui.replay;
  if (!r) return;
  r.playing = !r.playing;
  $("replay-play").textContent = r.playing ? "❚❚" : "▶";
  if (r.playing && r.index >= r.frames.length - 1) seek(0);
  r.playT = performance.now();
};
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
  for (const name of scen.scenarios.filter((n) => n.startsWith("case"))) {
    const b = document.createElement("button");
    b.textContent = name.replace("case", "Case ").replace(/ 1$/, " I").replace(/ 2$/, " II");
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
  const url3d = ui3d.viser_path ? viserUrl(ui3d.viser_path) : null;
  const query3d = new URLSearchParams(location.search).get("view3d");
  let show3d = query3d !== null ? query3d !== "0" : localStorage.getItem("tendril.view3d") !== "off";
  $("viser").addEventListener("load", () => throttle3d.attach($("viser").contentWindow));
  const apply3d = () => {
    if (throttle3d.suspended) {
      if (!show3d) throttle3d.resume(null); // hidden: no longer paused either
      else return;
    }
    $("viser").hidden = !(url3d && show3d);
    if (url3d && show3d) {
      if (!$("viser").getAttribute("src")) $("viser").src = url3d;
    } else {
      $("viser").removeAttribute("src");
    }
    $("no3d").hidden = !!(url3d && show3d);
    $("no3d").textContent = !url3d ? "The 3-D view is off (the server runs without viser)." : "The 3-D view is hidden.";
    $("toggle3d").hidden = !url3d;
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
  $("resume3d").onclick = () => throttle3d.resume(url3d);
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
setInterval(() => syncPlan(), 1500);
setInterval(() => sessions.refreshSizes(), 2000); // a recording session's size, live

// --- redraws: one region of the page per animation frame. A software-rendered page (no GPU)
// composites the union of what changed in a frame as one rectangle: plots (right column), x–z
// canvas (left) and status bar (top) changed together make every frame the whole screen
// (measured: 18–20 ms a frame in Chromium's software compositor, against ~6 ms for one region).
// So a frame draws one region. Each has a target period (plots PLOT_HZ, `?plot_hz=`, 5 … 60,
// default 40; the canvas 30 Hz; the status bar every 125 ms) and a floor (plots 15 Hz, canvas
// 10 Hz, status 5 Hz, scheduled at 6): a region that has waited 60 % of its floor goes first (the longest
// waiting, as a share of its floor, of those); otherwise the plots, then the canvas, then the
// status bar, as they fall due. (At 80 % the plots, always due, left the others just their
// floors: status 4.9 Hz measured.) No region starves while the page has ~30 frames a second;
// below that all three slow down together (the 3-D view gives up its frames first, and then
// pauses: see throttle3d).
const STARVED_SHARE = 0.6; // of its floor waited: the region goes first
const PLOT_HZ = Math.min(Math.max(Number(new URLSearchParams(location.search).get("plot_hz")) || 40, 5), 60);
const REGIONS = {
  plots: { period: 1000 / PLOT_HZ, floor: 1000 / 15, dirty: () => Object.values(plots).some((p) => p?.dirty), draw: drawPlots },
  canvas: { period: 1000 / 30, floor: 1000 / 10, dirty: () => canvas.dirty, draw: drawCanvas },
  status: { period: 125, floor: 1000 / 6, dirty: () => true, draw: drawStatus }, // 5 Hz promised: a margin
};
for (const r of Object.values(REGIONS)) Object.assign(r, { last: 0, next: 0, count: 0, count0: 0 });
let lastRate = performance.now(), lastLabels = 0, telem0 = 0, frames = 0, frames0 = 0;
function render(now) {
  frames++;
  let pick = null, starved = null, worst = STARVED_SHARE;
  for (const r of Object.values(REGIONS)) {
    if (now < r.next - 2 || !r.dirty()) continue;
    const waited = (now - r.last) / r.floor;
    if (waited >= worst) [starved, worst] = [r, waited];
    pick ??= r; // the first due in the order above
  }
  pick = starved ?? pick;
  if (pick) {
    pick.last = now;
    pick.next = Math.max(pick.next + pick.period, now - pick.period);
    if (pick.draw(now) !== false) pick.count++;
  }
  if (now - lastRate >= 1000) regionRates(now);
}
function drawPlots(now) {
  const t0 = performance.now();
  for (const p of Object.values(plots)) p?.draw();
  stats.draws++;
  stats.plotMs = 0.9 * (stats.plotMs || 0) + 0.1 * (performance.now() - t0);
  if (now - lastLabels >= 150) {
    lastLabels = now;
    for (const p of Object.values(plots)) p?.label();
  }
}
function drawCanvas() {
  const t1 = performance.now();
  if (!canvas.draw()) return false;
  stats.canvasMs = 0.9 * (stats.canvasMs || 0) + 0.1 * (performance.now() - t1);
  return true;
}
function drawStatus(now) {
  refreshButtons();
  $("rec").classList.toggle("dim", Math.floor(now / 600) % 2 === 1);
  renderStatus();
}
// each region's redraws a second, the page's frames and telemetry (shown above the plots; read
// by the tests and `tendril bench page`)
function regionRates(now) {
  const dt = (now - lastRate) / 1000;
  const hz = (r) => (r.count - r.count0) / dt;
  stats.plotHz = hz(REGIONS.plots);
  stats.canvasHz = hz(REGIONS.canvas);
  stats.statusHz = hz(REGIONS.status);
  stats.frameHz = (frames - frames0) / dt;
  stats.telemetryHz = (stats.telemetry - telem0) / dt;
  for (const r of Object.values(REGIONS)) r.count0 = r.count;
  frames0 = frames;
  telem0 = stats.telemetry;
  lastRate = now;
  setText(
    $("plot-rate"),
    `plots ${stats.plotHz.toFixed(0)} · x–z ${stats.canvasHz.toFixed(0)} · status ${stats.statusHz.toFixed(0)} · telemetry ${stats.telemetryHz.toFixed(0)} /s`,
  );
  stats.windowSamples = Math.max(...Object.values(plots).filter(Boolean).map((p) => p.size));
  if (performance.memory) stats.heapMB = performance.memory.usedJSHeapSize / 2 ** 20;
  throttle3d.adapt(stats.frameHz, dt);
}
function frame(now) {
  const r = ui.replay;
  if (r && r.playing) {
    const frames = r.frames, t0 = frames[0].stamp_ns;
    const speed = Number($("replay-speed").value) || 1; // 0.5 … 4×
    const target = (frames[r.index].stamp_ns - t0) / 1e9 + (speed * (now - r.playT)) / 1000;
    r.playT = now;
    let i = r.index;
    while (i < frames.length - 1 && (frames[i + 1].stamp_ns - t0) / 1e9 <= target) i++;
    if (i !== r.index) {
      seek(i);
      $("scrub").value = i;
    }
    if (i >= frames.length - 1) {
      r.playing = false;
      $("replay-play").textContent = "▶";
    }
  }
  render(now);
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);
