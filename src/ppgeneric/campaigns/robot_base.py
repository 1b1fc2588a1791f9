"""Base scenarios of a sweep taken from the ``--robot`` defaults (issue 11).

A sweep file may name ``base_robot`` instead of ``base``: one robot, or a list
of robots (then ``robot`` is an axis of the sweep). Each entry is one of

* an example-robot-data name (``"ur5"``, ``"panda"``, ``"kinova"``, ``"z1"``, ``"xarm7"``);
* a URDF file (a path ending in ``.urdf``, relative to the sweep file);
* ``"chain:N:SEED"``: the seeded random serial chain of ``N`` links
  (:func:`ppgeneric.synthetic.random_chain`), written once to the per-user cache
  ``$PPGENERIC_CACHE`` (default ``$XDG_CACHE_HOME/ppgeneric`` or ``~/.cache/ppgeneric``)
  under ``chains/chainN_seedSEED_<sha256[:16]>.urdf``. The file name is content-addressed
  and the case's scenario names it relative to that folder, so case ids depend on the
  chain's text only, not on where the cache is.

The base scenario is :func:`ppgeneric.scenario.derive.derive_scenario` of the robot
(``ppgeneric run --robot``'s scenario: home, reference, limits, perturbation, and the
recommended controller), with the options of ``[base_robot_options]``.
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import ScenarioError

CHAIN = re.compile(r"^chain:(\d+):(\d+)$")


@dataclass(frozen=True)
class RobotBase:
    """One derived base scenario.

    Attributes:
        label: the robot's label in the sweep (the ``base_robot`` entry).
        data: the scenario as a dict (validated by derivation, defaults filled).
        base_dir: folder the scenario's relative URDF path is resolved from.
    """

    label: str
    data: dict
    base_dir: str


def cache_dir() -> Path:
    """This user's ppgeneric cache folder (created on demand)."""
    env = os.environ.get("PPGENERIC_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "ppgeneric"


def chain_file(n_links: int, seed: int, folder: Path | None = None) -> Path:
    """Write (once) the random chain ``(n_links, seed)`` to the cache; return its content-addressed path."""
    from ..storage import atomic_write_text
    from ..synthetic import random_chain

    text = random_chain(n_links, seed)
    sha = hashlib.sha256(text.encode()).hexdigest()[:16]
    folder = (folder or cache_dir()) / "chains"
    path = folder / f"chain{n_links}_seed{seed}_{sha}.urdf"
    if not (path.is_file() and path.read_text() == text):
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, text)
    return path


def is_urdf_path(entry: str) -> bool:
    return entry.lower().endswith(".urdf")


def check_entry(entry: str) -> str:
    """Validate one ``base_robot`` entry's form (the robot itself is checked when the sweep expands)."""
    if not isinstance(entry, str) or not entry.strip():
        raise ValueError(f"a robot entry must be a non-empty string, got {entry!r}")
    if entry.startswith("chain"):
        m = CHAIN.match(entry)
        if not m:
            raise ValueError(f"{entry!r}: a random chain is written \"chain:N:SEED\" (N links >= 1, SEED >= 0), e.g. \"chain:6:1\"")
        if int(m.group(1)) < 1:
            raise ValueError(f"{entry!r}: a chain needs N >= 1 links")
    return entry


def derive_base(entry: str, sweep_dir: str | Path, options: dict) -> RobotBase:
    """The base scenario of one ``base_robot`` entry (see the module docstring)."""
    from ..scenario.derive import derive_scenario
    from ..scenario.schema import scenario_to_dict

    sweep_dir = Path(sweep_dir).resolve()
    m = CHAIN.match(entry)
    if m:
        path = chain_file(int(m.group(1)), int(m.group(2)))
        base_dir, rel = path.parent, path.name
    elif is_urdf_path(entry):
        path = Path(entry) if Path(entry).is_absolute() else sweep_dir / entry
        if not path.is_file():
            raise ScenarioError(f"base_robot: URDF file not found: {path} ({entry!r}, relative to {sweep_dir})")
        base_dir, rel = sweep_dir, os.path.relpath(path.resolve(), sweep_dir)
    else:
        path, base_dir, rel = None, sweep_dir, None
    try:
        derived = derive_scenario(str(path) if path is not None else entry, **options)
    except ScenarioError as e:
        raise ScenarioError(f"base_robot {entry!r}: {e}") from None
    except Exception as e:  # noqa: BLE001 - an unknown robot name or a broken URDF: say which entry
        raise ScenarioError(f"base_robot {entry!r}: cannot derive its --robot scenario: {type(e).__name__}: {e} "
                            "(valid: an example-robot-data name, a path ending in .urdf, or \"chain:N:SEED\")") from None
    data = scenario_to_dict(derived.scenario)
    if rel is not None:
        data["robot"]["source"] = rel  # relative: the case id does not depend on where the file lives
    data["name"] = re.sub(r"[^A-Za-z0-9_\-]", "_", entry) + "_defaults"
    return RobotBase(entry, data, str(base_dir))


__all__ = ["RobotBase", "cache_dir", "chain_file", "check_entry", "derive_base"]
