"""The paper's claims for its comparative study (Table V, Section IV-B): reported beside our numbers, never targets."""

from __future__ import annotations

#: The paper's Table V (main fault, q(0) = [-1.3, 0.7]); window not stated (steady assumed by the spec).
#: These are the paper's claims, reported beside our numbers, not targets.
PAPER_TABLE_V = {
    "rl_ppftc": {"RMSE": 0.0113, "ME": 0.0089, "SD": 0.0015, "MAE": 0.0137},
    "ppftc": {"RMSE": 0.0600, "ME": 0.0200, "SD": 0.0550, "MAE": 0.0900},
    "ppc": {"RMSE": 0.0750, "ME": 0.0280, "SD": 0.0650, "MAE": 0.1100},
    "ftc": {"RMSE": 0.0680, "ME": 0.0180, "SD": 0.0600, "MAE": 0.1000},
}
#: The paper's claimed improvement of RL-PPFTC over PPFTC, PPC and FTC [%] (Section IV-B).
PAPER_REDUCTIONS = {"RMSE": (81, 85), "ME": (50, 68), "MAE": (85, 88), "SD": (97, 100)}

METRICS = ("RMSE", "ME", "SD", "MAE")
