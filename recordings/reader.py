"""Reading sessions back, including files a crash left unfinished."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

__all__ = ["Session", "read_session"]


@dataclass
class Session:
    """What a file holds: messages per topic (decoded JSON, in log-time order), metadata,
    schemas, and whether the file was complete."""

    messages: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[str, tuple[str, dict[str, Any]]] = field(default_factory=dict)
    complete: bool = False
    error: str | None = None

    def topic(self, name: str) -> list[dict[str, Any]]:
        return [m for _, m in self.messages.get(name, [])]


def _records(path: Path) -> Iterator[Any]:
    with path.open("rb") as f:
        yield from StreamReader(f, skip_magic=False, validate_crcs=True).records


def read_session(path: str | Path, topics: set[str] | None = None) -> Session:
    """Read every record in file order. A file without its summary (the writer was killed)
    is read up to its last whole chunk: ``complete`` False and ``error`` says where it ended."""
    p = Path(path)
    out = Session()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        for rec in _records(p):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
                sch = schemas.get(rec.schema_id)
                if sch is not None:
                    out.schemas[rec.topic] = (sch.name, json.loads(sch.data or b"{}"))
                out.messages.setdefault(rec.topic, [])
            elif isinstance(rec, Message):
                topic = channels[rec.channel_id].topic
                if topics is None or topic in topics:
                    out.messages[topic].append((rec.log_time, json.loads(rec.data)))
            elif isinstance(rec, Metadata):
                out.metadata[rec.name] = dict(rec.metadata)
        out.complete = True
    except (McapError, EOFError, ValueError, KeyError, OSError) as e:
        out.error = f"{type(e).__name__}: {e}"
    for msgs in out.messages.values():
        msgs.sort(key=lambda m: m[0])
    return out
