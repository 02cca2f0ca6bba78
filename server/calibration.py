"""The FBG calibration, owned here once: the tare's reference wavelengths λ₀ (and the
temperature grating's, and the tendons' compression at that moment: the tip-force estimate's
axial zero) stored in ``<data-dir>/calibration.json`` when the loop tares, and
applied to the manipulator every new loop starts with and every session records."""

from __future__ import annotations

import json
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

from core.params import Manipulator
from server.rt.protocol import JsonObject

__all__ = ["store_calibration", "with_stored_calibration"]


def with_stored_calibration(manip: Manipulator, path: Path) -> Manipulator:
    """``manip`` with the stored λ₀, if there is a calibration that fits its layout."""
    try:
        cal = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return manip
    lam = cal.get("reference_wavelengths_nm", [])
    if len(lam) != manip.fbg.grating_count:
        return manip
    fbg = manip.fbg.with_reference(tuple(float(x) for x in lam))
    if cal.get("temperature_reference_nm") is not None:
        fbg = replace(fbg, temperature_reference_nm=float(cal["temperature_reference_nm"]))
    zero = cal.get("force_axial_zero_N", [])
    sensing = manip.sensing
    if len(zero) == len(manip.fbg.stations_mm):  # the tendons' compression at the tare
        sensing = replace(sensing, force_axial_zero_N=tuple(float(x) for x in zero))
    return replace(manip, fbg=fbg, sensing=sensing)


def store_calibration(path: Path, tare: JsonObject) -> None:
    """The loop's answer to a tare (λ₀), stamped, as the calibration from now on."""
    path.write_text(json.dumps({**tare, "stamp": datetime.now(UTC).isoformat()}))
