"""Foxglove's well-known schemas, as JSON schemas, and builders for the messages Tendril
records with them (``foxglove.SceneUpdate`` for backbones and obstacles,
``foxglove.FrameTransform`` for the tip). Foxglove, Lichtblick and Rerun match them by name.
Foxglove works in metres: the builders take mm and convert."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["FRAME_TRANSFORM", "SCENE_UPDATE", "frame_transform", "scene_update"]

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VEC3 = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z")},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("r", "g", "b", "a")},
}
_LINE = {
    "type": "object",
    "properties": {
        "type": {"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
        "pose": _POSE,
        "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _VEC3},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer"}},
    },
}
_SPHERE = {
    "type": "object",
    "properties": {"pose": _POSE, "size": _VEC3, "color": _COLOR},
}
_ARROW = {
    "type": "object",
    "properties": {
        "pose": _POSE,
        "shaft_length": {"type": "number"},
        "shaft_diameter": {"type": "number"},
        "head_length": {"type": "number"},
        "head_diameter": {"type": "number"},
        "color": _COLOR,
    },
}
_ENTITY = {
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _TIME,
        "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array", "items": {"type": "object"}},
        "arrows": {"type": "array", "items": _ARROW},
        "cubes": {"type": "array", "items": {"type": "object"}},
        "spheres": {"type": "array", "items": _SPHERE},
        "cylinders": {"type": "array", "items": {"type": "object"}},
        "lines": {"type": "array", "items": _LINE},
        "triangles": {"type": "array", "items": {"type": "object"}},
        "texts": {"type": "array", "items": {"type": "object"}},
        "models": {"type": "array", "items": {"type": "object"}},
    },
}
SCENE_UPDATE: dict[str, Any] = {
    "title": "foxglove.SceneUpdate",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": _ENTITY},
    },
}
FRAME_TRANSFORM: dict[str, Any] = {
    "title": "foxglove.FrameTransform",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VEC3,
        "rotation": _QUAT,
    },
}

_IDENTITY = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0, "y": 0, "z": 0, "w": 1},
}


def _time(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def _xz(p: Sequence[float]) -> dict[str, float]:
    return {"x": p[0] / 1000.0, "y": 0.0, "z": p[1] / 1000.0}


def _rgba(c: tuple[float, float, float, float]) -> dict[str, float]:
    return dict(zip("rgba", c, strict=True))


def scene_update(
    stamp_ns: int,
    measured_xz: Sequence[Sequence[float]] | None,
    model_xz: Sequence[Sequence[float]] | None,
    obstacles: Sequence[tuple[Sequence[float], float]],
    reference_xz: Sequence[float] | None,
) -> dict[str, Any]:
    """Backbones (line strips), obstacles (spheres) and the reference point, in frame ``base``."""
    t = _time(stamp_ns)

    def entity(eid: str, **prims: Any) -> dict[str, Any]:
        return {
            "timestamp": t,
            "frame_id": "base",
            "id": eid,
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False,
            **prims,
        }

    ents = []
    for eid, pts, color in (
        ("measured", measured_xz, (0.1, 0.6, 1.0, 1.0)),
        ("model", model_xz, (1.0, 0.6, 0.1, 0.8)),
    ):
        if pts:
            ents.append(
                entity(
                    eid,
                    lines=[
                        {
                            "type": 0,
                            "pose": _IDENTITY,
                            "thickness": 0.001,
                            "scale_invariant": False,
                            "points": [_xz(p) for p in pts],
                            "color": _rgba(color),
                        }
                    ],
                )
            )
    spheres = [
        {
            "pose": {"position": _xz(c), "orientation": _IDENTITY["orientation"]},
            "size": {"x": 2 * r / 1000.0, "y": 2 * r / 1000.0, "z": 2 * r / 1000.0},
            "color": _rgba((0.8, 0.2, 0.2, 0.5)),
        }
        for c, r in obstacles
    ]
    ents.append(entity("obstacles", spheres=spheres))
    if reference_xz is not None:
        ents.append(
            entity(
                "reference",
                spheres=[
                    {
                        "pose": {
                            "position": _xz(reference_xz),
                            "orientation": _IDENTITY["orientation"],
                        },
                        "size": {"x": 0.002, "y": 0.002, "z": 0.002},
                        "color": _rgba((0.2, 0.9, 0.2, 1.0)),
                    }
                ],
            )
        )
    return {"deletions": [], "entities": ents}


def frame_transform(stamp_ns: int, tip_xz: Sequence[float]) -> dict[str, Any]:
    """The tip frame in the base frame (position only; the planar tip's orientation is not
    estimated on this channel)."""
    return {
        "timestamp": _time(stamp_ns),
        "parent_frame_id": "base",
        "child_frame_id": "tip",
        "translation": _xz(tip_xz),
        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
    }
