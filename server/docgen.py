"""Sections of the docs made from the program: ``python -m server.docgen`` rewrites them,
``tests/test_docs.py`` fails while one is stale.

A generated section sits between two comments in a Markdown file::

    <!-- generated: NAME (python -m server.docgen) -->
    …
    <!-- end generated: NAME -->
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def op_states() -> str:
    """Which lifecycle state takes which command (``server/rt/protocol.py`` ``OP_STATES``,
    the rules the loop refuses by, with ``wrong_state``)."""
    from server.rt.protocol import OP_STATES, LoopState

    order = [s.value for s in LoopState]
    rows = ["| the loop's command | what sends it | taken in |", "| --- | --- | --- |"]
    for op, states in OP_STATES.items():
        names = sorted((str(s) for s in states), key=order.index)
        rows.append(f"| `{op}` | {_SENT_BY.get(op, '')} | {', '.join(names)} |")
    rows.append("| every other (`stop`, `heartbeat`, obstacles) | | every state |")
    return "\n".join(rows)


_SENT_BY = {
    "mode": "`POST /api/mode`",
    "trajectory": "`PUT /api/trajectory`",
    "plan": "the console: the path planned again after an obstacle, insertion or mode change",
    "control": "`PUT /api/controller`",
    "insertion": "`PUT /api/insertion`",
    "arm": "`POST /api/arm`",
    "start": "`POST /api/start`",
    "pause": "`POST /api/pause`",
    "reset": "`POST /api/reset`",
    "home": "`POST /api/calibration/home`",
    "straighten": "`POST /api/straighten`",
    "tare": "`POST /api/calibration/tare`",
}


#: name → (file, its text)
SECTIONS: dict[str, tuple[str, Callable[[], str]]] = {
    "op-states": ("docs/architecture.md", op_states),
}


def _pattern(name: str) -> re.Pattern[str]:
    return re.compile(
        rf"(<!-- generated: {re.escape(name)} [^\n]*-->\n)(.*?)(<!-- end generated: "
        rf"{re.escape(name)} -->)",
        re.S,
    )


def _render(name: str) -> tuple[Path, str, str]:
    """(file, its text now, its text with the section current)."""
    file, make = SECTIONS[name]
    path = ROOT / file
    text = path.read_text(encoding="utf-8")
    pat = _pattern(name)
    if not pat.search(text):
        raise LookupError(f"{file}: no generated section {name!r}")
    new = pat.sub(lambda m: m.group(1) + make() + "\n" + m.group(3), text)
    return path, text, new


def stale() -> list[str]:
    """The sections whose text is not what the program makes now."""
    out = []
    for name in SECTIONS:
        _, now, current = _render(name)
        if now != current:
            out.append(name)
    return out


def write() -> list[str]:
    """Rewrite every stale section; their names."""
    changed = []
    for name in SECTIONS:
        path, old, new = _render(name)
        if new != old:
            path.write_text(new, encoding="utf-8")
            changed.append(name)
    return changed


if __name__ == "__main__":
    done = write()
    print("rewrote: " + ", ".join(done) if done else "every generated section is current")
    sys.exit(0)
