"""The planar testbed's x–z form of base-frame points: the one representation a backbone and a
point take from the loop to the page, the recording and the scenario files (``[x, z]`` in mm;
the y of the bending plane left out). The conversions live here, once:

* ``x + i z`` nodes (the reconstruction's and the model's backbones, :mod:`core.fbg`) and
  ``(x, y, z)`` points → :func:`xz_points`;
* a base-frame 3-vector (a reference, a tip, an error, a force) → :func:`xz`.

Beyond the wire, the recording stores a backbone as Foxglove's points (``[{"x", "z"}]``, its
``[:].x`` plots) in its encoder (``server/channels.py``), and its reader gives ``[x, z]`` back.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

__all__ = ["xz", "xz_points"]


def xz(v: Sequence[float] | np.ndarray) -> list[float]:
    """A base-frame 3-vector ``(x, y, z)`` as ``[x, z]`` (plain floats)."""
    return [float(v[0]), float(v[2])]


def xz_points(points: np.ndarray | Iterable[Any]) -> list[list[float]]:
    """Points as ``[[x, z], …]``: an array of complex nodes ``x + i z``, or an iterable of
    ``(x, y, z)``."""
    if isinstance(points, np.ndarray) and np.iscomplexobj(points):
        return np.column_stack([points.real, points.imag]).tolist()  # type: ignore[no-any-return]
    return [xz(p) for p in points]
