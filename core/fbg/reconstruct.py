"""Strains → shape, tip pose, tip force: the three methods behind one call.

* ``"interp"``: eq. (37) per station, curvature interpolated along s (``ShapeSensing``
  interpolation), body frame integrated (:func:`~core.fbg.integrate.integrate_frames`);
* ``"paper"``: the same curvatures, integrated by eqs. (38)–(40);
* ``"model"``: the rigid-link model fitted to the curvatures, with a tip-force estimate and
  its covariance (:mod:`core.fbg.model_fit`).

Every method also reports the axial force E·A·ε₀ at the most distal valid station (§VI-D).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.fbg.integrate import BackboneGrid, integrate_frames, integrate_paper
from core.fbg.model_fit import ModelReconstructor
from core.fbg.stations import StationEstimates, StationFit
from core.params import Manipulator
from core.so3 import Array

__all__ = ["METHODS", "Reconstruction", "Reconstructor", "axial_force_N"]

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
    ) -> None:
        """``polish`` (model method): finish every sample on fresh Jacobians, so the result
        does not depend on the samples before it (offline use); the default reuses them within
        ``jacobian_reuse_rad`` (the loop's setting: about 2× faster, the difference a small
        fraction of the estimate's σ)."""
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r} (known: {', '.join(METHODS)})")
        self.manip = manip
        self.method = method
        self.stations = StationFit(manip.fbg)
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
