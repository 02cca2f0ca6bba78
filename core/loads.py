"""Concentrated loads on the backbone: actuation moments and external forces (paper eq. 9).

* :class:`PointMoment` — an actuation moment, given in the **body frame at its point of
  application** (as a tendon terminated there applies it: it turns with the backbone), N·mm.
* :class:`PointForce` — an external force, given in the **base frame** (a dead load: its
  direction does not turn with the backbone), N.

Both sit at an arc length ``s_mm`` from the base, 0 < s ≤ L.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.errors import ParameterError
from core.so3 import Array

__all__ = ["Loads", "PointForce", "PointMoment"]


def _vector(field: str, value: tuple[float, float, float]) -> Array:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,):
        raise ParameterError(field, f"must have 3 components, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ParameterError(field, f"must be finite, got {tuple(float(x) for x in v)}")
    return v


@dataclass(frozen=True)
class PointMoment:
    """Moment ``body_Nmm`` (body frame at ``s_mm``)."""

    s_mm: float
    body_Nmm: tuple[float, float, float]


@dataclass(frozen=True)
class PointForce:
    """Force ``base_N`` (base frame) applied at ``s_mm``."""

    s_mm: float
    base_N: tuple[float, float, float]


@dataclass(frozen=True)
class Loads:
    """All concentrated loads of one statics problem."""

    moments: tuple[PointMoment, ...] = ()
    forces: tuple[PointForce, ...] = ()

    def validated(self, length_mm: float) -> Loads:
        """Return ``self`` after checking every field against a backbone of ``length_mm``.

        Raises :class:`~core.errors.ParameterError` naming e.g. ``moments[1].s_mm``.
        """
        tol = 1e-9 * length_mm
        groups: tuple[tuple[str, tuple[PointMoment | PointForce, ...]], ...] = (
            ("moments", self.moments),
            ("forces", self.forces),
        )
        for kind, items in groups:
            for i, load in enumerate(items):
                s = load.s_mm
                name = f"{kind}[{i}].s_mm"
                if isinstance(s, bool) or not isinstance(s, int | float) or not math.isfinite(s):
                    raise ParameterError(name, f"must be a finite number, got {s!r}")
                if not (tol < s <= length_mm + tol):
                    raise ParameterError(
                        name, f"must lie on the backbone, 0 < s <= {length_mm:g} mm, got {s:g}"
                    )
                vec = load.body_Nmm if isinstance(load, PointMoment) else load.base_N
                _vector(f"{kind}[{i}].{'body_Nmm' if kind == 'moments' else 'base_N'}", vec)
        return self

    @staticmethod
    def tip(
        length_mm: float,
        moments: list[tuple[float, tuple[float, float, float]]] | None = None,
        tip_force_N: tuple[float, float, float] | None = None,
    ) -> Loads:
        """Convenience: moments at given arc lengths and one force at the tip."""
        ms = tuple(PointMoment(float(s), tuple(m)) for s, m in (moments or []))  # type: ignore[arg-type]
        fs = (PointForce(length_mm, tip_force_N),) if tip_force_N is not None else ()
        return Loads(ms, fs)

    def scaled(self, factor: float) -> Loads:
        """Every load times ``factor`` (load continuation)."""
        return Loads(
            tuple(
                PointMoment(m.s_mm, tuple(factor * x for x in m.body_Nmm))  # type: ignore[arg-type]
                for m in self.moments
            ),
            tuple(
                PointForce(f.s_mm, tuple(factor * x for x in f.base_N))  # type: ignore[arg-type]
                for f in self.forces
            ),
        )
