"""Scoring a fault diagnoser against the truth the plant knows (results side, not controller side).

The diagnoser's estimates are controller signals (``fdi_xi_hat``,
``fdi_offset``, ``fdi_residual``, ``fdi_dead``); the truth comes from the
plant's :class:`~ppgeneric.sim.faults.FaultSchedule`: the effectiveness
``xi zeta`` (0 under a total loss), whether the joint has lost actuation,
and the additive torque ``gamma`` of a bias or stuck actuator. The offset a
diagnoser sees also holds the disturbance ``d`` and the nominal model's
error, so the plots show ``gamma + d`` beside it (the model error is what
remains).
"""

from __future__ import annotations

import numpy as np

from .sim.faults import TOTAL_LOSS, FaultSchedule
from .sim.loop import SimulationResult

#: Signals an accommodated or monitored controller records.
FDI_SIGNALS = ("fdi_residual", "fdi_xi_hat", "fdi_offset", "fdi_dead")


def has_diagnosis(result: SimulationResult) -> bool:
    return all(k in result.signals for k in FDI_SIGNALS)


def true_fault_signals(result: SimulationResult, faults: FaultSchedule | None) -> dict[str, np.ndarray]:
    """The truth at every recorded sample: ``effectiveness``, ``dead`` and ``additive_torque`` (K, nv).

    ``additive_torque`` is ``gamma``: a bias's torque, a stuck actuator's
    torque (the recorded applied torque when it holds its command), 0 otherwise.
    """
    K, n = result.error.shape
    xi = np.ones((K, n))
    dead = np.zeros((K, n), dtype=bool)
    gamma = np.zeros((K, n))
    if faults:
        for k, t in enumerate(result.t):
            xi[k] = faults.true_effectiveness(float(t))
            for i in range(n):
                f = faults.active_fault(i, float(t))
                if f is None:
                    continue
                if f.mode in TOTAL_LOSS:
                    dead[k, i] = True
                if f.mode == "bias":
                    gamma[k, i] = (f.value or 0.0) + f.amplitude * np.sin(f.omega * t)
                elif f.mode == "stuck":
                    gamma[k, i] = f.value if f.value is not None else result.applied_torque[k, i]
    return {"effectiveness": xi, "dead": dead, "additive_torque": gamma}


def _segments(x: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges ``[s, e)`` over which ``x`` is constant."""
    if len(x) == 0:
        return []
    change = np.flatnonzero(np.diff(x) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(x)]])
    return list(zip(starts.tolist(), ends.tolist()))


def diagnosis_metrics(result: SimulationResult, faults: FaultSchedule | None, tolerance: float = 0.1) -> dict:
    """Every estimate and declaration against the truth, per joint, for ``metrics.json``.

    Per joint: when the plant lost actuation and when the diagnoser declared
    the joint dead (delay), false declarations (declared while the actuator
    worked), and for every interval of constant true effectiveness that is
    not a total loss: the first time ``|xi_hat - xi| <= tolerance``, the time
    from which it stays within until the interval ends, the largest error
    after that, the share of the interval within, and the mean estimate.
    """
    truth = true_fault_signals(result, faults)
    t = result.t
    xi_hat = result.signals["fdi_xi_hat"]
    offset = result.signals["fdi_offset"]
    dead_hat = result.signals["fdi_dead"].astype(bool)
    per = {}
    false_total = 0
    for i, name in enumerate(result.joint_names):
        xi, dead = truth["effectiveness"][:, i], truth["dead"][:, i]
        lost = np.flatnonzero(dead)
        declared = np.flatnonzero(dead_hat[:, i])
        t_lost = float(t[lost[0]]) if lost.size else None
        t_decl = float(t[declared[0]]) if declared.size else None
        false_idx = np.flatnonzero(dead_hat[:, i] & ~dead)
        # a declaration counts as false if it was made while the actuator worked
        onsets = np.flatnonzero(np.diff(np.concatenate([[False], dead_hat[:, i]])) > 0)
        false_decl = [float(t[k]) for k in onsets if not dead[k]]
        false_total += len(false_decl)
        entry: dict = {
            "lost_actuation_at": t_lost,
            "declared_dead_at": t_decl,
            "detection_delay": (t_decl - t_lost) if (t_decl is not None and t_lost is not None and t_decl >= t_lost) else None,
            "false_declarations": false_decl,
            "declared_while_actuated_s": float(false_idx.size * result.dt),
            "final_xi_hat": float(xi_hat[-1, i]) if len(t) else None,
            "final_true_effectiveness": float(xi[-1]) if len(t) else None,
            "final_offset": float(offset[-1, i]) if len(t) else None,
            "effectiveness_intervals": [],
        }
        for s, e in _segments(np.where(dead, -1.0, xi)):
            if dead[s]:
                continue
            err = np.abs(xi_hat[s:e, i] - xi[s])
            within = err <= tolerance
            first = np.flatnonzero(within)
            outside = np.flatnonzero(~within)
            settled = s if outside.size == 0 else (s + int(outside[-1]) + 1 if outside[-1] + 1 < e - s else None)
            entry["effectiveness_intervals"].append({
                "from": float(t[s]),
                "until": float(t[e - 1] + result.dt),
                "true_effectiveness": float(xi[s]),
                "mean_xi_hat": float(np.mean(xi_hat[s:e, i])),
                "time_to_within": float(t[s + int(first[0])] - t[s]) if first.size else None,
                "time_to_settle": float(t[settled] - t[s]) if settled is not None else None,
                "max_error_after_settling": float(np.max(err[settled - s:])) if settled is not None else None,
                "fraction_within": float(np.mean(within)),
                "max_error": float(np.max(err)),
            })
        per[name] = entry
    return {"tolerance": tolerance, "false_declarations": false_total, "per_joint": per}
