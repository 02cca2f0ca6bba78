// @ts-check
// A telemetry frame's plot rows (web/js/rows.js): every plot gets its row, a field absent is a
// gap (null), never a stale value or a zero.
import assert from "node:assert/strict";
import { test } from "node:test";

import { forceRows, plotRows } from "../../web/js/rows.js";
import { TELEMETRY_FIELDS } from "../../web/js/telemetry.js";

/** @type {any} */
const frame = {
  tick: 7, stamp_ns: 1, state: "running", reason: "", mode: "cl", t_run_s: 1.5, period_ms: 10.02,
  exec_ms: { read: 0.1, sense: 0.2, control: 0.3, write: 0.1 }, overruns: 0, fbg_age_ms: 1,
  pull_in_mm: [0.1, 0, 0, 0], insertion_mm: 3, feedback_mm: [0.1, 0, 0, 0, 3], tension_feedback_N: [2, 2.5, 1, 1.2],
  error_mm: [0.05, -0.02], bend_deg: [10, -5], tension_N: [2.1, 2.4, 1.1, 1.3], busy_ms: 0.4,
  tip_force_axial_N: 0.2, tip_force_axial_sigma_N: 0.05, tip_force_lateral_N: -0.1, tip_force_lateral_sigma_N: 0.02,
  strain_ue: [1, 2, 3],
};

test("each plot's row from the frame", () => {
  const rows = plotRows(frame);
  assert.deepEqual(rows.error, [0.05, -0.02]);
  assert.deepEqual(rows.dist, [null]); // no obstacle: a gap
  assert.deepEqual(rows.bend, [10, -5]);
  assert.deepEqual(rows.tension, [2, 2.5, 1, 1.2, 2.1, 2.4, 1.1, 1.3]); // measured, then commanded
  assert.deepEqual(rows.loop, [10.02, 0.4]);
  assert.deepEqual(rows.strain, [1, 2, 3]);
});

test("the force row: axial, lateral and each one's ±2σ; none without an estimate", () => {
  const [a, l, ahi, alo, lhi, llo] = forceRows(frame);
  assert.deepEqual([a, l], [0.2, -0.1]);
  assert.ok(Math.abs(ahi - 0.3) < 1e-12 && Math.abs(alo - 0.1) < 1e-12);
  assert.ok(Math.abs(lhi + 0.06) < 1e-12 && Math.abs(llo + 0.14) < 1e-12);
  assert.deepEqual(forceRows({ ...frame, tip_force_axial_N: undefined }), [null, null, null, null, null, null]);
});

test("a frame before the run (no controller): gaps, not zeros", () => {
  const idle = { ...frame, error_mm: undefined, bend_deg: undefined, tension_N: undefined };
  const rows = plotRows(idle);
  assert.deepEqual(rows.error, [null, null]);
  assert.deepEqual(rows.bend, []);
  assert.deepEqual(rows.tension, [2, 2.5, 1, 1.2]);
});

test("the generated field list holds every field the rows read", () => {
  for (const f of ["error_mm", "obstacle_distance_mm", "bend_deg", "tension_feedback_N", "tension_N", "strain_ue", "period_ms", "busy_ms"]) {
    assert.ok(TELEMETRY_FIELDS.includes(f), f);
  }
  assert.ok(Object.isFrozen(TELEMETRY_FIELDS));
});
