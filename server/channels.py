"""The channels of a session file (the console's and a headless experiment's alike), from the
wire models in :mod:`server.messages`:

| topic | schema | message handed to the recorder |
| --- | --- | --- |
| ``/loop/tick`` | ``tendril.Telemetry`` (JSON) | the loop's snapshot |
| ``/loop/stats`` | ``tendril.LoopStats`` (JSON) | the snapshot (its timing fields are kept) |
| ``/fbg/raw`` | ``tendril.FbgRaw`` (JSON) | the loop's columns of raw samples |
| ``/events`` | ``tendril.Event`` (JSON) | an event dict |
| ``/log`` | ``foxglove.Log`` (protobuf) | the same event dict |
| ``/commands`` | ``tendril.Command`` (JSON) | ``(op, client, args)`` |
| ``/scene`` | ``foxglove.SceneUpdate`` (protobuf) | :class:`recordings.foxglove.Scene` |
| ``/tip`` | ``foxglove.FrameTransform`` (protobuf) | the tip's ``[x, z]`` in mm |
| ``/backbone/measured``, ``…/model`` | ``foxglove.PointCloud`` (protobuf) | ``[[x, z], …]`` mm |

In the JSON channels a field with no value is left out, backbones (``measured_xz``,
``model_xz``) are arrays of ``{"x", "z"}`` points (mm), and raw samples are one object each:
the forms Lichtblick's and Foxglove's parsers read (:mod:`recordings.viewer_schema`);
:func:`recordings.reader.read_session` gives the ``[x, z]`` lists back.
"""

from __future__ import annotations

from collections.abc import Mapping

from recordings.channels import ChannelSpec, json_channel
from recordings.foxglove import (
    frame_transform_channel,
    log_channel,
    point_cloud_channel,
    scene_channel,
)
from recordings.jsonenc import json_text
from recordings.viewer_schema import drop_none, points_to_objects
from server.messages import CommandRecord, EventMessage, FbgRaw, LoopStats, Telemetry
from server.rt.envelope import FbgOut
from server.rt.protocol import JsonObject, Snapshot, StatsRow

__all__ = ["CHANNELS", "POINT_FIELDS", "STATS_KEYS"]

#: the snapshot's backbones, recorded as arrays of points
POINT_FIELDS = ("measured_xz", "model_xz")
#: the snapshot's fields on ``/loop/stats``
STATS_KEYS = tuple(LoopStats.model_fields)


def _tick(snap: Snapshot) -> JsonObject:
    return points_to_objects(drop_none(snap), POINT_FIELDS)


def _stats(snap: StatsRow | Snapshot) -> JsonObject:
    """A StatsRow as it came, or a whole snapshot's share of it (≤ 100 Hz)."""
    row: Mapping[str, object] = snap
    out = {k: row[k] for k in STATS_KEYS if row.get(k) is not None}
    xz = row.get("measured_xz")
    if isinstance(xz, list) and xz and "measured_tip_mm" not in out:
        out["measured_tip_mm"] = xz[-1]
    return out


def _fbg(raw: FbgOut) -> JsonObject:
    samples = [
        {"sequence": q, "stamp_ns": t, "wavelengths_nm": lam}
        for q, t, lam in zip(raw.sequence, raw.sample_stamp_ns, raw.wavelengths_nm, strict=True)
    ]
    return {"tick": raw.tick, "stamp_ns": raw.stamp_ns, "samples": samples}


def _command(cmd: tuple[str, str, Mapping[str, object]]) -> JsonObject:
    op, client, args = cmd
    return {"op": op, "client": client, "args": json_text(args)}


def _channels() -> dict[str, ChannelSpec]:
    return {
        "/loop/tick": json_channel(
            "tendril.Telemetry", Telemetry.model_json_schema(), _tick, POINT_FIELDS
        ),
        "/loop/stats": json_channel("tendril.LoopStats", LoopStats.model_json_schema(), _stats),
        "/fbg/raw": json_channel("tendril.FbgRaw", FbgRaw.model_json_schema(), _fbg),
        "/events": json_channel("tendril.Event", EventMessage.model_json_schema()),
        "/log": log_channel(),
        "/commands": json_channel("tendril.Command", CommandRecord.model_json_schema(), _command),
        "/scene": scene_channel(),
        "/tip": frame_transform_channel(),
        "/backbone/measured": point_cloud_channel(),
        "/backbone/model": point_cloud_channel(),
    }


CHANNELS: dict[str, ChannelSpec] = _channels()
