"""The README's console examples run as written (``./dev run`` → the CLI) and print what the
README shows (timings masked; a line ending in "…" is compared up to it)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def console_blocks() -> list[list[str]]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return [b.strip("\n").splitlines() for b in re.findall(r"```console\n(.*?)```", text, re.S)]


def mask(line: str) -> str:
    return re.sub(r"\d+(\.\d+)? ms", "<t> ms", line.rstrip())


def test_readme_has_examples() -> None:
    assert len(console_blocks()) >= 2


def test_readme_console_examples_print_what_they_say(tmp_path: Path) -> None:
    cli = f"{sys.executable} -m server.cli"
    for block in console_blocks():
        script, expected = [], []
        for line in block:
            if line.startswith("$ "):
                script.append(line[2:].replace("./dev run", cli))
            else:
                expected.append(line)
        env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
        p = subprocess.run(
            ["bash", "-e", "-c", "\n".join(script)],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert p.returncode == 0, p.stderr
        got = p.stdout.splitlines()
        assert len(got) >= len(expected), (block, got)
        for want, have in zip(expected, got, strict=False):
            want, have = mask(want), mask(have)
            if want.endswith("…"):
                assert have.startswith(want[:-1].rstrip()), (want, have)
            else:
                assert have == want, (want, have)
