"""Accuracy of the three reconstruction methods against independent references.

Cases (true shape → noise-free strains of the configured fibres → reconstruction):

* **constant curvature** over the whole backbone in eight bending directions, and a
  **two-segment** shape with a different curvature vector per segment (an S-shape out of plane):
  references integrated by scipy's DOP853 at rtol 1e-12 (not by Tendril's integrator);
* a **helix** of a torsion-free rod (its body curvature vector turns along s), same reference;
* the **Fig. 9** cases of the paper (segment moments and tip forces), reference: the Cosserat
  rod with rigid torsion (the model's kinematics).

The constant-curvature, two-segment and Fig. 9 shapes are "representable" by the model method's
loads (segment-end moments and a tip force); the helix is not. The noise study adds white noise
to the strains and reconstructs many draws, warm-started draw to draw as in the loop.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from core.cosserat import CosseratRod
from core.fbg.reconstruct import METHODS, Reconstructor
from core.fbg.synthetic import station_curvature_cosserat, synthetic_strains_ue
from core.params import Manipulator
from core.so3 import Array
from core.validation import fig9_cases

__all__ = ["AccuracyRow", "ShapeCase", "accuracy_table", "curvature_field_shape", "shape_cases"]

#: body curvature of the constant-curvature cases, 1/mm (a 160 mm backbone turns by 0.8 rad)
CC_CURVATURE_PER_MM = 1.0 / 200.0


@dataclass(frozen=True)
class ShapeCase:
    """A true shape: its tip, its body curvature at the stations, and its tip force if known."""

    name: str
    p_tip_mm: Array
    kappa_stations_per_mm: Array  # (S, 2)
    tip_force_N: Array | None  # None: the model cannot represent the shape's loads


@dataclass(frozen=True)
class AccuracyRow:
    case: str
    method: str
    tip_error_mm: float  # noise-free
    force_error_N: float | None
    noisy_tip_mean_mm: float
    noisy_tip_max_mm: float
    noisy_tip_rms_jitter_mm: float  # rms distance of the noisy tips from their mean
    noisy_force_mean_N: float | None
    noisy_force_max_N: float | None
    draws: int


def curvature_field_shape(
    kappa_of_s: Callable[[float], Array], length_mm: float, breaks_mm: Sequence[float] = ()
) -> Array:
    """Tip of the backbone whose body curvature is ``kappa_of_s(s)`` = (κ_x, κ_y), by scipy's
    DOP853 on R' = R [κ]×, p' = R e_z (rtol 1e-12), restarted at each break (curvature jumps)."""

    def rhs(s: float, y: Array) -> Array:
        R = y[3:].reshape(3, 3)
        kx, ky = kappa_of_s(s)
        K = np.array([[0.0, 0.0, ky], [0.0, 0.0, -kx], [-ky, kx, 0.0]])
        return np.concatenate([R[:, 2], (R @ K).ravel()])

    y = np.concatenate([np.zeros(3), np.eye(3).ravel()])
    knots = [0.0, *sorted(b for b in breaks_mm if 0.0 < b < length_mm), length_mm]
    for a, b in itertools.pairwise(knots):
        # evaluate the field strictly inside [a, b] so a jump at b is not seen early
        sol = solve_ivp(
            lambda s, yy, lo=a, hi=b: rhs(min(max(s, lo + 1e-12), hi - 1e-12), yy),
            (a, b),
            y,
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        y = sol.y[:, -1]
    return np.asarray(y[:3], dtype=float)


def _constant(kv: Array) -> Callable[[float], Array]:
    def field(s: float) -> Array:
        return kv

    return field


def shape_cases(manip: Manipulator) -> tuple[ShapeCase, ...]:
    """Every case of the module docstring, for ``manip``'s stations and stiffness."""
    L = manip.length_mm
    stations = np.array(manip.fbg.stations_mm)
    ends = manip.segment_ends_mm
    cases: list[ShapeCase] = []
    k = CC_CURVATURE_PER_MM
    for deg in range(0, 360, 45):
        b = np.radians(deg)
        kv = k * np.array([np.cos(b), np.sin(b)])
        tip = curvature_field_shape(_constant(kv), L)
        # a constant curvature is a tip moment EI κ: the model's representable load
        cases.append(
            ShapeCase(
                f"arc κ=1/200 mm at {deg}°", tip, np.tile(kv, (len(stations), 1)), np.zeros(3)
            )
        )
    if len(ends) >= 2:
        k1 = 0.004 * np.array([np.cos(0.3), np.sin(0.3)])
        k2 = 0.007 * np.array([np.cos(2.5), np.sin(2.5)])

        def two(s: float) -> Array:
            return k1 if s < ends[0] else k2

        tip = curvature_field_shape(two, L, ends)
        ks = np.array([two(s) for s in stations])
        cases.append(ShapeCase("two arcs, out of plane", tip, ks, np.zeros(3)))
    tau = np.pi / L  # the curvature vector turns half a turn along the backbone

    def helix(s: float) -> Array:
        return k * np.array([np.cos(tau * s), np.sin(tau * s)])

    tip = curvature_field_shape(helix, L)
    cases.append(
        ShapeCase(
            "helix κ=1/200 mm, half a turn",
            tip,
            np.array([helix(s) for s in stations]),
            None,
        )
    )
    rod = CosseratRod(manip, torsion="rigid")
    for c in fig9_cases(manip):
        sol = rod.solve(c.loads)
        cases.append(
            ShapeCase(
                f"Fig. 9 {c.name}",
                sol.p_tip_mm,
                station_curvature_cosserat(sol, manip.fbg),
                np.array(c.tip_force_N, dtype=float),
            )
        )
    return tuple(cases)


def accuracy_table(
    manip: Manipulator,
    cases: Sequence[ShapeCase] | None = None,
    methods: Sequence[str] = METHODS,
    draws: int = 1000,
    noise_ue: float = 10.0,
    seed: int = 0,
    progress: Callable[[str, int, int], None] | None = None,
) -> list[AccuracyRow]:
    """Noise-free and noisy tip (and tip-force) errors per case and method."""
    cases = shape_cases(manip) if cases is None else cases
    rng = np.random.default_rng(seed)
    recs = {m: Reconstructor(manip, m, polish=True) for m in methods}
    rows: list[AccuracyRow] = []
    for i, case in enumerate(cases):
        if progress:
            progress(case.name, i, len(cases))
        clean = synthetic_strains_ue(manip.fbg, case.kappa_stations_per_mm)
        noisy = synthetic_strains_ue(
            manip.fbg,
            np.broadcast_to(case.kappa_stations_per_mm, (draws, *case.kappa_stations_per_mm.shape)),
            noise_ue=noise_ue,
            rng=rng,
        )
        for name, rec in recs.items():
            if rec.model is not None:
                rec.model.reset()
            out = rec.reconstruct(clean)
            tip_err = float(np.linalg.norm(out.p_tip_mm[0] - case.p_tip_mm))
            f_err = None
            if out.tip_force_N is not None and case.tip_force_N is not None:
                f_err = float(np.linalg.norm(out.tip_force_N[0] - case.tip_force_N))
            nout = rec.reconstruct(noisy)
            d = np.linalg.norm(nout.p_tip_mm - case.p_tip_mm, axis=1)
            jitter = float(
                np.sqrt(np.mean(np.sum((nout.p_tip_mm - nout.p_tip_mm.mean(0)) ** 2, 1)))
            )
            fm = fx = None
            if nout.tip_force_N is not None and case.tip_force_N is not None:
                fe = np.linalg.norm(nout.tip_force_N - case.tip_force_N, axis=1)
                fm, fx = float(fe.mean()), float(fe.max())
            rows.append(
                AccuracyRow(
                    case.name,
                    name,
                    tip_err,
                    f_err,
                    float(d.mean()),
                    float(d.max()),
                    jitter,
                    fm,
                    fx,
                    draws,
                )
            )
    if progress:
        progress("done", len(cases), len(cases))
    return rows
