"""Writing TOML for scenario-shaped data (the stdlib's ``tomllib`` only reads).

Covers what scenario files use: tables, arrays of tables, arrays, strings,
booleans, integers and floats (``inf``/``nan`` included). ``None`` values are
left out (TOML has no null; the scenario models fill them back as defaults),
so ``tomllib.loads(dumps(d))`` equals ``d`` without its ``None`` entries.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    k = str(k)
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _is_table(v: Any) -> bool:
    return isinstance(v, dict)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None) + "}"
    raise TypeError(f"cannot write a {type(v).__name__} as TOML: {v!r}")


def _table(d: dict, path: tuple[str, ...], lines: list[str]) -> None:
    for k, v in d.items():
        if v is None or _is_table(v) or _is_table_array(v):
            continue
        lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in d.items():
        sub = path + (str(k),)
        name = ".".join(_key(p) for p in sub)
        if _is_table(v):
            lines += ["", f"[{name}]"]
            _table(v, sub, lines)
        elif _is_table_array(v):
            for item in v:
                lines += ["", f"[[{name}]]"]
                _table(item, sub, lines)


def dumps(data: dict, header: str = "") -> str:
    """TOML text of ``data``; ``header`` lines are written first as ``#`` comments."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()]
    _table(data, (), lines)
    return "\n".join(lines).lstrip("\n") + "\n"


__all__ = ["dumps"]
