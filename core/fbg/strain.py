"""Bragg wavelengths ↔ strain, with temperature compensation (§IV; docs/protocols.md "Devices").

A grating at reference wavelength λ₀ shifts by

    Δλ / λ₀ = (1 − p_e) ε + k_T ΔT

(p_e the photo-elastic coefficient, k_T the thermal sensitivity). Strain is returned in µε,
station-major (``FBGLayout.strain_order``).

Temperature compensation (``FBGLayout.temperature_compensation``):

* ``"reference"``: a strain-free grating (λ₀ = ``temperature_reference_nm``, sent after the
  array's gratings) sees only k_T ΔT; its apparent strain is subtracted from every grating.
  The axial strain ε₀ then carries the axial force (§VI-D).
* ``"common_mode"``: each station's mean strain is subtracted. Curvature is untouched (the
  fit of eq. 37 has ε₀ as a free term anyway), but ε₀ becomes zero: **the axial-force signal
  is removed with the temperature**, so no axial force can be estimated.
* ``"none"``: strains are taken as measured. Curvature is still unaffected by a temperature
  common to a station's fibres; ε₀ holds thermal strain too (about 8.3 µε/K, ≈ 0.5 N/K of
  apparent axial force on the testbed's backbone), so the axial force is only good relative to
  the last tare at constant temperature.
"""

from __future__ import annotations

import numpy as np

from core.errors import ParameterError, StrainInputError
from core.params import FBGLayout
from core.so3 import Array

__all__ = [
    "check_samples",
    "reference_wavelengths",
    "strain_to_wavelengths_nm",
    "wavelengths_to_strain_ue",
]


def check_samples(values: Array, layout: FBGLayout, count: int, what: str) -> Array:
    """``values`` as an (N, count) float array, or :class:`StrainInputError` naming the first
    bad row, station and fibre (wrong count, NaN, ±inf)."""
    x = np.asarray(values, dtype=float)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != count:
        got = x.shape[-1] if x.ndim >= 1 else 0
        raise StrainInputError(
            f"expected {count} {what} per sample ({_order_text(layout, count)}), got {got}",
            row=0 if x.ndim == 2 else None,
        )
    bad = ~np.isfinite(x)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])
        nf = len(layout.fibres)
        if col < layout.grating_count:
            station, fibre = col // nf + 1, layout.fibres[col % nf].name
            raise StrainInputError(f"{what} is {x[row, col]} (must be finite)", row, station, fibre)
        raise StrainInputError(f"temperature reference is {x[row, col]} (must be finite)", row)
    return x


def _order_text(layout: FBGLayout, count: int) -> str:
    order = list(layout.strain_order)
    if count > layout.grating_count:
        order.append("tref")
    return "station-major " + ",".join(order[:4]) + (",…" if len(order) > 4 else "")


def reference_wavelengths(layout: FBGLayout) -> Array:
    """λ₀ per grating (nm); :class:`ParameterError` if the layout has none (tare first)."""
    if not layout.reference_wavelengths_nm:
        raise ParameterError(
            "fbg.reference_wavelengths_nm",
            "no reference wavelengths: configure them or tare with the manipulator straight",
        )
    return np.asarray(layout.reference_wavelengths_nm, dtype=float)


def wavelengths_to_strain_ue(
    wavelengths_nm: Array, layout: FBGLayout, missing_ok: bool = False
) -> Array:
    """Strain per grating in µε from measured Bragg wavelengths (N, wavelength_count) in nm.

    Applies Δλ/λ₀ = (1 − p_e) ε (+ k_T ΔT) and the layout's temperature compensation.
    ``missing_ok``: a NaN wavelength is a missing grating and gives NaN strain (with
    ``common_mode`` compensation, its whole station's); otherwise it is an input error.
    """
    gone = None
    if missing_ok:
        wavelengths_nm = np.atleast_2d(np.asarray(wavelengths_nm, dtype=float))
        if np.isnan(wavelengths_nm).any():
            gone = np.isnan(wavelengths_nm)
            # checked as present, positive readings; NaN again below
            wavelengths_nm = np.where(gone, 1.0, wavelengths_nm)
    lam = check_samples(wavelengths_nm, layout, layout.wavelength_count, "wavelength")
    if (lam <= 0.0).any():
        row, col = (int(i) for i in np.argwhere(lam <= 0.0)[0])
        nf = len(layout.fibres)
        st = col // nf + 1 if col < layout.grating_count else None
        fib = layout.fibres[col % nf].name if col < layout.grating_count else ""
        raise StrainInputError(f"wavelength {lam[row, col]} nm must be > 0", row, st, fib)
    lam0 = reference_wavelengths(layout)
    g = layout.grating_count
    gain = 1e6 / (1.0 - layout.photoelastic_coefficient)
    if gone is not None:
        lam = np.where(gone, np.nan, lam)
    strain = (lam[:, :g] / lam0 - 1.0) * gain
    mode = layout.temperature_compensation
    if mode == "reference":
        assert layout.temperature_reference_nm is not None  # checked by FBGLayout
        thermal = (lam[:, g] / layout.temperature_reference_nm - 1.0) * gain
        strain -= thermal[:, None]
    elif mode == "common_mode":
        per_station = strain.reshape(strain.shape[0], len(layout.stations_mm), -1)
        per_station -= per_station.mean(axis=2, keepdims=True)
    return np.asarray(strain, dtype=float)


def strain_to_wavelengths_nm(
    strain_ue: Array, layout: FBGLayout, temperature_K: float | Array = 0.0
) -> Array:
    """The wavelengths an interrogator would report (inverse of
    :func:`wavelengths_to_strain_ue` without compensation, for the gratings' own unstrained λ₀
    ``unstrained_wavelengths_nm`` when the layout has them): mechanical strain (N, gratings) in
    µε plus a temperature rise ``temperature_K`` (scalar or (N,)) seen by every grating and by
    the reference grating, if the layout has one."""
    eps = np.atleast_2d(np.asarray(strain_ue, dtype=float)) * 1e-6
    dT = np.broadcast_to(np.asarray(temperature_K, dtype=float), (eps.shape[0],))[:, None]
    # the fibre's own λ₀ (a tare moves the reference, not the grating)
    own = layout.unstrained_wavelengths_nm
    lam0 = np.asarray(own, dtype=float) if own else reference_wavelengths(layout)
    k = layout.thermal_sensitivity_per_K
    lam = lam0 * (1.0 + (1.0 - layout.photoelastic_coefficient) * eps + k * dT)
    if layout.temperature_reference_nm is not None:
        lam = np.hstack([lam, layout.temperature_reference_nm * (1.0 + k * dT)])
    return np.asarray(lam, dtype=float)
