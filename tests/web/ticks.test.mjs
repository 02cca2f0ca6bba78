// @ts-check
// The plots' y scale (web/js/ticks.js): round ticks, at least two in any range, labels with the
// decimals the step needs.
import assert from "node:assert/strict";
import { test } from "node:test";

import { niceStep, tickLabels, yTicks } from "../../web/js/ticks.js";

test("round steps: 1, 2 or 5 × 10ⁿ", () => {
  assert.deepEqual([0.3, 0.07, 1.4, 3, 7, 40].map(niceStep), [0.5, 0.1, 2, 5, 10, 50]);
});

test("a tracking-error range gets several labelled ticks, not one '0'", () => {
  const t = yTicks(-0.06, 0.04);
  assert.ok(t.length >= 3, String(t));
  assert.ok(t.every((v) => v >= -0.06 && v <= 0.04));
  const labels = tickLabels(t);
  assert.deepEqual(labels.map(Number), t); // each label is its tick, exactly (0.025 not "0.03")
  assert.ok(labels.includes("0.000") || labels.includes("0.00"), String(labels));
});

test("ticks are round and inside the range, for ranges of every size", () => {
  for (const [lo, hi] of [[0, 30], [-90, 90], [9.9, 10.1], [1520, 1580], [-2000, 40], [0.001, 0.0012]]) {
    const t = yTicks(lo, hi);
    assert.ok(t.length >= 2, `${lo} … ${hi}: ${t}`);
    assert.ok(t.every((v) => v >= lo - 1e-12 && v <= hi + 1e-12), `${lo} … ${hi}: ${t}`);
    assert.deepEqual(tickLabels(t).map(Number).map((v, i) => Math.abs(v - t[i]) < 1e-9), t.map(() => true));
    const step = t[1] - t[0];
    assert.ok(t.every((v, i) => i === 0 || Math.abs(v - t[i - 1] - step) < step * 1e-6), `${t}`);
  }
});

test("never more ticks than fit (labels that would overlap): the step grows instead", () => {
  for (const [lo, hi] of [[0, 30], [-0.06, 0.04], [2.4, 10.2]]) {
    const t = yTicks(lo, hi, 3, 3);
    assert.ok(t.length >= 2 && t.length <= 3, `${lo} … ${hi}: ${t}`);
  }
  // room for one label only: still two (a scale needs two values), not the lone "0" of before
  // (three where no round step gives exactly two: −0.2, 0, 0.2 in −0.2 … 0.25)
  for (const [lo, hi] of [[-0.06, 0.04], [-0.2, 0.25], [0, 30]]) {
    const n = yTicks(lo, hi, 3, 1).length;
    assert.ok(n >= 2 && n <= 3, `${lo} … ${hi}: ${n}`);
  }
});

test("an empty or broken range has no ticks", () => {
  assert.deepEqual(yTicks(1, 1), []);
  assert.deepEqual(yTicks(NaN, 1), []);
});
