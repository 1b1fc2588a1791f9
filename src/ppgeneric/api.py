"""Python API mirroring the CLI: build, run and inspect a scenario, a study or a sweep from a notebook.

Each function here runs something and then writes its results or report: running belongs to
:mod:`ppgeneric.campaigns` and :mod:`ppgeneric.sim`, formatting to :mod:`ppgeneric.report`.

>>> from ppgeneric.api import load_scenario, run
>>> run_ = run(load_scenario("scenarios/paper_2dof.toml"), out="results/paper")
>>> run_.metrics["actuated_joints"]["steady"]["RMSE"]
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .report.results import compute_metrics, save_results
from .scenario.assembly import Setup, build, run_setup
from .scenario.schema import Scenario, load_scenario, scenario_from_dict, scenario_to_dict, with_horizon
from .sim.loop import SimulationResult

if TYPE_CHECKING:
    from .campaigns.study import Study
    from .campaigns.sweep import Sweep
    from .campaigns.sweep_runs import SweepRun


@dataclass
class Run:
    """A finished run: its setup, recorded result, metrics and (if written) results folder."""

    setup: Setup
    result: SimulationResult
    metrics: dict
    out: Path | None = None


def _task_reference(setup: Setup):
    """The run's task-space reference, else None; a run whose scenario has none never imports the task stack (pink, scipy)."""
    module = sys.modules.get("ppgeneric.task.reference")  # not loaded: nothing built a task reference
    return setup.reference if module is not None and isinstance(setup.reference, module.TaskReference) else None


def task_drawing(setup: Setup, result: SimulationResult) -> dict | None:
    """What the viewer draws of a task-space reference: its path, the frame's trace and the first fault's time (else None)."""
    ref = _task_reference(setup)
    if ref is None or not len(result.t):
        return None
    from .task.metrics import frame_trace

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
    ref = _task_reference(setup)
    if ref is None or not len(result.t):
        return {}
    from .task.metrics import task_metrics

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
                               animation=animation, faults=setup.plant.faults, extra_metrics=task_metrics_of(setup, result),
                               plant_files={k: v for k, v in setup.plant.replay_files().items() if k != "plant.urdf"})
        return Run(setup, result, metrics, Path(out))
    return Run(setup, result, {**compute_metrics(result, setup.steady_from, setup.plant.faults), **task_metrics_of(setup, result)})


def run_study(
    study: "Study | str | os.PathLike",
    out: str | os.PathLike | None = None,
    horizon: float | None = None,
    workers: int | None = None,
    quick: bool = False,
    progress: bool = True,
    command: str | None = None,
) -> Path:
    """Expand, run and report a study; returns the report folder (``report.md`` inside).

    Everything is written inside ``out`` (default ``results/<study name>``); a
    horizon not longer than a run's T_d is refused before anything runs or is deleted.
    """
    from .campaigns.study import Study, check_windows, expand, load_study
    from .campaigns.study_runs import run_plan
    from .report.study import write_report

    st = study if isinstance(study, Study) else load_study(study)
    plan = expand(st, horizon=horizon, quick=quick)
    check_windows(plan)  # up front: a clean error, not a half-written report
    out_dir = Path(out) if out is not None else Path("results") / st.name
    stale = out_dir / "report.md"
    if stale.exists():
        stale.unlink()  # the folder is incomplete until the new report is written
    t0 = time.perf_counter()
    outcomes = run_plan(plan, workers=workers, progress=progress)
    wall = time.perf_counter() - t0
    n_workers = max(1, min(int(workers or st.spec.workers), os.cpu_count() or 1))
    write_report(out_dir, plan, outcomes, wall_s=wall, workers=n_workers, command=command)
    return out_dir


def run_sweep(sweep: "Sweep | str | os.PathLike", out: str | os.PathLike | None = None, *, report: bool = True, **options) -> "SweepRun":
    """Run every missing case of a sweep on Dask, then rebuild the table and report.

    ``options``: those of :func:`~ppgeneric.campaigns.sweep_runs.execute_sweep`
    (``scheduler``, ``workers``, ``max_cases``, ``retry_failed``, ``progress``,
    ``log``, ``security``, ``job``); ``report``: write ``results.csv`` and
    ``report/`` at the end (else the case files only).
    """
    from .campaigns.sweep_runs import execute_sweep
    from .report.sweep import build_table, write_report

    run_ = execute_sweep(sweep, out, **options)
    if report:
        run_.table = build_table(run_.out)
        write_report(run_.out, run_.table)
    return run_


__all__ = ["Run", "build", "load_scenario", "task_metrics_of", "run", "run_setup", "run_study", "run_sweep", "scenario_from_dict", "scenario_to_dict",
           "write_animation"]
