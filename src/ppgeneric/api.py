"""Python API mirroring the CLI: build, run and inspect a scenario from a notebook.

>>> from ppgeneric.api import load_scenario, run
>>> run_ = run(load_scenario("scenarios/paper_2dof.toml"), out="results/paper")
>>> run_.metrics["actuated_joints"]["steady"]["RMSE"]
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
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


def task_drawing(setup: Setup, result: SimulationResult) -> dict | None:
    """What the viewer draws of a task-space reference: its path, the frame's trace and the first fault's time (else None)."""
    from .task.metrics import frame_trace
    from .task.reference import TaskReference

    ref = setup.reference
    if not isinstance(ref, TaskReference) or not len(result.t):
        return None
    ts = np.linspace(0.0, float(result.t[-1]), max(2, int(result.t[-1] * 50) + 1))
    trace, _ = frame_trace(setup.robot.model, ref.frame_id, result.q[:: max(1, len(result.t) // 2000)])
    starts = [f.start for f in setup.plant.faults.faults]
    return {"path": ref.path.positions(ts)[0], "trace": trace, "trace_t": result.t[:: max(1, len(result.t) // 2000)],
            "fault_time": min(starts) if starts else None}


def write_animation(path: Path, result: SimulationResult, robot=None, task: dict | None = None) -> Path | None:
    """``animation.html`` of a run (``robot`` given, with visual geometry), or remove a stale one; a failed export only warns.

    ``task``: a task-space reference's path and trace to draw (:func:`task_drawing`).
    """
    if robot is None or robot.visual_model.ngeoms == 0:  # no geometry: an empty page shows nothing
        path.unlink(missing_ok=True)
        return None
    from .errors import PPGenericError
    from .viz import export_static_html

    try:
        return export_static_html(robot, result.t, result.q, path, q_ref=result.q_ref, fault_mode=result.fault_mode, task=task)
    except (PPGenericError, ValueError, OSError) as e:  # the run's data matter more than its animation
        import warnings

        path.unlink(missing_ok=True)
        warnings.warn(f"{path.name} not written: {e}", stacklevel=2)
        return None


def task_metrics_of(setup: Setup, result: SimulationResult) -> dict:
    """The ``task`` and ``recovered_task`` entries of a run whose reference is a task-space path (else ``{}``)."""
    from .task.metrics import task_metrics
    from .task.reference import TaskReference

    ref = setup.reference
    if not isinstance(ref, TaskReference) or not len(result.t):
        return {}
    lost = (result.controller_report or {}).get("task_reconfiguration", {}).get("lost_directions", {})
    starts = [f.start for f in setup.plant.faults.faults]
    return task_metrics(setup.robot.model, ref.frame, ref.path, result.t, result.q, setup.steady_from, starts, lost_directions=lost)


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
        task = task_drawing(setup, result)
        if task is not None:  # for `ppgeneric replay` (the live viewer draws it too)
            from .storage import atomic_savez

            Path(out).mkdir(parents=True, exist_ok=True)
            atomic_savez(Path(out) / "task.npz", target_path=task["path"], trace=task["trace"], trace_t=task["trace_t"],
                         fault_time=np.array(np.nan if task["fault_time"] is None else task["fault_time"]))
        else:
            (Path(out) / "task.npz").unlink(missing_ok=True)
        animation = (lambda path: write_animation(path, result, setup.robot, task)) if html else None
        metrics = save_results(out, result, setup.steady_from, recorded, setup.plant.urdf_xml, plots=plots, model=setup.robot.model,
                               animation=animation, faults=setup.plant.faults, extra_metrics=task_metrics_of(setup, result))
        return Run(setup, result, metrics, Path(out))
    return Run(setup, result, {**compute_metrics(result, setup.steady_from, setup.plant.faults), **task_metrics_of(setup, result)})


__all__ = ["Run", "build", "task_metrics_of", "load_scenario", "run", "run_setup", "scenario_from_dict", "scenario_to_dict", "write_animation"]
