"""Fig. 9b of the paper: tip difference between the rigid-link model and the Cosserat rod versus
the number of links, over the paper's loading (§VI-A).

Loading: M1 = 150 N·mm about body y at 80 mm, M2 = −125 N·mm about body y at the tip (the same
for every case), plus a tip force of 0 … 0.2 N in several in-plane (x–z) directions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from core.cosserat import CosseratRod
from core.loads import Loads, PointForce, PointMoment
from core.params import Manipulator
from core.rigid_link import Chain
from core.so3 import Array
from core.statics import RigidLinkStatics

__all__ = ["Fig9Case", "Fig9Result", "fig9_cases", "fig9_sweep"]

FIG9_M1_NMM = 150.0
FIG9_M2_NMM = -125.0
FIG9_FORCE_MAGNITUDES_N = (0.05, 0.1, 0.2)
FIG9_FORCE_DIRECTIONS_DEG = (0.0, 90.0, 180.0, 270.0)  # in the x–z plane, from +x toward +z


@dataclass(frozen=True)
class Fig9Case:
    name: str
    loads: Loads
    tip_force_N: tuple[float, float, float]


@dataclass(frozen=True)
class Fig9Result:
    links: tuple[int, ...]
    cases: tuple[Fig9Case, ...]
    cosserat_tip_mm: Array  # (cases, 3)
    rigid_tip_mm: Array  # (links, cases, 3)

    @property
    def tip_error_mm(self) -> Array:
        """(links, cases) distance between rigid-link and Cosserat tips."""
        return np.asarray(np.linalg.norm(self.rigid_tip_mm - self.cosserat_tip_mm[None], axis=2))

    def order_of_convergence(self) -> float:
        """Slope of log(max error) against log(links) over the upper half of the sweep."""
        err = self.tip_error_mm.max(axis=1)
        n = np.array(self.links, dtype=float)
        sel = n >= np.median(n)
        slope = np.polyfit(np.log(n[sel]), np.log(err[sel]), 1)[0]
        return float(-slope)


def fig9_cases(manip: Manipulator) -> tuple[Fig9Case, ...]:
    """The unloaded case and one per tip-force magnitude and direction."""
    L = manip.length_mm
    s1 = manip.segment_ends_mm[0]
    moments = (PointMoment(s1, (0.0, FIG9_M1_NMM, 0.0)), PointMoment(L, (0.0, FIG9_M2_NMM, 0.0)))
    cases = [Fig9Case("unloaded", Loads(moments), (0.0, 0.0, 0.0))]
    for mag in FIG9_FORCE_MAGNITUDES_N:
        for ang in FIG9_FORCE_DIRECTIONS_DEG:
            r = np.radians(ang)
            f = (mag * float(np.cos(r)), 0.0, mag * float(np.sin(r)))
            cases.append(
                Fig9Case(f"F={mag:g} N at {ang:g}°", Loads(moments, (PointForce(L, f),)), f)
            )
    return tuple(cases)


def fig9_sweep(
    manip: Manipulator,
    links: Sequence[int] = tuple(range(2, 51)),
    progress: Callable[[str, int, int], None] | None = None,
) -> Fig9Result:
    """Solve every case with the Cosserat rod once and with the rigid-link model per link count."""
    cases = fig9_cases(manip)
    rod = CosseratRod(manip)
    total = len(cases) + len(links)
    cos_tips = []
    for k, case in enumerate(cases):
        cos_tips.append(rod.solve(case.loads).p_tip_mm)
        if progress:
            progress("cosserat", k + 1, total)
    rigid = np.zeros((len(links), len(cases), 3))
    for i, n in enumerate(links):
        chain = Chain.from_manipulator(manip, n)
        solver = RigidLinkStatics(chain, cases[0].loads)
        prev = None
        for c, case in enumerate(cases):
            if len(case.loads.forces) != len(solver.loads.forces):
                solver = RigidLinkStatics(chain, case.loads)
            sol = solver.solve(case.loads, a0=prev)
            prev = sol.a
            rigid[i, c] = sol.state.p_tip_mm
        if progress:
            progress("rigid-link", len(cases) + i + 1, total)
    return Fig9Result(tuple(links), cases, np.array(cos_tips), rigid)
