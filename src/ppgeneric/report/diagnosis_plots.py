"""``diagnosis.png``: a diagnoser's estimates beside the truth the plant knows.

One row per joint. Left: estimated effectiveness ``xi_hat`` and the true
``xi zeta`` (0 under a total loss), the dead-joint threshold, when the joint
was declared dead and when it really lost actuation. Right: the momentum
residual ``r``, the estimated offset ``b_hat`` and the true ``gamma + d``
(additive fault plus disturbance; what is left between them is model error).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..fdi_evaluation import has_diagnosis, true_fault_signals  # noqa: E402
from ..sim.faults import FaultSchedule  # noqa: E402
from ..sim.loop import SimulationResult  # noqa: E402
from .plots import _save, _shade_faults  # noqa: E402


def _robust_limits(*series: np.ndarray, pad: float = 0.15) -> tuple[float, float]:
    data = np.concatenate([np.ravel(s)[np.isfinite(np.ravel(s))] for s in series])
    if data.size == 0:
        return -1.0, 1.0
    lo, hi = np.percentile(data, [1, 99])
    span = max(hi - lo, 1e-3)
    return float(lo - pad * span), float(hi + pad * span)


def plot_diagnosis(path: Path, result: SimulationResult, faults: FaultSchedule | None = None, threshold: float | None = None) -> Path | None:
    """Write ``diagnosis.png`` for a run that recorded a diagnoser; ``None`` if it did not."""
    if not has_diagnosis(result) or len(result.t) < 2:
        return None
    truth = true_fault_signals(result, faults)
    t = result.t
    xi_hat = result.signals["fdi_xi_hat"]
    offset = result.signals["fdi_offset"]
    residual = result.signals["fdi_residual"]
    dead = result.signals["fdi_dead"].astype(bool)
    n = result.n
    fig, axes = plt.subplots(n, 2, figsize=(12, max(3.0, 2.4 * n)), sharex=True, squeeze=False)
    for i in range(n):
        ax, bx = axes[i]
        ax.plot(t, truth["effectiveness"][:, i], "k--", lw=1.2, label="true ξζ (plant)")
        ax.plot(t, xi_hat[:, i], lw=1.3, label="estimate ξ̂")
        if threshold is not None:
            ax.axhline(threshold, color="r", lw=0.8, ls=":", label=f"dead threshold {threshold:g}")
        lost = np.flatnonzero(truth["dead"][:, i])
        if lost.size:
            ax.axvline(t[lost[0]], color="grey", lw=1, ls="--", label=f"actuation lost {t[lost[0]]:.3f} s")
        declared = np.flatnonzero(dead[:, i])
        if declared.size:
            ax.axvline(t[declared[0]], color="r", lw=1.2, label=f"declared dead {t[declared[0]]:.3f} s")
        _shade_faults(ax, result, i)
        ax.set_ylim(-0.05, 1.1)
        ax.set_ylabel(f"{result.joint_names[i]}\neffectiveness [-]")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=7)
        true_off = truth["additive_torque"][:, i] + result.disturbance[:, i]
        bx.plot(t, residual[:, i], color="0.7", lw=0.6, label="residual r")
        bx.plot(t, true_off, "k--", lw=1.2, label="true γ + d (plant)")
        bx.plot(t, offset[:, i], lw=1.3, label="estimate b̂")
        late = t >= min(0.5, t[-1])
        bx.set_ylim(*_robust_limits(true_off[late], offset[late, i], residual[late, i]))
        bx.set_ylabel("[N m]")
        bx.grid(alpha=0.3)
        bx.legend(loc="lower left", fontsize=7)
    axes[0, 0].set_title(f"{result.controller_name}: estimated vs true actuator effectiveness")
    axes[0, 1].set_title("momentum residual and offset (b̂ also holds the model error)")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    _save(fig, path)
    return path
