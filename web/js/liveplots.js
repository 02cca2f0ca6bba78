// @ts-check
// The live plots: one LivePlot per panel, a telemetry frame's rows for each, and their controls
// (the window, Pause/Live).

import { $, setText } from "./dom.js";
import { COLORS, LivePlot, setView, view, windowSetting } from "./plots.js";
import { plotRows } from "./rows.js";
import { ui } from "./state.js";

export const plots = {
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
  force: null,
  strain: null,
  loop: new LivePlot($("p-loop"), {
    title: "loop", unit: "ms",
    series: [{ label: "period", color: "#4cc9f0" }, { label: "busy", color: "#c77dff" }], minSpan: 1, decimals: 3,
  }),
};
export function makeShapePlots(ws) {
  // the tip-force estimate (core/force.py): axial (pushing on the tip) and lateral, each with
  // its ±2σ band; the interlock's bound red dashed
  const maxF = ws.max_tip_force_N;
  const band = () => ({ label: "", color: "rgba(0,0,0,0)", width: 0 });
  plots.force = new LivePlot($("p-force"), {
    title: "tip force", unit: `N (${ws.force_filter || "filtered"}; ±2σ shaded; limit ${maxF} N)`,
    series: [
      { label: "axial", color: "#f2c94c" }, { label: "lateral", color: "#4cc9f0" },
      band(), band(), band(), band(),
    ],
    bands: [[3, 4, "rgba(242, 201, 76, 0.22)"], [5, 6, "rgba(76, 201, 240, 0.22)"]],
    minSpan: 0.1, decimals: 3, hideValuesAfter: 2,
    limits: () => [maxF, -maxF],
  });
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
export function pushFrame(f, t_s) {
  const rows = plotRows(f);
  for (const [k, p] of Object.entries(plots)) if (p) p.push(t_s, rows[k]);
}
export function clearPlots() {
  for (const p of Object.values(plots)) p?.clear();
}

$("window").onchange = (e) => {
  windowSetting.s = Number(/** @type {HTMLInputElement} */ (e.target).value);
  for (const p of Object.values(plots)) p?.setWindow(windowSetting.s);
  // (while replaying, replay.js draws the plots again around its frame)
};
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
