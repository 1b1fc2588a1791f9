"""Finding scenario files: as given, or by name in ``scenarios/`` (the current folder, then the source tree)."""

from __future__ import annotations

from pathlib import Path

from ..errors import PPGenericError

PAPER_SCENARIO = "paper_2dof.toml"


def _repo_scenarios() -> list[Path]:
    here = Path(__file__).resolve()
    return [Path.cwd() / "scenarios", here.parents[3] / "scenarios"]


def find_scenario(name: str | None) -> Path:
    """A scenario path: as given, or looked up in ``scenarios/`` (cwd, then the source tree)."""
    if name is None:
        name = PAPER_SCENARIO
    p = Path(name)
    if p.is_file():
        return p
    for d in _repo_scenarios():
        for cand in (d / name, d / f"{name}.toml"):
            if cand.is_file():
                return cand
    raise PPGenericError(f"scenario {name!r} not found (looked in the current folder and in {', '.join(str(d) for d in _repo_scenarios())})")
