// @ts-check
// The plots' data path (web/js/plots.js Ring): a fixed-capacity ring per plot, read as one
// contiguous slice, decimated so that the kept samples do not change as the window slides.
// Run by `./dev test` (node --test tests/web/).
import assert from "node:assert/strict";
import { test } from "node:test";

import { Ring, capacity } from "../../web/js/plots.js";

/** @param {Ring} ring @param {number} n @param {number} [from] */
function fill(ring, n, from = 0) {
  for (let i = from; i < from + n; i++) ring.push([i * 0.1, 10 * i]);
}

test("memory is bounded by the window, not by the run", () => {
  assert.equal(capacity(10), 1240); // two windows at 62 samples a second
  const ring = new Ring(capacity(10), 2);
  fill(ring, 100_000);
  assert.equal(ring.n, 1240);
  assert.equal(ring.cols[0].length, 2 * 1240); // each sample twice: no growth
  assert.equal(ring.total, 100_000);
});

test("the view is the newest samples, oldest first, after wrapping", () => {
  const ring = new Ring(4, 2);
  fill(ring, 6); // 0 … 5: the ring keeps 2 … 5
  const [t, y] = ring.view();
  assert.deepEqual([...y], [20, 30, 40, 50]);
  assert.deepEqual(
    [...t].map((x) => Math.round(x * 10)),
    [2, 3, 4, 5],
  );
  assert.deepEqual(ring.span()?.map((x) => Math.round(x * 10)), [2, 5]);
});

test("a decimated view keeps the same samples as the window slides (no shimmer)", () => {
  const ring = new Ring(100, 2);
  fill(ring, 50);
  const kept = (r) => [...r.view(3)[1]].map((v) => v / 10);
  const before = kept(ring);
  // every third global index, and the newest sample
  assert.deepEqual(before.slice(0, 4), [0, 3, 6, 9]);
  assert.equal(before.at(-1), 49);
  fill(ring, 1, 50); // one more sample: the old ones kept stay kept
  const after = kept(ring);
  assert.deepEqual(after.slice(0, -1).filter((i) => i <= 48), before.filter((i) => i % 3 === 0));
  assert.equal(after.at(-1), 50);
});

test("range finds the samples of a time window, one more either side", () => {
  const ring = new Ring(100, 2);
  fill(ring, 50); // t = 0.0 … 4.9 s
  const [a, b] = ring.range(1.0, 2.0);
  // [a, b): from the last sample before 1.0 s (offset 9) to the first at or after 2.0 s
  // (offset 20), so the line runs to the plot's edges
  assert.equal(a, 9);
  assert.equal(b, 21);
  const [t] = ring.view(1, a, b);
  assert.equal(t.length, b - a);
  assert.ok(t[0] < 1.0 && t[1] >= 1.0, `${t[0]} ${t[1]}`);
  assert.ok(t[t.length - 1] >= 2.0 && t[t.length - 2] < 2.0);
  assert.deepEqual(ring.range(-5, -1), [0, 1]); // before everything: the first sample alone
});

test("clear empties the ring; pushing again starts from nothing", () => {
  const ring = new Ring(8, 2);
  fill(ring, 5);
  ring.clear();
  assert.equal(ring.n, 0);
  assert.equal(ring.span(), null);
  fill(ring, 2, 100);
  assert.deepEqual([...ring.view()[1]], [1000, 1010]);
});
