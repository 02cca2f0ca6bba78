"""The console's plan as plain tables, the scenario file's form (``docs/scenarios.md``): what
the console holds, the API answers, the session's metadata records and the 3-D view draws.
Points are x–z pairs in mm (the planar canvas's; the scenario file's 2-element form)."""

from typing import NotRequired

from typing_extensions import TypedDict

from server.rt.protocol import JsonObject

__all__ = ["ObstacleTable", "Plan", "TrajectoryTable"]


class TrajectoryTable(TypedDict):
    """A scenario file's ``trajectory`` table, as the plan keeps the applied path."""

    type: str  # spline | polyline
    waypoints_mm: list[list[float]]  # [x, z], mm
    speed_mm_per_s: float
    dwell_s: list[float]  # [start, end], s


class ObstacleTable(TypedDict):
    """One obstacle of the plan (the API's ``ObstacleBody``), x–z, mm."""

    shape: NotRequired[str]  # circle
    center_mm: list[float]
    radius_mm: float
    velocity_mm_per_s: NotRequired[list[float]]
    name: NotRequired[str]


class Plan(TypedDict):
    """The path applied, the obstacles by id, the start insertion and, for a loaded scenario,
    what the simulated shaft can touch (its ``environment`` and ``tip_loads``)."""

    trajectory: TrajectoryTable | None
    obstacles: dict[str, ObstacleTable]
    insertion_mm: float
    environment: NotRequired[JsonObject]
