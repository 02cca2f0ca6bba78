"""One definition of a tick snapshot's fields (``server.rt.protocol.Snapshot``, its model
``server.messages.Telemetry``): the page's
generated typedef (``web/js/telemetry.js``) matches it, and the copies that pick fields out of
a snapshot (the replay's keys, the page's plot rows) name only fields it has."""

from __future__ import annotations

import re
from pathlib import Path

from recordings.replay import REPLAY_KEYS
from server.messages import Telemetry
from server.typedefs import TYPEDEF_PATH, jsdoc

ROOT = Path(__file__).resolve().parents[1]
FIELDS = set(Telemetry.model_fields)


def test_the_pages_typedef_is_generated_from_the_model() -> None:
    assert TYPEDEF_PATH.read_text(encoding="utf-8") == jsdoc(), (
        "web/js/telemetry.js is stale: run `.venv/bin/python -m server.typedefs`"
    )


def test_the_generated_typedef_names_every_field_and_its_optionality() -> None:
    text = jsdoc()
    for name, info in Telemetry.model_fields.items():
        ref = name if info.is_required() else f"[{name}]"
        assert re.search(rf"@property {{[^}}]+}} {re.escape(ref)}(\s|$)", text), name
    assert '{"ol" | "cl" | "cl-noa"} mode' in text  # a Literal as its values
    assert (
        '@typedef {"idle" | "armed" | "running" | "done" | "stopped" | "fault"} LoopState' in text
    )
    assert "@property {LoopState} state" in text  # the enum by its name


def test_the_snapshot_model_is_the_loops_typed_dict() -> None:
    """The model's fields, their optionality and their order are the TypedDict's."""
    from server.rt.protocol import Snapshot

    assert list(Telemetry.model_fields) == list(Snapshot.__annotations__)
    required = {k for k, f in Telemetry.model_fields.items() if f.is_required()}
    assert required == set(Snapshot.__required_keys__)


def test_the_replay_keeps_only_telemetry_fields() -> None:
    assert set(REPLAY_KEYS) <= FIELDS, sorted(set(REPLAY_KEYS) - FIELDS)


def test_the_pages_plots_read_only_telemetry_fields() -> None:
    js = (ROOT / "web" / "js" / "rows.js").read_text(encoding="utf-8")
    for fn in ("plotRows", "forceRows"):
        body = re.search(rf"function {fn}\(f\) \{{(.*?)\n\}}", js, re.S)
        assert body, f"{fn}(f) not found in web/js/rows.js"
        used = set(re.findall(r"\bf\.([A-Za-z_]\w*)", body.group(1)))
        assert used and used <= FIELDS, (fn, sorted(used - FIELDS))
