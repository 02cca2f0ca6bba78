"""Compliant environments and probe loads the manipulator can touch (beyond the paper; §VI-D's
spring on a force sensor is one).

An :class:`Environment` is a body in the x–z plane, a half-plane or a disc (a cylinder along y),
with a linear spring (and optional damper) normal to its surface: a backbone point inside it
by a depth δ (its centre line within the shaft's outer radius of the surface) is pushed out by

    f = max(0, k δ + c δ̇) n,        n the surface normal at that point, out of the body.

A plane may be a plate: ``half_width_mm`` bounds its face (and how deep behind it a point
still counts as inside). The contact is frictionless (the force is normal to the surface): a
tip on a plane slides freely along it. Each environment touches the backbone at one point,
its deepest (the force of a line contact is lumped there). An obstacle with a stiffness is an
environment of its own shape and motion (:meth:`Environment.from_obstacle`).

:class:`TipLoads` is a timed probe force at the tip (base frame, a dead load), linear between
its knots, zero before the first and held after the last (two knots at one time: a step).

Coordinates are the base frame's (x, z) mm, as for obstacles (core/obstacles.py); forces N.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.errors import ParameterError
from core.obstacles import Obstacle
from core.so3 import Array
from core.tables import finite, non_negative, positive

__all__ = ["ENV_SHAPES", "Contact", "Environment", "ExternalLoads", "TipLoads"]

ENV_SHAPES = ("plane", "circle")


def _pair(name: str, v: Sequence[float]) -> tuple[float, float]:
    if not isinstance(v, list | tuple) or len(v) != 2:
        raise ParameterError(name, f"must be [x, z], got {v!r}")
    return (finite(f"{name}[0]", v[0]), finite(f"{name}[1]", v[1]))


@dataclass(frozen=True)
class Environment:
    """A compliant body: ``plane`` (``point_mm`` on its surface, ``normal`` out of it) or
    ``circle`` (``point_mm`` its centre, ``radius_mm``), moving at ``velocity_mm_per_s``."""

    shape: str
    point_mm: tuple[float, float]
    stiffness_N_per_mm: float
    normal: tuple[float, float] = (0.0, -1.0)
    radius_mm: float = 0.0
    damping_N_s_per_mm: float = 0.0
    velocity_mm_per_s: tuple[float, float] = (0.0, 0.0)
    name: str = ""
    #: plane only: the face's half extent along its surface from ``point_mm`` (a plate: a
    #: point beside it or deeper than that behind it is clear); 0: the whole half-plane
    half_width_mm: float = 0.0
    #: an obstacle with a stiffness: its centre and motion are the obstacle's
    obstacle: Obstacle | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.shape not in ENV_SHAPES:
            raise ParameterError(
                "shape", f"must be one of {', '.join(ENV_SHAPES)}, got {self.shape!r}"
            )
        _pair("point_mm", self.point_mm)
        _pair("velocity_mm_per_s", self.velocity_mm_per_s)
        positive("stiffness_N_per_mm", self.stiffness_N_per_mm)
        non_negative("damping_N_s_per_mm", self.damping_N_s_per_mm)
        if self.shape == "plane":
            nx, nz = _pair("normal", self.normal)
            norm = math.hypot(nx, nz)
            if norm < 1e-9:
                raise ParameterError("normal", f"must not be zero, got {self.normal!r}")
            object.__setattr__(self, "normal", (nx / norm, nz / norm))
            non_negative("half_width_mm", self.half_width_mm)
        else:
            positive("radius_mm", self.radius_mm)

    @staticmethod
    def from_obstacle(o: Obstacle, stiffness_N_per_mm: float, damping: float = 0.0) -> Environment:
        """The contact body of an obstacle with a stiffness (a circle, or a sphere on y = 0)."""
        if o.shape not in ("circle", "sphere"):
            raise ParameterError("shape", f"a {o.shape} cannot carry a stiffness (circle, sphere)")
        c = o.center_mm
        return Environment(
            "circle",
            (c[0], c[2]),
            stiffness_N_per_mm,
            radius_mm=o.radius_mm,
            damping_N_s_per_mm=damping,
            name=o.name or "obstacle",
            obstacle=o,
        )

    def origin_at(self, t_s: float) -> tuple[float, float]:
        """The plane's point or the circle's centre at time t (s)."""
        if self.obstacle is not None:
            c = self.obstacle.center_at(t_s)
            return float(c[0]), float(c[2])
        v = self.velocity_mm_per_s
        return self.point_mm[0] + v[0] * t_s, self.point_mm[1] + v[1] * t_s

    def depths(self, x_mm: Array, z_mm: Array, t_s: float, shaft_radius_mm: float) -> Array:
        """How deep each backbone point's shaft is inside the body (mm, < 0: clear of it)."""
        ox, oz = self.origin_at(t_s)
        if self.shape == "plane":
            nx, nz = self.normal
            d = np.asarray(shaft_radius_mm - ((x_mm - ox) * nx + (z_mm - oz) * nz), float)
            w = self.half_width_mm
            if w > 0.0:  # a plate: beside its face, or through it, is clear
                along = (x_mm - ox) * nz - (z_mm - oz) * nx
                d = np.where((np.abs(along) <= w) & (d <= w), d, -np.inf)
            return d
        return np.asarray(self.radius_mm + shaft_radius_mm - np.hypot(x_mm - ox, z_mm - oz), float)

    def normal_at(self, x_mm: float, z_mm: float, t_s: float) -> tuple[float, float]:
        """The unit normal out of the body nearest (x, z): the direction it pushes."""
        if self.shape == "plane":
            return self.normal
        ox, oz = self.origin_at(t_s)
        dx, dz = x_mm - ox, z_mm - oz
        d = math.hypot(dx, dz)
        return (dx / d, dz / d) if d > 1e-12 else (0.0, 1.0)


@dataclass(frozen=True)
class TipLoads:
    """A timed probe force at the tip: knots (t_s, (f_x, f_z) N), times non-decreasing."""

    knots: tuple[tuple[float, tuple[float, float]], ...] = ()

    def __post_init__(self) -> None:
        for i, (t, f) in enumerate(self.knots):
            non_negative(f"tip_loads[{i}].t_s", t)
            _pair(f"tip_loads[{i}].force_N", f)
        for i, ((a, _), (b, _)) in enumerate(itertools.pairwise(self.knots)):
            if b < a:
                raise ParameterError(f"tip_loads[{i + 1}].t_s", "times must not decrease")

    def at(self, t_s: float) -> tuple[float, float]:
        """The tip force at time t (N, base frame x and z)."""
        ks = self.knots
        if not ks or t_s < ks[0][0]:
            return (0.0, 0.0)
        for (ta, fa), (tb, fb) in itertools.pairwise(ks):
            if ta <= t_s < tb:
                w = (t_s - ta) / (tb - ta)
                return (fa[0] + w * (fb[0] - fa[0]), fa[1] + w * (fb[1] - fa[1]))
        return ks[-1][1]


@dataclass(frozen=True)
class ExternalLoads:
    """Everything outside the manipulator that can push it."""

    environments: tuple[Environment, ...] = ()
    tip_loads: TipLoads = field(default_factory=TipLoads)

    @property
    def empty(self) -> bool:
        return not self.environments and not self.tip_loads.knots

    @property
    def time_varying(self) -> bool:
        """Whether the loads change with time alone (a moving body, a damper, a timed probe):
        a still shaft's equilibrium must then be solved again."""
        if self.tip_loads.knots:
            return True
        for e in self.environments:
            moving = any(e.velocity_mm_per_s) or (
                e.obstacle is not None and e.obstacle.max_speed_mm_per_s() > 0.0
            )
            if moving or e.damping_N_s_per_mm > 0.0:
                return True
        return False

    def to_dict(self) -> dict[str, Any]:
        """The scenario format (``core.scenario.loads_from_dict`` reads it back): plain
        environments, the stiff obstacles as obstacles, the tip loads."""
        envs: list[dict[str, Any]] = []
        obstacles: list[dict[str, Any]] = []
        for e in self.environments:
            common: dict[str, Any] = {
                "stiffness_N_per_mm": e.stiffness_N_per_mm,
                "damping_N_s_per_mm": e.damping_N_s_per_mm,
                "name": e.name,
            }
            o = e.obstacle
            if o is not None:
                obstacles.append(
                    {
                        "shape": o.shape,
                        "center_mm": list(o.center_mm),
                        "radius_mm": o.radius_mm,
                        "velocity_mm_per_s": list(o.velocity_mm_per_s),
                        **(
                            {"path": [{"t_s": t, "center_mm": list(c)} for t, c in o.path]}
                            if o.path
                            else {}
                        ),
                        **common,
                        "name": o.name,
                    }
                )
            elif e.shape == "plane":
                envs.append(
                    {
                        "shape": "plane",
                        "point_mm": list(e.point_mm),
                        "normal": list(e.normal),
                        "half_width_mm": e.half_width_mm,
                        "velocity_mm_per_s": list(e.velocity_mm_per_s),
                        **common,
                    }
                )
            else:
                envs.append(
                    {
                        "shape": "circle",
                        "center_mm": list(e.point_mm),
                        "radius_mm": e.radius_mm,
                        "velocity_mm_per_s": list(e.velocity_mm_per_s),
                        **common,
                    }
                )
        tips = [{"t_s": t, "force_N": list(f)} for t, f in self.tip_loads.knots]
        return {"environment": envs, "obstacles": obstacles, "tip_loads": tips}


@dataclass(frozen=True)
class Contact:
    """One environment's force on the backbone (the simulated force sensor's truth)."""

    name: str
    s_mm: float  # arc length of the contact point from the base
    point_mm: tuple[float, float]  # (x, z), base frame (insertion included)
    force_N: tuple[float, float]  # (f_x, f_z) on the manipulator, base frame
    depth_mm: float
