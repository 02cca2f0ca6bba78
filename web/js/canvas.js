// @ts-check
// The x–z drawing canvas, at true scale (one scale for both axes), base frame: x right, z up
// (along the undeflected backbone). Waypoints and obstacles are drawn and edited here; the live
// (or replayed) measured and model backbones, reference point and critical point are drawn over.

const HIT_PX = 8;

export class XZCanvas {
  constructor(canvas, callbacks) {
    this.c = canvas;
    this.cb = callbacks;
    this.ctx = canvas.getContext("2d");
    this.tool = "trajectory";
    this.enabled = false;
    this.waypoints = []; // draft, [x, z] mm
    this.preview = null; // {points_mm, ok}
    this.applied = null; // points of the applied path
    this.obstacles = {}; // id → {center_mm, radius_mm, velocity_mm_per_s, name}
    this.environment = []; // a scenario's compliant bodies (plane | circle): drawn, not edited
    this.frame = null; // newest telemetry or replay frame
    this.workspace = [];
    this.eps = 5;
    this.bounds = { x0: -120, x1: 120, z0: -10, z1: 200 };
    this.selected = null; // {kind: "wp"|"ob", id}
    this.drag = null;
    // the view: zoom (× the fit scale) about a centre (mm); the wheel zooms about the cursor, a
    // drag on empty canvas (or with the middle button, or Shift) pans, reset() fits again
    this.zoom = 1;
    this.center = null; // [x, z] mm; null: the bounds' centre
    this.dirty = true;
    canvas.tabIndex = 0;
    new ResizeObserver(() => this.resize()).observe(canvas);
    canvas.addEventListener("pointerdown", (e) => this.down(e));
    canvas.addEventListener("pointermove", (e) => this.move(e));
    canvas.addEventListener("pointerleave", () => this.cb.cursor?.(null));
    canvas.addEventListener("pointerup", (e) => this.up(e));
    canvas.addEventListener("contextmenu", (e) => this.context(e));
    canvas.addEventListener("keydown", (e) => this.key(e));
    canvas.addEventListener("wheel", (e) => this.wheel(e), { passive: false });
  }

  /** Zoom by ``factor`` about canvas px (px, py), kept under it; within 1 … 16× the fit. */
  zoomAt(factor, px, py) {
    const before = this.toMm(px, py);
    this.zoom = Math.min(Math.max(this.zoom * factor, 1), 16);
    if (this.zoom === 1) this.center = null;
    else {
      const c = this.center || this.boundsCenter();
      this.center = c;
      this.place();
      const after = this.toMm(px, py);
      this.center = [c[0] + before[0] - after[0], c[1] + before[1] - after[1]];
    }
    this.place();
  }

  /** Back to the whole workspace (zoom 1). */
  reset() {
    this.zoom = 1;
    this.center = null;
    this.place();
  }

  wheel(e) {
    e.preventDefault();
    const [px, py] = this.event(e);
    this.zoomAt(Math.exp(-e.deltaY * 0.0015), px, py);
  }

  /** The smallest spacing (mm) between waypoints a click can place at this zoom: closer, the
   * click grabs the waypoint there (its hit radius, HIT_PX). */
  get minSpacingMm() {
    return HIT_PX / this.scale;
  }

  boundsCenter() {
    const { x0, x1, z0, z1 } = this.bounds;
    return [(x0 + x1) / 2, (z0 + z1) / 2];
  }

  setWorkspace(ws) {
    this.workspace = ws.points_mm;
    this.eps = ws.avoidance_distance_mm;
    let x0 = 0, x1 = 0, z0 = 0, z1 = 0;
    for (const [x, z] of ws.points_mm) {
      x0 = Math.min(x0, x); x1 = Math.max(x1, x); z0 = Math.min(z0, z); z1 = Math.max(z1, z);
    }
    const m = 10;
    this.bounds = { x0: x0 - m, x1: x1 + m, z0: z0 - m, z1: z1 + m };
    this.resize();
  }

  resize() {
    const r = this.c.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    this.c.width = Math.max(1, Math.round(r.width * dpr));
    this.c.height = Math.max(1, Math.round(r.height * dpr));
    this.dpr = dpr;
    this.place();
  }

  /** The mm → px mapping for the canvas's size, the fit scale, the zoom and the centre. */
  place() {
    const r = this.c.getBoundingClientRect();
    const { x0, x1, z0, z1 } = this.bounds;
    const fit = Math.min(r.width / (x1 - x0), r.height / (z1 - z0)); // px per mm, both axes
    this.scale = fit * this.zoom;
    const [cx, cz] = this.center || this.boundsCenter();
    this.ox = r.width / 2 - cx * this.scale;
    this.oy = r.height / 2 + cz * this.scale;
    this.layer = null; // the grid and workspace, drawn once per size and view
    this.dirty = true;
    this.cb?.view?.(this);
  }

  /** mm (x, z) → canvas px. @param {number[]} p @returns {[number, number]} */
  toPx([x, z]) { return [this.ox + x * this.scale, this.oy - z * this.scale]; }
  toMm(px, py) { return [(px - this.ox) / this.scale, (this.oy - py) / this.scale]; }
  event(e) {
    const r = this.c.getBoundingClientRect();
    return [e.clientX - r.left, e.clientY - r.top];
  }

  /** What is under canvas px (px, py) of what ``tool`` acts on (the tool in use by default):
   * the Waypoints tool's waypoints, the Obstacles tool's obstacles (a right-click with the
   * Obstacles tool deleted a waypoint lying over the obstacle). */
  hit(px, py, tool = this.tool) {
    if (tool === "trajectory") {
      for (let i = this.waypoints.length - 1; i >= 0; i--) {
        const [wx, wy] = this.toPx(this.waypoints[i]);
        if (Math.hypot(wx - px, wy - py) <= HIT_PX) return { kind: "wp", id: i };
      }
      return null;
    }
    for (const [id, ob] of Object.entries(this.obstacles)) {
      const [cx, cy] = this.toPx(ob.center_mm);
      if (Math.hypot(cx - px, cy - py) <= ob.radius_mm * this.scale + 2) return { kind: "ob", id };
    }
    return null;
  }

  down(e) {
    const [px, py] = this.event(e);
    if (e.button === 1 || (e.button === 0 && e.shiftKey)) {
      // pan (anyone may: it changes only this page's view)
      e.preventDefault();
      this.c.setPointerCapture(e.pointerId);
      this.drag = { kind: "pan", at: [px, py], moved: false };
      return;
    }
    if (e.button !== 0) return;
    this.c.focus();
    if (!this.enabled) {
      // an observer pans its own view; a click (no drag) is refused with the reason
      this.c.setPointerCapture(e.pointerId);
      this.drag = { kind: "add-wp", from: this.toMm(px, py), moved: false, refused: true };
      return;
    }
    const h = this.hit(px, py);
    const p = this.toMm(px, py);
    this.c.setPointerCapture(e.pointerId);
    if (h) {
      this.select(h);
      this.drag = { kind: h.kind === "wp" ? "move-wp" : "move-ob", id: h.id, from: p, moved: false };
    } else if (this.tool === "trajectory") {
      this.drag = { kind: "add-wp", from: p, moved: false };
    } else {
      this.drag = { kind: "new-ob", center: p, radius: 0 };
    }
  }

  move(e) {
    const [px, py] = this.event(e);
    const p = this.toMm(px, py);
    this.cb.cursor?.(p);
    const d = this.drag;
    if (!d) return;
    if (d.kind === "pan" || (d.kind === "add-wp" && d.moved)) {
      // a drag on empty canvas with the Waypoints tool pans (it added nothing before)
      const at = d.at || this.toPx(d.from);
      if (d.kind === "add-wp") {
        d.kind = "pan";
        d.at = at;
      }
      const c = this.center || this.boundsCenter();
      this.center = [c[0] - (px - d.at[0]) / this.scale, c[1] + (py - d.at[1]) / this.scale];
      d.at = [px, py];
      d.moved = true;
      this.place();
      return;
    }
    if (d.kind === "move-wp") {
      this.waypoints[d.id] = p;
      d.moved = true;
    } else if (d.kind === "move-ob") {
      const ob = this.obstacles[d.id];
      ob.center_mm = [ob.center_mm[0] + p[0] - d.from[0], ob.center_mm[1] + p[1] - d.from[1]];
      d.from = p;
      d.moved = true;
    } else if (d.kind === "new-ob") {
      d.radius = Math.hypot(p[0] - d.center[0], p[1] - d.center[1]);
    } else if (d.kind === "add-wp" && Math.hypot(p[0] - d.from[0], p[1] - d.from[1]) * this.scale > 4) {
      d.moved = true;
    }
    this.dirty = true;
  }

  up(e) {
    const d = this.drag;
    this.drag = null;
    if (!d) return;
    const [px, py] = this.event(e);
    const p = this.toMm(px, py);
    if (d.kind === "add-wp" && !d.moved && d.refused) {
      this.cb.refused?.();
    } else if (d.kind === "add-wp" && !d.moved) {
      this.waypoints.push(p);
      this.select({ kind: "wp", id: this.waypoints.length - 1 });
      this.cb.draft?.(this.waypoints);
    } else if (d.kind === "move-wp" && d.moved) {
      this.cb.draft?.(this.waypoints);
    } else if (d.kind === "move-ob" && d.moved) {
      this.cb.moveObstacle?.(d.id, this.obstacles[d.id]);
    } else if (d.kind === "new-ob") {
      if (d.radius * this.scale < 3) this.cb.message?.("drag from the centre outward to set the obstacle's radius", true);
      else this.cb.addObstacle?.(d.center, d.radius);
    }
    this.dirty = true;
  }

  context(e) {
    e.preventDefault();
    if (!this.enabled) return;
    const [px, py] = this.event(e);
    const h = this.hit(px, py);
    if (h) this.remove(h);
  }

  key(e) {
    if ((e.key === "Delete" || e.key === "Backspace") && this.selected && this.enabled) {
      e.preventDefault();
      this.remove(this.selected);
    }
  }

  remove(h) {
    if (h.kind === "wp") {
      this.waypoints.splice(h.id, 1);
      this.cb.draft?.(this.waypoints);
    } else {
      this.cb.deleteObstacle?.(h.id);
    }
    this.select(null);
  }

  select(h) {
    this.selected = h;
    this.cb.select?.(h);
    this.dirty = true;
  }

  // --- drawing ------------------------------------------------------------------------------------
  line(points, color, width, dash = []) {
    if (!points || points.length < 2) return;
    const g = this.ctx;
    g.beginPath();
    points.forEach((p, i) => {
      const [x, y] = this.toPx(p);
      if (i === 0) g.moveTo(x, y);
      else g.lineTo(x, y);
    });
    g.strokeStyle = color;
    g.lineWidth = width;
    g.setLineDash(dash);
    g.stroke();
    g.setLineDash([]);
  }

  dot(p, r, color) {
    if (!p) return;
    const [x, y] = this.toPx(p);
    const g = this.ctx;
    g.beginPath();
    g.arc(x, y, r, 0, 2 * Math.PI);
    g.fillStyle = color;
    g.fill();
  }

  draw() {
    if (!this.dirty) return false;
    this.dirty = false;
    const g = this.ctx;
    const W = this.c.width / this.dpr, H = this.c.height / this.dpr;
    if (!this.layer) this.layer = this.staticLayer(W, H);
    g.setTransform(1, 0, 0, 1, 0, 0);
    g.clearRect(0, 0, this.c.width, this.c.height);
    g.drawImage(this.layer, 0, 0);
    g.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    const f = this.frame;
    // obstacles move with the run's time and stay where the run ended or stopped (a replayed
    // frame too: where the obstacle was then)
    const t = f ? f.t_run_s || 0 : 0;
    for (const env of this.environment) this.body(env);
    for (const [id, ob] of Object.entries(this.obstacles)) this.obstacle(id, ob, t);
    if (this.drag && this.drag.kind === "new-ob") {
      this.obstacle(null, { center_mm: this.drag.center, radius_mm: this.drag.radius, velocity_mm_per_s: [0, 0] }, 0);
    }
    this.line(this.applied, "rgba(200, 210, 225, 0.55)", 2);
    if (this.preview) this.previewLines(this.preview);
    /** @type {number[][]} */
    const labels = []; // the number labels placed so far (their boxes' centres, px)
    this.waypoints.forEach((p, i) => {
      const sel = this.selected && this.selected.kind === "wp" && this.selected.id === i;
      this.dot(p, sel ? 6 : 5, sel ? "#ffffff" : "#4cc9f0");
      const [x, y] = this.toPx(p);
      // the first of eight places around the dot whose label clears the others' (they
      // overlapped where waypoints lie close: "3 2 1" in one blur)
      const spots = [[7, -6], [7, 14], [-15, -6], [-15, 14], [-4, -10], [-4, 20], [12, 4], [-20, 4]];
      const [ox, oy] = spots.find(([dx, dy]) => labels.every(([lx, ly]) => Math.abs(lx - (x + dx)) > 11 || Math.abs(ly - (y + dy)) > 11)) || spots[0];
      labels.push([x + ox, y + oy]);
      g.fillStyle = "#cfe8ff";
      g.font = "11px system-ui";
      g.fillText(String(i + 1), x + ox, y + oy);
    });
    if (f) {
      this.line(f.model_xz, "#ff9a2e", 2);
      this.line(f.measured_xz, "#3d8cff", 3);
      if (f.critical_mm && f.d0_mm) {
        const q = [f.critical_mm[0] - f.d0_mm[0], f.critical_mm[1] - f.d0_mm[1]];
        this.line([q, f.critical_mm], "#ff4d4d", 1.5);
        this.dot(f.critical_mm, 3.5, "#ff4d4d");
      }
      this.proximity(f, W);
      this.dot(f.reference_mm, 4.5, "#3ccf6e");
      this.dot(f.tip_mm || (f.measured_xz && f.measured_xz[f.measured_xz.length - 1]), 3.5, "#9cc7ff");
    }
    this.legend(W, H);
    return true;
  }

  // The proximity cue: closer than ε, a yellow ring at the critical point and the distance in a
  // banner; in collision (d < 0), red.
  proximity(f, W) {
    const d = f.obstacle_distance_mm;
    this.cue = null; // what the banner says (read by the tests)
    if (d == null || !(d < this.eps) || !f.critical_mm) return;
    const g = this.ctx;
    const hit = d < 0;
    const color = hit ? "#ff4d4d" : "#f2c94c";
    const [x, y] = this.toPx(f.critical_mm);
    g.beginPath();
    g.arc(x, y, 11, 0, 2 * Math.PI);
    g.strokeStyle = color;
    g.lineWidth = 2.5;
    g.stroke();
    const text = hit ? `COLLISION: ${(-d).toFixed(1)} mm deep` : `proximity: d ${d.toFixed(1)} mm < ε ${this.eps} mm`;
    this.cue = text;
    g.font = "bold 12px system-ui";
    const w = g.measureText(text).width + 14;
    g.fillStyle = hit ? "rgba(92, 27, 27, 0.92)" : "rgba(77, 60, 10, 0.92)";
    const top = 22; // under the legend's line (y 14)
    g.fillRect(W / 2 - w / 2, top, w, 20);
    g.strokeStyle = color;
    g.lineWidth = 1;
    g.strokeRect(W / 2 - w / 2 + 0.5, top + 0.5, w - 1, 19);
    g.fillStyle = "#fff";
    g.fillText(text, W / 2 - w / 2 + 7, top + 14);
  }

  staticLayer(W, H) {
    const layer = document.createElement("canvas");
    layer.width = this.c.width;
    layer.height = this.c.height;
    const main = this.ctx;
    this.ctx = layer.getContext("2d");
    this.ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    this.grid(W, H);
    this.ctx.fillStyle = "rgba(140, 160, 185, 0.22)";
    for (const p of this.workspace) {
      const [x, y] = this.toPx(p);
      this.ctx.fillRect(x - 1, y - 1, 2, 2);
    }
    this.ctx = main;
    return layer;
  }

  /** A compliant body the shaft can touch (a spring's face, a disc): green-grey, hatched on
   * its inside, with its stiffness. */
  body(env) {
    const g = this.ctx;
    g.save();
    g.strokeStyle = "#8fd19e";
    g.fillStyle = "rgba(143, 209, 158, 0.16)";
    g.lineWidth = 2;
    let label;
    if (env.shape === "circle") {
      const [x, y] = this.toPx(env.center_mm);
      g.beginPath();
      g.arc(x, y, env.radius_mm * this.scale, 0, 2 * Math.PI);
      g.fill();
      g.stroke();
      label = [x, y];
    } else {
      const [px, pz] = env.point_mm, [nx, nz] = env.normal;
      const w = env.half_width_mm > 0 ? env.half_width_mm : 400;
      const a = [px + nz * w, pz - nx * w], b = [px - nz * w, pz + nx * w];
      const depth = Math.min(w, 6);
      const back = (p) => [p[0] - nx * depth, p[1] - nz * depth];
      const pts = [a, b, back(b), back(a)].map((p) => this.toPx(p));
      g.beginPath();
      pts.forEach(([x, y], i) => (i ? g.lineTo(x, y) : g.moveTo(x, y)));
      g.closePath();
      g.fill();
      g.beginPath();
      g.moveTo(...pts[0]);
      g.lineTo(...pts[1]);
      g.stroke();
      label = this.toPx([px - nx * depth, pz - nz * depth]);
    }
    g.fillStyle = "#bfe8c8";
    g.font = "10px system-ui";
    g.fillText(`${env.stiffness_N_per_mm} N/mm`, label[0] + 4, label[1] + 3);
    g.restore();
  }

  obstacle(id, ob, t) {
    const g = this.ctx;
    const v = ob.velocity_mm_per_s || [0, 0];
    const c = [ob.center_mm[0] + v[0] * t, ob.center_mm[1] + v[1] * t];
    const [x, y] = this.toPx(c);
    const r = ob.radius_mm * this.scale;
    const sel = this.selected && this.selected.kind === "ob" && this.selected.id === id;
    g.beginPath();
    g.arc(x, y, r, 0, 2 * Math.PI);
    g.fillStyle = "rgba(220, 60, 60, 0.28)";
    g.fill();
    g.strokeStyle = sel ? "#ffffff" : "#ff6b6b";
    g.lineWidth = sel ? 2 : 1.3;
    g.stroke();
    g.beginPath();
    g.arc(x, y, r + this.eps * this.scale, 0, 2 * Math.PI);
    g.setLineDash([3, 4]);
    g.strokeStyle = "rgba(242, 201, 76, 0.6)";
    g.lineWidth = 1;
    g.stroke();
    g.setLineDash([]);
    if (v[0] || v[1]) {
      const end = this.toPx([c[0] + v[0] * 3, c[1] + v[1] * 3]); // 3 s of motion
      g.beginPath();
      g.moveTo(x, y);
      g.lineTo(end[0], end[1]);
      g.strokeStyle = "#f2c94c";
      g.lineWidth = 2;
      g.stroke();
      const a = Math.atan2(end[1] - y, end[0] - x);
      g.beginPath();
      g.moveTo(end[0], end[1]);
      g.lineTo(end[0] - 8 * Math.cos(a - 0.4), end[1] - 8 * Math.sin(a - 0.4));
      g.lineTo(end[0] - 8 * Math.cos(a + 0.4), end[1] - 8 * Math.sin(a + 0.4));
      g.closePath();
      g.fillStyle = "#f2c94c";
      g.fill();
    }
    if (id) {
      g.fillStyle = "#ffb3b3";
      g.font = "11px system-ui";
      g.fillText(ob.name || id, x - r, y - r - 4);
    }
  }

  grid(W, H) {
    const g = this.ctx;
    const [xa, za] = this.toMm(0, H), [xb, zb] = this.toMm(W, 0);
    for (let step of [10, 50]) {
      g.strokeStyle = step === 10 ? "rgba(60, 80, 100, 0.25)" : "rgba(80, 105, 130, 0.45)";
      g.lineWidth = 1;
      g.beginPath();
      for (let x = Math.ceil(xa / step) * step; x <= xb; x += step) {
        const [px] = this.toPx([x, 0]);
        g.moveTo(px, 0);
        g.lineTo(px, H);
      }
      for (let z = Math.ceil(za / step) * step; z <= zb; z += step) {
        const [, py] = this.toPx([0, z]);
        g.moveTo(0, py);
        g.lineTo(W, py);
      }
      g.stroke();
    }
    // base and the insertion axis
    const [bx, by] = this.toPx([0, 0]);
    g.fillStyle = "#8a9bb0";
    g.fillRect(bx - 12, by, 24, 5);
    g.fillStyle = "#8a9bb0";
    g.font = "10.5px system-ui";
    g.fillText("base", bx + 15, by + 5);
    for (let x = Math.ceil(xa / 50) * 50; x <= xb; x += 50) {
      const [px] = this.toPx([x, 0]);
      g.fillText(`${x}`, px + 2, H - 4);
    }
    for (let z = Math.ceil(za / 50) * 50; z <= zb; z += 50) {
      const [, py] = this.toPx([0, z]);
      g.fillText(`${z}`, 3, py - 2);
    }
  }

  // the path as the server sampled it: blue where a continuous joint motion follows it, red
  // from where it breaks (or all red when it cannot be drawn at all); the tip path the
  // preview on the model predicts, thin green
  previewLines(p) {
    const pts = p.points_mm || [];
    const s = p.s_mm || [];
    const cut = p.ok ? pts.length : p.fail_s_mm != null && s.length ? s.findIndex((v) => v >= p.fail_s_mm) : 0;
    const k = cut < 0 ? pts.length : cut;
    if (k > 1) this.line(pts.slice(0, k), "#4cc9f0", 1.5, [6, 4]);
    if (k < pts.length) this.line(pts.slice(Math.max(k - 1, 0)), "#ff6b6b", 2, [6, 4]);
    if (p.predicted_xz_mm) this.line(p.predicted_xz_mm, "rgba(60, 207, 110, 0.8)", 1);
  }

  legend(W, H) {
    const g = this.ctx;
    const items = [["measured (FBG)", "#3d8cff"], ["model", "#ff9a2e"], ["reference", "#3ccf6e"], ["path", "#4cc9f0"]];
    g.font = "10.5px system-ui";
    let x = W - 8;
    for (const [label, color] of items.reverse()) {
      const w = g.measureText(label).width;
      x -= w;
      g.fillStyle = "#c6d0db";
      g.fillText(label, x, 14);
      x -= 14;
      g.fillStyle = color;
      g.fillRect(x, 9, 10, 3);
      x -= 10;
    }
    // scale bar: 10 mm
    const px = 10 * this.scale;
    g.fillStyle = "#c6d0db";
    g.fillRect(W - 12 - px, H - 24, px, 2);
    g.fillText("10 mm", W - 12 - px - 36, H - 20);
  }
}
