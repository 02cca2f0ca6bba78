"""Plain data (TOML, JSON) into typed, validated values: the one loader of the manipulator's
configuration (:mod:`core.params`), the devices' (``drivers/config.py``) and the scenario
files (:mod:`core.scenario`). Every unknown key and bad value is a
:class:`~core.errors.ParameterError` naming its dotted path, in one form
(``trajectory.speed_mm_per_s: must be > 0, got -1``). The wire's bodies are pydantic's
(``server/messages.py``), and the edge gives their errors the same ``field: message`` form."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from core.errors import ParameterError

__all__ = [
    "dataclass_from_table",
    "finite",
    "merge_tables",
    "non_negative",
    "positive",
    "read_toml",
    "table",
    "tuple_from_list",
]


def finite(path: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParameterError(path, f"must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(path, f"must be finite, got {value!r}")
    return v


def positive(path: str, value: Any) -> float:
    v = finite(path, value)
    if v <= 0.0:
        raise ParameterError(path, f"must be > 0, got {value!r}")
    return v


def non_negative(path: str, value: Any) -> float:
    v = finite(path, value)
    if v < 0.0:
        raise ParameterError(path, f"must be >= 0, got {value!r}")
    return v


def table(path: str, data: Any, known: Iterable[str]) -> dict[str, Any]:
    """``data`` as a table whose every key is one of ``known``: a :class:`ParameterError`
    naming its dotted ``path`` when it is no table, or naming the first unknown key."""
    if not isinstance(data, Mapping):
        raise ParameterError(path, f"must be a table, got {type(data).__name__}")
    names = set(known)
    unknown = set(data) - names
    if unknown:
        raise ParameterError(
            f"{path}.{sorted(unknown)[0]}" if path else sorted(unknown)[0],
            f"unknown field (known: {', '.join(sorted(names))})",
        )
    return dict(data)


def dataclass_from_table(
    path: str, data: Any, cls: type, converters: Mapping[str, Any] | None = None
) -> Any:
    """``cls(**data)`` with every unknown key and bad value named by its dotted ``path``;
    ``converters`` build nested fields (``converters[key](path.key, value)``)."""
    data = table(path, data, (f.name for f in fields(cls)))
    kwargs: dict[str, Any] = {}
    for k, v in data.items():
        sub = f"{path}.{k}" if path else k
        conv = (converters or {}).get(k)
        kwargs[k] = conv(sub, v) if conv else v
    try:
        return cls(**kwargs)
    except ParameterError as e:
        raise e.under(path) from e
    except TypeError as e:
        raise ParameterError(path or cls.__name__, str(e)) from e


def tuple_from_list(path: str, value: Any, item: Any) -> tuple[Any, ...]:
    """A TOML/JSON list as a tuple, each element built by ``item(path[i], element)``."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise ParameterError(path, f"must be a list, got {type(value).__name__}")
    return tuple(item(f"{path}[{i}]", v) for i, v in enumerate(value))


def merge_tables(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_tables(out[k], v)
        else:
            out[k] = v
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML file; unreadable or invalid files are a :class:`ParameterError`
    naming the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ParameterError(str(p), f"cannot read: {e.strerror}") from e
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ParameterError(str(p), f"invalid TOML: {e}") from e
