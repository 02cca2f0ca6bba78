"""Synthetic FBG strains: what the configured fibres would read on a given backbone.

Used by the simulated testbed (through :func:`core.fbg.strain.strain_to_wavelengths_nm`) and the
tests. The backbone is given by its body curvature at the stations, from any model:
:func:`station_curvature_cosserat` (the Cosserat reference), :func:`station_curvature_chain`
(a rigid-link solution), or an analytic field (constant curvature, helix).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from core.fbg.stations import StationFit
from core.params import FBGLayout
from core.rigid_link import Chain
from core.so3 import Array

if TYPE_CHECKING:  # keeps scipy's integrators out of the sensing import path
    from core.cosserat import CosseratSolution

__all__ = [
    "station_curvature_chain",
    "station_curvature_cosserat",
    "synthetic_strains_ue",
]


def station_curvature_cosserat(solution: CosseratSolution, layout: FBGLayout) -> Array:
    """(S, 2) body curvature (κ_x, κ_y) of a Cosserat solution at the FBG stations, 1/mm."""
    return np.asarray(solution.curvature_at(np.array(layout.stations_mm))[:, :2], dtype=float)


def station_curvature_chain(chain: Chain, a: Array, layout: FBGLayout) -> Array:
    """(S, 2) body curvature of a rigid-link solution (joint rotations ``a``) at the stations."""
    H = chain.curvature_weights(np.array(layout.stations_mm))
    return np.asarray(H @ np.asarray(a, dtype=float).reshape(-1, 2), dtype=float)


def synthetic_strains_ue(
    layout: FBGLayout,
    kappa_body_per_mm: Array,
    axial_ue: float | Array = 0.0,
    noise_ue: float = 0.0,
    bias_ue: float | Array = 0.0,
    temperature_K: float | Array = 0.0,
    rng: np.random.Generator | None = None,
) -> Array:
    """Strains (N, gratings) in µε by eq. (37) for (N, S, 2) or (S, 2) station curvatures.

    ``axial_ue``: ε₀ per sample/station (broadcast to (N, S)); ``noise_ue``: white noise rms;
    ``bias_ue``: a fixed offset per grating (scalar or (gratings,)); ``temperature_K``: a
    temperature rise seen by every grating, added as the apparent strain k_T ΔT / (1 − p_e)
    that an uncompensated reading shows.
    """
    k = np.asarray(kappa_body_per_mm, dtype=float)
    if k.ndim == 2:
        k = k[None]
    N, S = k.shape[:2]
    eps0 = np.broadcast_to(np.asarray(axial_ue, dtype=float), (N, S))
    eps = StationFit(layout).strains_from_curvature_ue(k, eps0)
    eps = eps + np.asarray(bias_ue, dtype=float)
    dT = np.broadcast_to(np.asarray(temperature_K, dtype=float), (N,))
    p_e = layout.photoelastic_coefficient
    apparent_ue_per_K = 1e6 * layout.thermal_sensitivity_per_K / (1.0 - p_e)
    eps = eps + apparent_ue_per_K * dT[:, None]
    if noise_ue > 0.0:
        gen = rng if rng is not None else np.random.default_rng()
        eps = eps + gen.normal(0.0, noise_ue, eps.shape)
    return np.asarray(eps, dtype=float)
