"""Strains → shape, tip pose, tip force: the three methods behind one call.

* ``"interp"``: eq. (37) per station, curvature interpolated along s (``ShapeSensing``
  interpolation), body frame integrated (:func:`~core.fbg.integrate.integrate_frames`);
* ``"paper"``: the same curvatures, integrated by eqs. (38)–(40);
* ``"model"``: the rigid-link model fitted to the curvatures, with a tip-force estimate and
  its covariance (:mod:`core.fbg.model_fit`).

Every method also reports the axial force E·A·ε₀ at the most distal valid station (§VI-D).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.fbg.integrate import BackboneGrid, arc_chain, integrate_frames, integrate_paper
from core.fbg.model_fit import ModelReconstructor
from core.fbg.stations import StationEstimates, StationFit
from core.params import Manipulator
from core.so3 import Array, CArray

__all__ = ["METHODS", "LoopSensor", "Reconstruction", "Reconstructor", "axial_force_N"]

METHODS = ("interp", "paper", "model")


@dataclass(frozen=True)
class Reconstruction:
    """Results for N samples."""

    method: str
    stations: StationEstimates
    s_mm: Array  # (G + 1,)
    points_mm: Array  # (N, G + 1, 3) backbone, base frame
    R_tip: Array  # (N, 3, 3)
    axial_force_N: Array  # (N,) E·A·ε₀ at the distal station (NaN when not measurable)
    tip_force_N: Array | None = None  # (N, 3) model method only
    tip_force_sigma_N: Array | None = None  # (N, 3)

    @property
    def p_tip_mm(self) -> Array:
        return np.asarray(self.points_mm[:, -1], dtype=float)

    @property
    def warnings(self) -> tuple[str, ...]:
        return self.stations.warnings()


def axial_force_N(manip: Manipulator, stations: StationEstimates) -> Array:
    """Axial force E·A·ε₀ (N, tension positive) from the most distal station, per sample (§VI-D).

    NaN where that station is dropped, or when temperature compensation is ``"common_mode"``
    (ε₀ removed). Without a temperature reference (``"none"``) it includes thermal strain.
    """
    eps0 = stations.axial_ue[:, -1] * 1e-6
    force = manip.backbone_axial_stiffness_N * eps0
    bad = ~stations.valid[:, -1]
    if manip.fbg.temperature_compensation == "common_mode":
        bad = np.ones_like(bad)
    return np.where(bad, np.nan, force)


class Reconstructor:
    """One method for one manipulator; keeps its grids, weights and warm start across calls."""

    def __init__(
        self,
        manip: Manipulator,
        method: str = "interp",
        interpolation: str | None = None,
        polish: bool = False,
        missing_ok: bool = False,
    ) -> None:
        """``polish`` (model method): finish every sample on fresh Jacobians, so the result
        does not depend on the samples before it (offline use); the default reuses them within
        ``jacobian_reuse_rad`` (the loop's setting: about 2× faster, the difference a small
        fraction of the estimate's σ). ``missing_ok``: a NaN strain is a missing grating (its
        station dropped, :data:`~core.fbg.stations.MISSING`), not an input error."""
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
        self.manip = manip
        self.method = method
        self.stations = StationFit(manip.fbg, missing_ok=missing_ok)
        self.grid = BackboneGrid(manip, kind=interpolation)
        self.model = ModelReconstructor(manip, polish=polish) if method == "model" else None

    def reconstruct(self, strain_ue: Array, base_z_mm: float = 0.0) -> Reconstruction:
        """(N, gratings) or (gratings,) strains in µε, station-major → shapes of N samples."""
        est = self.stations.fit(strain_ue)
        force = axial_force_N(self.manip, est)
        if self.model is not None:
            fit = self.model.fit(est)
            points = fit.points_mm
            if base_z_mm:
                points = points + np.array([0.0, 0.0, base_z_mm])
            return Reconstruction(
                "model",
                est,
                fit.s_mm,
                points,
                fit.R_tip,
                force,
                fit.tip_force_N,
                fit.tip_force_sigma_N,
            )
        kappa = self.grid.midpoint_curvature(est.kappa_body_per_mm, est.valid)
        integrate = integrate_frames if self.method == "interp" else integrate_paper
        shape = integrate(self.grid, kappa, base_z_mm)
        return Reconstruction(self.method, est, shape.s_mm, shape.points_mm, shape.R_tip, force)


class LoopSensor:
    """The real-time loop's sense phase for one sample: eq. 37 and the frame integration of
    :class:`Reconstructor` ("interp"), with the per-call overhead cut (one matmul per step, a
    coarser grid: ``step_mm``, 8 mm by default; segment ends stay nodes). A sample that fails any
    check (a grating missing (NaN), out of range, a misfit, an axial outlier) goes through the
    full path, so dropped stations and errors are exactly those of :class:`Reconstructor`; a
    NaN strain is a missing grating (the receiver held it back): its station is dropped."""

    def __init__(
        self,
        manip: Manipulator,
        step_mm: float = 4.0,
        planar: bool = False,
        out_of_plane_rad: float = 0.01,
    ) -> None:
        """``planar``: integrate in the x–z plane only (bends about body y: the planar
        testbed) while the out-of-plane bend ∫|κ_x| ds stays below ``out_of_plane_rad``
        (its effect on the x–z shape is second order: ≲ θ² L / 2 ≈ 0.01 mm at 0.01 rad);
        beyond that, the full 3-D integration."""
        self.manip = manip
        self.fit = StationFit(manip.fbg)
        self.grid = BackboneGrid(manip, step_mm=step_mm)
        S = len(manip.fbg.stations_mm)
        self.W = self.grid.weights(np.ones(S, dtype=bool))  # (G, S)
        self.pinv_T = self.fit.pinv.T  # (F, 3)
        self.F = len(manip.fbg.fibres)
        self.S = S
        self.count = manip.fbg.grating_count
        self._full = Reconstructor(manip, "interp", missing_ok=True)
        self._full.grid = self.grid
        lay = manip.fbg
        self._max_strain = lay.max_strain_ue
        self._max_axial = lay.max_axial_deviation_ue
        self._h = self.grid.h
        self._Wh = self.W * (self._h[:, None] * 1e-6)  # µε-scaled curvature → step angle
        self._oop_gain = float(np.abs(self._Wh).sum(axis=0).max()) * self.S
        self._step_gain = float(np.abs(self._Wh).sum(axis=1).max())
        self._ih = 1j * self._h
        self.planar = planar
        self.out_of_plane_rad = out_of_plane_rad
        self.s_nodes_mm = self.grid.s_nodes
        self.last_fallback = False
        #: stations (0-based) the last sample dropped, and each one's reason code
        #: (:mod:`core.fbg.stations`)
        self.last_dropped: tuple[int, ...] = ()
        self.last_reasons: tuple[int, ...] = ()
        self.last_axial_ue = math.nan  # ε₀ of the distal station in the last sample
        #: the last sample's stations: body κ_y (1/mm), ε₀ (µε), valid (the force estimate's)
        self.last_kappa_y = np.zeros(S)
        self.last_station_axial_ue = np.zeros(S)
        self.last_valid = np.ones(S, dtype=bool)
        self._EA_N = manip.backbone_axial_stiffness_N
        self._axial_ok = manip.fbg.temperature_compensation != "common_mode"

    def axial_force_N(self) -> float:
        """E·A·ε₀ of the distal station of the last sample (§VI-D; N, tension positive), as
        :func:`axial_force_N`: NaN if that station was dropped or ε₀ is removed by
        ``common_mode`` temperature compensation."""
        if not self._axial_ok:
            return math.nan
        return self._EA_N * self.last_axial_ue * 1e-6

    def points_mm(self, strain_ue: Array, base_z_mm: float = 0.0) -> Array:
        """Backbone nodes (G + 1, 3) in the base frame for one strain sample (µε)."""
        out = self._sense(strain_ue, base_z_mm)
        if out.dtype.kind == "c":
            pts = np.zeros((out.size, 3))
            pts[:, 0] = out.real
            pts[:, 2] = out.imag
            return pts
        return np.asarray(out, dtype=float)

    def points_xz(self, strain_ue: Array, base_z_mm: float = 0.0) -> CArray:
        """The backbone's x–z projection as complex x + i z (G + 1,): the planar loop's form."""
        out = self._sense(strain_ue, base_z_mm)
        if out.dtype.kind == "c":
            return np.asarray(out, dtype=complex)
        return np.asarray(out[:, 0] + 1j * out[:, 2], dtype=complex)

    def _sense(self, strain_ue: Array, base_z_mm: float) -> Array | CArray:
        """Complex x + i z nodes on the planar path, (G + 1, 3) points otherwise."""
        e = np.asarray(strain_ue, dtype=float)
        # NaN fails the comparison and ±inf exceeds the limit: one test for both checks
        ok = e.size == self.count and self.F == 3 and bool(np.abs(e).max() <= self._max_strain)
        if ok:
            x = e.reshape(self.S, self.F) @ self.pinv_T
            xl = x.tolist()
            if self.S >= 3:
                ax = [r[2] for r in xl]
                for k in range(self.S):
                    others = sorted(ax[:k] + ax[k + 1 :])
                    n = len(others)
                    med = 0.5 * (others[(n - 1) // 2] + others[n // 2])
                    if abs(ax[k] - med) > self._max_axial:
                        ok = False
                        break
        self.last_fallback = not ok
        if not ok:
            est = self._full.reconstruct(e, base_z_mm)
            self.last_axial_ue = float(est.axial_force_N[0]) / self._EA_N * 1e6
            st = est.stations
            self.last_kappa_y = np.nan_to_num(st.kappa_body_per_mm[0, :, 1])
            self.last_station_axial_ue = np.nan_to_num(st.axial_ue[0])
            self.last_valid = np.asarray(st.valid[0], dtype=bool)
            self.last_dropped = tuple(int(k) for k in np.flatnonzero(~est.stations.valid[0]))
            self.last_reasons = tuple(int(est.stations.reason[0, k]) for k in self.last_dropped)
            return np.asarray(est.points_mm[0], dtype=float)
        self.last_dropped = self.last_reasons = ()
        self.last_axial_ue = xl[-1][2]
        self.last_kappa_y = x[:, 1] * 1e-6
        self.last_station_axial_ue = x[:, 2]
        self.last_valid = np.ones(self.S, dtype=bool)
        # ∫|κ_x| ds ≤ max_k |κ_x,k| · Σ|W h| (the interpolation is linear in the stations)
        if self.planar and max(abs(r[0]) for r in xl) * self._oop_gain < self.out_of_plane_rad:
            # the largest step turn is bounded the same way (max_g Σ_k |W h|)
            big = max(abs(r[1]) for r in xl) * self._step_gain >= 0.2
            return self._planar(self._Wh @ x[:, 1], base_z_mm, big)
        w = self._Wh @ x[:, :2]  # (G, 2) step rotation h κ at the step midpoints
        pts: Array = arc_chain(w[None], self._h)[0][0]
        pts[:, 2] += base_z_mm
        return pts

    def _planar(self, dphi: Array, base_z_mm: float, big_steps: bool = True) -> CArray:
        """Exact arcs in the x–z plane (step i turns by Δφ_i about y), as complex x + i z."""
        # In x + i z the chord of an arc turning by Δφ from heading φ is
        # h · i · sinc(Δφ/2) · e^{−i(φ + Δφ/2)} (a straight step is h·i: along +z).
        psi = np.cumsum(dphi) - 0.5 * dphi  # heading at each step's middle
        # sinc(Δφ/2) ≈ 1 − Δφ²/24 while every |Δφ| < 0.2 rad (relative error < 1e-6: under
        # 0.2 µm over the backbone); np.sinc for bigger steps
        sinc = np.sinc(dphi * (0.5 / np.pi)) if big_steps else 1.0 - dphi * dphi * (1.0 / 24.0)
        chord = self._ih * sinc * np.exp(-1j * psi)
        Z = np.empty(dphi.size + 1, dtype=complex)
        Z[0] = 1j * base_z_mm
        np.cumsum(chord, out=Z[1:])
        Z[1:] += 1j * base_z_mm
        return Z
