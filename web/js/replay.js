// @ts-check
// The recorded sessions and their replay: the list (download, delete, replay), the scrubber
// with the session's events on it, playback, and the frame shown in the 3-D view.

import { $ } from "./dom.js";
import { clearPlots, pushFrame } from "./liveplots.js";
import { refreshButtons } from "./controls.js";
import { syncPlan } from "./plan.js";
import { setView, windowSetting } from "./plots.js";
import { Sessions } from "./sessions.js";
import { canvas } from "./sheet.js";
import { api, iControl, toast, ui } from "./state.js";

export const sessions = new Sessions($("sessions"), api, {
  canDelete: () => iControl(),
  error: toast,
  replay: (rep) => startReplay(rep),
});

export function startReplay(rep) {
  if (!rep.frames.length) return toast(`session ${rep.uid} has no loop snapshots to replay`);
  setView(false); // the replay drives the plots' time
  ui.replay = { ...rep, index: rep.frames.length - 1, playing: false, sentAt: 0 };
  $("replay-bar").hidden = false;
  const s = $("scrub");
  s.max = String(rep.frames.length - 1);
  s.value = s.max;
  scrubMarks(rep);
  // the session's own obstacles and path, none if it had none (not today's: syncPlan leaves
  // the canvas alone while a replay is shown)
  canvas.obstacles = structuredClone(rep.plan?.obstacles || {});
  canvas.applied = rep.plan?.trajectory ? rep.plan.trajectory.waypoints_mm : null;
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
export function seek(i) {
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
export function exitReplay() {
  const r = ui.replay;
  ui.replay = null;
  $("replay-bar").hidden = true;
  if (r) api.put("/replay/frame", { uid: r.uid, index: null }).catch(() => {});
  clearPlots();
  ui.planKey = "";
  syncPlan(true);
  refreshButtons();
}

$("scrub").oninput = (e) => seek(Number(/** @type {HTMLInputElement} */ (e.target).value));
$("replay-exit").onclick = exitReplay;
$("replay-play").onclick = () => {
  const r = ui.replay;
  if (!r) return;
  r.playing = !r.playing;
  $("replay-play").textContent = r.playing ? "❚❚" : "▶";
  if (r.playing && r.index >= r.frames.length - 1) seek(0);
  r.playT = performance.now();
};

/** One animation frame of playback (the scheduler calls it before it draws). */
export function playStep(now) {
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
}

// a new plot window while replaying: the plots drawn again around the frame
$("window").addEventListener("change", () => {
  if (ui.replay) seek(ui.replay.index);
});
