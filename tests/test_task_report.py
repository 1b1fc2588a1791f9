"""The sweep report's task-space section (issue 19): shown only when the cases carry the task columns."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ppgeneric.report.sweep import _task_section


def _ran(task: bool) -> pd.DataFrame:
    rows = []
    for c, post in (("rl_ppftc_fdi", [0.012, 0.030]), ("task_reconfig", [0.002, 0.004])):
        for k, p in enumerate(post):
            r = {"case_id": f"{c}-{k}", "controller": c, "fault": "jammed@panda_joint3", "steady_RMSE": 0.01}
            if task:
                r.update(task_steady_position_RMSE=0.0019 + k * 1e-4, task_steady_orientation_RMSE=0.004,
                         task_post_fault_position_RMSE=p, task_post_fault_orientation_RMSE=0.01,
                         recovered_task=bool(p < 0.005), task_lost_directions="x@4.08" if c == "task_reconfig" and k else "")
            rows.append(r)
    return pd.DataFrame(rows)


def test_no_task_columns_no_section():
    assert _task_section(_ran(False), ["rl_ppftc_fdi", "task_reconfig"]) == []


def test_task_section_medians_in_mm_recovery_rate_and_lost_directions():
    text = "\n".join(_task_section(_ran(True), ["rl_ppftc_fdi", "task_reconfig"]))
    assert "## Task-space error" in text
    # post-fault medians: (12 + 30) / 2 = 21 mm and (2 + 4) / 2 = 3 mm; steady (1.9 + 2.0) / 2 = 1.95 mm
    assert "| rl_ppftc_fdi | 21.00 |" in text and "| task_reconfig | 3.00 |" in text
    assert "| rl_ppftc_fdi | 1.95 |" in text
    # recovered_task: 0 of 2 and 2 of 2
    assert "| rl_ppftc_fdi | 0 |" in text and "| task_reconfig | 100 |" in text
    assert "| `task_reconfig-1` | task_reconfig | jammed@panda_joint3 | x@4.08 |" in text
    assert not np.isnan(_ran(True)["task_post_fault_position_RMSE"]).any()
