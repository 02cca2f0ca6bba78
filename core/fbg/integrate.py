"""Backbone shape from per-station curvature: interpolation along s, then integration (§IV).

Two integrations, both vectorised over samples:

* :func:`integrate_frames` (default): the body frame is carried along the backbone,
  ``R' = R [κ]×``, ``p' = R e_z``, step by step with the curvature at each step's midpoint
  (an exact circular arc per step: the rotation by ``exp(h κ)``, the chord in closed form).
  This is a proper rotation integration: it stays right when the bending direction turns
  along the backbone (3-D shapes).
* :func:`integrate_paper` (eqs. 38–40): the bend angle θ(s) = ∫κ ds (eq. 39) with the bending
  direction φ(s), tangent t = (sinθ cosφ, sinθ sinφ, cosθ) (eq. 38) and r = ∫t ds by the
  trapezoidal rule (eq. 40). The curvature is integrated as the vector (κ_y, −κ_x) (the bend
  direction in the x–y plane times |κ|), so an S-shape (φ jumping by π where κ passes zero)
  is handled; but the frame's rotation is not tracked, so it is exact only for planar shapes.

Interpolation (``ShapeSensing.interpolation``), of each curvature component, over the valid
stations only:

* ``"segment"`` (default): piecewise linear within each segment, extrapolated linearly to the
  segment's ends from its own stations; curvature may jump at a segment end (tendons end there).
  Exact for the tendon moments plus a tip force of a small deflection (moment linear in s).
* ``"linear"``: piecewise linear over all stations, extrapolated linearly at both ends.
* ``"cubic"``: natural cubic spline over all stations (linear with two, constant with one).

Every interpolation is linear in the station values, so each is a weight matrix (grid × valid
stations), computed once per pattern of valid stations and cached.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from core.params import Manipulator
from core.so3 import Array, cumulative_product, exp_so3, inplane_exp

__all__ = ["BackboneGrid", "ShapeEstimate", "arc_chain", "integrate_frames", "integrate_paper"]

_CHUNK = 1024  # samples integrated at once (bounds memory: chunk × steps × 3 × 3)


@dataclass(frozen=True)
class ShapeEstimate:
    """Reconstructed backbones, base frame, mm. N samples × (G + 1) nodes."""

    s_mm: Array  # (G + 1,)
    points_mm: Array  # (N, G + 1, 3)
    R_tip: Array  # (N, 3, 3)

    @property
    def p_tip_mm(self) -> Array:
        return np.asarray(self.points_mm[:, -1], dtype=float)

    @property
    def T_base_tip(self) -> Array:
        N = self.points_mm.shape[0]
        T = np.tile(np.eye(4), (N, 1, 1))
        T[:, :3, :3] = self.R_tip
        T[:, :3, 3] = self.p_tip_mm
        return T


class BackboneGrid:
    """Integration nodes along the backbone (segment ends always nodes) and the interpolation
    weights from station curvatures to step midpoints."""

    def __init__(self, manip: Manipulator, step_mm: float | None = None, kind: str | None = None):
        sensing = manip.sensing
        self.step_mm = float(step_mm if step_mm is not None else sensing.step_mm)
        self.kind = kind if kind is not None else sensing.interpolation
        if self.kind not in ("segment", "linear", "cubic"):
            raise ValueError(f"unknown interpolation {self.kind!r}")
        nodes = [0.0]
        start = 0.0
        self.segment_bounds = []
        for end in manip.segment_ends_mm:
            n = max(1, int(np.ceil((end - start) / self.step_mm - 1e-9)))
            nodes.extend(np.linspace(start, end, n + 1)[1:])
            self.segment_bounds.append((start, end))
            start = end
        self.s_nodes = np.array(nodes)
        self.h = np.diff(self.s_nodes)
        self.s_mid = 0.5 * (self.s_nodes[1:] + self.s_nodes[:-1])
        self.stations_mm = np.asarray(manip.fbg.stations_mm, dtype=float)
        self._cache: dict[bytes, Array] = {}

    def weights(self, valid: NDArray[np.bool_]) -> Array:
        """(G, S) weights: midpoint curvature = W @ station curvature; columns of invalid
        stations are zero. All stations invalid → all-NaN weights (no shape)."""
        valid = np.asarray(valid, dtype=bool)
        key = valid.tobytes()
        W = self._cache.get(key)
        if W is None:
            W = self._build(valid)
            self._cache[key] = W
        return W

    def _build(self, valid: NDArray[np.bool_]) -> Array:
        S = self.stations_mm.shape[0]
        W = np.zeros((self.s_mid.shape[0], S))
        idx = np.flatnonzero(valid)
        if idx.size == 0:
            return np.full_like(W, np.nan)
        if self.kind == "segment":
            W[:, idx] = _linear(self.s_mid, self.stations_mm[idx])
            for lo, hi in self.segment_bounds:
                mine = idx[(self.stations_mm[idx] > lo) & (self.stations_mm[idx] <= hi)]
                rows = (self.s_mid > lo) & (self.s_mid < hi)
                if mine.size:
                    W[rows] = 0.0
                    W[np.ix_(rows, mine)] = _linear(self.s_mid[rows], self.stations_mm[mine])
        elif self.kind == "linear" or idx.size < 3:
            W[:, idx] = _linear(self.s_mid, self.stations_mm[idx])
        else:
            W[:, idx] = _natural_cubic(self.s_mid, self.stations_mm[idx])
        return W

    def midpoint_curvature(self, kappa: Array, valid: NDArray[np.bool_]) -> Array:
        """(N, S, 2) station curvatures with (N, S) validity → (N, G, 2) at step midpoints."""
        N = kappa.shape[0]
        out = np.empty((N, self.s_mid.shape[0], 2))
        if N and valid.all():
            return np.asarray(self.weights(valid[0]) @ kappa, dtype=float)
        patterns, inverse = np.unique(valid, axis=0, return_inverse=True)
        for k, pattern in enumerate(patterns):
            rows = np.flatnonzero(inverse.ravel() == k)
            out[rows] = self.weights(pattern) @ np.where(pattern[:, None], kappa[rows], 0.0)
        return out


def _natural_cubic(s: Array, knots: Array) -> Array:
    """Weights of the natural cubic spline through ``knots`` (S'' = 0 at both ends), its end
    cubics extended beyond the knots. From the tridiagonal system for the knot second
    derivatives, M = A⁻¹ B y; on interval i with t = (s − x_i)/h_i:
    S = (1 − t) y_i + t y_{i+1} + h_i²/6 [((1 − t)³ − (1 − t)) M_i + (t³ − t) M_{i+1}]."""
    K = knots.shape[0]
    h = np.diff(knots)
    A = np.zeros((K, K))
    B = np.zeros((K, K))
    A[0, 0] = A[-1, -1] = 1.0
    for k in range(1, K - 1):
        A[k, k - 1], A[k, k], A[k, k + 1] = h[k - 1], 2.0 * (h[k - 1] + h[k]), h[k]
        B[k, k - 1], B[k, k], B[k, k + 1] = 6.0 / h[k - 1], -6.0 / h[k - 1] - 6.0 / h[k], 6.0 / h[k]
    M = np.linalg.solve(A, B)  # (K, K): second derivatives per unit knot value
    i = np.clip(np.searchsorted(knots, s) - 1, 0, K - 2)
    t = (s - knots[i]) / h[i]
    u = 1.0 - t
    W = (h[i] ** 2 / 6.0)[:, None] * ((u**3 - u)[:, None] * M[i] + (t**3 - t)[:, None] * M[i + 1])
    rows = np.arange(s.shape[0])
    W[rows, i] += u
    W[rows, i + 1] += t
    return np.asarray(W, dtype=float)


def _linear(s: Array, knots: Array) -> Array:
    """Weights of piecewise-linear interpolation through ``knots``, extrapolated linearly."""
    K = knots.shape[0]
    if K == 1:
        return np.ones((s.shape[0], 1))
    i = np.clip(np.searchsorted(knots, s) - 1, 0, K - 2)
    t = (s - knots[i]) / (knots[i + 1] - knots[i])
    W = np.zeros((s.shape[0], K))
    rows = np.arange(s.shape[0])
    W[rows, i] = 1.0 - t
    W[rows, i + 1] = t
    return W


def integrate_frames(grid: BackboneGrid, kappa_mid: Array, base_z_mm: float = 0.0) -> ShapeEstimate:
    """Carry the body frame base → tip: ``R_{i+1} = R_i exp(h_i κ_i)``, ``p_{i+1} = p_i + R_i
    c_i`` with the exact arc chord ``c_i = h_i (B ω_y, −B ω_x, A)`` of ω = h_i κ_i (A = sinθ/θ,
    B = (1 − cosθ)/θ², θ = |ω|). ``kappa_mid`` (N, G, 2) body curvature, 1/mm."""
    kappa_mid = np.asarray(kappa_mid, dtype=float)
    N, G = kappa_mid.shape[:2]
    points = np.empty((N, G + 1, 3))
    R_tip = np.empty((N, 3, 3))
    for lo in range(0, N, _CHUNK):
        k = kappa_mid[lo : lo + _CHUNK]
        n = k.shape[0]
        pts = points[lo : lo + n]
        pts[:, 0] = (0.0, 0.0, base_z_mm)
        if n >= G:  # many samples: step along the backbone, all samples at once
            R_tip[lo : lo + n] = _march(k, grid.h, pts)
        else:  # few samples: a doubling scan along the backbone
            rel, R_tip[lo : lo + n] = arc_chain(k * grid.h[None, :, None], grid.h)
            pts[:, 1:] = pts[:, :1] + rel[:, 1:]
    return ShapeEstimate(grid.s_nodes, points, R_tip)


def arc_chain(w: Array, h: Array) -> tuple[Array, Array]:
    """Chain of exact arcs from the origin: step i turns the body frame by the in-plane
    rotation vector ``w[..., i, :]`` (= h_i κ_i) over length ``h[i]``, its chord
    h_i (B ω_y, −B ω_x, A) in the frame before it. ``w`` (n, G, 2) → points (n, G + 1, 3)
    relative to the base, tip frames (n, 3, 3); by a doubling scan (few samples, any G)."""
    n, G = w.shape[:2]
    R_step = inplane_exp(w.reshape(-1, 2)).reshape(n, G, 3, 3)
    A, B = _arc_coefficients(w[..., 0], w[..., 1])
    chord = np.stack([B * w[..., 1], -B * w[..., 0], A], axis=-1) * h[None, :, None]
    P = np.moveaxis(cumulative_product(np.moveaxis(R_step, 1, 0), copy=False), 0, 1)
    inc = np.empty_like(chord)
    inc[:, 0] = chord[:, 0]
    inc[:, 1:] = (P[:, :-1] @ chord[:, 1:, :, None])[..., 0]
    pts = np.zeros((n, G + 1, 3))
    pts[:, 1:] = np.cumsum(inc, axis=1)
    return pts, np.asarray(P[:, -1], dtype=float)


def _arc_coefficients(x: Array, y: Array) -> tuple[Array, Array]:
    """A = sin θ / θ and B = (1 − cos θ)/θ² of the step rotation vector (x, y, 0)."""
    theta = np.hypot(x, y) + 1e-300
    half = 0.5 * theta
    return np.sin(theta) / theta, 0.5 * (np.sin(half) / half) ** 2


def _march(kappa: Array, h: Array, pts: Array) -> Array:
    """Step base → tip for n samples at once, in structure-of-arrays form (entries of R as
    length-n rows: four times faster than stacked 3 × 3 matmuls). Fills ``pts[:, 1:]``; returns
    the tip frames (n, 3, 3)."""
    n, G = kappa.shape[:2]
    x = np.ascontiguousarray((kappa[..., 0] * h).T)  # (G, n)
    y = np.ascontiguousarray((kappa[..., 1] * h).T)
    A, B = _arc_coefficients(x, y)
    Bx, By = B * x, B * y
    Rs = np.empty((G, 3, 3, n))
    Rs[:, 0, 0] = 1.0 - By * y
    Rs[:, 0, 1] = Rs[:, 1, 0] = Bx * y
    Rs[:, 0, 2] = A * y
    Rs[:, 1, 1] = 1.0 - Bx * x
    Rs[:, 1, 2] = -A * x
    Rs[:, 2, 0] = -A * y
    Rs[:, 2, 1] = A * x
    Rs[:, 2, 2] = 1.0 - Bx * x - By * y
    chord = np.stack([By, -Bx, A], axis=1) * h[:, None, None]  # (G, 3, n)
    R = np.zeros((3, 3, n))
    R[0, 0] = R[1, 1] = R[2, 2] = 1.0
    p = pts[:, 0].T.copy()  # (3, n)
    for i in range(G):
        p += (R * chord[i][None]).sum(axis=1)
        R = (R[:, :, None, :] * Rs[i][None]).sum(axis=1)
        pts[:, i + 1] = p.T
    return np.ascontiguousarray(R.transpose(2, 0, 1))


def integrate_paper(grid: BackboneGrid, kappa_mid: Array, base_z_mm: float = 0.0) -> ShapeEstimate:
    """Eqs. (38)–(40): θ(s) = ∫κ ds with direction φ(s); t from (θ, φ); r = ∫t ds (trapezoid).

    The bend vector ψ(s) = θ (cos φ, sin φ) is integrated from (κ_y, −κ_x), so t =
    (sinθ/θ ψ_x, sinθ/θ ψ_y, cosθ). Tip frame: the rotation turning e_z onto t about e_z × t.
    """
    kappa_mid = np.asarray(kappa_mid, dtype=float)
    N, G = kappa_mid.shape[:2]
    points = np.empty((N, G + 1, 3))
    R_tip = np.empty((N, 3, 3))
    for lo in range(0, N, _CHUNK):
        k = kappa_mid[lo : lo + _CHUNK]
        n = k.shape[0]
        bend = np.stack([k[..., 1], -k[..., 0]], axis=-1) * grid.h[None, :, None]
        psi = np.concatenate([np.zeros((n, 1, 2)), np.cumsum(bend, axis=1)], axis=1)
        theta = np.hypot(psi[..., 0], psi[..., 1])
        sinc = np.where(theta > 0, np.sin(theta) / np.where(theta > 0, theta, 1.0), 1.0)
        t = np.stack([sinc * psi[..., 0], sinc * psi[..., 1], np.cos(theta)], axis=-1)
        inc = 0.5 * (t[:, 1:] + t[:, :-1]) * grid.h[None, :, None]
        pts = points[lo : lo + n]
        pts[:, 0] = (0.0, 0.0, base_z_mm)
        pts[:, 1:] = pts[:, :1] + np.cumsum(inc, axis=1)
        rotvec = np.stack([-psi[:, -1, 1], psi[:, -1, 0], np.zeros(n)], axis=-1)
        R_tip[lo : lo + n] = exp_so3(rotvec)
    return ShapeEstimate(grid.s_nodes, points, R_tip)
