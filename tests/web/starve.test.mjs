// @ts-check
// The 3-D view's starvation judge (web/js/starve.js): a whole window of measured seconds, the
// page's average against its floors, a hidden or frozen tab never counted; the words say what
// was measured (issue 29's item 9: "0 frames a second for 8 s" after a background tab, a pause
// at 44 frames a second).
import assert from "node:assert/strict";
import { test } from "node:test";

import { StarveJudge, WINDOW_S } from "../../web/js/starve.js";

const sec = (frames, over = {}) => ({
  dt_s: 1,
  frames,
  visible: true,
  capHz: 4,
  regionsHz: { plots: frames * 0.5, canvas: frames * 0.3, status: frames * 0.2 },
  ...over,
});

test("starved for a whole window: paused, saying the average and the regions below their floors", () => {
  const j = new StarveJudge(4);
  for (let i = 0; i < WINDOW_S - 1; i++) assert.equal(j.add(sec(12)), null, `second ${i + 1}`);
  const why = j.add(sec(20));
  assert.ok(why, "8 s at 13 frames a second");
  assert.match(why, /over the last 8 s the page averaged 13 frames a second/);
  assert.match(why, /plots 7\/s \(floor 15\)/);
  assert.match(why, /at its lowest cap, 4 Hz/);
});

test("a hidden or frozen tab is not starvation: its stall resets the window", () => {
  const j = new StarveJudge(4);
  for (let i = 0; i < 5; i++) j.add(sec(12));
  assert.equal(j.add(sec(0, { dt_s: 9 })), null); // frozen 9 s, back: not "0 frames for 8 s"
  assert.equal(j.add(sec(0, { visible: false })), null); // hidden
  for (let i = 0; i < WINDOW_S - 1; i++) assert.equal(j.add(sec(12)), null); // a new window
  assert.ok(j.add(sec(12)));
});

test("a page at 44 frames a second is never paused, nor one whose regions keep their floors", () => {
  const j = new StarveJudge(4);
  for (let i = 0; i < 30; i++) assert.equal(j.add(sec(44)), null);
  // mostly starved but not on average over the window
  j.reset();
  for (let i = 0; i < 30; i++) assert.equal(j.add(sec(i % 2 ? 50 : 10)), null);
  // few frames, yet every region at its floor (nothing starves)
  const ok = { plots: 15, canvas: 10, status: 5 };
  j.reset();
  for (let i = 0; i < 20; i++) assert.equal(j.add(sec(27, { regionsHz: ok })), null);
});

test("the view above its lowest cap still has frames to give: not judged", () => {
  const j = new StarveJudge(4);
  for (let i = 0; i < 20; i++) assert.equal(j.add(sec(10, { capHz: 6 })), null);
  for (let i = 0; i < WINDOW_S - 1; i++) assert.equal(j.add(sec(10)), null); // from its floor on
  assert.ok(j.add(sec(10)));
});
