"""A run's results folder: time series, metrics, plots and the true plant as a URDF.

Layout of ``OUT/``::

    metrics.json        Table V metrics (whole run and steady window, total and
                        per joint, all joints and actuated joints only),
                        envelope violations, loss of actuation, controller report
    timeseries.csv      one row per control sample (pandas.read_csv / numpy.genfromtxt)
    timeseries.npz      the same plus every controller signal (numpy.load)
    scenario.json       the scenario exactly as run (validated, defaults filled)
    plant.urdf          the perturbed true plant (with friction as <dynamics>)
    animation.html      the run as a self-contained meshcat animation (opens
                        offline; reference ghost, faulty links in red)
    tracking.png, errors.png, torques.png, weights.png, performance_index.png
    diagnosis.png       (runs with a fault diagnoser) estimates beside the plant's
                        truth, also in metrics.json ("diagnosis") and the time series

Every file is written atomically; ``metrics.json`` is written last, so a
folder with a ``metrics.json`` is complete.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from .. import __version__
from ..faults import MODES
from ..fdi_evaluation import diagnosis_metrics, has_diagnosis, true_fault_signals
from ..metrics import envelope_report, tracking_metrics
from ..simulate import SimulationResult
from ..storage import atomic_path, atomic_savez, atomic_write_json, atomic_write_text


def loss_of_actuation(result: SimulationResult) -> list[dict]:
    """Joints whose actuator was stuck or out, from when to when (from the recorded fault modes)."""
    out = []
    fm = result.fault_mode
    total = np.isin(fm, [MODES.index("stuck"), MODES.index("outage")])
    for i, name in enumerate(result.joint_names):
        idx = np.flatnonzero(total[:, i])
        if idx.size:
            modes = sorted({MODES[c] for c in fm[idx, i]})
            end = None if total[-1, i] else float(result.t[idx[-1]] + result.dt)
            out.append({"joint": name, "modes": modes, "from": float(result.t[idx[0]]), "until": end})
    return out


def compute_metrics(result: SimulationResult, steady_from: float, faults=None) -> dict:
    """Everything ``metrics.json`` holds, from a result.

    ``faults``: the plant's :class:`~ppgeneric.faults.FaultSchedule`; with it, a
    run that recorded a fault diagnoser gets its estimates scored against the
    truth (``diagnosis``).
    """
    lost = loss_of_actuation(result)
    lost_names = {d["joint"] for d in lost}
    actuated = [i for i, n in enumerate(result.joint_names) if n not in lost_names]
    m = {
        "ppgeneric_version": __version__,
        "controller": result.controller_name,
        "completed": result.completed,
        "divergence": None if result.divergence is None else {"t": result.divergence.t, "joint": result.divergence.joint, "reason": result.divergence.reason},
        "simulated_time": float(result.t[-1] + result.dt) if len(result.t) else 0.0,
        "units": "rad (revolute joints), m (prismatic joints); TE = ||q - q_d|| over the joints listed",
        "all_joints": tracking_metrics(result.t, result.error, steady_from, result.joint_names),
        "actuated_joints": tracking_metrics(result.t, result.error, steady_from, result.joint_names, actuated),
        "loss_of_actuation": lost,
        "controller_report": result.controller_report,
    }
    if "envelope" in result.signals:
        env = result.signals["envelope"]
        m["envelope"] = {
            "whole": envelope_report(result.t, result.error, env, result.joint_names),
            "steady": envelope_report(result.t, result.error, env, result.joint_names, steady_from),
        }
    sat_cmd = np.abs(result.commanded_torque - result.applied_torque) > 1e-9
    m["torque_differs_from_command_s"] = dict(zip(result.joint_names, (sat_cmd.sum(axis=0) * result.dt).tolist()))
    if faults is not None and has_diagnosis(result):
        m["diagnosis"] = diagnosis_metrics(result, faults)
    return m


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
    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
    atomic_write_text(path, buf.getvalue())


def save_results(
    out_dir: str | os.PathLike,
    result: SimulationResult,
    steady_from: float,
    scenario: dict | None = None,
    plant_urdf: str | None = None,
    plots: bool = True,
    model=None,
    robot=None,
    faults=None,
) -> dict:
    """Write a results folder (atomically, ``metrics.json`` last) and return the metrics.

    ``robot``: the :class:`~ppgeneric.model.Robot` that ran; with it,
    ``animation.html`` is written (:func:`ppgeneric.viz.export_static_html`),
    without it a stale ``animation.html`` of an earlier run is removed.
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
    truth = true_fault_signals(result, faults) if (faults is not None and has_diagnosis(result)) else None
    true_arrays = {f"true.{k}": v for k, v in (truth or {}).items()}
    atomic_savez(out / "timeseries.npz", joint_names=np.array(result.joint_names), dt=np.array(result.dt), **result.arrays(), **true_arrays)
    write_timeseries_csv(out / "timeseries.csv", result, truth)
    metrics = compute_metrics(result, steady_from, faults)
    if plots:
        from .plots import plot_all

        plot_all(out, result, steady_from, model)
        if has_diagnosis(result):
            from .diagnosis_plots import plot_diagnosis

            threshold = result.controller_report.get("diagnosis", {}).get("gains", {}).get("dead_threshold")
            plot_diagnosis(out / "diagnosis.png", result, faults, threshold)
    write_animation(out / "animation.html", result, robot)
    atomic_write_json(out / "metrics.json", metrics)
    return metrics


def write_animation(path: Path, result: SimulationResult, robot=None) -> Path | None:
    """``animation.html`` of a run (``robot`` given, with visual geometry), or remove a stale one; a failed export only warns."""
    if robot is None or robot.visual_model.ngeoms == 0:  # no geometry: an empty page shows nothing
        path.unlink(missing_ok=True)
        return None
    from ..errors import PPGenericError
    from ..viz import export_static_html

    try:
        return export_static_html(robot, result.t, result.q, path, q_ref=result.q_ref, fault_mode=result.fault_mode)
    except (PPGenericError, ValueError, OSError) as e:  # the run's data matter more than its animation
        import warnings

        path.unlink(missing_ok=True)
        warnings.warn(f"{path.name} not written: {e}", stacklevel=2)
        return None


def load_timeseries(out_dir: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of ``timeseries.npz`` in a results folder."""
    with np.load(Path(out_dir) / "timeseries.npz") as z:
        return {k: z[k] for k in z.files}


__all__ = ["atomic_path", "compute_metrics", "load_timeseries", "loss_of_actuation", "save_results"]
