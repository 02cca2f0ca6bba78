// @ts-check
// The page's controls and status bar: which commands are enabled now (the server's allowed_ops,
// whether this page may command), why not, the hint line, the status bar. The commands
// themselves (Arm, Start, …, Stop) go through ``command`` and ``stop``.

import { $, all, setClass, setText } from "./dom.js";
import { PHASES } from "./readouts.js";
import { canvas } from "./sheet.js";
import { api, iControl, run, showRefusal, ui } from "./state.js";

// --- control and commands -------------------------------------------------------------------------
export function whyNot() {
  if (!ui.connected) return "not connected to the server";
  if (ui.replay) return "replaying a session: go back to live to command";
  if (!iControl()) {
    return ui.controller
      ? `observing: control is held by ${ui.controllerName || ui.controller} (Take control to hand it over to you)`
      : "observing: nobody holds control (Take control to command)";
  }
  return "";
}
export async function command(op) {
  // Arm's refusal stays on the path panel (a toast vanished before it was read)
  const where = op === "arm" ? (text) => showRefusal("arm", text) : undefined;
  const res = await run(() => api.post(`/${op}`), where);
  if (res) refreshButtons(res.state);
  // armed: the applied path runs; a refused draft and its refusal are stale now
  if (res && op === "arm") document.dispatchEvent(new CustomEvent("tendril:armed"));
}
export async function setMode(mode) {
  await run(() => api.post("/mode", { mode }));
}
export async function stop() {
  // a safety command: accepted from every client, even an observer
  await run(() => api.post("/stop"));
}

/** Whether the server takes command ``op`` now: its ``allowed_ops`` (the page keeps no copy
 * of the rules); none known yet (before the first telemetry), nothing is enabled. */
const allows = (op) => !!ui.allowed && ui.allowed.includes(op);

export function refreshButtons(stateOverride) {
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
    straighten: can && allows("straighten"),
    relax: can && allows("relax"),
    "jog-minus": can && allows("jog"),
    "jog-plus": can && allows("jog"),
    apply: can && allows("trajectory"),
    clear: can,
    "ob-apply": can,
    "ob-delete": can,
    // a scenario (file or preset) sets the start insertion too, and the controller
    "load-file": can && allows("scenario"),
    "set-ctl": can && allows("controller"),
  };
  for (const [id, on] of Object.entries(enable)) $(id).disabled = !on;
  // the fields go with their command: an observer cannot type into what it cannot send
  for (const id of ["gain", "vm", "eps"]) $(id).disabled = !enable["set-ctl"];
  $("jog-step").disabled = !enable["jog-plus"];
  for (const id of ["speed", "kind"]) $(id).disabled = !can; // as the drawing itself
  document.querySelector(".cmd-label").classList.toggle("disabled", !enable["load-file"]);
  for (const b of all("[data-mode]")) {
    b.disabled = !(can && allows("mode"));
    b.classList.toggle("on", b.dataset.mode === (ui.latest?.mode || "cl"));
  }
  for (const b of all("#presets button")) b.disabled = !enable["load-file"];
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
export function renderStatus() {
  const m = ui.latest;
  const me = ui.myName ? `${ui.myName} (${ui.me})` : ui.me;
  setText($("conn"), ui.connected ? (ui.me ? `connected as ${me}` : "connected") : "disconnected");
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
  }
  setText(
    $("controller"),
    ui.controller ? (ui.controller === ui.me ? `you (${ui.me})` : ui.controllerName || ui.controller) : "nobody",
  );
}

