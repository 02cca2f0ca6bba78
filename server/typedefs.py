"""The page's types of the WebSocket's messages, generated: the telemetry message from
:class:`server.rt.protocol.Snapshot` (through its model, :data:`server.messages.Telemetry`),
every message ``/ws`` sends from ``server/ws_messages.py`` (``ServerMessage``, their union).

``Snapshot`` is the one definition of a tick snapshot's fields: the loop builds it (mypy
checks the keys), its model validates every recorded message (the recording tests), the
recording's ``/loop/tick`` schema is made from it, and the page gets ``web/js/telemetry.js``
from it: a JSDoc typedef and ``TELEMETRY_FIELDS``, the list of its field names.
``tests/test_typedefs.py`` fails when the committed file drifts from what this module
generates, and when the page's plots or the replay's keys name a field the model does not
have. Regenerate with::

    .venv/bin/python -m server.typedefs
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, TypeAdapter

from server.messages import Telemetry
from server.rt.envelope import Event
from server.rt.protocol import Snapshot
from server.ws_messages import WS_MESSAGES, ws_type

__all__ = ["TYPEDEF_PATH", "jsdoc", "main"]

TYPEDEF_PATH = Path(__file__).resolve().parents[1] / "web" / "js" / "telemetry.js"


def _type(node: dict[str, Any]) -> str:
    """A JSON-schema node as a JSDoc type expression (``| undefined`` for optional fields is
    added by the caller)."""
    if "$ref" in node:
        return str(node["$ref"]).rsplit("/", 1)[-1]
    if "const" in node:
        return json.dumps(node["const"])
    if "enum" in node:
        return " | ".join(json.dumps(v) for v in node["enum"])
    if "anyOf" in node:
        kinds = [_type(n) for n in node["anyOf"] if n.get("type") != "null"]
        return kinds[0] if len(kinds) == 1 else "(" + " | ".join(kinds) + ")"
    kind = node.get("type")
    if kind == "array":
        inner = _type(node.get("items", {}))
        return f"{inner}[]" if " " not in inner else f"Array<{inner}>"
    return {
        "number": "number",
        "integer": "number",
        "string": "string",
        "boolean": "boolean",
        "object": "Object<string, *>",
    }.get(str(kind), "*")


def _typedef(name: str, schema: dict[str, Any]) -> list[str]:
    required = set(schema.get("required", []))
    lines = ["/**"]
    doc = " ".join(str(schema.get("description", "")).split())
    if doc:
        lines.append(f" * {doc}")
    if "enum" in schema:
        return [*lines, f" * @typedef {{{_type(schema)}}} {name}", " */"]
    lines.append(f" * @typedef {{object}} {name}")
    for field, node in schema["properties"].items():
        text = " ".join(str(node.get("description", "")).split())
        ref = field if field in required else f"[{field}]"
        lines.append(f" * @property {{{_type(node)}}} {ref}{' ' + text if text else ''}")
    lines.append(" */")
    return lines


def _ws_typedef(td: type) -> list[str]:
    """A WebSocket message's typedef: its own fields, over its base's (``Telemetry`` for the
    snapshot's, ``Event`` for an event's) as an intersection."""
    base = next((b for b in td.__orig_bases__ if b in _WS_BASES), None)  # type: ignore[attr-defined]
    schema = TypeAdapter(td).json_schema()
    inherited = base.__required_keys__ | base.__optional_keys__ if base is not None else set()
    own = {
        "description": schema.get("description", ""),
        "properties": {k: v for k, v in schema["properties"].items() if k not in inherited},
        "required": [k for k in schema.get("required", []) if k not in inherited],
    }
    if base is None:
        return _typedef(td.__name__, own)
    lines = _typedef(f"{td.__name__}Own", own)
    doc = " ".join(str(own["description"]).split())
    return [
        *lines,
        "",
        "/**",
        f" * {doc}",
        f" * @typedef {{{_WS_BASES[base]} & {td.__name__}Own}} {td.__name__}",
        " */",
    ]


#: the TypedDicts a WebSocket message extends, by their typedef's name
_WS_BASES: dict[type, str] = {Snapshot: "Telemetry", Event: "LoopEvent"}


def jsdoc(model: type[BaseModel] = Telemetry) -> str:
    """The generated module's text: the typedefs of ``model`` and of the models it uses, the
    list of its fields, and the WebSocket's messages (``server/ws_messages.py``) with their
    union ``ServerMessage``."""
    schema = model.model_json_schema()
    out = [
        "// @ts-check",
        "// Generated from server/rt/protocol.py (Snapshot) and server/ws_messages.py by",
        "// `python -m server.typedefs`: do not edit. tests/test_typedefs.py fails when this",
        "// file and the models disagree.",
        "",
    ]
    for name, sub in sorted(schema.get("$defs", {}).items()):
        out += [*_typedef(name, sub), ""]
    out += _typedef(model.__name__, schema)
    fields = ", ".join(json.dumps(f) for f in schema["properties"])
    out += [
        "",
        f"/** The fields of a {model.__name__} message, in the model's order. */",
        f"export const TELEMETRY_FIELDS = Object.freeze([{fields}]);",
        "",
    ]
    event = TypeAdapter(Event).json_schema()
    out += [*_typedef("LoopEvent", event), ""]
    for td in WS_MESSAGES:
        out += [*_ws_typedef(td), ""]
    union = " | ".join(td.__name__ for td in WS_MESSAGES)
    out += [
        "/**",
        " * Every message the WebSocket /ws sends, told apart by its `type`.",
        f" * @typedef {{{union}}} ServerMessage",
        " */",
        "",
        "/** The `type` of every message the WebSocket sends. */",
        "export const SERVER_MESSAGE_TYPES = Object.freeze(["
        + ", ".join(json.dumps(ws_type(td)) for td in WS_MESSAGES)
        + "]);",
        "",
    ]
    return "\n".join(out)


def main() -> int:
    TYPEDEF_PATH.write_text(jsdoc(), encoding="utf-8")
    print(f"wrote {TYPEDEF_PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
