// @ts-check
// Whether the embedded 3-D view starves the page (pure: no DOM; view3d.js feeds it each second,
// tests/web/starve.test.mjs checks it), and the words that say what was measured.
//
// The view is paused only when, over a whole window of WINDOW_S seconds the page was visible
// and ran (a hidden or frozen tab's seconds are not frames the view took: they reset the
// window), the page averaged fewer than MIN_FPS frames a second, a region of it (plots, x–z
// canvas, status bar) averaged below its floor, and the view sat at its lowest cap all along.
// (It judged on the last second's rate with a leaky counter: a tab back from the background
// said "0 frames a second for 8 s", and a page at 44 frames a second was paused.)

export const WINDOW_S = 8;
export const MIN_FPS = 28; // the floors need ~30 page frames a second (15 + 10 + 5)
export const FLOORS_HZ = Object.freeze({ plots: 15, canvas: 10, status: 5 });
const NAMES = Object.freeze({ plots: "plots", canvas: "x–z", status: "status" });
const STALL_S = 3; // a second measured over more than this: the page did not run (hidden, frozen)

/**
 * One second's measurement.
 * @typedef {object} Sample
 * @property {number} dt_s how long it covers
 * @property {number} frames the page's animation frames in it
 * @property {boolean} visible the page was visible at its end
 * @property {number} capHz the view's frame cap
 * @property {{plots: number, canvas: number, status: number}} regionsHz the regions' redraws a second
 */

export class StarveJudge {
  /** @param {number} lowestCapHz the view's lowest cap (at it, the view has given all it can) */
  constructor(lowestCapHz) {
    this.lowestCapHz = lowestCapHz;
    /** @type {Sample[]} */
    this.window = [];
  }

  reset() {
    this.window = [];
  }

  /**
   * Adds a second's measurement; the reason to pause the view (what was measured), or null.
   * @param {Sample} s
   * @returns {string | null}
   */
  add(s) {
    if (!s.visible || !(s.dt_s > 0) || s.dt_s > STALL_S || s.capHz > this.lowestCapHz) {
      this.window = []; // not the view's doing, or it still has frames to give up
      return null;
    }
    this.window.push(s);
    let span = this.window.reduce((a, w) => a + w.dt_s, 0);
    while (this.window.length > 1 && span - this.window[0].dt_s >= WINDOW_S) span -= this.window.shift().dt_s;
    if (span < WINDOW_S - 0.5) return null; // a whole window first
    const frames = this.window.reduce((a, w) => a + w.frames, 0);
    const fps = frames / span;
    /** @type {Record<string, number>} */
    const avg = {};
    for (const k of Object.keys(FLOORS_HZ)) avg[k] = this.window.reduce((a, w) => a + w.regionsHz[k] * w.dt_s, 0) / span;
    const below = Object.keys(FLOORS_HZ).filter((k) => avg[k] < FLOORS_HZ[k]);
    if (fps >= MIN_FPS || below.length === 0) return null;
    const regions = Object.keys(FLOORS_HZ)
      .map((k) => `${NAMES[k]} ${avg[k].toFixed(0)}/s${below.includes(k) ? ` (floor ${FLOORS_HZ[k]})` : ""}`)
      .join(", ");
    return (
      `over the last ${span.toFixed(0)} s the page averaged ${fps.toFixed(0)} frames a second ` +
      `(${regions}) with the 3-D view at its lowest cap, ${this.lowestCapHz} Hz`
    );
  }
}
