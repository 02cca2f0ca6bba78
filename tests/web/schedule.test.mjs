// @ts-check
// The redraw scheduler's choice (web/js/schedule.js): one region a frame, in priority order
// when due, a starved one first, none starved while the page has frames to give.
import assert from "node:assert/strict";
import { test } from "node:test";

import { pickRegion, schedule } from "../../web/js/schedule.js";

/** @param {string} name @param {number} period @param {number} floor */
const region = (name, period, floor, dirty = true) => ({ name, period, floor, last: 0, next: 0, count: 0, dirty: () => dirty });

test("nothing due, nothing new: no region draws", () => {
  const plots = region("plots", 25, 66.7, false);
  assert.equal(pickRegion([plots], 100, 0.6), null);
  const due = region("plots", 25, 66.7);
  due.next = 200;
  assert.equal(pickRegion([due], 100, 0.6), null); // not due before 198
  assert.equal(pickRegion([due], 198.5, 0.6), due); // 2 ms early is due
});

test("of the regions due, the first in priority order; a starved one before it", () => {
  const plots = region("plots", 25, 66.7), canvas = region("canvas", 33.3, 100);
  plots.last = canvas.last = 90;
  assert.equal(pickRegion([plots, canvas], 100, 0.6), plots);
  canvas.last = 0; // waited 100 ms of its 100 ms floor: starved
  assert.equal(pickRegion([plots, canvas], 100, 0.6), canvas);
});

test("schedule: due one period on, never owing a burst after a late frame", () => {
  const r = region("status", 125, 166.7);
  schedule(r, 10);
  assert.deepEqual([r.last, r.next], [10, 125]);
  schedule(r, 1000); // a long stall: next is not 250 (a burst of catch-up draws)
  assert.equal(r.next, 875);
});

/** Each region's draws a second at ``fps`` page frames a second (10 s simulated). */
function rates(fps) {
  const regions = [region("plots", 25, 1000 / 15), region("canvas", 1000 / 30, 100), region("status", 125, 1000 / 6)];
  const counts = [0, 0, 0];
  for (let now = 0; now < 10_000; now += 1000 / fps) {
    const r = pickRegion(regions, now, 0.6);
    if (r) {
      schedule(r, now);
      counts[regions.indexOf(r)]++;
    }
  }
  return counts.map((n) => n / 10);
}

test("at 40 frames a second every region keeps above its floor (15, 10, 6 a second)", () => {
  const [plots, canvas, status] = rates(40);
  assert.ok(plots >= 15 && canvas >= 10 && status >= 6, `rates ${[plots, canvas, status]}`);
});

test("below the floors' sum (31 a second) all three slow down together, none starves", () => {
  const [plots, canvas, status] = rates(20);
  assert.ok(plots >= 7.5 && canvas >= 5 && status >= 3, `rates ${[plots, canvas, status]}`);
});
