"""Tendon model of §III-B (eqs. 26–36): moments, tensions, tendon lengths, motor set-points.

Sign convention (physical; see the note on eq. 26). A tendon at body offset d = (d_x, d_y)
pulled with tension T ≥ 0 pulls its termination toward the base, −T e_z at d, so its moment is

    M_t = d × (−T e_z) = (−d_y T, d_x T, 0):                                 (eq. 26, sign)

a tendon at +x bends the segment toward +x (κ_y > 0), as the testbed's. The paper writes
d × (T e_z); with its own curvature sign the two agree, and eqs. 27–36 keep their form with
D_i = [−d_y …; d_x …] (2 × p). Everything here is in the body frame of each segment.

* eq. 28–29: the bending moment along segment i is m_i = Σ_{j ≥ i} D_j T_j (tendons of distal
  segments run through segment i), so with constant curvature κ_i = m_i / EI_i (eq. 34–35);
* eq. 31: a tendon's path changes by l₀ ε with ε = d_y κ_x − d_x κ_y summed over the segments it
  runs through (its *pull-in* is minus that);
* eq. 32: it stretches by T / K_t;
* eq. 36: pull-in = C_m T with C_m = Dᵀ K_m⁻¹ L D + K_t⁻¹ (L: segment lengths).

Motor set-points are tendon pull-ins in mm, relative to the straight manipulator with every
tendon at its pretension: u = C_m T − T_pre / K_t.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.errors import ParameterError
from core.params import Manipulator
from core.so3 import Array

__all__ = ["TendonModel", "TendonSolution", "dahl_slip", "guide_bounds_mm"]


@dataclass(frozen=True)
class TendonSolution:
    """Tensions and motor set-points for one set of segment bends."""

    tension_N: Array  # (p_total,)
    pull_in_mm: Array  # (p_total,) motor set-points
    segment_moment_Nmm: Array  # (n_seg, 2) M_i at each segment end (body x, y)
    saturated: bool  # a tension hit max_tension_N (clipped)
    #: largest segment-end moment the tendons cannot produce (e.g. out of the plane of an
    #: antagonistic pair), N·mm; 0 when every requested moment is realised
    unrealised_Nmm: float = 0.0

    @property
    def feasible(self) -> bool:
        return not self.saturated and self.unrealised_Nmm <= 1e-6


class TendonModel:
    """Eqs. 26–36 for one manipulator; tendons numbered segment by segment, base to tip."""

    def __init__(self, manip: Manipulator, pretension_N: float | None = None) -> None:
        self.manip = manip
        ctl = manip.control
        self.pretension_N = ctl.pretension_N if pretension_N is None else float(pretension_N)
        self.max_tension_N = ctl.max_tension_N
        self.n_seg = len(manip.segments)
        self.seg_of_tendon = np.array(
            [k for k, seg in enumerate(manip.segments) for _ in seg.tendons], dtype=int
        )
        if any(len(seg.tendons) == 0 for seg in manip.segments):
            raise ParameterError("segments", "every segment needs at least one tendon")
        pos = np.array([t.position_mm for seg in manip.segments for t in seg.tendons])
        self.d_mm = pos  # (p, 2)
        self.stiffness_N_per_mm = np.array(
            [t.stiffness_N_per_mm for seg in manip.segments for t in seg.tendons]
        )
        p = pos.shape[0]
        # D_j columns (eq. 27, physical sign): moment per unit tension of each tendon
        self.arm = np.stack([-pos[:, 1], pos[:, 0]], axis=1)  # (p, 2)
        # eq. 29: block upper-triangular coupling, m (2·n_seg) = D_full @ T
        D = np.zeros((2 * self.n_seg, p))
        for t in range(p):
            for i in range(self.seg_of_tendon[t] + 1):
                D[2 * i : 2 * i + 2, t] = self.arm[t]
        self.D_full = D
        L = np.array([s.length_mm for s in manip.segments])
        EI = np.array(manip.segment_bending_stiffness_Nmm2())
        self.length_mm = L
        self.EI_Nmm2 = EI
        Km_inv_L = np.kron(np.diag(L / EI), np.eye(2))
        # eq. 36: pull-in = C_m T
        self.C_m = D.T @ Km_inv_L @ D + np.diag(1.0 / self.stiffness_N_per_mm)
        self._pair = [self._antagonistic(k) for k in range(self.n_seg)]
        self._ei_over_l = EI / L
        self._ei_over_l_list = self._ei_over_l.tolist()
        self._C_rows = self.C_m.tolist()
        self._pre_offset = (self.pretension_N / self.stiffness_N_per_mm).tolist()
        self._pair_y = [
            (p[0], p[1], float(p[2][1]), float(np.linalg.norm(self.arm[p[0]])))
            for p in self._pair
            if p is not None
        ]

    def _antagonistic(self, k: int) -> tuple[int, int, Array] | None:
        """(i, j, unit arm) when segment k has exactly two tendons with opposite arms."""
        idx = np.flatnonzero(self.seg_of_tendon == k)
        if idx.size != 2:
            return None
        a, b = self.arm[idx[0]], self.arm[idx[1]]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if abs(a @ b + na * nb) > 1e-9 * na * nb:
            return None
        return int(idx[0]), int(idx[1]), a / na

    # -- moments -------------------------------------------------------------------------------

    def internal_moments_for_bends(self, bends_rad: Array) -> Array:
        """Bending moment m_i (n_seg, 2) along each segment for constant-curvature bends:
        m_i = EI_i θ_i / L_i (eq. 34 with κ = θ/L). ``bends_rad``: (n_seg,) planar bends about
        body y, or (n_seg, 2) bend vectors (about body x, y)."""
        b = np.asarray(bends_rad, dtype=float)
        if b.ndim == 1:
            b = np.stack([np.zeros_like(b), b], axis=1)
        return np.asarray((self.EI_Nmm2 / self.length_mm)[:, None] * b, dtype=float)

    @staticmethod
    def segment_end_moments(internal_Nmm: Array) -> Array:
        """Inverse of eq. 28: M_i = m_i − m_{i+1} (the moment each segment's tendons apply at
        its end); eq. 25 (F = Υ⁻¹ τ) gives the same for moments at the segment ends."""
        m = np.asarray(internal_Nmm, dtype=float)
        M = m.copy()
        M[:-1] -= m[1:]
        return M

    # -- tensions ------------------------------------------------------------------------------

    def tensions_for_moments(self, M_Nmm: Array) -> tuple[Array, bool]:
        """Tendon tensions ≥ pretension realising the segment-end moments M (n_seg, 2).

        An antagonistic pair in closed form (the pulling side adds |M|/d); other layouts by
        non-negative least squares. Tensions above ``max_tension_N`` are clipped (flagged)."""
        M = np.asarray(M_Nmm, dtype=float).reshape(self.n_seg, 2)
        T = np.full(self.arm.shape[0], self.pretension_N)
        for k, pair in enumerate(self._pair):
            if pair is not None:
                i, j, unit = pair
                m = float(unit @ M[k])
                d = float(np.linalg.norm(self.arm[i]))
                if m >= 0.0:
                    T[i] += m / d
                else:
                    T[j] -= m / d
            else:
                from scipy.optimize import nnls

                idx = np.flatnonzero(self.seg_of_tendon == k)
                A = self.arm[idx].T
                extra, _ = nnls(A, M[k] - A @ T[idx])
                T[idx] += extra
        saturated = bool(np.any(self.max_tension_N < T))
        return np.minimum(T, self.max_tension_N), saturated

    def pull_in_mm(self, tension_N: Array) -> Array:
        """Motor set-points (eq. 36): u = C_m T − T_pre / K_t, zero when straight at pretension."""
        T = np.asarray(tension_N, dtype=float)
        return np.asarray(self.C_m @ T - self.pretension_N / self.stiffness_N_per_mm, dtype=float)

    def for_bends(self, bends_rad: Array) -> TendonSolution:
        """Bends → moments (eqs. 25, 28, 34) → tensions → motor set-points (eq. 36)."""
        b = np.asarray(bends_rad, dtype=float)
        if b.ndim == 1 and all(p is not None for p in self._pair):
            return self._planar_pairs(b)
        M = self.segment_end_moments(self.internal_moments_for_bends(bends_rad))
        T, sat = self.tensions_for_moments(M)
        miss = 0.0
        for k in range(self.n_seg):
            idx = np.flatnonzero(self.seg_of_tendon == k)
            miss = max(miss, float(np.linalg.norm(self.arm[idx].T @ T[idx] - M[k])))
        return TendonSolution(T, self.pull_in_mm(T), M, sat, miss)

    @property
    def planar_pairs(self) -> bool:
        """Every segment an antagonistic pair: :meth:`for_planar_bends` applies."""
        return all(p is not None for p in self._pair)

    def for_planar_bends(self, bends: list[float]) -> TendonSolution:
        """:meth:`for_bends` for planar bends (a list of floats) and antagonistic pairs, in
        plain floats: the loop's fast path (same numbers)."""
        return self._planar_pairs(bends)

    def _planar_pairs(self, bends: Array | list[float]) -> TendonSolution:
        """The loop's fast path of :meth:`for_bends`: planar bends, antagonistic pairs."""
        b = bends.tolist() if isinstance(bends, np.ndarray) else bends
        m = [g * x for g, x in zip(self._ei_over_l_list, b, strict=True)]
        n = self.n_seg
        T = [self.pretension_N] * self.arm.shape[0]
        Ml = [0.0] * n
        for k in range(n):
            Mk = m[k] - (m[k + 1] if k + 1 < n else 0.0)
            Ml[k] = Mk
            i, j, uy, d = self._pair_y[k]
            mk = uy * Mk
            if mk >= 0.0:
                T[i] += mk / d
            else:
                T[j] -= mk / d
        tmax = self.max_tension_N
        saturated = max(T) > tmax
        T = [min(x, tmax) for x in T]
        u = [
            sum(c * x for c, x in zip(row, T, strict=True)) - off
            for row, off in zip(self._C_rows, self._pre_offset, strict=True)
        ]
        M = np.zeros((n, 2))
        M[:, 1] = Ml
        return TendonSolution(np.array(T), np.array(u), M, saturated)

    def planar_bends_for_pull_in(self, pull_in_mm: Array) -> Array:
        """The planar bends (rad, about body y, one per segment) whose tendon solution has the
        motor set-points ``pull_in_mm``: eq. 36 inverted (T = C_m⁻¹ (u + T_pre / K_t)), then
        eqs. 29 and 35 (θ_i = κ_i L_i). What the drives' positions say the shape is, as far as
        the model goes (the plant's friction holds it off by up to the command offset)."""
        u = np.asarray(pull_in_mm, dtype=np.float64)
        T = np.linalg.solve(self.C_m, u + self.pretension_N / self.stiffness_N_per_mm)
        kappa = self.curvature_for_tensions(np.asarray(T, dtype=np.float64))
        return np.asarray(kappa[:, 1] * self.length_mm, dtype=np.float64)

    def curvature_for_tensions(self, tension_N: Array) -> Array:
        """Constant curvature per segment (n_seg, 2) from tensions (eqs. 29, 35)."""
        m = (self.D_full @ np.asarray(tension_N, dtype=float)).reshape(self.n_seg, 2)
        return np.asarray(m / self.EI_Nmm2[:, None], dtype=float)


def guide_bounds_mm(manip: Manipulator) -> Array:
    """Arc lengths of the base, every tendon guide and every segment end (sorted, unique):
    the intervals the tendon friction acts over (``guide_spacing_mm`` per segment)."""
    bounds = {0.0}
    start = 0.0
    for seg, end in zip(manip.segments, manip.segment_ends_mm, strict=True):
        n = max(1, round((end - start) / seg.guide_spacing_mm))
        bounds.update(np.linspace(start, end, n + 1).tolist())
        start = end
    return np.array(sorted(bounds))


def dahl_slip(z: Array, du_mm: Array, reversal_mm: float) -> Array:
    """The tendons' slip direction z ∈ [−1, 1] after motor travel ``du_mm`` (Dahl:
    dz/du = (1 − z sgn u̇)/δ, exact for a piecewise-constant direction: z → sgn − (sgn − z)
    e^(−|du|/δ)); unchanged where a motor did not move."""
    du = np.asarray(du_mm, dtype=float)
    sign = np.sign(du)
    moved = sign - (sign - np.asarray(z, dtype=float)) * np.exp(-np.abs(du) / reversal_mm)
    return np.asarray(np.where(sign != 0.0, moved, z), dtype=float)
