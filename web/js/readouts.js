// @ts-check
// The readouts under the run controls: insertion, bends and every tendon's tension against
// their ranges, as bars (written at the status bar's rate, only what changed).

import { $, setClass, setText } from "./dom.js";

/** The run's phase (telemetry ``phase``) as the status bar says it. */
export const PHASES = { ramp: "ramp to start", ready: "at start", paused: "paused", dwell: "dwell", path: "on the path", done: "✓ completed" };

const meters = {};
function meter(key, label) {
  const box = $("readouts");
  const k = document.createElement("span");
  k.className = "k";
  k.textContent = label;
  const bar = document.createElement("div");
  bar.className = "meter";
  bar.innerHTML = '<i class="zero"></i><i class="fill"></i><i class="mark" hidden></i><i class="lim"></i><i class="lim"></i>';
  const val = document.createElement("span");
  val.className = "val";
  box.append(k, bar, val);
  return (meters[key] = { bar, val, parts: bar.children, shown: "" });
}
// a value (and a second marker, e.g. the measured bend) on [lo, hi]; ``lims`` drawn red; the bar
// turns yellow within 10 % of a limit and red beyond it
function setMeter(key, label, v, lo, hi, text, { mark = null, lims = [], from = 0 } = {}) {
  const m = meters[key] ?? meter(key, label);
  // nothing that shows changed (the bar to a thousandth of its range, the text): no style
  // writes (each invalidates the region's paint, and the readouts are redrawn 5–8 times a second)
  const q = (x) => (x == null ? "" : Math.round((1000 * (x - lo)) / (hi - lo)));
  const shown = `${q(v)}|${q(mark)}|${lims.map(q).join(",")}|${q(from)}|${text}`;
  if (m.shown === shown) return;
  m.shown = shown;
  const pct = (x) => `${(100 * (Math.min(Math.max(x, lo), hi) - lo)) / (hi - lo)}%`;
  const [zero, fill, mk, l1, l2] = m.parts;
  zero.style.left = pct(from);
  const a = Math.min(from, v ?? from), b = Math.max(from, v ?? from);
  fill.style.left = pct(a);
  fill.style.width = `calc(${pct(b)} - ${pct(a)})`;
  mk.hidden = mark == null;
  if (mark != null) mk.style.left = pct(mark);
  [l1, l2].forEach((el, i) => {
    el.hidden = lims[i] == null;
    if (lims[i] != null) el.style.left = pct(lims[i]);
  });
  const worst = Math.max(...lims.map((L) => (v == null || L === 0 ? 0 : v / L)), 0);
  setClass(m.bar, `meter${worst >= 1 ? " over" : worst >= 0.9 ? " near" : ""}`);
  setText(m.val, text);
}
export function renderReadouts(m, ws) {
  if (!ws) return;
  const [i0, i1] = ws.insertion_mm;
  const ins = m.insertion_mm ?? null; // (a replay of an older recording may not have it)
  setMeter("ins", "insertion", ins, i0, i1, ins == null ? "—" : `${ins.toFixed(1)} mm (${i0}…${i1})`, { from: i0 });
  const maxB = ws.max_bend_deg;
  const bends = m.bend_deg || [];
  const measured = m.bend_measured_deg || [];
  for (let i = 0; i < ws.segments; i++) {
    const b = bends[i] ?? null;
    const meas = measured[i] ?? null;
    const text = b == null ? "—" : `${b.toFixed(1)}°${meas != null ? ` (FBG ${meas.toFixed(1)}°)` : ""} / ±${maxB}°`;
    setMeter(`bend${i}`, `θ${i + 1}`, b, -maxB, maxB, text, { mark: meas, lims: [-maxB, maxB] });
  }
  // every tendon: commanded (the bar; the measured one when nothing is commanded) and measured
  // (the marker), against the limit, with its segment
  const maxT = ws.max_tension_N;
  const T = m.tension_N || m.tension_feedback_N || [];
  const Tfb = m.tension_feedback_N || [];
  const segs = ws.tendon_segments || [];
  for (let k = 0; k < Math.max(T.length, segs.length); k++) {
    const cmd = T[k] ?? null;
    const meas = m.tension_N ? Tfb[k] ?? null : null;
    const text = cmd == null ? "—" : `${cmd.toFixed(1)}${meas != null ? ` (meas. ${meas.toFixed(1)})` : ""} / ${maxT} N`;
    setMeter(`tension${k}`, `T${k + 1}${segs[k] ? ` · s${segs[k]}` : ""}`, cmd, 0, maxT * 1.05, text, { lims: [maxT], mark: meas });
  }
  // the tip-force estimate's magnitude against the interlock's bound; CONTACT while the
  // estimate's alarm is up (and where: the tip, or along the shaft)
  const fa = m.tip_force_axial_N, fl = m.tip_force_lateral_N;
  const maxF = ws.max_tip_force_N;
  if (fa != null && fl != null && maxF) {
    const mag = Math.hypot(fa, fl);
    const where = m.contact_s_mm != null && m.contact_s_mm < ws.length_mm - 1e-6 ? ` at ${m.contact_s_mm.toFixed(0)} mm` : " at the tip";
    setMeter("force", "tip force", mag, 0, maxF * 1.05,
      `${mag.toFixed(3)} N${m.contact ? ` · CONTACT${where}` : ""} / ${maxF} N`, { lims: [maxF] });
    meters.force.val.classList.toggle("alarm", !!m.contact);
  }
}

