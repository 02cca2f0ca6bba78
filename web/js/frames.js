// @ts-check
// The redraw scheduler: one region of the page (plots, x–z canvas, status bar) per animation
// frame, each at its rate, none starved; the rates the tests and `tendril bench page` read.

import { refreshButtons, renderStatus } from "./controls.js";
import { $, setText } from "./dom.js";
import { plots } from "./liveplots.js";
import { pickRegion, schedule } from "./schedule.js";
import { playStep } from "./replay.js";
import { canvas } from "./sheet.js";
import { renderReadouts } from "./readouts.js";
import { stats, ui } from "./state.js";
import { throttle3d } from "./view3d.js";

// One region of the page per animation frame. A software-rendered page (no GPU)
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
const at0 = { last: 0, next: 0, count: 0, count0: 0 }; // when drawn, when due, draws counted
const REGIONS = {
  plots: { period: 1000 / PLOT_HZ, floor: 1000 / 15, dirty: () => Object.values(plots).some((p) => p?.dirty), draw: drawPlots, ...at0 },
  canvas: { period: 1000 / 30, floor: 1000 / 10, dirty: () => canvas.dirty, draw: drawCanvas, ...at0 },
  status: { period: 125, floor: 1000 / 6, dirty: () => true, draw: drawStatus, ...at0 }, // 5 Hz promised: a margin
  // the readouts (bars under the run controls) in frames of their own: drawn with the status
  // bar, the two made one damage rectangle from the top of the screen to the readouts' bottom
  // (a third of the page, the plots' tops in it) 8 times a second
  readouts: { period: 200, floor: 1000 / 3, dirty: () => readoutsFrame() !== readoutsShown, draw: drawReadouts, ...at0 },
};
// what the readouts show: the replayed frame while replaying (the status bar itself stays live)
const readoutsFrame = () => (ui.replay ? ui.replay.frames[ui.replay.index] : ui.latest);
let readoutsShown = null;
let lastRate = performance.now(), lastLabels = 0, telem0 = 0, frames = 0, frames0 = 0;
function render(now) {
  frames++;
  const pick = pickRegion(Object.values(REGIONS), now, STARVED_SHARE);
  if (pick) {
    schedule(pick, now);
    if (pick.draw(now) !== false) pick.count++;
  }
  if (now - lastRate >= 1000) regionRates(now);
}
// Each region's draw: whether it drew (a region with nothing new draws nothing and says so).
/** @param {number} now @returns {boolean} */
function drawPlots(now) {
  const t0 = performance.now();
  for (const p of Object.values(plots)) p?.draw();
  stats.draws++;
  stats.plotMs = 0.9 * (stats.plotMs || 0) + 0.1 * (performance.now() - t0);
  if (now - lastLabels >= 150) {
    lastLabels = now;
    for (const p of Object.values(plots)) p?.label();
  }
  return true;
}
/** @returns {boolean} */
function drawCanvas() {
  const t1 = performance.now();
  if (!canvas.draw()) return false;
  stats.canvasMs = 0.9 * (stats.canvasMs || 0) + 0.1 * (performance.now() - t1);
  return true;
}
/** @param {number} now @returns {boolean} */
function drawStatus(now) {
  refreshButtons();
  $("rec").classList.toggle("dim", Math.floor(now / 600) % 2 === 1);
  renderStatus();
  return true;
}
/** @returns {boolean} */
function drawReadouts() {
  if (!ui.workspace) return false; // their ranges come with it
  readoutsShown = readoutsFrame();
  if (readoutsShown) renderReadouts(readoutsShown, ui.workspace);
  return true;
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
  // Chromium's non-standard heap figure (absent elsewhere)
  const memory = /** @type {{memory?: {usedJSHeapSize: number}}} */ (/** @type {unknown} */ (performance)).memory;
  if (memory) stats.heapMB = memory.usedJSHeapSize / 2 ** 20;
  throttle3d.adapt(stats.frameHz, dt, { plots: stats.plotHz, canvas: stats.canvasHz, status: stats.statusHz });
}
/** Starts the page's redraws. */
export function startFrames() {
  const frame = (now) => {
    playStep(now);
    render(now);
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
}
