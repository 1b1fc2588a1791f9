"""A run's results folder: time series, metrics, plots and the true plant as a URDF.

Layout of ``OUT/``::

    metrics.json        Table V metrics (whole run and steady window, total and
                        per joint, all joints and actuated joints only),
                        envelope violations, loss of actuation, controller report
    timeseries.csv      one row per control sample (pandas.read_csv / numpy.genfromtxt)
    timeseries.npz      the same plus every controller signal (numpy.load)
    scenario.json       the scenario exactly as run (validated, defaults filled)
    plant.urdf          the perturbed true plant (with friction as <dynamics>)
    plant_drives.json   its drives per joint: armature (which URDF cannot carry), damping, friction
    plant.xml           the true plant as MJCF (MuJoCo): armature, damping, frictionloss, stops
    animation.html      the run as a self-contained meshcat animation (opens
                        offline; reference ghost, faulty links in red)
    tracking.png, errors.png, torques.png, weights.png, performance_index.png
    diagnosis.png       (runs with a fault diagnoser) estimates beside the plant's
                        truth, also in metrics.json ("diagnosis") and the time series

Every file is written atomically; ``metrics.json`` is written last, so a
folder with a ``metrics.json`` is complete.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import numpy as np

from ..fdi_evaluation import has_diagnosis, true_fault_signals
from ..metrics import Metrics, compute_metrics
from ..metrics import loss_of_actuation as _loss_of_actuation
from ..sim.loop import SimulationResult
from ..storage import atomic_path, atomic_savez, atomic_write_json, atomic_write_text, load_timeseries  # noqa: F401 (re-exported)


def loss_of_actuation(result: SimulationResult) -> list[dict]:
    """Joints whose actuator was stuck or out, from when to when (as in ``metrics.json``)."""
    return [d.to_dict() for d in _loss_of_actuation(result)]


def write_timeseries_csv(path: Path, result: SimulationResult, truth: dict[str, np.ndarray] | None = None) -> None:
    cols = [result.t[:, None]]
    names = ["t"]
    nq = result.q.shape[1]
    for key, arr in (("q", result.q), ("q_ref", result.q_ref)):
        cols.append(arr)
        names += [f"{key}[{k}]" for k in range(nq)]
    for key, arr in (
        ("v", result.v),
        ("v_ref", result.v_ref),
        ("error", result.error),
        ("commanded_torque", result.commanded_torque),
        ("applied_torque", result.applied_torque),
        ("disturbance", result.disturbance),
        ("fault_mode", result.fault_mode),
    ):
        cols.append(arr)
        names += [f"{key}.{j}" for j in result.joint_names]
    for key in ("envelope", "z1", "z2", "alpha", "robust_gain", "fdi_residual", "fdi_xi_hat", "fdi_offset", "fdi_dead"):
        if key in result.signals:
            cols.append(result.signals[key])
            names += [f"{key}.{j}" for j in result.joint_names]
    for key, arr in (truth or {}).items():  # the plant's truth beside the diagnoser's estimates
        cols.append(arr)
        names += [f"true_{key}.{j}" for j in result.joint_names]
    data = np.hstack([np.asarray(c, dtype=float) for c in cols])
    atomic_write_text(path, csv_text(names, data))


def csv_text(names: list[str], data: np.ndarray) -> str:
    """The CSV text of ``data`` under a header of ``names``, each value as ``%.9g``: the bytes ``numpy.savetxt`` writes,
    formatted in one ``%`` over all rows (a third faster than its row loop)."""
    row = ",".join(["%.9g"] * data.shape[1]) + "\n"
    return ",".join(names) + "\n" + (row * data.shape[0]) % tuple(data.ravel().tolist())


def save_results(
    out_dir: str | os.PathLike,
    result: SimulationResult,
    steady_from: float,
    scenario: dict | None = None,
    plant_urdf: str | None = None,
    plots: bool = True,
    model=None,
    animation: Callable[[Path], object] | None = None,
    faults=None,
    extra_metrics: dict | None = None,
    plant_files: dict[str, str] | None = None,
) -> dict:
    """Write a results folder (atomically, ``metrics.json`` last) and return the metrics.

    ``extra_metrics``: more top-level entries of ``metrics.json`` (e.g. the ``task`` section of a
    task-space reference, :func:`ppgeneric.task.metrics.task_metrics`).

    ``animation``: writes ``animation.html`` given its path (the caller's choice of
    viewer: :func:`ppgeneric.api.run` passes the meshcat export); without it a stale
    ``animation.html`` of an earlier run is removed. ``plant_files``: more files that
    replay the plant, by name (``Plant.replay_files``: ``plant_drives.json``, ``plant.xml``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stale = out / "metrics.json"
    if stale.exists():
        stale.unlink()  # the folder is incomplete until the new metrics are written
    if scenario is not None:
        atomic_write_json(out / "scenario.json", scenario)
    if plant_urdf is not None:
        atomic_write_text(out / "plant.urdf", plant_urdf)
    for fname, text in (plant_files or {}).items():
        atomic_write_text(out / fname, text)
    truth = true_fault_signals(result, faults) if (faults is not None and has_diagnosis(result)) else None
    true_arrays = {f"true.{k}": v for k, v in (truth or {}).items()}
    atomic_savez(out / "timeseries.npz", joint_names=np.array(result.joint_names), dt=np.array(result.dt), **result.arrays(), **true_arrays)
    write_timeseries_csv(out / "timeseries.csv", result, truth)
    metrics = compute_metrics(result, steady_from, faults)
    metrics.update(extra_metrics or {})
    if plots:
        from .plots import plot_all

        plot_all(out, result, steady_from, model)
        if has_diagnosis(result):
            from .diagnosis_plots import plot_diagnosis

            threshold = result.controller_report.get("diagnosis", {}).get("gains", {}).get("dead_threshold")
            plot_diagnosis(out / "diagnosis.png", result, faults, threshold)
    (out / "animation.html").unlink(missing_ok=True)
    if animation is not None:
        animation(out / "animation.html")
    atomic_write_json(out / "metrics.json", metrics)
    return metrics


__all__ = ["Metrics", "atomic_path", "compute_metrics", "load_timeseries", "loss_of_actuation", "save_results"]
