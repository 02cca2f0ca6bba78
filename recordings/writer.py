"""The session recorder: one MCAP file per session, written by a thread of its own.

* zstd chunks, all indexes (mcap's writer), a flush every ``flush_s`` seconds: a crash loses at
  most the last few seconds; :func:`recordings.reader.read_session` recovers a file that was
  never finished (no summary, a torn last record);
* channels are JSON with JSON schemas, given by the caller per topic (the server's pydantic
  models; Foxglove's well-known schemas for 3-D, :mod:`recordings.foxglove`);
* session metadata (``session``: uid, operator, start/stop time, exit status and reason,
  software versions) as MCAP metadata, the configuration as an attachment;
* :meth:`SessionRecorder.put` never blocks: a full queue drops the message and counts it
  (:attr:`SessionRecorder.drops`).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from recordings.jsonenc import json_bytes

__all__ = ["SessionRecorder"]

log = logging.getLogger(__name__)
_STOP = object()


def _now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds")


class SessionRecorder:
    """Records to ``path``. ``schemas``: topic → (schema name, JSON schema)."""

    def __init__(
        self,
        path: Path,
        schemas: Mapping[str, tuple[str, dict[str, Any]]],
        metadata: Mapping[str, str],
        config_text: str = "",
        flush_s: float = 2.0,
        max_queue: int = 200_000,
    ) -> None:
        self.path = Path(path)
        self.metadata = dict(metadata)
        self.metadata.setdefault("start_time", _now_iso())
        self.flush_s = flush_s
        self.drops = 0
        self.written = 0
        self.counts: dict[str, int] = {}
        self._q: queue.Queue[Any] = queue.Queue(maxsize=max_queue)
        self._file = self.path.open("wb")
        self._w = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=512 * 1024)
        self._w.start(profile="", library="tendril")
        self._channels: dict[str, int] = {}
        for topic, (name, schema) in schemas.items():
            sid = self._w.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._w.register_channel(topic, "json", sid)
            self.counts[topic] = 0
        if config_text:
            now = time.time_ns()
            self._w.add_attachment(
                now, now, "config.toml", "application/toml", config_text.encode()
            )
        self._w.add_metadata("session_start", {k: str(v) for k, v in self.metadata.items()})
        self._w.flush()  # type: ignore[no-untyped-call]
        self._failure: BaseException | None = None
        self._finished = False
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()

    def put(self, topic: str, log_time_ns: int, message: Mapping[str, Any]) -> None:
        """Queue one message (never blocks; dropped and counted when the queue is full)."""
        if self._finished:
            return
        try:
            self._q.put_nowait((topic, log_time_ns, message))
        except queue.Full:
            self.drops += 1

    def _run(self) -> None:
        last_flush = time.monotonic()
        seq = 0
        try:
            while True:
                try:
                    item = self._q.get(timeout=0.2)
                except queue.Empty:
                    item = None
                if item is _STOP:
                    break
                if item is not None:
                    topic, t_ns, msg = item
                    seq += 1
                    self._w.add_message(
                        self._channels[topic],
                        log_time=t_ns,
                        publish_time=t_ns,
                        data=json_bytes(msg),
                        sequence=seq,
                    )
                    self.counts[topic] += 1
                    self.written += 1
                if time.monotonic() - last_flush >= self.flush_s:
                    self._w.flush()  # type: ignore[no-untyped-call]
                    last_flush = time.monotonic()
        except BaseException as e:  # stored: finish() reports it
            log.exception("recorder thread failed")
            self._failure = e

    def finish(self, exit_status: str, reason: str = "") -> dict[str, str]:
        """Drain the queue, write the closing metadata and the summary, close the file."""
        if self._finished:
            return self.metadata
        self._finished = True
        self._q.put(_STOP)
        self._thread.join(30.0)
        self.metadata.update(
            stop_time=_now_iso(),
            exit_status=exit_status,
            reason=reason,
            drops=str(self.drops),
            messages=str(self.written),
        )
        try:
            self._w.add_metadata("session", {k: str(v) for k, v in self.metadata.items()})
            self._w.finish()  # type: ignore[no-untyped-call]
        finally:
            self._file.close()
        if self._failure is not None:
            raise RuntimeError(f"recording {self.path.name} failed: {self._failure!r}")
        return self.metadata
