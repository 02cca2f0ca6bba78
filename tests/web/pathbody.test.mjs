// @ts-check
// The plan's pure parts (web/js/pathbody.js): a drawn path as the API's body, and the newest
// request's answer the only one that speaks.
import assert from "node:assert/strict";
import { test } from "node:test";

import { Newest, pathBody, round2 } from "../../web/js/pathbody.js";

test("a drawn path as the TrajectoryBody: waypoints to 0.01 mm, the speed a number", () => {
  const body = pathBody([[1.23456, 159.999], [-40.004, 20.006]], "polyline", "7.5");
  assert.deepEqual(body, { waypoints_mm: [[1.23, 160], [-40, 20.01]], kind: "polyline", speed_mm_per_s: 7.5 });
  assert.equal(round2(-0.004), -0);
});

test("answers out of order: only the newest request's speaks", () => {
  const req = new Newest();
  const preview = req.next();
  const apply = req.next();
  assert.equal(req.isNewest(preview), false); // the preview came back late: silent
  assert.equal(req.isNewest(apply), true);
});
