"""Writing TOML for scenario-shaped data with tomli-w (the stdlib's ``tomllib`` only reads).

``None`` values are left out (TOML has no null; the scenario models fill them back
as defaults), so ``tomllib.loads(dumps(d))`` equals ``d`` without its ``None``
entries; ``inf``/``nan`` floats are written as TOML's ``inf``/``nan``.
"""

from __future__ import annotations

from typing import Any

import tomli_w


def _drop_none(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _drop_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, (list, tuple)):
        return [_drop_none(x) for x in v if x is not None]
    return v


def dumps(data: dict, header: str = "") -> str:
    """TOML text of ``data``; ``header`` lines are written first as ``#`` comments."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()]
    body = tomli_w.dumps(_drop_none(data))
    return ("\n".join(lines) + "\n\n" if lines else "") + body


__all__ = ["dumps"]
