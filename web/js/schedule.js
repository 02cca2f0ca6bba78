// @ts-check
// The redraw scheduler's choice (pure: no DOM; frames.js runs it each animation frame,
// tests/web/schedule.test.mjs checks it): which region draws in this frame.

/**
 * A region of the page the scheduler draws: its target ``period`` and its ``floor`` (ms), when
 * it last drew and is next due, and whether it has anything new.
 * @typedef {object} Region
 * @property {number} period
 * @property {number} floor
 * @property {number} last
 * @property {number} next
 * @property {() => boolean} dirty
 */

/**
 * The region to draw at ``now`` (ms), or null: of the regions due (in their order) with
 * something new, the one that has waited the largest share of its floor once that share is at
 * least ``starvedShare``; otherwise the first due.
 * @template {Region} R
 * @param {R[]} regions in priority order
 * @param {number} now
 * @param {number} starvedShare
 * @returns {R | null}
 */
export function pickRegion(regions, now, starvedShare) {
  let pick = null, starved = null, worst = starvedShare;
  for (const r of regions) {
    if (now < r.next - 2 || !r.dirty()) continue;
    const waited = (now - r.last) / r.floor;
    if (waited >= worst) [starved, worst] = [r, waited];
    pick ??= r; // the first due in the order given
  }
  return starved ?? pick;
}

/**
 * ``region`` drew at ``now``: it is next due one period on (a late frame does not make it owe a
 * burst of draws: never more than one period in the past).
 * @param {Region} region
 * @param {number} now
 */
export function schedule(region, now) {
  region.last = now;
  region.next = Math.max(region.next + region.period, now - region.period);
}
