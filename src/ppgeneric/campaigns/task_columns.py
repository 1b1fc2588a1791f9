"""The task-space columns of a campaign case whose scenario has a task-space reference (``results.csv``).

``task_steady_position_RMSE`` / ``_max`` [m], ``task_steady_orientation_RMSE`` [rad] over the steady
window; ``task_post_fault_position_RMSE`` / ``_max`` [m] and ``task_post_fault_orientation_RMSE`` [rad]
from 1 s after the first fault to the next fault or the end; ``recovered_task`` (position within 5 mm
there, :mod:`ppgeneric.task.metrics`); ``task_lost_directions`` (those a reconfigured IK reported).
A case without a task reference gets none of them.
"""

from __future__ import annotations

import sys
from typing import Any


def task_columns(setup, result) -> dict[str, Any]:
    """Flat task-space metrics of a case (empty for a joint-space reference)."""
    module = sys.modules.get("ppgeneric.task.reference")  # not loaded: nothing built a task reference (no pink, scipy)
    ref = setup.reference
    if module is None or not isinstance(ref, module.TaskReference) or result is None or not len(result.t):
        return {}
    from ..task.metrics import task_metrics

    lost = (result.controller_report or {}).get("task_reconfiguration", {}).get("lost_directions", {})
    m = task_metrics(setup.robot.model, ref.frame, ref.path, result.t, result.q, setup.steady_from,
                     [f.start for f in setup.plant.faults.faults], lost_directions=lost)
    task, rec = m["task"], m["recovered_task"]
    nan = float("nan")
    out: dict[str, Any] = {
        "task_steady_position_RMSE": task["steady"]["position"]["RMSE"],
        "task_steady_position_max": task["steady"]["position"]["max"],
        "task_steady_orientation_RMSE": (task["steady"]["orientation"] or {}).get("RMSE", nan),
    }
    post = task["post_fault"][0]["after_settle"] if task["post_fault"] else None
    out["task_post_fault_position_RMSE"] = post["position"]["RMSE"] if post else nan
    out["task_post_fault_position_max"] = post["position"]["max"] if post else nan
    out["task_post_fault_orientation_RMSE"] = (post["orientation"] or {}).get("RMSE", nan) if post else nan
    out["recovered_task"] = rec["recovered"]
    out["task_lost_directions"] = ";".join(f"{d}@{t:g}" for d, t in lost.items())
    return out


__all__ = ["task_columns"]
