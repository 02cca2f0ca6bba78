"""Reference trajectories for the tip: polyline, circular arc, Catmull–Rom spline.

A path is sampled densely (0.05 mm) and timed at constant speed along its arc length (the
paper's 5 mm/s, §VI-C), with a dwell at the start and at the end: the reference x_d(t) and its
velocity ẋ_d(t) of eq. (16). Points are (x, y, z) in mm in the base frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from core.errors import ParameterError
from core.so3 import Array

__all__ = ["KINDS", "TimedPath", "arc_points", "catmull_rom", "timed_path", "with_lead_in"]

KINDS = ("polyline", "spline", "arc")
_SAMPLE_MM = 0.05
_MAX_LENGTH_MM = 10_000.0  # 10 m: any longer is an input error, not a trajectory


def catmull_rom(waypoints: Array, samples_per_span: int = 200) -> Array:
    """Centripetal Catmull–Rom spline through every waypoint (no cusps or self-loops), the ends
    extended by mirrored points. A waypoint repeated in a row counts once (a span of zero
    length has no parameter: its division made NaN points, found by the operator fuzz)."""
    P = np.asarray(waypoints, dtype=float)
    if len(P) > 1:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-9])
        P = P[keep]
    if len(P) < 3:
        return P
    ext = np.vstack([2 * P[0] - P[1], P, 2 * P[-1] - P[-2]])
    out = [P[:1]]
    for i in range(1, len(ext) - 2):
        p0, p1, p2, p3 = ext[i - 1 : i + 3]
        t0 = 0.0
        t1 = t0 + np.linalg.norm(p1 - p0) ** 0.5
        t2 = t1 + np.linalg.norm(p2 - p1) ** 0.5
        t3 = t2 + np.linalg.norm(p3 - p2) ** 0.5
        t = np.linspace(t1, t2, samples_per_span + 1)[1:, None]
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        out.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    return np.vstack(out)


def arc_points(
    center_mm: Sequence[float], radius_mm: float, start_deg: float, end_deg: float
) -> Array:
    """A circular arc in the x–z plane: angle measured from +z toward +x (the tip's usual
    heading), so ``start_deg = 0`` is the point straight above the centre."""
    n = max(2, int(abs(np.radians(end_deg - start_deg)) * radius_mm / _SAMPLE_MM) + 1)
    a = np.radians(np.linspace(start_deg, end_deg, n))
    c = np.asarray(center_mm, dtype=float)
    return np.stack(
        [c[0] + radius_mm * np.sin(a), np.full(n, c[1]), c[2] + radius_mm * np.cos(a)], 1
    )


@dataclass(frozen=True)
class TimedPath:
    """Constant-speed timing of a dense path, with dwells."""

    points_mm: Array  # (m, 3) dense samples
    s_mm: Array  # (m,) arc length of each
    speed_mm_per_s: float
    dwell_start_s: float
    dwell_end_s: float

    @property
    def length_mm(self) -> float:
        return float(self.s_mm[-1])

    @property
    def duration_s(self) -> float:
        return self.dwell_start_s + self.length_mm / self.speed_mm_per_s + self.dwell_end_s

    def s_at(self, t_s: float) -> float:
        """Arc length of the reference at time t (0 during the first dwell, L after)."""
        return min(max(self.speed_mm_per_s * (t_s - self.dwell_start_s), 0.0), self.length_mm)

    def at_many(self, t_s: Array) -> tuple[Array, Array]:
        """:meth:`at` for many times at once: positions and velocities (k, 3)."""
        s_raw = self.speed_mm_per_s * (np.asarray(t_s, dtype=float) - self.dwell_start_s)
        moving = (s_raw > 0.0) & (s_raw < self.length_mm)
        s = np.clip(s_raw, 0.0, self.length_mm)
        i = np.clip(np.searchsorted(self.s_mm, s) - 1, 0, len(self.s_mm) - 2)
        seg = self.points_mm[i + 1] - self.points_mm[i]
        ds = (self.s_mm[i + 1] - self.s_mm[i])[:, None]
        x = self.points_mm[i] + (s - self.s_mm[i])[:, None] / ds * seg
        v = np.where(moving[:, None], seg / ds * self.speed_mm_per_s, 0.0)
        return x, v

    def at(self, t_s: float) -> tuple[Array, Array]:
        """Reference position and velocity at time t."""
        s = self.speed_mm_per_s * (t_s - self.dwell_start_s)
        moving = 0.0 < s < self.length_mm
        s = min(max(s, 0.0), self.length_mm)
        i = int(np.clip(np.searchsorted(self.s_mm, s) - 1, 0, len(self.s_mm) - 2))
        seg = self.points_mm[i + 1] - self.points_mm[i]
        ds = self.s_mm[i + 1] - self.s_mm[i]
        x = self.points_mm[i] + (s - self.s_mm[i]) / ds * seg
        v = seg / ds * self.speed_mm_per_s if moving else np.zeros(3)
        return x, v


def timed_path(
    kind: str,
    points_mm: Array,
    speed_mm_per_s: float = 5.0,
    dwell_s: tuple[float, float] = (1.0, 1.0),
) -> TimedPath:
    """Time a polyline or spline through ``points_mm`` (or an already-dense arc)."""
    if kind not in KINDS:
        raise ParameterError("type", f"must be one of {', '.join(KINDS)}, got {kind!r}")
    P = np.asarray(points_mm, dtype=float)
    if kind == "spline":
        P = catmull_rom(P)
    # resample densely so that timing is uniform in arc length
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    P = P[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    if s[-1] <= 0.0:
        raise ParameterError("waypoints_mm", "the path has zero length")
    if s[-1] > _MAX_LENGTH_MM:
        raise ParameterError(
            "waypoints_mm", f"the path is {s[-1]:.3g} mm long (at most {_MAX_LENGTH_MM:g} mm)"
        )
    n = max(2, int(s[-1] / _SAMPLE_MM) + 1)
    s_new = np.linspace(0.0, s[-1], n)
    dense = np.stack([np.interp(s_new, s, P[:, i]) for i in range(3)], axis=1)
    s_dense = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    return TimedPath(dense, s_dense, float(speed_mm_per_s), float(dwell_s[0]), float(dwell_s[1]))


def with_lead_in(path: TimedPath, start_mm: Array, tolerance_mm: float = 0.5) -> TimedPath:
    """``path`` preceded by a straight line from ``start_mm`` (the tip at the start pose) to its
    first point, at the path's speed, when the two are more than ``tolerance_mm`` apart: the
    operator may draw a path anywhere, and the tip has to get there continuously."""
    start = np.asarray(start_mm, dtype=float)
    gap = float(np.linalg.norm(path.points_mm[0] - start))
    if gap <= tolerance_mm:
        return path
    n = max(2, int(gap / _SAMPLE_MM) + 1)
    line = start + np.linspace(0.0, 1.0, n)[:, None] * (path.points_mm[0] - start)
    pts = np.vstack([line[:-1], path.points_mm])
    s = np.concatenate([np.linspace(0.0, gap, n)[:-1], gap + path.s_mm])
    return TimedPath(pts, s, path.speed_mm_per_s, path.dwell_start_s, path.dwell_end_s)
