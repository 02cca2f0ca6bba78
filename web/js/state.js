// @ts-check
// The page's shared state: the API client, what the page knows (ui), the numbers the tests read
// (stats), its messages and alarms, and `page`, the parts the other modules provide.

import { Api, ApiError } from "./api.js";
import { $ } from "./dom.js";

export const api = new Api();

export const ui = {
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

// numbers the tests read (measured in the page)
export const stats = { telemetry: 0, draws: 0, telemetryHz: 0, plotHz: 0, canvasHz: 0, statusHz: 0, frameHz: 0, view3dHz: null, view3dSuspended: false, heapMB: null, windowSamples: 0 };
window.tendril = { stats, ui, api };

/** The page's parts by name, filled in as their modules load (main.js: refreshButtons, whyNot,
 * stop, renderStatus, loadController; plan.js: syncPlan; replay.js: seek). Called at run
 * time only, never while the modules load: no module imports another in a cycle. */
export const page = {};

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
export function toastOk(text) {
  drawMsg(text, "ok");
}
export function drawMsg(text, kind = "") {
  const m = $("draw-msg");
  m.textContent = text;
  m.title = text; // the whole of it (the box holds two lines)
  m.className = `msg ${kind}`;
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

