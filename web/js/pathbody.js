// @ts-check
// The plan's pure parts (no DOM; tests/web/pathbody.test.mjs): a drawn path as the API's
// TrajectoryBody, and which of several answers in flight may still speak.

/** ``v`` to 0.01 (mm, mm/s: the canvas's resolution is coarser; the wire carries no noise). */
export const round2 = (v) => Math.round(v * 100) / 100;

/**
 * The canvas's waypoints as the API's TrajectoryBody (PUT /api/trajectory, POST …/preview).
 * @param {number[][]} waypoints [x, z] mm
 * @param {string} kind spline | polyline
 * @param {string | number} speed mm/s, as the speed field holds it
 */
export function pathBody(waypoints, kind, speed) {
  return {
    waypoints_mm: waypoints.map(([x, z]) => [round2(x), round2(z)]),
    kind,
    speed_mm_per_s: Number(speed),
  };
}

/** Numbers requests; an answer speaks only while its request is the newest one sent. */
export class Newest {
  constructor() {
    this.seq = 0;
  }
  /** A new request's number. */
  next() {
    return ++this.seq;
  }
  /** @param {number} seq */
  isNewest(seq) {
    return seq === this.seq;
  }
}
