"""JSON encoding for the recorder and the WebSocket telemetry.

orjson, not the standard library: on a recorded 1 kHz loop tick (≈2.9 kB) it takes 7.6 µs
against 163 µs, so at 1 kHz the standard encoder alone took a sixth of the server's core.
Two differences that matter: NaN and ±inf become ``null`` (valid JSON; the standard library
writes ``NaN``, which a browser's ``JSON.parse`` rejects), and numpy arrays and scalars are
encoded as lists and numbers. Output is compact (no spaces).
"""

from __future__ import annotations

from typing import Any

import orjson

__all__ = ["json_bytes", "json_text"]

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def json_bytes(obj: Any) -> bytes:
    """``obj`` as compact UTF-8 JSON; raises ``TypeError`` for what JSON cannot hold."""
    return orjson.dumps(obj, option=_OPTIONS)


def json_text(obj: Any) -> str:
    """As :func:`json_bytes`, decoded (for text WebSocket frames)."""
    return json_bytes(obj).decode()
