"""Tracking metrics of the paper's Table V: RMSE, ME, SD, MAE of ``TE = ||q - q_d||``.

Over the whole run and over the steady window ``t >= T_d``, in total and per
joint, optionally over a subset of joints (e.g. those that keep actuation).
Units are those of the joints: rad for revolute joints; a report that mixes
revolute and prismatic joints says so.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


def error_stats(te: np.ndarray) -> dict[str, float]:
    """RMSE, ME, SD, MAE of a sample of non-negative tracking errors."""
    te = np.asarray(te, dtype=float)
    if te.size == 0:
        nan = float("nan")
        return {"RMSE": nan, "ME": nan, "SD": nan, "MAE": nan, "samples": 0}
    return {
        "RMSE": float(np.sqrt(np.mean(te**2))),
        "ME": float(np.mean(te)),
        "SD": float(np.std(te)),
        "MAE": float(np.max(te)),
        "samples": int(te.size),
    }


def tracking_metrics(
    t: np.ndarray,
    error: np.ndarray,
    t_steady: float,
    joint_names: Sequence[str],
    joints: Sequence[int] | None = None,
) -> dict:
    """Table V metrics over ``joints`` (default all).

    Returns ``{"whole": {...}, "steady": {...}, "per_joint": {name: {"whole", "steady"}}}``
    where the total rows use ``TE = ||e||`` over the selected joints and the
    per-joint rows ``|e_i|``.
    """
    idx = list(range(error.shape[1])) if joints is None else list(joints)
    e = np.asarray(error)[:, idx]
    steady = np.asarray(t) >= t_steady - 1e-12
    te = np.linalg.norm(e, axis=1) if idx else np.zeros(len(t))
    out = {
        "joints": [joint_names[i] for i in idx],
        "window_steady": f"t >= {t_steady:g} s",
        "whole": error_stats(te),
        "steady": error_stats(te[steady]),
        "per_joint": {},
    }
    for col, i in enumerate(idx):
        a = np.abs(e[:, col])
        out["per_joint"][joint_names[i]] = {"whole": error_stats(a), "steady": error_stats(a[steady])}
    return out


def envelope_report(t: np.ndarray, error: np.ndarray, bound: np.ndarray, joint_names: Sequence[str], t_from: float = 0.0) -> dict:
    """Where ``|e| >= bound`` (the prescribed envelope), per joint, from ``t_from`` on."""
    mask = (np.asarray(t) >= t_from)[:, None] & (np.abs(error) >= bound)
    per = {}
    for i, name in enumerate(joint_names):
        idx = np.flatnonzero(mask[:, i])
        per[name] = {
            "samples_outside": int(idx.size),
            "first_time": float(t[idx[0]]) if idx.size else None,
            "max_ratio": float(np.max(np.abs(error[idx, i]) / bound[idx, i])) if idx.size else 0.0,
        }
    return {"from": t_from, "samples_outside": int(mask.sum()), "per_joint": per}
