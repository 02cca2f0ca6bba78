"""The planar workspace of the controller's model: where the tip can go in the x–z plane.

Sampled over the joints the controller may use, q = (q1, θ_1, …, θ_k) with q1 over the
insertion stage's range and every θ_i within ±``max_bend_deg`` (the same bounds
:func:`core.scenario.check_feasible` uses), through the reduced rigid-link model's forward
kinematics (eqs. 1–2 in the planar case). Units: mm, base frame.
"""

from __future__ import annotations

import itertools

import numpy as np

from core.params import Manipulator
from core.reduced import ReducedModel

__all__ = ["workspace_xz"]


def workspace_xz(manip: Manipulator, bends: int = 17, insertions: int = 3) -> np.ndarray:
    """Tip positions ``(N, 2)`` as ``[x, z]`` mm over a grid of ``bends`` angles per segment
    and ``insertions`` stage positions (N = insertions · bends^segments)."""
    if bends < 2 or insertions < 1:
        raise ValueError("workspace_xz needs bends ≥ 2 and insertions ≥ 1")
    model = ReducedModel(manip, manip.control.links)
    lim = np.radians(manip.control.max_bend_deg)
    angles = np.linspace(-lim, lim, bends)
    stage = np.linspace(manip.insertion.min_mm, manip.insertion.max_mm, insertions)
    out = []
    for q1 in stage:
        for th in itertools.product(angles, repeat=model.n_q - 1):
            Z = model.planar_xz(np.array([q1, *th]))
            out.append((Z[-1].real, Z[-1].imag))
    return np.array(out)
