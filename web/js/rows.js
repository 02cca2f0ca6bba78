// @ts-check
// A telemetry frame's rows for each live plot (pure: no DOM; unit-tested by tests/web/rows.test.mjs,
// and tests/test_typedefs.py checks that it reads only fields the telemetry model has).

/** A frame's rows for each plot. @param {import("./telemetry.js").Telemetry} f */
export function plotRows(f) {
  return {
    error: f.error_mm ? f.error_mm : [null, null],
    dist: [f.obstacle_distance_mm ?? null],
    bend: f.bend_deg || [],
    tension: [...(f.tension_feedback_N || []), ...(f.tension_N || [])],
    force: forceRows(f),
    strain: f.strain_ue || [],
    loop: [f.period_ms ?? null, f.busy_ms ?? null],
  };
}
/** The force panel's row: axial, lateral, then each one's ±2σ (null where there is none). */
/** @param {import("./telemetry.js").Telemetry} f */
export function forceRows(f) {
  const a = f.tip_force_axial_N, l = f.tip_force_lateral_N;
  if (a == null || l == null) return [null, null, null, null, null, null];
  const sa = 2 * (f.tip_force_axial_sigma_N ?? 0), sl = 2 * (f.tip_force_lateral_sigma_N ?? 0);
  return [a, l, a + sa, a - sa, l + sl, l - sl];
}
