"""Python API mirroring the CLI: build, run and inspect a scenario from a notebook.

>>> from ppgeneric.api import load_scenario, run
>>> run_ = run(load_scenario("scenarios/paper_2dof.toml"), out="results/paper")
>>> run_.metrics["actuated_joints"]["steady"]["RMSE"]
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from .report.results import compute_metrics, save_results
from .scenario.assembly import Setup, build, run_setup
from .scenario.schema import Scenario, load_scenario, scenario_from_dict, scenario_to_dict, with_horizon
from .sim.loop import SimulationResult


@dataclass
class Run:
    """A finished run: its setup, recorded result, metrics and (if written) results folder."""

    setup: Setup
    result: SimulationResult
    metrics: dict
    out: Path | None = None


def write_animation(path: Path, result: SimulationResult, robot=None) -> Path | None:
    """``animation.html`` of a run (``robot`` given, with visual geometry), or remove a stale one; a failed export only warns."""
    if robot is None or robot.visual_model.ngeoms == 0:  # no geometry: an empty page shows nothing
        path.unlink(missing_ok=True)
        return None
    from .errors import PPGenericError
    from .viz import export_static_html

    try:
        return export_static_html(robot, result.t, result.q, path, q_ref=result.q_ref, fault_mode=result.fault_mode)
    except (PPGenericError, ValueError, OSError) as e:  # the run's data matter more than its animation
        import warnings

        path.unlink(missing_ok=True)
        warnings.warn(f"{path.name} not written: {e}", stacklevel=2)
        return None


def run(
    scenario: Scenario | str | os.PathLike,
    out: str | os.PathLike | None = None,
    progress: bool = False,
    horizon: float | None = None,
    plots: bool = True,
    html: bool = True,
    robot=None,
) -> Run:
    """Run a scenario (object or TOML path); write a results folder if ``out`` is given.

    ``html``: also write ``animation.html`` (a static meshcat animation) there.
    ``robot``: the scenario's robot if already loaded (else it is loaded).
    """
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if horizon is not None:
        sc = with_horizon(sc, horizon)  # the caps are checked again (issue 14)
    setup = build(sc, robot)
    result = run_setup(setup, progress=progress)
    if out is not None:
        recorded = {**scenario_to_dict(sc), "base_dir": str(Path(sc.base_dir).resolve())}  # relative robot paths resolve from any cwd
        animation = (lambda path: write_animation(path, result, setup.robot)) if html else None
        metrics = save_results(out, result, setup.steady_from, recorded, setup.plant.urdf_xml, plots=plots, model=setup.robot.model,
                               animation=animation, faults=setup.plant.faults,
                               plant_files={k: v for k, v in setup.plant.replay_files().items() if k != "plant.urdf"})
        return Run(setup, result, metrics, Path(out))
    return Run(setup, result, compute_metrics(result, setup.steady_from, setup.plant.faults))


__all__ = ["Run", "build", "load_scenario", "run", "run_setup", "scenario_from_dict", "scenario_to_dict", "write_animation"]
