"""A results folder read back: its scenario (robot source resolved) and its recorded run.

The robot source recorded in ``scenario.json`` may be a path relative to the
original scenario file; ``scenario.json`` records that file's folder as
``base_dir``, so a results folder can be read from any current folder. Older
results without ``base_dir`` are looked up from the results folder and the
``scenarios/`` folders.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from ..errors import PPGenericError, ScenarioError


def _robot_search_dirs(results_dir: Path, base_dir: str | None) -> list[Path]:
    from ..scenario.locate import _repo_scenarios

    dirs = [Path(base_dir)] if base_dir else []
    return dirs + [results_dir.resolve(), *(d.resolve() for d in _repo_scenarios())]


def scenario_of(results_dir: str | Path):
    """Return the :class:`~ppgeneric.scenario.Scenario` of a results folder, its robot source resolved."""
    from ..scenario.assembly import resolve_robot_source
    from ..scenario.schema import scenario_from_dict

    d = Path(results_dir)
    path = d / "scenario.json"
    if not path.is_file():
        raise PPGenericError(f"{d} is not a results folder: no scenario.json (write one with `ppgeneric run`)")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ScenarioError(f"{path} cannot be read: {e}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path} does not hold a scenario (a JSON object)")
    base_dir = data.pop("base_dir", None)
    tried = []
    for folder in _robot_search_dirs(d, base_dir):
        sc = scenario_from_dict(data, folder, str(path))
        src = resolve_robot_source(sc)
        if src == sc.robot.source and not Path(src).is_absolute():
            return sc  # an example-robot-data name: nothing to look up
        if Path(src).is_file():
            return sc
        tried.append(src)
    raise ScenarioError(f"{path}: robot.source {data['robot']['source']!r} not found; tried {', '.join(dict.fromkeys(tried))}")


def load_run(results_dir: str | Path):
    """Return ``(robot, arrays)`` of a results folder: the robot rebuilt from its scenario, and ``timeseries.npz``."""
    from ..scenario.assembly import build_robot

    d = Path(results_dir)
    if not d.is_dir():
        raise PPGenericError(f"results folder not found: {d}")
    if not (d / "timeseries.npz").is_file():
        raise PPGenericError(f"{d} is not a results folder: no timeseries.npz (write one with `ppgeneric run`)")
    if not (d / "metrics.json").is_file():
        warnings.warn(f"{d} has no metrics.json: the run was not finished writing (showing what is there)", stacklevel=2)
    robot = build_robot(scenario_of(d))
    try:
        with np.load(d / "timeseries.npz") as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise PPGenericError(f"{d / 'timeseries.npz'} cannot be read: {e}") from None
    for key in ("t", "q"):
        if key not in arrays:
            raise PPGenericError(f"{d / 'timeseries.npz'} has no {key!r} array")
    names = [str(n) for n in arrays.get("joint_names", [])]
    if names and names != list(robot.joint_names):
        raise PPGenericError(
            f"{d}: the recorded joints ({', '.join(names)}) are not the robot's ({', '.join(robot.joint_names)}); "
            "was the robot's URDF changed since the run?"
        )
    return robot, arrays


__all__ = ["load_run", "scenario_of"]


def load_task(results_dir: str | Path) -> dict | None:
    """The task drawing of a results folder (``task.npz``: target_path, trace, trace_t, fault_time), or None without one."""
    f = Path(results_dir) / "task.npz"
    if not f.is_file():
        return None
    try:
        with np.load(f) as z:
            ft = float(z["fault_time"])
            return {"path": z["target_path"], "trace": z["trace"], "trace_t": z["trace_t"], "fault_time": None if np.isnan(ft) else ft}
    except (OSError, ValueError, KeyError) as e:
        raise PPGenericError(f"{f} cannot be read: {e}") from None
