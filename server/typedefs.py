"""The page's type of a telemetry message, generated from :class:`server.rt.protocol.Snapshot`
(through its model, :data:`server.messages.Telemetry`).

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

from pydantic import BaseModel

from server.messages import Telemetry

__all__ = ["TYPEDEF_PATH", "jsdoc", "main"]

TYPEDEF_PATH = Path(__file__).resolve().parents[1] / "web" / "js" / "telemetry.js"


def _type(node: dict[str, Any]) -> str:
    """A JSON-schema node as a JSDoc type expression (``| undefined`` for optional fields is
    added by the caller)."""
    if "$ref" in node:
        return str(node["$ref"]).rsplit("/", 1)[-1]
    if "enum" in node:
        return " | ".join(json.dumps(v) for v in node["enum"])
    if "anyOf" in node:
        kinds = [_type(n) for n in node["anyOf"] if n.get("type") != "null"]
        return kinds[0] if len(kinds) == 1 else "(" + " | ".join(kinds) + ")"
    kind = node.get("type")
    if kind == "array":
        inner = _type(node.get("items", {}))
        return f"{inner}[]" if " " not in inner else f"Array<{inner}>"
    return {"number": "number", "integer": "number", "string": "string", "boolean": "boolean"}.get(
        str(kind), "*"
    )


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


def jsdoc(model: type[BaseModel] = Telemetry) -> str:
    """The generated module's text: the typedefs of ``model`` and of the models it uses, and
    the list of its fields."""
    schema = model.model_json_schema()
    out = [
        "// @ts-check",
        "// Generated from server/rt/protocol.py (Snapshot) by `python -m server.typedefs`: do not",
        "// edit. tests/test_typedefs.py fails when this file and the model disagree.",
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
    return "\n".join(out)


def main() -> int:
    TYPEDEF_PATH.write_text(jsdoc(), encoding="utf-8")
    print(f"wrote {TYPEDEF_PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
