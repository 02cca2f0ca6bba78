"""What software made a recording: Tendril's version and commit, Python, the libraries that
shape the numbers (numerics, protocols, recording). Read once per process."""

from __future__ import annotations

import functools
import platform
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

__all__ = ["software_metadata"]

_PACKAGES = (
    "numpy",
    "scipy",
    "python-can",
    "canopen",
    "mcap",
    "protobuf",
    "foxglove-schemas-protobuf",
    "fastapi",
    "uvicorn",
    "viser",
    "pydantic",
    "orjson",
)


def _commit() -> str:
    """The checkout's commit (``+dirty`` with uncommitted changes); ``unknown`` outside git."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "") if head else "unknown"


def _version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return "not installed"


@functools.cache
def software_metadata() -> dict[str, str]:
    """``tendril``, ``commit``, ``python`` and one ``<package>`` entry per library above."""
    return {
        "tendril": _version("tendril"),
        "commit": _commit(),
        "python": platform.python_version(),
        **{name: _version(name) for name in _PACKAGES},
    }
