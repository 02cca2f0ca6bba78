"""Piecewise constant-curvature model: the unloaded baseline (paper §I, §III-B).

Tendons terminated at a segment's end load every cross-section proximal of it with the same
*body-frame* moment (eq. 28: m_i = Σ_{j≥i} M_j), so without external forces each piece between
load points bends with constant body-frame curvature κ = m / EI (eq. 34) and is an exact
circular arc. Forces are outside this model: pass them to the rigid-link or Cosserat model.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from core.errors import ParameterError
from core.loads import Loads
from core.params import Manipulator
from core.so3 import Array, exp_so3, right_jacobian

__all__ = ["ConstantCurvatureShape", "constant_curvature_shape"]


@dataclass(frozen=True)
class ConstantCurvatureShape:
    s_mm: Array
    points_mm: Array
    R_tip: Array

    @property
    def p_tip_mm(self) -> Array:
        return np.asarray(self.points_mm[-1], dtype=float)


def _arc(R0: Array, p0: Array, u: Array, s: Array) -> tuple[Array, Array]:
    """Points and frames along an arc of body curvature ``u`` (1/mm) from pose (R0, p0):
    R(s) = R0 exp(s[u]x), p(s) = p0 + s R0 J_l(s u) e_z with J_l(φ) = J_r(−φ)."""
    phi = s[:, None] * u[None, :]
    Jl = right_jacobian(-phi)
    pts = p0 + s[:, None] * (R0 @ Jl[:, :, 2].T).T
    return pts, exp_so3(phi)


def constant_curvature_shape(
    manip: Manipulator, loads: Loads, samples_per_mm: float = 1.0
) -> ConstantCurvatureShape:
    """Backbone under moments only, as constant-curvature arcs between load points."""
    L = manip.length_mm
    loads.validated(L)
    if loads.forces:
        raise ParameterError(
            "forces",
            "the constant-curvature model takes no external forces; use the rigid-link or "
            "Cosserat model",
        )
    ends = np.array(manip.segment_ends_mm)
    ei = np.array(manip.segment_bending_stiffness_Nmm2())
    breaks = sorted({0.0, L, *ends.tolist(), *(m.s_mm for m in loads.moments)})
    R = np.eye(3)
    p = np.zeros(3)
    all_s = [np.array([0.0])]
    all_p = [p[None, :]]
    for s0, s1 in itertools.pairwise(breaks):
        mid = 0.5 * (s0 + s1)
        m_body = (
            np.sum([np.asarray(m.body_Nmm, float) for m in loads.moments if m.s_mm > mid], axis=0)
            if any(m.s_mm > mid for m in loads.moments)
            else np.zeros(3)
        )
        k = min(int(np.searchsorted(ends, mid)), len(ei) - 1)
        u = np.array([m_body[0], m_body[1], 0.0]) / ei[k]
        n = max(1, int(np.ceil((s1 - s0) * samples_per_mm)))
        ss = np.linspace(0.0, s1 - s0, n + 1)[1:]
        pts, Rs = _arc(R, p, u, ss)
        all_s.append(s0 + ss)
        all_p.append(pts)
        R = R @ Rs[-1]
        p = pts[-1]
    return ConstantCurvatureShape(np.concatenate(all_s), np.vstack(all_p), R)
