"""Foxglove's well-known types, in protobuf with the official definitions
(``foxglove-schemas-protobuf``): ``foxglove.SceneUpdate`` for backbones, obstacles and the
reference, ``foxglove.PointCloud`` for each backbone's samples, ``foxglove.FrameTransform`` for
the tip, ``foxglove.Log`` for events. Foxglove, Lichtblick and Rerun decode them as they are
(Rerun decodes these types only in protobuf; it turns PointCloud into ``Points3D``,
FrameTransform into ``Transform3D`` and Log into ``TextLog``, and shows SceneUpdate as its
fields: the point clouds are what draws the backbones there).

Foxglove works in metres: the builders take mm and convert. Every message's own timestamp is
its log time (ns since the epoch), so viewers that go by either agree. The caller hands the
recorder plain data (:class:`Scene`, a tip point, an event dict); the protobuf is built in the
recorder's thread by the channel's ``encode``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap_protobuf.schema import build_file_descriptor_set

from recordings.channels import ChannelSpec

__all__ = [
    "Scene",
    "frame_transform",
    "frame_transform_channel",
    "log_channel",
    "log_message",
    "point_cloud",
    "point_cloud_channel",
    "scene_channel",
    "scene_update",
]

FRAME_ID = "base"
_MEASURED_RGBA = (0.1, 0.6, 1.0, 1.0)
_MODEL_RGBA = (1.0, 0.6, 0.1, 0.8)
_OBSTACLE_RGBA = (0.8, 0.2, 0.2, 0.5)
_REFERENCE_RGBA = (0.2, 0.9, 0.2, 1.0)
_LEVELS = {"info": Log.INFO, "warning": Log.WARNING, "error": Log.ERROR}


@dataclass(frozen=True)
class Scene:
    """What one ``/scene`` message draws, in mm in the x–z plane of the base frame."""

    measured_xz: Sequence[Sequence[float]] | None = None
    model_xz: Sequence[Sequence[float]] | None = None
    obstacles: Sequence[tuple[Sequence[float], float]] = field(default_factory=tuple)
    reference_xz: Sequence[float] | None = None
    #: the tip-force estimate as an arrow: its tail and its head (the load's point), x–z mm,
    #: and whether the contact alarm is up (red) or not (yellow)
    force_arrow: tuple[Sequence[float], Sequence[float], bool] | None = None


_FORCE_RGBA = (0.98, 0.86, 0.16, 1.0)
_CONTACT_RGBA = (1.0, 0.24, 0.24, 1.0)


def _channel(cls: Any, encode: Any) -> ChannelSpec:
    fds = build_file_descriptor_set(cls).SerializeToString()
    return ChannelSpec(cls.DESCRIPTOR.full_name, "protobuf", fds, "protobuf", encode)


def _identity(pose: Any) -> None:
    """An identity pose, both parts set (a reader must not have to assume defaults)."""
    pose.position.SetInParent()
    pose.orientation.w = 1.0


def _set_xz(p: Any, xz: Sequence[float]) -> None:
    p.x, p.y, p.z = xz[0] / 1000.0, 0.0, xz[1] / 1000.0


def _set_rgba(c: Any, rgba: tuple[float, float, float, float]) -> None:
    c.r, c.g, c.b, c.a = rgba


def scene_update(log_time_ns: int, scene: Scene) -> SceneUpdate:
    """Backbones (line strips), obstacles and the reference (spheres), in frame ``base``."""
    msg = SceneUpdate()

    def entity(eid: str) -> Any:
        e = msg.entities.add()
        e.timestamp.FromNanoseconds(log_time_ns)
        e.lifetime.SetInParent()  # zero: until replaced (set, not left out: strict readers)
        e.frame_id, e.id, e.frame_locked = FRAME_ID, eid, False
        return e

    for eid, pts, rgba in (
        ("measured", scene.measured_xz, _MEASURED_RGBA),
        ("model", scene.model_xz, _MODEL_RGBA),
    ):
        if pts:
            line = entity(eid).lines.add()
            line.type = line.LINE_STRIP
            _identity(line.pose)
            line.thickness = 0.001
            line.scale_invariant = False
            for p in pts:
                _set_xz(line.points.add(), p)
            _set_rgba(line.color, rgba)
    obs = entity("obstacles")
    for c, r in scene.obstacles:
        s = obs.spheres.add()
        _set_xz(s.pose.position, c)
        s.pose.orientation.w = 1.0
        s.size.x = s.size.y = s.size.z = 2 * r / 1000.0
        _set_rgba(s.color, _OBSTACLE_RGBA)
    if scene.reference_xz is not None:
        s = entity("reference").spheres.add()
        _set_xz(s.pose.position, scene.reference_xz)
        s.pose.orientation.w = 1.0
        s.size.x = s.size.y = s.size.z = 0.002
        _set_rgba(s.color, _REFERENCE_RGBA)
    if scene.force_arrow is not None:
        tail, head, contact = scene.force_arrow
        dx, dz = (head[0] - tail[0]) / 1000.0, (head[1] - tail[1]) / 1000.0
        length = math.hypot(dx, dz)
        if length > 1e-9:
            a = entity("tip_force").arrows.add()
            _set_xz(a.pose.position, tail)
            # an arrow points along its pose's +x: turn +x about y onto (dx, 0, dz)
            half = 0.5 * math.atan2(-dz, dx)
            a.pose.orientation.w, a.pose.orientation.y = math.cos(half), math.sin(half)
            a.head_length = min(0.003, 0.4 * length)
            a.shaft_length = length - a.head_length
            a.shaft_diameter, a.head_diameter = 0.0012, 0.003
            _set_rgba(a.color, _CONTACT_RGBA if contact else _FORCE_RGBA)
    return msg


def frame_transform(log_time_ns: int, tip_xz: Sequence[float]) -> FrameTransform:
    """The tip frame in the base frame (position only: the planar tip's orientation is not
    estimated on this channel)."""
    msg = FrameTransform(parent_frame_id=FRAME_ID, child_frame_id="tip")
    msg.timestamp.FromNanoseconds(log_time_ns)
    _set_xz(msg.translation, tip_xz)
    msg.rotation.w = 1.0
    return msg


def point_cloud(log_time_ns: int, points_xz: Sequence[Sequence[float]]) -> PointCloud:
    """Backbone samples as a point cloud in frame ``base`` (x, y, z float32, m)."""
    msg = PointCloud(frame_id=FRAME_ID, point_stride=12)
    msg.timestamp.FromNanoseconds(log_time_ns)
    _identity(msg.pose)
    for k, name in enumerate("xyz"):
        msg.fields.add(name=name, offset=4 * k, type=PackedElementField.FLOAT32)
    xyz = np.zeros((len(points_xz), 3), dtype=np.float32)
    if len(points_xz):
        p = np.asarray(points_xz, dtype=np.float64)
        xyz[:, 0], xyz[:, 2] = p[:, 0] / 1000.0, p[:, 1] / 1000.0
    msg.data = xyz.tobytes()
    return msg


def log_message(log_time_ns: int, event: Mapping[str, Any]) -> Log:
    """An event (``kind``, ``message``, ``severity``) as a log line named by its kind."""
    msg = Log(
        level=_LEVELS.get(str(event.get("severity", "info")), Log.INFO),
        message=str(event.get("message", "")),
        name=f"tendril.{event.get('kind', 'event')}",
    )
    msg.timestamp.FromNanoseconds(log_time_ns)
    return msg


def scene_channel() -> ChannelSpec:
    """``foxglove.SceneUpdate``; messages are :class:`Scene`."""
    return _channel(SceneUpdate, lambda s, t: scene_update(t, s).SerializeToString())


def point_cloud_channel() -> ChannelSpec:
    """``foxglove.PointCloud``; messages are ``[[x, z], …]`` (mm)."""
    return _channel(PointCloud, lambda p, t: point_cloud(t, p).SerializeToString())


def frame_transform_channel() -> ChannelSpec:
    """``foxglove.FrameTransform`` base → tip; messages are the tip's ``[x, z]`` (mm)."""
    return _channel(FrameTransform, lambda p, t: frame_transform(t, p).SerializeToString())


def log_channel() -> ChannelSpec:
    """``foxglove.Log``; messages are event dicts."""
    return _channel(Log, lambda e, t: log_message(t, e).SerializeToString())
