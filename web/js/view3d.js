// @ts-check
// The embedded 3-D view's pacing (same origin: it comes through /viser/), and its pause on a
// starved page. The page gives it its stats, the Space handler and the event log.

import { $ } from "./dom.js";
import { StarveJudge } from "./starve.js";

// The embedded 3-D view (same origin: it comes through /viser/) renders on its own window's
// requestAnimationFrame, and in software rendering its frames are the page's: at 11 page frames a
// second the canvas and the status bar hardly got a turn. So the view's frames go through a cap:
// additive increase / multiplicative decrease on the page's own frame rate (below 40 a second
// the cap falls by a third, down to 4 Hz; above 55 it rises by 2 Hz, up to 30 Hz, the scene's
// update rate). `?view3d_hz=N` fixes it. viser's "software WebGL rendering" toast is hidden
// (that is the usual case here, and the page says how fast the view draws).
// ``?view3d_suspend=0``: never pause the 3-D view
const SUSPEND_3D = new URLSearchParams(location.search).get("view3d_suspend") !== "0";
const LOWEST_CAP_HZ = 4;
const VIEW3D_FIXED = Number(new URLSearchParams(location.search).get("view3d_hz")) || null;
export const throttle3d = {
  /** The page's parts it uses: ``stats`` (view3dHz, view3dCapHz, view3dSuspended written),
   * ``spaceStops`` (a keydown handler), ``addEvent`` (the event log). */
  page: null,
  win: null,
  capHz: VIEW3D_FIXED ? Math.min(Math.max(VIEW3D_FIXED, 1), 60) : 30,
  last: 0,
  queue: [],
  seq: 0,
  scheduled: false,
  rendered: 0,
  rendered0: 0,
  attach(win) {
    try {
      if (!win || !win.document) return;
    } catch {
      return; // not same origin: the view draws as it likes
    }
    this.win = win;
    this.queue = [];
    this.scheduled = false;
    const native = win.requestAnimationFrame.bind(win);
    win.requestAnimationFrame = (cb) => {
      const id = ++this.seq;
      this.queue.push([id, cb]);
      if (!this.scheduled) this.schedule(win, native);
      return id;
    };
    win.cancelAnimationFrame = (id) => {
      this.queue = this.queue.filter(([i]) => i !== id);
    };
    win.addEventListener("keydown", this.page.spaceStops, true); // capture: before viser sees it
    const style = win.document.createElement("style");
    style.textContent = ".mantine-Notifications-root { display: none !important; }";
    win.document.head.append(style);
  },
  schedule(win, native) {
    this.scheduled = true;
    const wait = Math.max(0, this.last + 1000 / this.capHz - performance.now());
    const go = () =>
      native((t) => {
        this.scheduled = false;
        this.last = performance.now();
        this.rendered++;
        const due = this.queue;
        this.queue = [];
        for (const [, cb] of due) {
          try {
            cb(t);
          } catch (e) {
            console.error(e);
          }
        }
        if (this.pending) {
          const still = this.still(); // right after a frame it drew: null if it drew nothing
          if (still) this.finishSuspend(still);
        }
      });
    if (wait > 1) win.setTimeout(go, wait);
    else go();
  },
  /**
   * Each second, from the page's rates: the cap follows the page's frame rate, and the judge
   * (starve.js) decides whether the view starves the page.
   * @param {number} pageFps @param {number} dt @param {{plots: number, canvas: number, status: number}} regionsHz
   */
  adapt(pageFps, dt, regionsHz) {
    if (!this.win) return;
    this.page.stats.view3dHz = (this.rendered - this.rendered0) / dt;
    this.rendered0 = this.rendered;
    this.page.stats.view3dCapHz = this.capHz;
    if (VIEW3D_FIXED) return;
    const cap = this.capHz; // the cap this second ran at
    if (pageFps < 40) this.capHz = Math.max(LOWEST_CAP_HZ, this.capHz * 0.67);
    else if (pageFps > 55) this.capHz = Math.min(30, this.capHz + 2);
    // At its lowest cap the view still costs the page its frames (viser's client handles the
    // scene's messages whether it draws or not: measured, three pages made 8–11 frames a second
    // with it, 17–23 with it unloaded). Starved a whole window, it gives way entirely: a still
    // of its last frame stays, and a click brings it back.
    const visible = document.visibilityState === "visible";
    const judged = performance.now() > this.graceUntil;
    const why = judged ? this.judge.add({ dt_s: dt, frames: pageFps * dt, visible, capHz: cap, regionsHz }) : null;
    if (why && SUSPEND_3D) this.suspend(why);
  },
  judge: new StarveJudge(LOWEST_CAP_HZ),
  graceUntil: 0,
  suspended: null, // why, while the view is suspended
  // the still: the view's canvas read right after a frame it drew (its buffer is valid then)
  still() {
    try {
      // the scene's canvas: the largest (viser keeps a 0 × 0 one too)
      const c = [...this.win.document.querySelectorAll("canvas")].sort((a, b) => b.width * b.height - a.width * a.height)[0];
      if (!c || c.width === 0 || blank(c)) return null;
      return c.toDataURL("image/jpeg", 0.8);
    } catch {
      return null;
    }
  },
  pending: null,
  /** @param {string} why what was measured */
  suspend(why) {
    if (this.pending || this.suspended) return;
    this.pending = why;
    setTimeout(() => this.pending && this.finishSuspend(null), 1500); // it drew nothing readable since
  },
  finishSuspend(still) {
    const why = this.pending;
    this.pending = null;
    const img = $("still3d");
    img.hidden = !still;
    if (still) img.src = still;
    this.suspended = why;
    this.page.stats.view3dSuspended = true;
    this.win = null;
    this.judge.reset();
    $("viser").removeAttribute("src"); // viser's client gone: its socket closes with it
    $("viser").hidden = true;
    $("paused3d").hidden = false;
    const noStill = still ? "" : " (its last frame could not be read: no still)";
    $("paused3d-why").textContent = `3-D view paused: ${why}${noStill}. The plots, the x–z canvas and STOP keep their rates.`;
    this.page.addEvent({ kind: "view", message: `3-D view paused (${why})`, severity: "info", stamp_ns: 0, utc: new Date().toISOString() });
  },
  resume(url) {
    this.suspended = null;
    this.page.stats.view3dSuspended = false;
    this.capHz = 30;
    this.judge.reset();
    this.graceUntil = performance.now() + 20_000; // it may load and settle before it is judged
    $("paused3d").hidden = true;
    $("still3d").hidden = true;
    if (url) {
      $("viser").hidden = false;
      $("viser").src = url;
    }
  },
};

/**
 * Whether a WebGL canvas's buffer reads as nothing (all black or transparent: read outside the
 * frame that drew it, the buffer is cleared; the scene's background is light).
 * @param {HTMLCanvasElement} c
 */
function blank(c) {
  const probe = document.createElement("canvas");
  probe.width = probe.height = 16;
  const g = probe.getContext("2d");
  g.drawImage(c, 0, 0, 16, 16);
  const px = g.getImageData(0, 0, 16, 16).data;
  for (let i = 0; i < px.length; i += 4) if (px[i + 3] > 0 && px[i] + px[i + 1] + px[i + 2] > 30) return false;
  return true;
}

