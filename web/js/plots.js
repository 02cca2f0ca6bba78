// @ts-check
// Live plots on uPlot with a sliding time window. Each plot keeps a fixed-capacity ring of samples
// (memory does not grow with the run's length) and redraws only when new samples came in.

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { tickLabels, yTicks } from "./ticks.js";

// The sliding window (s), chosen in the page; the rings hold two windows at 60 Hz (the telemetry's
// top rate) plus a margin: memory is bounded by the window, never by the run's length, and a paused
// plot scrolls back one whole window before the one it shows.
export const windowSetting = { s: 10 };
export const capacity = (s) => Math.ceil(2 * s * 62);

// All plots follow one view: live (the newest window) or paused at an end time (scrolled back with
// the wheel, within what the rings hold). The page owns it; the plots read it.
export const view = { paused: false, t1: null, listeners: [] };
export function setView(paused, t1 = null) {
  view.paused = paused;
  view.t1 = paused ? t1 : null;
  for (const f of view.listeners) f();
}

// Fixed capacity; each sample is written twice (at i and i + cap) so the newest n samples are always
// one contiguous slice.
export class Ring {
  constructor(cap, columns) {
    this.cap = cap;
    this.cols = Array.from({ length: columns }, () => new Array(2 * cap).fill(null));
    this.head = 0;
    this.n = 0;
    this.total = 0; // samples ever pushed: the global index that keeps decimation stable
  }
  push(row) {
    const { head, cap } = this;
    for (let c = 0; c < this.cols.length; c++) {
      const v = row[c] ?? null;
      this.cols[c][head] = v;
      this.cols[c][head + cap] = v;
    }
    this.head = (head + 1) % cap;
    this.n = Math.min(this.n + 1, cap);
    this.total++;
  }
  clear() {
    this.head = 0;
    this.n = 0;
  }
  get start() {
    return this.head >= this.n ? this.head - this.n : this.head - this.n + this.cap;
  }
  /** The first and last sample time held (column 0), or null. */
  span() {
    if (!this.n) return null;
    const t = this.cols[0], s = this.start;
    return [t[s], t[s + this.n - 1]];
  }
  /** Offsets (from the oldest held sample) of the samples with t0 ≤ time ≤ t1, plus one either side
   * (the line runs to the plot's edges); times are increasing. */
  range(t0, t1) {
    const t = this.cols[0], s = this.start;
    const first = (x) => { // the first offset whose time is ≥ x
      let lo = 0, hi = this.n;
      while (lo < hi) {
        const mid = (lo + hi) >> 1;
        if (t[s + mid] < x) lo = mid + 1;
        else hi = mid;
      }
      return lo;
    };
    return [Math.max(first(t0) - 1, 0), Math.min(first(t1) + 1, this.n)];
  }
  /** Samples [a, b) (offsets from the oldest held), oldest first; with ``stride`` k > 1 only those
   * whose global index is a multiple of k, and the last: the kept samples do not change as the
   * window slides, so a decimated line does not shimmer.
   * @returns {uPlot.AlignedData} the x column, then one column per series */
  view(stride = 1, a = 0, b = this.n) {
    const start = this.start + a, n = b - a;
    if (stride <= 1) return /** @type {uPlot.AlignedData} */ (this.cols.map((c) => c.slice(start, start + n)));
    const first = this.total - this.n + a;
    const idx = [];
    for (let j = (stride - (first % stride)) % stride; j < n; j += stride) idx.push(start + j);
    if (n > 0 && idx[idx.length - 1] !== start + n - 1) idx.push(start + n - 1);
    return /** @type {uPlot.AlignedData} */ (this.cols.map((c) => idx.map((i) => c[i])));
  }
}

// the y axis as wide as its longest label ("-2,000" was cut to ",000" at a fixed 44 px)
const yAxisSize = (u, values) => (values ? Math.max(44, Math.ceil(Math.max(...values.map((v) => String(v).length)) * 6.6 + 16)) : 44);
const AXIS = { stroke: "#8a9bb0", grid: { stroke: "#223041", width: 1 }, ticks: { stroke: "#263241" }, size: 36, font: "11px system-ui" };

/**
 * A plot's description.
 * ``limits``: values drawn as red dashed lines (a bound the loop enforces) when in view;
 * ``bands``: [upper, lower, fill] series pairs (1-based) shaded between (a ±2σ band);
 * ``rangeWith``: values the y range always includes (0 and a limit, say); ``hideValues`` /
 * ``hideValuesAfter``: no live value in the title (for every series / from that index on).
 * @typedef {{
 *   title: string, unit: string,
 *   series: {label: string, color: string, dash?: number[], width?: number}[],
 *   minSpan?: number, band?: () => number|null, decimals?: number,
 *   limits?: () => number[], rangeWith?: () => number[],
 *   bands?: [number, number, string][], hideValues?: boolean, hideValuesAfter?: number,
 * }} PlotSpec
 */

export class LivePlot {
  /**
   * @param {HTMLElement} el
   * @param {PlotSpec} spec
   */
  constructor(el, spec) {
    this.spec = spec;
    this.window_s = windowSetting.s;
    this.ring = new Ring(capacity(this.window_s), 1 + spec.series.length);
    this.t1 = this.window_s; // the view's end (s)
    this.tNow = this.window_s; // the newest sample's time
    this.tDrawn = this.window_s; // … at the last redraw (the axis labels count from it)
    this.dirty = false;
    this.last = null;
    el.innerHTML = "";
    const title = document.createElement("div");
    title.className = "title";
    title.innerHTML = `<b>${spec.title}</b> <span class="muted">${spec.unit}</span>`;
    this.values = spec.series.map((s, i) => {
      const span = document.createElement("span");
      span.className = "v";
      span.innerHTML = `<i class="key" style="background:${s.color}"></i>${s.label} <span>—</span>`;
      if (!spec.hideValues && !(i >= (spec.hideValuesAfter ?? Infinity))) title.append(span);
      return span.lastChild;
    });
    const area = document.createElement("div");
    area.className = "area";
    el.append(title, area);
    this.area = area;
    const minSpan = spec.minSpan ?? 1;
    this.hoverAt = document.createElement("span");
    this.hoverAt.className = "v hover-t";
    title.append(this.hoverAt);
    const opts = {
      width: Math.max(area.clientWidth, 100),
      height: Math.max(area.clientHeight, 40),
      legend: { show: false },
      // hover: a cursor line on every plot at once (one sync key) and the samples' values in the
      // titles; drawn on mouse moves only
      cursor: { show: true, x: true, y: false, points: { show: false }, drag: { x: false, y: false }, sync: { key: "tendril" } },
      scales: {
        x: { time: false, range: () => [this.t1 - this.window_s, this.t1] },
        y: {
          range: (u, min, max) => {
            if (min == null || !isFinite(min)) return [-minSpan / 2, minSpan / 2];
            const band = spec.band?.();
            if (band != null) {
              min = Math.min(min, -0.2 * band);
              max = Math.max(max, 2 * band);
            }
            for (const v of spec.rangeWith?.() ?? []) {
              if (v == null) continue;
              min = Math.min(min, v);
              max = Math.max(max, v);
            }
            const mid = (min + max) / 2;
            const half = Math.max((max - min) / 2 * 1.1, minSpan / 2);
            return [mid - half, mid + half];
          },
        },
      },
      // times relative to the newest sample (at the redraw): a plot scrolled back reads −12 s … −2 s
      // the y scale: round values, three ticks or one every ~28 px, labels never closer than 15 px
      axes: [
        { ...AXIS, size: 22, values: (u, v) => v.map((x) => `${Math.round(x - this.tDrawn) || 0}s`) },
        {
          ...AXIS,
          size: yAxisSize,
          splits: (u, _axis, lo, hi) => {
            const px = u.bbox.height / uPlot.pxRatio;
            return yTicks(lo, hi, Math.max(3, Math.floor(px / 28)), Math.floor(px / 15));
          },
          values: (u, ticks) => tickLabels(ticks),
        },
      ],
      series: [{}, ...spec.series.map((s) => ({ label: s.label, stroke: s.color, width: s.width ?? 1, dash: s.dash, points: { show: false } }))],
      // ``bands``: [upper, lower, fill] series (1-based) shaded between (a ±2σ band)
      bands: (spec.bands ?? []).map(([hi, lo, fill]) => ({ series: [hi, lo], fill })),
      hooks: {
        drawClear: spec.band ? [(u) => this.drawBand(u)] : [],
        draw: spec.limits ? [(u) => this.drawLimits(u)] : [],
        setCursor: [(u) => this.hover(u)],
      },
    };
    this.u = new uPlot(/** @type {uPlot.Options} */ (/** @type {unknown} */ (opts)), this.ring.view(), area);
    this.hovering = false;
    // the wheel scrolls all plots back (or forward) through what the rings hold; it pauses them
    area.addEventListener("wheel", (e) => {
      e.preventDefault();
      const span = this.ring.span();
      if (!span) return;
      const step = (Math.sign(e.deltaY || e.deltaX) || 0) * 0.2 * this.window_s;
      const t1 = Math.min(Math.max((view.paused ? view.t1 : span[1]) + step, span[0] + this.window_s), span[1]);
      setView(true, t1);
    }, { passive: false });
    view.listeners.push(() => (this.dirty = true));
    new ResizeObserver(() => {
      const w = area.clientWidth, h = area.clientHeight;
      if (w > 0 && h > 0) this.u.setSize({ width: w, height: h });
    }).observe(area);
  }

  // The ε band (0 … ε, where avoidance acts) and collision shading (below 0).
  drawBand(u) {
    const eps = this.spec.band();
    if (eps == null) return;
    const { ctx, bbox } = u;
    const y0 = u.valToPos(0, "y", true), ye = u.valToPos(eps, "y", true);
    const top = bbox.top, bottom = bbox.top + bbox.height;
    ctx.save();
    ctx.fillStyle = "rgba(242, 201, 76, 0.13)";
    ctx.fillRect(bbox.left, Math.max(ye, top), bbox.width, Math.min(y0, bottom) - Math.max(ye, top));
    ctx.fillStyle = "rgba(255, 77, 77, 0.22)";
    if (y0 < bottom) ctx.fillRect(bbox.left, Math.max(y0, top), bbox.width, bottom - Math.max(y0, top));
    ctx.restore();
  }

  // A bound the loop enforces (a tension limit, a bend range): red dashed, where it is in view.
  drawLimits(u) {
    const { ctx, bbox } = u;
    const [lo, hi] = [u.scales.y.min, u.scales.y.max];
    ctx.save();
    ctx.strokeStyle = "rgba(255, 77, 77, 0.85)";
    ctx.lineWidth = 1;
    ctx.setLineDash([5, 4]);
    for (const v of this.spec.limits() ?? []) {
      if (v == null || v < lo || v > hi) continue;
      const y = Math.round(u.valToPos(v, "y", true)) + 0.5;
      ctx.beginPath();
      ctx.moveTo(bbox.left, y);
      ctx.lineTo(bbox.left + bbox.width, y);
      ctx.stroke();
    }
    ctx.restore();
  }

  // The hovered sample's values in the title (and its time); the live values again on leaving.
  hover(u) {
    const i = u.cursor.idx;
    this.hovering = i != null && u.data[0][i] != null;
    if (!this.hovering) {
      this.hoverAt.textContent = "";
      this.label(true);
      return;
    }
    this.hoverAt.textContent = `@ ${(u.data[0][i] - this.tDrawn).toFixed(2)} s`;
    this.showValues(u.data.slice(1).map((col) => col[i]));
  }

  /** A new window length: the ring is re-made (its samples are dropped). */
  setWindow(s) {
    this.window_s = s;
    this.ring = new Ring(capacity(s), this.ring.cols.length);
    this.dirty = true;
  }

  push(t_s, row) {
    this.ring.push([t_s, ...row]);
    this.last = row;
    this.tNow = Math.max(t_s, this.window_s);
    if (view.paused) return; // held where it is; the ring keeps filling
    this.t1 = Math.max(t_s, this.window_s);
    this.dirty = true;
  }

  clear() {
    this.ring.clear();
    this.tNow = this.window_s;
    this.dirty = true;
  }

  /** Redraw if samples came in (or the view moved); true if it drew. Only the samples in the
   * window are drawn (the ring holds more, for scrolling back). */
  draw() {
    if (!this.dirty) return false;
    this.dirty = false;
    if (view.paused && view.t1 != null) this.t1 = Math.max(view.t1, this.window_s);
    this.tDrawn = this.tNow;
    const [a, b] = this.ring.range(this.t1 - this.window_s, this.t1);
    // at most one sample per device-pixel column: more only costs segments on the same pixels
    const px = Math.max(this.u.bbox.width, 50);
    const n = b - a;
    const stride = n > px ? Math.ceil(n / px) : 1;
    // drawn now, not in a microtask
    this.u.batch(() => this.u.setData(this.ring.view(stride, a, b)));
    return true;
  }

  /** The title's live values (called at a lower rate than draw; not while hovering, unless
   * ``force``: the hovered values stay until the cursor leaves). */
  label(force = false) {
    if (!this.last || (this.hovering && !force)) return;
    this.showValues(this.last);
  }

  showValues(row) {
    const d = this.spec.decimals ?? 2;
    row.forEach((v, i) => {
      const el = this.values[i];
      const text = v == null ? "—" : v.toFixed(d);
      if (el && el.textContent !== text) el.textContent = text;
    });
  }

  /** Samples held now, and the most it can hold (the memory check: bounded by the ring). */
  get size() { return this.ring.n; }
  get capacity() { return this.ring.cap; }
}

export const COLORS = {
  x: "#3d8cff", z: "#ff9a2e", seg: ["#3ccf6e", "#c77dff", "#ffd166", "#4cc9f0"],
  fibre: [["#ff6b6b", "#ff8f8f", "#ffb3b3", "#ffd6d6"], ["#4cc9f0", "#7dd8f5", "#a8e6f9", "#d4f3fc"], ["#95e06c", "#addf8f", "#c6ebb2", "#e2f5d8"]],
};
