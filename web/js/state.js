// @ts-check
// The page's shared state: the API client, what the page knows (ui, declared and sealed), the
// numbers the tests read (stats), its messages and alarms.

import { Api, ApiError } from "./api.js";
import { $ } from "./dom.js";

export const api = new Api();

/**
 * What the page knows: one declared, sealed object (tsc checks every field's use; no field is
 * added at run time). Modules read it; the ones named beside a field write it.
 * @typedef {object} UiState
 * @property {string | null} me this page's client id (main.js: hello, resumed)
 * @property {string | null} controller who holds control (main.js)
 * @property {string | null} controllerName the controller's operator name, if it gave one
 * @property {string | null} myName this tab's operator name (main.js: Take control asks for it)
 * @property {boolean} connected the socket is open (main.js)
 * @property {import("./telemetry.js").WsTelemetry | null} latest the newest telemetry (main.js)
 * @property {string | null} lastState its state, as last rendered
 * @property {number | null} t0_ns the plots' time origin (main.js)
 * @property {any} workspace GET /api/workspace, with the loop's period (main.js: init)
 * @property {boolean} ready init() done: plan, controller and sessions loaded (tests wait for it)
 * @property {string} planKey the applied trajectory as last drawn (plan.js)
 * @property {any} replay the session being replayed: frames, index, playing (replay.js)
 * @property {{id: number, severity: string, message: string, at: Date}[]} alarms latched alarms
 * @property {number} nextAlarm the next alarm's id
 * @property {string[] | null} allowed the commands the server takes now (allowed_ops)
 * @property {{client_id: string, secret: string} | null} resuming the identity a resume asks back
 * @property {boolean} heldBeforeDrop this page held control when its connection dropped
 * @property {boolean} releasing a release of control in flight (no lost-control alarm)
 * @property {boolean} backfilled the events missed while disconnected were fetched
 */

/** This tab's operator name: given at Take control (remembered in the tab) or as ``?name=``. */
export function operatorNameKnown() {
  return sessionStorage.getItem("tendril.name") || new URLSearchParams(location.search).get("name");
}

/** @type {UiState} */
export const ui = Object.seal({
  me: null,
  controller: null,
  controllerName: null,
  myName: operatorNameKnown(),
  connected: false,
  latest: null,
  lastState: null,
  t0_ns: null,
  workspace: null,
  ready: false,
  planKey: "",
  replay: null,
  alarms: [],
  nextAlarm: 1,
  allowed: null,
  resuming: null,
  heldBeforeDrop: false,
  releasing: false,
  backfilled: false,
});

// numbers the tests read (measured in the page)
export const stats = { telemetry: 0, draws: 0, telemetryHz: 0, plotHz: 0, canvasHz: 0, statusHz: 0, frameHz: 0, view3dHz: null, view3dSuspended: false, heapMB: null, windowSamples: 0 };
window.tendril = { stats, ui, api };

/** Whether this page holds control. */
export const iControl = () => ui.me !== null && ui.controller === ui.me;

// --- messages -----------------------------------------------------------------------------------
let toastTimer = null;
export function toast(text) {
  const t = $("toast");
  t.textContent = text;
  t.hidden = false;
  clearTimeout(toastTimer);
  toastTimer = setTimeout(() => (t.hidden = true), 7000);
}
export function drawMsg(text, kind = "") {
  const m = $("draw-msg");
  m.textContent = text;
  m.title = text; // the whole of it (the box holds two lines)
  m.className = `msg ${kind}`;
}
/**
 * The last refusal of Apply or Arm, whole (wrapped, not cut), on the path panel until the next
 * Apply, a run of the applied path, or a dismissal (null: clear it).
 * @param {string | null} op @param {string} [text]
 */
export function showRefusal(op, text = "") {
  $("refusal").hidden = op === null;
  $("refusal-op").textContent = op ? `${op} refused:` : "";
  $("refusal-text").textContent = text;
}
/**
 * The last run's summary (server.run_summary) on the panel, until the next run is armed (null).
 * @param {string | null} text
 */
export function showSummary(text) {
  $("run-summary").hidden = text === null;
  $("run-summary-text").textContent = text || "";
}
/**
 * Run ``fn`` (an API call), keep the commands the answer says are taken now, and show a
 * refusal (a toast, or ``where``: the panel's message line).
 * @param {() => Promise<any>} fn
 * @param {(text: string, kind?: string) => void} [where]
 */
export async function run(fn, where = toast) {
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
export const utcTime = (d) => `${d.toISOString().slice(11, 19)} Z`;
export function raise(severity, message, at = new Date()) {
  ui.alarms.push({ id: ui.nextAlarm++, severity, message, at });
  renderAlarms();
}
export function renderAlarms() {
  const box = $("alarms");
  box.innerHTML = ui.alarms.length ? "" : '<span class="muted none">no alarms</span>';
  for (const a of ui.alarms.slice(-3)) {
    const el = document.createElement("span");
    el.className = `alarm ${a.severity}`;
    el.title = a.message;
    el.innerHTML = `<b>${a.severity}</b><span></span><button title="acknowledge">ack</button>`;
    el.children[1].textContent = `${utcTime(a.at)} ${a.message}`;
    /** @type {HTMLElement} */ (el.lastChild).onclick = () => {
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

