"""Reading the docs as the docs test checks them: fenced blocks with their directives, console
examples and how their output is compared, TOML blocks as configurations, links, the endpoint
table. ``tests/test_docs.py`` runs the checks; this module only parses and compares, so the
test can also show that a deliberately wrong example fails.

A block may be preceded (on the line before its fence) by a directive the reader does not
see rendered::

    <!-- docs-test: not run: <why> -->     a console block that is not cheap (a benchmark)
    <!-- docs-test: fragment -->           a TOML block that is part of a file (merged into the
                                           defaults; an axis or bus merged by its name)
    <!-- docs-test: tolerance 5% -->       numbers of a console block within 5 % of the text

How a console block's output is compared (each line against the program's):
  * the numbers within one unit of the last decimal the text shows (``60.660`` ±0.001,
    ``-0.000`` equals ``0.000``), or the block's stated tolerance;
  * a duration, a number followed by ``ms`` or ``s``, may be any number (machines differ);
  * ``<name>`` (angle brackets around a word) stands for any text without spaces;
  * a line that is only ``…`` stands for any number of lines;
  * the rest of the text as it is (runs of spaces are one).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

_FENCE = re.compile(r"^```(\w*)\s*$")
_DIRECTIVE = re.compile(r"^<!--\s*docs-test:\s*(.*?)\s*-->\s*$")
_NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
_DURATION_AFTER = re.compile(r"^\s*(ms|s)\b")


@dataclass(frozen=True)
class Block:
    """One fenced block of a Markdown file."""

    path: Path
    line: int  # 1-based line of the opening fence
    lang: str
    text: str
    directive: str  # "" when none

    @property
    def where(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def blocks(path: Path) -> list[Block]:
    """Every fenced block of ``path`` with the directive on the line before it."""
    lines = path.read_text(encoding="utf-8").splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        start = i
        j = i + 1
        while j < len(lines) and lines[j].strip() != "```":
            j += 1
        d = _DIRECTIVE.match(lines[start - 1]) if start > 0 else None
        out.append(
            Block(
                path,
                start + 1,
                m.group(1),
                "\n".join(lines[start + 1 : j]),
                d.group(1) if d else "",
            )
        )
        i = j + 1
    return out


def all_blocks() -> list[Block]:
    return [b for p in DOCS for b in blocks(p)]


# --- console examples ---------------------------------------------------------------------


@dataclass(frozen=True)
class Example:
    """A console block: its commands (one script) and the output it shows."""

    block: Block
    commands: list[str]
    expected: list[str]


def example(block: Block) -> Example:
    commands: list[str] = []
    expected: list[str] = []
    lines = block.text.splitlines()
    k = 0
    while k < len(lines):
        line = lines[k]
        if line.startswith("$ "):
            cmd = line[2:]
            while cmd.endswith("\\") and k + 1 < len(lines):
                k += 1
                cmd = cmd[:-1] + " " + lines[k].strip()
            commands.append(cmd)
        else:
            expected.append(line)
        k += 1
    return Example(block, commands, expected)


def tolerance_of(directive: str) -> float | None:
    """A block's relative tolerance (``tolerance 5%`` → 0.05), or None: the last decimal."""
    m = re.fullmatch(r"tolerance\s+(\d+(?:\.\d+)?)\s*%", directive)
    return float(m.group(1)) / 100.0 if m else None


def _split(line: str) -> tuple[list[str], list[str]]:
    """Text pieces and number tokens (``len(text) == len(numbers) + 1``)."""
    numbers = _NUMBER.findall(line)
    text = [re.sub(r"\s+", " ", t) for t in _NUMBER.split(line)]
    return text, numbers


def _decimals(token: str) -> int:
    mantissa = token.split("e")[0]
    return len(mantissa.split(".")[1]) if "." in mantissa else 0


def line_matches(want: str, have: str, rel_tol: float | None) -> str | None:
    """None when ``have`` is what ``want`` shows, else why not."""
    # placeholders become a mark the number split leaves alone, then a pattern
    want_text, want_nums = _split(re.sub(r"<[\w.-]+>", "\x00", want.strip()))
    number = r"(-?\d+(?:\.\d+)?(?:e[-+]?\d+)?)"
    skeleton = "".join(
        re.escape(t).replace("\x00", r"\S+") + (number if i < len(want_nums) else "")
        for i, t in enumerate(want_text)
    )
    m = re.fullmatch(skeleton, re.sub(r"\s+", " ", have.strip()))
    if not m:
        return f"text differs:\n  docs: {want.strip()}\n  got:  {have.strip()}"
    for i, (w, h) in enumerate(zip(want_nums, m.groups(), strict=True)):
        if _DURATION_AFTER.match(want_text[i + 1]):
            continue  # a duration: machines differ
        wv, hv = float(w), float(h)
        tol = abs(wv) * rel_tol if rel_tol is not None else 10.0 ** (-_decimals(w))
        if abs(wv - hv) > tol * (1 + 1e-9):
            return (
                f"number {i + 1} ({w}) differs beyond ±{tol:g}: got {h}\n"
                f"  docs: {want.strip()}\n  got:  {have.strip()}"
            )
    return None


def output_matches(expected: list[str], got: list[str], rel_tol: float | None) -> str | None:
    """None when the program's lines are the block's (``…`` lines: any number of lines)."""
    return _match(expected, got, rel_tol, 0, 0)


def _match(want: list[str], have: list[str], tol: float | None, i: int, j: int) -> str | None:
    while i < len(want):
        if want[i].strip() == "…":
            if i + 1 == len(want):
                return None
            first_error = None
            for k in range(j, len(have) + 1):
                err = _match(want, have, tol, i + 1, k)
                if err is None:
                    return None
                first_error = first_error or err
            return first_error
        if j >= len(have):
            return f"the docs show more lines than the program printed: {want[i]!r} …"
        err = line_matches(want[i], have[j], tol)
        if err:
            return f"line {j + 1}: {err}"
        i, j = i + 1, j + 1
    if j < len(have):
        return f"the program printed more than the docs show: {have[j]!r} …"
    return None


def shell_command(cmd: str, cli: str) -> str:
    """A command as written, made to run here: ``./dev run X`` and ``tendril X`` are this
    checkout's CLI (``./dev run`` only adds the set-up, done already)."""
    cmd = re.sub(r"(^|[;&|]\s*)\./dev run\b", lambda m: m.group(1) + cli, cmd)
    cmd = re.sub(r"(^|[;&|]\s*)(\.venv/bin/)?tendril\b", lambda m: m.group(1) + cli, cmd)
    return cmd


# --- TOML --------------------------------------------------------------------------------


def merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` laid on ``base``: tables merged, lists of named tables merged by ``name`` (a
    fragment's one axis replaces that axis, the others stay), other lists replaced."""
    out = dict(base)
    for k, v in over.items():
        b = out.get(k)
        if isinstance(v, dict) and isinstance(b, dict):
            out[k] = merged(b, v)
        elif (
            isinstance(v, list)
            and isinstance(b, list)
            and all(isinstance(x, dict) and "name" in x for x in [*v, *b])
        ):
            by_name = {x["name"]: x for x in b}
            for x in v:
                by_name[x["name"]] = merged(by_name.get(x["name"], {}), x)
            out[k] = list(by_name.values())
        else:
            out[k] = v
    return out


def toml_of(block: Block) -> dict[str, Any]:
    return tomllib.loads(block.text)


# --- links -------------------------------------------------------------------------------

_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(([^)\s]+)\)", re.S)


def _prose(text: str) -> str:
    """The text without fenced blocks and code spans (a ``[x](y)`` in code is no link)."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces → ``-``."""
    h = re.sub(r"`", "", heading.strip().lower())
    h = re.sub(r"[^\w\- ]", "", h)
    return h.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", path.read_text(encoding="utf-8"), flags=re.S | re.M)
    heads = re.findall(r"^#+\s+(.*)$", text, re.M)
    return {slug(h) for h in heads}


def _shown(path: Path) -> str:
    return str(path.relative_to(ROOT) if path.is_relative_to(ROOT) else path)


def links(path: Path) -> Iterator[tuple[str, str]]:
    """(target, what is wrong) of each relative link or image that does not resolve."""
    for target in _LINK.findall(_prose(path.read_text(encoding="utf-8"))):
        if re.match(r"[a-z]+:", target):
            continue  # http:, https:, mailto:
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            yield (
                target,
                f"{dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest} does not exist",
            )
            continue
        if anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            yield target, f"no heading #{anchor} in {_shown(dest)}"


# --- endpoints ---------------------------------------------------------------------------

_METHODS = ("GET", "POST", "PUT", "DELETE", "PATCH")


def table_endpoints(path: Path) -> set[tuple[str, str]]:
    """(method, path) of each endpoint in the first column of the ``| endpoint |`` table:
    ``GET/POST /api/obstacles``, ``POST /api/arm``, ``/start`` (the last method and folder)."""
    text = path.read_text(encoding="utf-8")
    out: set[tuple[str, str]] = set()
    in_table = False
    for line in text.splitlines():
        if line.startswith("| endpoint |"):
            in_table = True
            continue
        if in_table and not line.startswith("|"):
            in_table = False
        if not in_table or line.startswith("| ---"):
            continue
        first = line.split(" | ")[0].lstrip("| ")
        methods: list[str] = []
        folder = ""
        for code in re.findall(r"`([^`]*)`", first):
            m = re.fullmatch(r"((?:[A-Z]+/)*[A-Z]+)\s+(/\S*)", code)
            if m and all(x in _METHODS for x in m.group(1).split("/")):
                methods = m.group(1).split("/")
                p = m.group(2)
            elif code.startswith("/") and methods:
                p = folder + code
            else:
                continue  # a body: `{"mode": …}`
            p = p.split("?")[0]
            folder = p.rsplit("/", 1)[0] if p.count("/") > 1 else folder
            out.update((meth, p) for meth in methods)
    return out
