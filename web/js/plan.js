// @ts-check
// The x–z canvas and the plan on it: the drawn path (previewed as it is drawn, applied), the
// obstacles (added, moved, given a velocity, deleted) and the plan as the server holds it.

import { refreshButtons, whyNot } from "./controls.js";
import { $, all } from "./dom.js";
import { Newest, pathBody, round2 } from "./pathbody.js";
import { canvas } from "./sheet.js";
import { api, drawMsg, iControl, run, showRefusal, ui } from "./state.js";

let previewTimer = null;
// what the canvas's gestures do (the plan's: previews, obstacles)
canvas.cb = {
  // the pointer's position over the canvas (null: it left)
  cursor: (p) => ($("cursor").textContent = p ? `x ${p[0].toFixed(1)}  z ${p[1].toFixed(1)} mm` : ""),
  refused: () => drawMsg(whyNot() || "drawing is disabled", "error"),
  message: (text, bad) => drawMsg(text, bad ? "error" : ""),
  draft: () => {
    notice = "";
    clearTimeout(previewTimer);
    previewTimer = setTimeout(preview, 200);
  },
  addObstacle: (center, r) => addObstacle(center, r),
  moveObstacle: (id, ob) => moveObstacle(id, ob),
  deleteObstacle: (id) => deleteObstacle(id),
  select: (h) => showObstacleEditor(h),
  // the view's zoom and the closest two waypoints can be placed at it (closer, a click grabs
  // the one there): zoom in to place them closer
  view: (c) => {
    $("zoom").textContent = `${c.zoom.toFixed(1)}× · ≥ ${c.minSpacingMm.toFixed(1)} mm`;
    $("zoom").title = `zoom ${c.zoom.toFixed(1)}×: waypoints can be placed ${c.minSpacingMm.toFixed(1)} mm apart or more (closer, a click grabs the one there: zoom in to place them closer) · wheel: zoom about the cursor · drag on empty canvas (Waypoints), Shift-drag or the middle button: pan`;
    $("fit").disabled = c.zoom === 1;
  },
};
$("fit").onclick = () => canvas.reset();

const trajectoryBody = () => pathBody(canvas.waypoints, $("kind").value, $("speed").value);

// Previews and Apply answer out of order on a busy server: only the answer to the newest
// request speaks (a late preview must not say "Apply to send" over "path applied").
const requests = new Newest();
// a confirmation the draft's messages keep in front of them until the draft changes (the
// controller's Set: a preview asked for before it must not hide that it was set)
let notice = "";
const say = (text, kind) => drawMsg(notice ? `${notice} · ${text}` : text, kind);

/**
 * The controller changed (K, v_m, ε): the draft's prediction was made with the old one, so a
 * preview still on its way is dropped and the draft is previewed again; the confirmation stays
 * in front of the draft's message until the draft changes.
 * @param {string} confirmation
 */
export function controllerChanged(confirmation) {
  notice = confirmation;
  requests.next();
  drawMsg(confirmation, "ok");
  if (canvas.waypoints.length >= 2) preview();
}

async function preview() {
  const seq = requests.next();
  if (canvas.waypoints.length < 2) {
    canvas.preview = null;
    canvas.dirty = true;
    say(canvas.waypoints.length ? "add a second waypoint for a path" : "click to add waypoints");
    return;
  }
  const res = await run(() => api.post("/trajectory/preview", trajectoryBody()), (text) => requests.isNewest(seq) && say(text, "error"));
  if (!res || !requests.isNewest(seq)) return;
  canvas.preview = res;
  canvas.dirty = true;
  const pred = res.predicted_max_error_mm;
  const predText = pred == null ? "" : `, predicted max error ${pred.toFixed(2)} mm`;
  if (res.ok) say(`path ${res.length_mm.toFixed(1)} mm, ${res.duration_s.toFixed(1)} s at ${$("speed").value} mm/s${predText} — Apply to send`, "ok");
  else say(res.error, "error");
}

// Apply's testbed preview as it goes (GET /api/trajectory/check, polled while Apply waits):
// how much of the run it has simulated, and Cancel (DELETE: nothing is applied)
let checkTimer = null;
const bar = /** @type {HTMLProgressElement} */ (document.getElementById("apply-progress"));
function watchCheck(on) {
  clearInterval(checkTimer);
  $("apply-check").hidden = !on;
  if (!on) return;
  bar.value = 0;
  $("apply-progress-text").textContent = "";
  checkTimer = setInterval(async () => {
    const c = await api.get("/trajectory/check").catch(() => null);
    if (!c || !c.active) return;
    bar.value = c.of_s > 0 ? c.done_s / c.of_s : 0;
    $("apply-progress-text").textContent = `${c.what}: ${c.done_s.toFixed(1)} of ${c.of_s.toFixed(1)} s simulated (${c.elapsed_s.toFixed(1)} s)${c.cancelling ? " · cancelling…" : ""}`;
  }, 250);
}
$("apply-cancel").onclick = () => run(() => api.del("/trajectory/check"), drawMsg);

async function applyPath() {
  if (canvas.waypoints.length < 2) return drawMsg("draw at least two waypoints first", "error");
  const seq = requests.next();
  const body = trajectoryBody();
  const key = JSON.stringify(body);
  // the answer belongs to the path sent: drawn on it however late it comes (a preview asked
  // for meanwhile does not silence it), unless the draft has changed since
  const same = () => JSON.stringify(trajectoryBody()) === key;
  notice = "";
  showRefusal(null); // the next Apply: the last refusal is answered by this one
  drawMsg("checking the run on the testbed's friction model…");
  watchCheck(true);
  const res = await run(async () => {
    try {
      return await api.put("/trajectory", body);
    } catch (e) {
      // refused where along the path: draw it red from there, as a failed preview is
      const failS = e?.data?.fail_s_mm;
      if (same() && failS != null && canvas.preview) {
        canvas.preview = { ...canvas.preview, ok: false, fail_s_mm: failS };
        canvas.dirty = true;
      }
      throw e;
    } finally {
      watchCheck(false);
    }
  }, (text) => {
    showRefusal("apply", same() ? text : `${text} (the path as it was when Apply was pressed)`);
    if (requests.isNewest(seq) || same()) drawMsg(text, "error");
  });
  if (!res) return;
  if (!same() && !requests.isNewest(seq)) {
    // applied, but the draft has moved on: the canvas shows the applied path from the plan
    syncPlan(true);
    refreshButtons();
    return drawMsg("the path as it was when Apply was pressed is applied (the draft has changed since)", "ok");
  }
  canvas.applied = canvas.preview?.points_mm ?? canvas.waypoints.slice();
  refreshButtons(); // Arm is possible now
  const pred = res.data.predicted_max_error_mm;
  const predText = pred == null ? "" : `, predicted max error ${pred.toFixed(2)} mm`;
  drawMsg(`path applied: ${res.data.length_mm.toFixed(1)} mm, ${res.data.duration_s.toFixed(1)} s${predText}`, "ok");
  syncPlan(true);
}

async function addObstacle(center, r) {
  const body = { center_mm: center.map(round2), radius_mm: round2(r), velocity_mm_per_s: [0, 0] };
  const res = await run(() => api.post("/obstacles", body), drawMsg);
  if (res) drawMsg(`obstacle ${res.id} added (r = ${r.toFixed(1)} mm)`, "ok");
  syncPlan();
}
async function moveObstacle(id, ob, what = "moved") {
  const body = { ...ob, center_mm: ob.center_mm.map(round2) };
  const res = await run(() => api.put(`/obstacles/${id}`, body), drawMsg);
  if (res && what === "moved") drawMsg(`obstacle ${id} moved to (${body.center_mm.join(", ")}) mm`, "ok");
  else if (res) drawMsg(`obstacle ${id}: velocity (${body.velocity_mm_per_s.join(", ")}) mm/s`, "ok");
  syncPlan();
}
async function deleteObstacle(id) {
  const res = await run(() => api.del(`/obstacles/${id}`), drawMsg);
  if (res) drawMsg(`obstacle ${id} deleted`, "ok");
  $("obstacle-edit").hidden = true;
  syncPlan();
}
function showObstacleEditor(h) {
  const box = $("obstacle-edit");
  if (!h || h.kind !== "ob" || !canvas.obstacles[h.id]) {
    box.hidden = true;
    return;
  }
  const ob = canvas.obstacles[h.id];
  box.hidden = false;
  box.dataset.id = h.id;
  $("ob-name").textContent = `${ob.name || h.id}: r ${ob.radius_mm.toFixed(1)} mm`;
  $("ob-name").title = $("ob-name").textContent;
  $("ob-vx").value = ob.velocity_mm_per_s[0];
  $("ob-vz").value = ob.velocity_mm_per_s[1];
}

// Armed: the applied path is what runs, so a draft drawn since (refused, or not applied) and a
// refusal go; the canvas shows the path that runs.
document.addEventListener("tendril:armed", () => {
  showRefusal(null);
  syncPlan(true, true);
});
$("refusal-close").onclick = () => showRefusal(null);

// The plan as the server holds it (every client sees the controller's trajectory and obstacles);
// ``revert``: the draft goes back to the applied path even for the controller.
export async function syncPlan(force = false, revert = false) {
  const [traj, obs] = await Promise.all([api.get("/trajectory").catch(() => null), api.get("/obstacles").catch(() => null)]);
  if (!traj || !obs) return;
  if (ui.replay) return; // the canvas shows the replayed session's plan (replay.js); its exit syncs
  if (!canvas.drag) canvas.obstacles = structuredClone(obs.obstacles);
  canvas.environment = obs.environment || [];
  const editing = $("obstacle-edit").dataset.id;
  if (!$("obstacle-edit").hidden && !(editing in obs.obstacles)) $("obstacle-edit").hidden = true; // its obstacle is gone
  const key = JSON.stringify(traj.trajectory);
  if (key !== ui.planKey || force) {
    ui.planKey = key;
    const t = traj.trajectory;
    if (t) {
      const res = await api
        .post("/trajectory/preview", { waypoints_mm: t.waypoints_mm, kind: t.type, speed_mm_per_s: t.speed_mm_per_s, dwell_s: t.dwell_s })
        .catch(() => null);
      canvas.applied = res ? res.points_mm : t.waypoints_mm;
      if (!iControl() || canvas.waypoints.length === 0 || revert) {
        canvas.waypoints = t.waypoints_mm.map((p) => p.slice());
        canvas.preview = null;
        $("kind").value = t.type;
        $("speed").value = t.speed_mm_per_s;
      }
    } else {
      canvas.applied = null;
    }
  }
  canvas.dirty = true;
}

for (const b of all("[data-tool]")) {
  b.onclick = () => {
    canvas.tool = b.dataset.tool;
    for (const o of all("[data-tool]")) o.classList.toggle("on", o === b);
  };
}
$("kind").onchange = $("speed").onchange = () => {
  notice = "";
  preview();
};
$("apply").onclick = applyPath;
$("clear").onclick = () => {
  canvas.waypoints = [];
  canvas.preview = null;
  canvas.dirty = true;
  drawMsg("click to add waypoints");
};
$("ob-apply").onclick = () => {
  const id = $("obstacle-edit").dataset.id;
  const ob = canvas.obstacles[id];
  if (ob) moveObstacle(id, { ...ob, velocity_mm_per_s: [Number($("ob-vx").value), Number($("ob-vz").value)] }, "velocity");
};
$("ob-delete").onclick = () => deleteObstacle($("obstacle-edit").dataset.id);

