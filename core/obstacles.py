"""Obstacles and the critical point of §III-A (the backbone point closest to an obstacle).

Shapes: ``circle`` in the x–z plane (a cylinder along y: the planar testbed's obstacles),
``sphere`` and ``capsule`` (a segment with a radius) in 3-D. Each is static, moves with a constant
velocity, or follows a timed path of centres (linear between knots, held after the last).

:func:`critical_point` returns, for a backbone polyline, the closest obstacle, the distance
‖d₀‖ (negative when penetrating), d₀ as the vector from the obstacle's surface to the backbone
(eq. 41's d₀, pointing away from the obstacle), and the critical point's arc length.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from core.errors import ParameterError
from core.so3 import Array

__all__ = ["CriticalPoint", "Obstacle", "critical_point"]

SHAPES = ("circle", "sphere", "capsule")


@dataclass(frozen=True)
class Obstacle:
    """One obstacle. Points are (x, y, z) mm in the base frame (a circle's y is ignored)."""

    shape: str
    center_mm: tuple[float, float, float]
    radius_mm: float
    #: capsule only: the other end of its axis (moves with the centre)
    end_mm: tuple[float, float, float] | None = None
    velocity_mm_per_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: timed path: ((t_s, (x, y, z)), …) with increasing t; overrides the velocity
    path: tuple[tuple[float, tuple[float, float, float]], ...] = field(default=())
    name: str = ""

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ParameterError("shape", f"must be one of {', '.join(SHAPES)}, got {self.shape!r}")
        _finite_vec("center_mm", self.center_mm)
        if not (np.isfinite(self.radius_mm) and self.radius_mm > 0):
            raise ParameterError("radius_mm", f"must be > 0, got {self.radius_mm!r}")
        if self.shape == "capsule":
            if self.end_mm is None:
                raise ParameterError("end_mm", "a capsule needs the other end of its axis")
            _finite_vec("end_mm", self.end_mm)
        _finite_vec("velocity_mm_per_s", self.velocity_mm_per_s)
        times = [t for t, _ in self.path]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ParameterError("path", "times must increase")
        for i, (_, c) in enumerate(self.path):
            _finite_vec(f"path[{i}]", c)

    def center_at(self, t_s: float) -> Array:
        """Centre at time t (s since the start)."""
        if self.path:
            t = np.array([k for k, _ in self.path])
            c = np.array([v for _, v in self.path], dtype=float)
            return np.array([np.interp(t_s, t, c[:, i]) for i in range(3)])
        return np.asarray(self.center_mm, float) + t_s * np.asarray(self.velocity_mm_per_s, float)

    def velocity_at(self, t_s: float, dt_s: float = 1e-3) -> Array:
        return (self.center_at(t_s + dt_s) - self.center_at(t_s)) / dt_s

    def axis_at(self, t_s: float) -> tuple[Array, Array]:
        """The obstacle's core as a segment (a point twice for circles and spheres)."""
        c = self.center_at(t_s)
        if self.shape == "capsule":
            assert self.end_mm is not None
            return c, c + (np.asarray(self.end_mm, float) - np.asarray(self.center_mm, float))
        return c, c


def _finite_vec(name: str, v: Sequence[float]) -> None:
    if len(v) != 3 or not all(isinstance(x, int | float) and np.isfinite(x) for x in v):
        raise ParameterError(name, f"must be three finite numbers, got {v!r}")


@dataclass(frozen=True)
class CriticalPoint:
    index: int  # which obstacle
    distance_mm: float  # ‖d₀‖ minus nothing: surface distance, < 0 when penetrating
    d0_mm: Array  # (3,) from the obstacle surface to the backbone point (eq. 41)
    s_mm: float  # arc length of the critical point
    point_mm: Array  # (3,) the critical point on the backbone


def _segment_segment(P0: Array, P1: Array, Q0: Array, Q1: Array) -> tuple[Array, Array]:
    """Closest points between segments P0P1 (n of them) and one segment Q0Q1: parameters
    (t on P, u on Q) in [0, 1] (the standard clamped solution, vectorised over P)."""
    d1 = P1 - P0
    d2 = Q1 - Q0
    r = P0 - Q0
    a = np.einsum("ij,ij->i", d1, d1)
    e = float(d2 @ d2)
    f = r @ d2
    c = np.einsum("ij,ij->i", d1, r)
    if e < 1e-12:  # the obstacle's core is a point
        t = np.clip(-c / np.maximum(a, 1e-300), 0.0, 1.0)
        return t, np.zeros_like(t)
    b = d1 @ d2
    denom = a * e - b * b
    t = np.where(
        denom > 1e-12, np.clip((b * f - c * e) / np.where(denom > 1e-12, denom, 1.0), 0, 1), 0.0
    )
    u = (b * t + f) / e
    t = np.where(
        u < 0,
        np.clip(-c / np.maximum(a, 1e-300), 0, 1),
        np.where(u > 1, np.clip((b - c) / np.maximum(a, 1e-300), 0, 1), t),
    )
    u = np.clip((b * t + f) / e, 0.0, 1.0)
    return t, u


def critical_point(
    points_mm: Array, obstacles: Sequence[Obstacle], t_s: float, s_start_mm: float = 0.0
) -> CriticalPoint | None:
    """Closest backbone point to any obstacle. ``points_mm`` (m, 3): the backbone polyline
    from base to tip; ``s_start_mm``: arc length of its first point."""
    if not obstacles:
        return None
    P = np.asarray(points_mm, dtype=float)
    seg = np.linalg.norm(P[1:] - P[:-1], axis=1)
    s_nodes = s_start_mm + np.concatenate([[0.0], np.cumsum(seg)])
    best: CriticalPoint | None = None
    for k, ob in enumerate(obstacles):
        Q0, Q1 = ob.axis_at(t_s)
        A, B = P[:-1], P[1:]
        if ob.shape == "circle":  # distance in the x–z plane
            A, B = A * [1, 0, 1], B * [1, 0, 1]
            Q0, Q1 = Q0 * [1, 0, 1], Q1 * [1, 0, 1]
        t, u = _segment_segment(A, B, Q0, Q1)
        on_p = A + t[:, None] * (B - A)
        on_q = Q0 + u[:, None] * (Q1 - Q0)
        gap = on_p - on_q
        dist = np.linalg.norm(gap, axis=1)
        i = int(np.argmin(dist))
        g = gap[i]
        n = g / dist[i] if dist[i] > 1e-12 else np.array([1.0, 0.0, 0.0])
        surface = float(dist[i] - ob.radius_mm)
        if best is None or surface < best.distance_mm:
            point = P[i] + t[i] * (P[i + 1] - P[i])
            best = CriticalPoint(k, surface, surface * n, float(s_nodes[i] + t[i] * seg[i]), point)
    return best
