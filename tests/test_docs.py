"""The docs tell the truth: README.md and docs/*.md checked as a new user would check them.

* every ``console`` block runs as written (``./dev run`` → this checkout's CLI) in an empty
  folder and prints what it shows (the comparison rules: ``tests/docs_check.py``), unless its
  directive says why it is not run (a benchmark of minutes);
* every ``toml`` block loads as a configuration, a fragment merged into the defaults, and so
  does every file in ``docs/examples/``; every ``json`` block is a scenario file;
* every relative link and image resolves (files and headings);
* the endpoint table of docs/architecture.md lists every ``/api`` route of the OpenAPI, and
  nothing else;
* the generated sections (``server/docgen.py``) are current;
* the comparison is shown to fail on wrong examples (a number, a line, an endpoint).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import tomli_w

from drivers.config import config_toml, load_config
from tests import docs_check as dc

CONSOLE = [b for b in dc.all_blocks() if b.lang == "console"]
TOML = [b for b in dc.all_blocks() if b.lang == "toml"]
CLI = f"{sys.executable} -m cli"


def _run(ex: dc.Example, cwd: Path) -> tuple[int, list[str]]:
    script = "\n".join(dc.shell_command(c, CLI) for c in ex.commands)
    env = dict(os.environ, PYTHONPATH=str(dc.ROOT), MPLBACKEND="Agg", COLUMNS="100")
    p = subprocess.run(
        ["bash", "-c", "exec 2>&1\n" + script],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return p.returncode, p.stdout.splitlines()


def test_the_docs_have_examples_of_each_kind() -> None:
    assert len(CONSOLE) >= 8 and len(TOML) >= 2
    run = [b for b in CONSOLE if not b.directive.startswith("not run")]
    assert len(run) >= 6
    for b in CONSOLE:
        if b.directive.startswith("not run"):
            # a block left out says why, in words a reader can judge
            assert len(b.directive.split(":", 1)[1].strip()) >= 10, b.where


@pytest.mark.parametrize(
    "block",
    [b for b in CONSOLE if not b.directive.startswith("not run")],
    ids=lambda b: b.where,
)
def test_console_example_prints_what_the_docs_show(block: dc.Block, tmp_path: Path) -> None:
    ex = dc.example(block)
    assert ex.commands, f"{block.where}: a console block without a `$ ` command"
    rc, got = _run(ex, tmp_path)
    err = dc.output_matches(ex.expected, got, dc.tolerance_of(block.directive))
    assert err is None, f"{block.where} (exit {rc}): {err}\n--- printed:\n" + "\n".join(got)


def _defaults() -> dict[str, Any]:
    import tomllib

    return tomllib.loads(config_toml(*load_config(None)))


@pytest.mark.parametrize("block", TOML, ids=lambda b: b.where)
def test_toml_example_loads_as_a_configuration(block: dc.Block, tmp_path: Path) -> None:
    data = dc.toml_of(block)
    if block.directive == "fragment":
        data = dc.merged(_defaults(), data)
    else:
        assert block.directive == "", f"{block.where}: unknown directive {block.directive!r}"
    f = tmp_path / "c.toml"
    f.write_text(tomli_w.dumps(data))
    load_config(f)  # raises ParameterError naming the field when the docs are wrong


@pytest.mark.parametrize(
    "block", [b for b in dc.all_blocks() if b.lang == "json"], ids=lambda b: b.where
)
def test_json_example_is_a_scenario_file(block: dc.Block, tmp_path: Path) -> None:
    """A scenario file shown in the docs is one `tendril experiment` takes."""
    import json

    from core.params import testbed
    from core.scenario import scenario_from_dict

    scenario_from_dict(json.loads(block.text), testbed())


@pytest.mark.parametrize(
    "path", sorted((dc.ROOT / "docs" / "examples").glob("*.toml")), ids=lambda p: p.name
)
def test_example_files_load(path: Path) -> None:
    load_config(path)


@pytest.mark.parametrize("path", dc.DOCS, ids=lambda p: p.name)
def test_every_relative_link_and_image_resolves(path: Path) -> None:
    broken = list(dc.links(path))
    assert broken == [], broken


def test_the_endpoint_table_is_the_openapi(tmp_path: Path) -> None:
    from server.app import ServeSettings, create_app

    app = create_app(ServeSettings(viser_port=None, data_dir=tmp_path))
    served = {
        (m.upper(), p)
        for p, ops in app.openapi()["paths"].items()
        if p.startswith("/api")
        for m in ops
        if m != "head"
    }
    documented = dc.table_endpoints(dc.ROOT / "docs" / "architecture.md")
    assert served - documented == set(), "served but not in the table"
    assert documented - served == set(), "in the table but not served"


def test_generated_sections_are_current() -> None:
    from server import docgen

    stale = docgen.stale()
    assert stale == [], f"run `python -m server.docgen` to rewrite: {stale}"


# --- the checks fail on wrong docs ----------------------------------------------------------


def test_the_comparison_catches_a_wrong_number_a_wrong_line_and_a_missing_one() -> None:
    got = ["model rigid: tip at x=-27.513 y=0.000 z=133.981 mm (4 iterations, 1.85 ms)"]
    ok = "model rigid: tip at x=-27.513 y=-0.000 z=133.981 mm (4 iterations, 9.99 ms)"
    assert dc.output_matches([ok], got, None) is None
    off = ok.replace("-27.513", "-27.515")
    assert "beyond ±0.001" in str(dc.output_matches([off], got, None))
    assert "text differs" in str(dc.output_matches([ok.replace("tip at", "tip")], got, None))
    assert "more lines" in str(dc.output_matches([ok, "row 2"], got, None))
    assert "printed more" in str(dc.output_matches([], got, None))
    assert dc.output_matches(["…"], got, None) is None
    assert dc.output_matches([ok.replace("133.981", "134.5")], got, 0.01) is None


def test_a_deliberately_wrong_readme_example_fails(tmp_path: Path) -> None:
    """The README's shape example with its tip moved by 0.1 mm: run, it is refused."""
    block = next(b for b in CONSOLE if "shape --model rigid" in b.text)
    wrong = dc.Block(
        block.path, block.line, "console", block.text.replace("-27.513", "-27.413"), ""
    )
    assert wrong.text != block.text
    ex = dc.example(wrong)
    _, got = _run(ex, tmp_path)
    assert "differs beyond" in str(dc.output_matches(ex.expected, got, None))


def test_a_wrong_endpoint_and_a_wrong_link_are_found(tmp_path: Path) -> None:
    doc = tmp_path / "x.md"
    doc.write_text(
        "# A\n\n| endpoint | |\n| --- | --- |\n| `GET /api/nothing`, `/else` | x |\n\n"
        "[there](missing.md) [here](#a) [nowhere](#b) `[code](missing.md)`\n"
    )
    assert dc.table_endpoints(doc) == {("GET", "/api/nothing"), ("GET", "/api/else")}
    broken = [t for t, _ in dc.links(doc)]
    assert broken == ["missing.md", "#b"]


def test_a_fragment_merges_an_axis_by_name() -> None:
    base = {"devices": {"axes": [{"name": "a", "node_id": 1}, {"name": "b", "node_id": 2}]}}
    frag = {"devices": {"axes": [{"name": "a", "node_id": 7}]}}
    assert dc.merged(base, frag)["devices"]["axes"] == [
        {"name": "a", "node_id": 7},
        {"name": "b", "node_id": 2},
    ]
