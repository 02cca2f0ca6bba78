"""Kirchhoff (Cosserat) rod reference: the ground truth the rigid-link model is checked against.

A Kirchhoff rod is inextensible and unshearable (the special Cosserat rod of Rucker & Webster,
the paper's ref. [18]). In the base frame, with internal force n(s) and moment m(s) (exerted by
the distal part on the proximal part, about p(s)):

    p' = R e_z,   R' = R [u]x,   u = K⁻¹ Rᵀ m,   m' = −p' × n,   n' = 0

with K = diag(EI, EI, GJ) per segment (``torsion="rigid"`` sets u_z = 0, the rigid-link
chain's assumption). Concentrated loads make n and m jump: a force F at s_ℓ gives
n(s_ℓ⁻) = n(s_ℓ⁺) + F, a body-frame moment M gives m(s_ℓ⁻) = m(s_ℓ⁺) + R(s_ℓ) M. The free tip
needs m(L⁺) = 0; n(0) = ΣF is known (forces are dead loads), so the shooting unknown is m(0)
alone, solved with scipy's ``root`` (MINPACK hybrd) on a tightly integrated IVP (DOP853).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root

from core.errors import ConvergenceError
from core.loads import Loads
from core.params import Manipulator
from core.so3 import Array

__all__ = ["CosseratRod", "CosseratSolution"]


@dataclass(frozen=True)
class CosseratSolution:
    """Shape of the rod: dense samples, tip pose and the base moment found by shooting."""

    s_mm: Array  # (k,)
    points_mm: Array  # (k, 3)
    R_tip: Array  # (3, 3)
    m_base_Nmm: Array  # (3,)
    iterations: int
    solve_s: float
    #: arc lengths of the curvature samples; a segment end or load point appears twice
    #: (just before and just after the jump)
    curvature_s_mm: Array  # (k',)
    curvature_body_per_mm: Array  # (k', 3) body-frame u = K⁻¹ Rᵀ m (κ_x, κ_y, twist)

    @property
    def p_tip_mm(self) -> Array:
        return np.asarray(self.points_mm[-1], dtype=float)

    def curvature_at(self, s_mm: Array) -> Array:
        """Body curvature (len(s), 3) by linear interpolation of the dense samples (1 mm
        apart); on either side of a jump it uses that side's samples."""
        s = np.atleast_1d(np.asarray(s_mm, dtype=float))
        return np.stack(
            [np.interp(s, self.curvature_s_mm, self.curvature_body_per_mm[:, i]) for i in range(3)],
            axis=1,
        )


class CosseratRod:
    """Shooting solver for one manipulator. ``torsion``: ``"elastic"`` (GJ = EI/(1+ν), circular
    sections) or ``"rigid"`` (no twist, as the rigid-link chain)."""

    def __init__(self, manip: Manipulator, torsion: str = "elastic", rtol: float = 1e-11) -> None:
        if torsion not in ("elastic", "rigid"):
            raise ValueError(f"torsion must be 'elastic' or 'rigid', got {torsion!r}")
        self._manip = manip
        self.length_mm = manip.length_mm
        self.segment_ends_mm = np.array(manip.segment_ends_mm)
        self.EI = np.array(manip.segment_bending_stiffness_Nmm2())
        self.GJ = self.EI / (1.0 + manip.poisson_ratio)
        self.torsion = torsion
        self.rtol = rtol

    def _stiffness_inv(self, s: float) -> Array:
        k = min(int(np.searchsorted(self.segment_ends_mm, s, side="left")), len(self.EI) - 1)
        gj_inv = 0.0 if self.torsion == "rigid" else 1.0 / self.GJ[k]
        return np.array([1.0 / self.EI[k], 1.0 / self.EI[k], gj_inv])

    def _rhs(self, s: float, y: Array, n: Array, k_inv: Array) -> Array:
        R = y[3:12].reshape(3, 3)
        m = y[12:15]
        u = k_inv * (R.T @ m)
        t = R[:, 2]
        dR = R @ np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
        dm = -np.cross(t, n)
        return np.concatenate([t, dR.ravel(), dm])

    def _shoot(self, m0: Array, loads: Loads, dense: bool = False) -> tuple[Array, list[Array]]:
        """Integrate base → tip from m(0) = m0; return m(L⁺) and, if dense, the samples."""
        events = sorted(
            {float(x.s_mm) for x in loads.moments}
            | {float(x.s_mm) for x in loads.forces}
            | {float(e) for e in self.segment_ends_mm}
        )
        n = np.sum([f.base_N for f in loads.forces], axis=0) if loads.forces else np.zeros(3)
        n = np.array(n, dtype=float)
        y = np.concatenate([np.zeros(3), np.eye(3).ravel(), m0])
        s0 = 0.0
        samples: list[Array] = []
        for s1 in events:
            if s1 - s0 > 1e-12:
                k_inv = self._stiffness_inv(0.5 * (s0 + s1))
                sol = solve_ivp(
                    self._rhs,
                    (s0, s1),
                    y,
                    method="DOP853",
                    rtol=self.rtol,
                    atol=self.rtol,
                    args=(n, k_inv),
                    dense_output=dense,
                )
                if not sol.success:
                    raise ConvergenceError("Cosserat IVP", 0, float("nan"))
                if dense:
                    ss = np.linspace(s0, s1, max(2, int(np.ceil((s1 - s0) / 1.0)) + 1))
                    samples.append(np.vstack([ss, sol.sol(ss)]))
                y = sol.y[:, -1].copy()
            R = y[3:12].reshape(3, 3)
            for mo in loads.moments:
                if abs(mo.s_mm - s1) < 1e-9:
                    y[12:15] -= R @ np.asarray(mo.body_Nmm, dtype=float)
            for fo in loads.forces:
                if abs(fo.s_mm - s1) < 1e-9:
                    n = n - np.asarray(fo.base_N, dtype=float)
            s0 = s1
        return y[12:15].copy(), samples

    def solve(self, loads: Loads, m0_guess: Array | None = None) -> CosseratSolution:
        """Shape under ``loads`` (validated). ``m0_guess`` is the base moment to start from
        (default: the rigid-link model's, which is close)."""
        t0 = time.perf_counter()
        loads.validated(self.length_mm)
        if m0_guess is None:
            m0_guess = self._rigid_link_guess(loads)
        scale = max(1.0, float(np.max(np.abs(m0_guess))))
        sol = root(
            lambda x: self._shoot(x * scale, loads)[0] / scale,
            m0_guess / scale,
            method="hybr",
            options={"xtol": 1e-13},
        )
        m0 = sol.x * scale
        resid, samples = self._shoot(m0, loads, dense=True)
        res = float(np.max(np.abs(resid)))
        if res > 1e-8 * scale:
            raise ConvergenceError("Cosserat shooting", int(sol.nfev), res)
        data = np.hstack(samples)
        s = data[0]
        R_all = data[4:13].T.reshape(-1, 3, 3)
        m_all = data[13:16].T
        k_inv = np.array([self._stiffness_inv(x) for x in s])
        # The first sample of each interval lies just after a jump: stiffness of that side.
        starts = np.concatenate([[True], np.diff(s) <= 1e-12])
        for i in np.flatnonzero(starts):
            k_inv[i] = self._stiffness_inv(s[i] + 1e-9)
        u = k_inv * np.einsum("kji,kj->ki", R_all, m_all)
        keep = np.concatenate([[True], np.diff(s) > 1e-12])
        data = data[:, keep]
        return CosseratSolution(
            s_mm=data[0],
            points_mm=data[1:4].T.copy(),
            R_tip=data[4:13, -1].reshape(3, 3),
            m_base_Nmm=m0,
            iterations=int(sol.nfev),
            solve_s=time.perf_counter() - t0,
            curvature_s_mm=s.copy(),
            curvature_body_per_mm=u,
        )

    def _rigid_link_guess(self, loads: Loads) -> Array:
        """Base moment of the rigid-link solution at 40 links: a start value within about 1 %."""
        from core.rigid_link import Chain
        from core.statics import RigidLinkStatics

        st = RigidLinkStatics(Chain.from_manipulator(self._manip, 40), loads).solve().state
        m = np.zeros(3)
        for mo in loads.moments:
            _, R = st.point(mo.s_mm)
            m += R @ np.asarray(mo.body_Nmm, dtype=float)
        for fo in loads.forces:
            p, _ = st.point(fo.s_mm)
            m += np.cross(p - st.p[0], np.asarray(fo.base_N, dtype=float))
        return m
