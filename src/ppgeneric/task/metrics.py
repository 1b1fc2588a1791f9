"""Task-space metrics of a run: how far the frame was from its path.

``metrics.json``'s ``task`` section: the frame's position error ``||p - p_d||``
[m] and orientation error ``||log(R_d^T R)||`` [rad] (pose paths), each as
RMSE, ME, SD and max over the whole run, the steady window and each
post-fault window (from the fault's start, and from ``settle`` after it, to
the next fault or the end). ``recovered_task``: whether the position error
stayed within ``tolerance`` [m] from ``settle`` [s] after each fault to the
end of its window.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import pinocchio as pin

from .path import TaskPath

#: Position tolerance of ``recovered_task`` [m] (the issue's 5 mm).
RECOVERY_TOLERANCE = 5e-3
#: Time after a fault's start before ``recovered_task`` is judged [s] (the issue's "from 1 s after the fault").
RECOVERY_SETTLE = 1.0


def stats(x: np.ndarray) -> dict:
    """RMSE, ME, SD and max of a sample of non-negative errors (NaN and 0 samples when empty)."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        nan = float("nan")
        return {"RMSE": nan, "ME": nan, "SD": nan, "max": nan, "samples": 0}
    return {"RMSE": float(np.sqrt(np.mean(x**2))), "ME": float(np.mean(x)), "SD": float(np.std(x)), "max": float(np.max(x)),
            "samples": int(x.size)}


def frame_trace(model: pin.Model, frame_id: int, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (K, 3) [m] and rotations (K, 3, 3) of a frame along configurations ``q`` (K, nq)."""
    data = model.createData()
    p = np.empty((len(q), 3))
    R = np.empty((len(q), 3, 3))
    for k, qk in enumerate(q):
        pin.forwardKinematics(model, data, qk)
        M = pin.updateFramePlacement(model, data, frame_id)
        p[k], R[k] = M.translation, M.rotation
    return p, R


def task_errors(model: pin.Model, frame_id: int, path: TaskPath, t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(position error [m], orientation error [rad], actual positions)`` of the frame at every sample."""
    p, R = frame_trace(model, frame_id, q)
    p_d, _ = path.positions(t)
    pe = np.linalg.norm(p - p_d, axis=1)
    if path.rotation is None:
        oe = np.zeros(len(t))
    else:
        oe = np.array([np.linalg.norm(pin.log3(path.rotation.T @ Rk)) for Rk in R])
    return pe, oe, p


def task_metrics(model: pin.Model, frame: str, path: TaskPath, t: np.ndarray, q: np.ndarray, steady_from: float,
                 fault_starts: Sequence[float] = (), tolerance: float = RECOVERY_TOLERANCE, settle: float = RECOVERY_SETTLE,
                 lost_directions: dict | None = None) -> dict:
    """The ``task`` and ``recovered_task`` entries of ``metrics.json`` (see the module's docstring)."""
    fid = model.getFrameId(frame)
    t = np.asarray(t, dtype=float)
    pe, oe, p = task_errors(model, fid, path, t, q)
    axis_err = np.abs(p - path.positions(t)[0])  # |x - x_d|, |y - y_d|, |z - z_d| [m]
    lost_axes = [i for i, a in enumerate("xyz") if a in (lost_directions or {})]
    kept_axes = [i for i in range(3) if i not in lost_axes]
    kept_err = np.linalg.norm(axis_err[:, kept_axes], axis=1) if kept_axes else np.zeros(len(t))
    eps = 1e-12

    def window(lo: float, hi: float = np.inf) -> dict:
        m = (t >= lo - eps) & (t < hi - eps)
        w = {"from": float(lo), "until": None if not np.isfinite(hi) else float(hi), "position": stats(pe[m]),
             "orientation": stats(oe[m]) if path.has_orientation else None,
             "position_per_axis_RMSE": {a: stats(axis_err[m, i])["RMSE"] for i, a in enumerate("xyz")}}
        if lost_axes:  # the error along the world axes the reduced arm still holds
            w["position_kept_directions"] = {"axes": "".join("xyz"[i] for i in kept_axes), **stats(kept_err[m])}
        return w

    starts = sorted(set(float(s) for s in fault_starts if s < t[-1] + eps)) if len(t) else []
    post = []
    recovered = []
    for i, s in enumerate(starts):
        end = starts[i + 1] if i + 1 < len(starts) else np.inf
        w = {"fault_start": s, "after_fault": window(s, end), "after_settle": window(s + settle, end)}
        post.append(w)
        m = (t >= s + settle - eps) & (t < end - eps)
        recovered.append(bool(np.max(pe[m]) <= tolerance) if m.any() else None)  # None: the run ends before it is judged
    task = {
        "frame": frame,
        "path": path.describe(),
        "units": "position error ||p - p_d|| [m], orientation error ||log(R_d^T R)|| [rad]",
        "orientation_tracked": path.has_orientation,
        "whole": window(0.0),
        "steady": window(steady_from),
        "before_fault": window(steady_from, starts[0]) if starts and starts[0] > steady_from else None,
        "post_fault": post,
        "lost_directions": dict(lost_directions or {}),
    }
    rec = {"tolerance_m": tolerance, "settle_s": settle, "rule": f"position error <= {tolerance * 1e3:g} mm from {settle:g} s after "
           "each fault's start to the next fault or the end", "recovered": all(recovered) if recovered and None not in recovered else None,
           "per_fault": recovered}
    return {"task": task, "recovered_task": rec}


__all__ = ["RECOVERY_SETTLE", "RECOVERY_TOLERANCE", "frame_trace", "stats", "task_errors", "task_metrics"]
