"""Did the healthy joints recover after each fault? The ``recovered`` / ``excursion_ratio`` metric of issue 11.

A run *recovered* when every healthy joint is inside its envelope on
``t >= T_d``, except during ``[t_f, t_f + T_d)`` after each fault start
``t_f`` (the controller is given one prescribed time to absorb a fault, as it
is given one at the start). ``excursion_ratio`` is the largest ``|e_i| /
envelope_i`` over those samples and healthy joints; ``recovered`` means
``excursion_ratio <= 1``.

Dead joints (stuck, outage, jammed: no command reaches the joint) are left
out: no controller can keep them on their reference.

A run that stopped early (``result.divergence``) or whose error is not finite
has ``excursion_ratio = inf`` and is not recovered.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np


class Recovery(NamedTuple):
    """The recovery of one run.

    Attributes:
        recovered: every healthy joint inside its envelope on the evaluated samples.
        excursion_ratio: largest ``|e_i| / envelope_i`` there [-] (0 with no sample; inf if diverged).
        worst_joint: name of the joint with the largest ratio (``None`` if no sample).
        worst_time: time of that sample [s] (``None`` if no sample).
        samples: number of evaluated samples (times).
        diverged: the run stopped early or its error is not finite.
    """

    recovered: bool
    excursion_ratio: float
    worst_joint: str | None
    worst_time: float | None
    samples: int
    diverged: bool


#: A dead joint "leaves half its envelope" (issue 17's declaration target) once ``|e| >`` this [rad]: the recommended
#: controller's tracking gate (0.5) times its settled envelope (tan 0.2 rad on the default preset), about 0.1 rad.
OFF_TRACK = 0.1


def first_off_track(t: np.ndarray, error: np.ndarray, joint: int, start: float, threshold: float = OFF_TRACK) -> float:
    """The first time ``t >= start`` at which joint ``joint``'s ``|error|`` exceeds ``threshold`` [s] (NaN: never)."""
    t = np.asarray(t, dtype=float)
    e = np.abs(np.asarray(error, dtype=float)[:, int(joint)])
    hit = np.flatnonzero((t >= float(start) - 1e-12) & (e > threshold))
    return float(t[hit[0]]) if hit.size else float("nan")


def evaluation_mask(t: np.ndarray, fault_starts: Sequence[float], T_d: float) -> np.ndarray:
    """Boolean mask of the samples evaluated: ``t >= T_d`` outside every ``[t_f, t_f + T_d)``."""
    t = np.asarray(t, dtype=float)
    if not (np.isfinite(T_d) and T_d >= 0):
        raise ValueError(f"T_d must be a finite time >= 0 s, got {T_d}")
    mask = t >= T_d
    for tf in fault_starts:
        tf = float(tf)
        if not np.isfinite(tf):
            raise ValueError(f"fault start must be finite, got {tf}")
        mask &= ~((t >= tf) & (t < tf + T_d))
    return mask


def _joint_indices(names: Sequence[str], dead: Sequence[int | str]) -> list[int]:
    out = []
    for d in dead:
        if isinstance(d, str):
            if d not in names:
                raise ValueError(f"dead joint {d!r} is not a joint of the run; joints: {', '.join(names)}")
            out.append(list(names).index(d))
        else:
            i = int(d)
            if not 0 <= i < len(names):
                raise ValueError(f"dead joint index {i} out of range 0..{len(names) - 1}")
            out.append(i)
    return out


def recovery(
    result,
    fault_starts: Sequence[float],
    T_d: float,
    envelope: float | np.ndarray,
    dead_joints: Sequence[int | str] = (),
) -> Recovery:
    """Recovery of a run (see the module docstring).

    Args:
        result: a :class:`~ppgeneric.sim.loop.SimulationResult` (uses ``t``,
            ``error``, ``joint_names``, ``divergence``).
        fault_starts: start time of each fault [s].
        T_d: prescribed time [s]: start of the evaluation and length of the
            window excluded after each fault start.
        envelope: the envelope ``|e_i| < envelope_i`` [rad or m]: scalar,
            per joint (n,), or per sample and joint (K, n).
        dead_joints: joints (indices or names) that lost their actuator; left out.

    """
    t = np.asarray(result.t, dtype=float)
    err = np.asarray(result.error, dtype=float)
    names = list(result.joint_names)
    K, n = err.shape
    env = np.broadcast_to(np.asarray(envelope, dtype=float), (K, n)) if np.ndim(envelope) < 2 else np.asarray(envelope, dtype=float)
    if env.shape != (K, n):
        raise ValueError(f"envelope has shape {env.shape}, expected a scalar, ({n},) or ({K}, {n})")
    if np.any(~(env > 0)):
        raise ValueError("envelope must be > 0 everywhere (inf allowed)")
    healthy = np.ones(n, dtype=bool)
    healthy[_joint_indices(names, dead_joints)] = False
    mask = evaluation_mask(t, fault_starts, T_d)
    diverged = getattr(result, "divergence", None) is not None
    sel = err[mask][:, healthy]
    if sel.size and not np.all(np.isfinite(sel)):
        diverged = True
    if diverged:
        return Recovery(False, float("inf"), None, None, int(mask.sum()), True)
    if not sel.size:
        return Recovery(True, 0.0, None, None, int(mask.sum()), False)
    ratio = np.abs(sel) / env[mask][:, healthy]
    k, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    worst = float(ratio[k, j])
    joint = [names[i] for i in np.flatnonzero(healthy)][j]
    return Recovery(bool(worst <= 1.0), worst, joint, float(t[mask][k]), int(mask.sum()), False)


__all__ = ["OFF_TRACK", "Recovery", "evaluation_mask", "first_off_track", "recovery"]
