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
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from core.errors import ParameterError
from core.so3 import Array, CArray

__all__ = ["CriticalPoint", "Obstacle", "critical_point", "critical_point_xz", "obstacle_name"]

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
        if not self.path:
            c, v = self.center_mm, self.velocity_mm_per_s
            return np.array([c[0] + t_s * v[0], c[1] + t_s * v[1], c[2] + t_s * v[2]])
        t = np.array([k for k, _ in self.path])
        cs = np.array([p for _, p in self.path], dtype=float)
        return np.array([np.interp(t_s, t, cs[:, i]) for i in range(3)])

    def max_speed_mm_per_s(self) -> float:
        """The fastest its centre ever moves (its velocity, or its timed path's fastest leg)."""
        if not self.path:
            return math.hypot(*self.velocity_mm_per_s)
        legs = itertools.pairwise(self.path)
        return max((math.dist(a, b) / (tb - ta) for (ta, a), (tb, b) in legs), default=0.0)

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


def obstacle_name(obstacles: Sequence[Obstacle], cp: CriticalPoint) -> str:
    """An obstacle's name for a message (its index when it has none)."""
    ob = obstacles[cp.index] if 0 <= cp.index < len(obstacles) else None
    return repr(ob.name) if ob is not None and ob.name else f"#{cp.index}"


#: below this distance (mm) from an obstacle's core the direction to it is rounding noise (the
#: backbone runs through the centre): every path then takes the same normal, +x
NORMAL_MIN_MM = 1e-6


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


def _point_core(
    P: Array, seg: Array, s_nodes: Array, ob: Obstacle, k: int, t_s: float
) -> CriticalPoint:
    """Closest point of the polyline to a circle's (x–z) or a sphere's centre."""
    c = ob.center_at(t_s)
    if ob.shape == "circle":  # x–z points as complex numbers x + i z: a handful of array ops
        Z = P[:, 0] + 1j * P[:, 2]
        Dc = Z[1:] - Z[:-1]
        Rc = (c[0] + 1j * c[2]) - Z[:-1]
        dd2 = Dc.real**2 + Dc.imag**2
        tc = np.clip((Dc.conjugate() * Rc).real / np.maximum(dd2, 1e-300), 0.0, 1.0)
        gc = tc * Dc - Rc
        d2 = gc.real**2 + gc.imag**2
        i = int(np.argmin(d2))
        dist = math.sqrt(float(d2[i]))
        g = gc[i]
        n3 = (
            np.array([g.real / dist, 0.0, g.imag / dist])
            if dist > NORMAL_MIN_MM
            else np.array([1.0, 0, 0])
        )
        surface = dist - ob.radius_mm
        point = P[i] + tc[i] * (P[i + 1] - P[i])
        return CriticalPoint(k, surface, surface * n3, float(s_nodes[i] + tc[i] * seg[i]), point)
    A = P[:-1]
    D = P[1:] - A
    R = c - A
    dd = (D * D).sum(axis=1)
    t = np.clip((R * D).sum(axis=1) / np.maximum(dd, 1e-300), 0.0, 1.0)
    gap = t[:, None] * D - R  # closest point minus centre
    dist2 = (gap * gap).sum(axis=1)
    i = int(np.argmin(dist2))
    dist = math.sqrt(float(dist2[i]))
    g = gap[i]
    n3 = g / dist if dist > NORMAL_MIN_MM else np.array([1.0, 0.0, 0.0])
    surface = dist - ob.radius_mm
    point = P[i] + t[i] * (P[i + 1] - P[i])
    return CriticalPoint(k, surface, surface * n3, float(s_nodes[i] + t[i] * seg[i]), point)


def critical_point_xz(
    Z: CArray, s_nodes_mm: Array, obstacles: Sequence[Obstacle], t_s: float
) -> CriticalPoint | None:
    """:func:`critical_point` for a planar backbone given as complex x + i z points (the loop's
    fast path): nearest node by one vectorised distance, then the exact closest point on its
    two adjacent segments in plain complex arithmetic. Capsules take the general path."""
    if not obstacles:
        return None
    best: CriticalPoint | None = None
    m = Z.shape[0]
    for k, ob in enumerate(obstacles):
        if ob.shape == "capsule":
            P = np.zeros((m, 3))
            P[:, 0] = Z.real
            P[:, 2] = Z.imag
            cp = critical_point(P, [ob], t_s, s_nodes_mm=s_nodes_mm)
            assert cp is not None
            cp = CriticalPoint(k, cp.distance_mm, cp.d0_mm, cp.s_mm, cp.point_mm)
        else:
            c3 = ob.center_at(t_s)
            c = complex(c3[0], c3[2])
            cy = 0.0 if ob.shape == "circle" else float(c3[1])
            i = int(np.argmin(np.abs(Z - c)))
            best_d2, best_p, best_s = np.inf, 0j, 0.0
            for j in (i - 1, i):
                if j < 0 or j + 1 >= m:
                    continue
                a, b = complex(Z[j]), complex(Z[j + 1])
                D = b - a
                dd = D.real * D.real + D.imag * D.imag
                t = 0.0 if dd <= 0 else ((c - a) * D.conjugate()).real / dd
                t = min(max(t, 0.0), 1.0)
                p = a + t * D
                g = p - c
                d2 = g.real * g.real + g.imag * g.imag
                if d2 < best_d2:
                    best_d2, best_p = d2, p
                    best_s = float(s_nodes_mm[j] + t * (s_nodes_mm[j + 1] - s_nodes_mm[j]))
            g = best_p - c
            dist = math.sqrt(best_d2 + cy * cy)
            n3 = (
                np.array([g.real / dist, -cy / dist, g.imag / dist])
                if dist > NORMAL_MIN_MM
                else np.array([1.0, 0.0, 0.0])
            )
            surface = dist - ob.radius_mm
            cp = CriticalPoint(
                k, surface, surface * n3, best_s, np.array([best_p.real, 0.0, best_p.imag])
            )
        if best is None or cp.distance_mm < best.distance_mm:
            best = cp
    return best


def critical_point(
    points_mm: Array,
    obstacles: Sequence[Obstacle],
    t_s: float,
    s_start_mm: float = 0.0,
    s_nodes_mm: Array | None = None,
) -> CriticalPoint | None:
    """Closest backbone point to any obstacle. ``points_mm`` (m, 3): the backbone polyline
    from base to tip; ``s_start_mm``: arc length of its first point; ``s_nodes_mm``: the arc
    length of every point when known (saves computing it from the chords)."""
    if not obstacles:
        return None
    P = np.asarray(points_mm, dtype=float)
    if s_nodes_mm is None:
        seg = np.linalg.norm(P[1:] - P[:-1], axis=1)
        s_nodes = s_start_mm + np.concatenate([[0.0], np.cumsum(seg)])
    else:
        s_nodes = np.asarray(s_nodes_mm, dtype=float)
        seg = np.diff(s_nodes)
    best: CriticalPoint | None = None
    for k, ob in enumerate(obstacles):
        if ob.shape != "capsule":  # a point core: point-to-polyline, the loop's fast path
            cp = _point_core(P, seg, s_nodes, ob, k, t_s)
            if best is None or cp.distance_mm < best.distance_mm:
                best = cp
            continue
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
        n = g / dist[i] if dist[i] > NORMAL_MIN_MM else np.array([1.0, 0.0, 0.0])
        surface = float(dist[i] - ob.radius_mm)
        if best is None or surface < best.distance_mm:
            point = P[i] + t[i] * (P[i + 1] - P[i])
            best = CriticalPoint(k, surface, surface * n, float(s_nodes[i] + t[i] * seg[i]), point)
    return best
