"""The study's runs on the campaign engine: what each run computes besides its metrics, and running a plan.

:func:`analyse` is the engine's per-case analysis hook for studies (it runs in
the worker, on the full-rate result): steady-window statistics over several
windows, transients, what a joint that lost actuation did, where the error left
the reference envelope, and downsampled time series for the figures.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ..metrics import joint_positions
from .engine import Case, CaseRecord, Job, open_pool, run_cases
from .study import Plan, StudyAnalysis  # noqa: F401  (re-exported)

#: Samples kept per second for plots (the metrics use every sample).
PLOT_RATE = 100.0




def _window_stats(result, t_from: float, actuated: list[int]) -> dict:
    from ..metrics import tracking_metrics

    names = result.joint_names
    return {"all": tracking_metrics(result.t, result.error, t_from, names)["steady"],
            "actuated": tracking_metrics(result.t, result.error, t_from, names, actuated)["steady"]}


def _transient(result, tol: float, first_fault: float = math.inf) -> dict:
    """Per joint: reach time (first |e| < tol), settling time (|e| < tol from then on), overshoot past zero.

    ``overshoot_pre_fault`` and ``reach_time`` look only at ``t < first_fault``
    (the initial transient, before a fault adds its own error).
    """
    out = {}
    t, e = result.t, result.error
    pre = t < first_fault
    for i, name in enumerate(result.joint_names):
        a = np.abs(e[:, i])
        above = np.flatnonzero(a >= tol)
        if above.size == 0:
            settle = 0.0
        elif above[-1] == len(a) - 1:
            settle = None  # never settled
        else:
            settle = float(t[above[-1] + 1])
        below = np.flatnonzero((a < tol) & pre)
        reach = float(t[below[0]]) if below.size else None
        s0 = np.sign(e[0, i]) if e[0, i] != 0 else 1.0
        over = -s0 * e[:, i]
        out[name] = {"settling_time": settle, "reach_time": reach,
                     "overshoot": float(max(0.0, np.max(over))) if len(a) else 0.0,
                     "overshoot_pre_fault": float(max(0.0, np.max(over[pre]))) if np.any(pre) else 0.0,
                     "initial_error": float(e[0, i]), "final_error": float(e[-1, i])}
    return out


def _gravity_balance(plant, q_mean: np.ndarray, joint: int, torque: float) -> dict:
    """Angles of ``joint`` where the true plant's gravity balances ``torque``, others at ``q_mean``."""
    import pinocchio as pin

    model = plant.model
    data = model.createData()
    neutral = pin.neutral(model)
    grid = np.linspace(-np.pi, np.pi, 1441)
    G = np.empty_like(grid)
    for k, x in enumerate(grid):
        dq = np.array(q_mean, dtype=float)
        dq[joint] = x
        G[k] = pin.computeGeneralizedGravity(model, data, pin.integrate(model, neutral, dq))[joint]
    f = G - torque
    roots = []
    for k in np.flatnonzero(np.sign(f[:-1]) * np.sign(f[1:]) <= 0):
        x = grid[k] - f[k] * (grid[k + 1] - grid[k]) / (f[k + 1] - f[k]) if f[k + 1] != f[k] else grid[k]
        slope = (G[k + 1] - G[k]) / (grid[k + 1] - grid[k])
        roots.append({"angle": float(x), "stable": bool(slope > 0)})  # M dd(dq) = -dG/dq dq
    return {"max_gravity_torque": float(np.max(np.abs(G))), "roots": roots}


def _wrap_near(x: float, ref: float) -> float:
    return x + 2 * np.pi * round((ref - x) / (2 * np.pi))


def _tloe_analysis(result, plant, model, lost: list[dict]) -> list[dict]:
    """For each joint that lost actuation: what it did (from the time series and the true plant's gravity)."""
    if not lost:
        return []
    q_t, _ = joint_positions(result, model)
    t = result.t
    out = []
    for d in lost:
        i = result.joint_names.index(d["joint"])
        after = t >= d["from"] - 1e-12
        if not np.any(after):
            continue
        t_end = float(t[-1])
        span = t_end - d["from"]
        last = t >= t_end - min(5.0, 0.5 * span)
        qi = q_t[:, i]
        q_start = float(qi[after][0])
        tau = float(np.mean(result.applied_torque[after, i]))
        dist = float(np.mean(result.disturbance[last, i]))
        q_mean_all = q_t[last].mean(axis=0)
        bal = _gravity_balance(plant, q_mean_all, i, tau + dist)
        mean_last = float(np.mean(qi[last]))
        lo, hi = float(np.min(qi[last])), float(np.max(qi[last]))
        rev_total = float((qi[-1] - q_start) / (2 * np.pi))
        rev_last = float((qi[last][-1] - qi[last][0]) / (2 * np.pi))
        centre = 0.5 * (lo + hi)
        spins = abs(rev_total) >= 1.0 or abs(rev_last) >= 1.0 or (hi - lo) >= 2 * np.pi
        stable = [r["angle"] for r in bal["roots"] if r["stable"]]
        nearest = min((_wrap_near(a, centre) for a in stable), key=lambda a: abs(a - centre), default=None)
        if spins:
            why = (f"the applied {tau + dist:.3g} N m (stuck torque + disturbance) exceeds the largest gravity torque "
                   f"{bal['max_gravity_torque']:.3g} N m" if not bal["roots"] else
                   f"gravity alone could hold it near {stable[0] if stable else float('nan'):.3f} rad, but the motion of the rest of the arm throws it over the top")
            behaviour = f"spins: {abs(rev_total):.1f} revolutions after the fault ({'+' if rev_total > 0 else '-'} direction); {why}"
            kind = "spins"
        else:
            near = nearest is not None and abs(nearest - centre) < 0.1 + 0.25 * (hi - lo)
            where = (f"near {nearest:.3f} rad, where the true plant's gravity balances the applied {tau + dist:.3g} N m"
                     if near else (f"away from the gravity-balance angle {nearest:.3f} rad" if nearest is not None else "with no gravity-balance angle"))
            direction = "falls" if abs(mean_last - q_start) > 0.1 else "stays"
            behaviour = (f"{direction} from {q_start:.3f} rad and swings between {lo:.3f} and {hi:.3f} rad (centre {centre:.3f}, "
                         f"mean {mean_last:.3f} rad over the last {t_end - float(t[last][0]):.1f} s), {where}")
            kind = "swings" if hi - lo > 0.05 else "hangs"
        out.append({
            "joint": d["joint"], "modes": d["modes"], "from": d["from"], "until": d["until"],
            "applied_torque": tau, "disturbance_last": dist, "angle_at_fault": q_start,
            "final_angle": float(qi[-1]), "mean_angle_last": mean_last, "centre_angle_last": centre, "min_angle_last": lo, "max_angle_last": hi,
            "revolutions": rev_total, "revolutions_last_window": rev_last,
            "mean_abs_velocity_last": float(np.mean(np.abs(result.v[last, i]))),
            "gravity_balance": bal, "balance_angle_nearest": nearest,
            "kind": kind, "behaviour": behaviour,
            "final_error": float(result.error[-1, i]),
        })
    return out


def _reference_envelope(t: np.ndarray, env: dict) -> np.ndarray:
    from ..performance import PredefinedTimeAngle

    ang = PredefinedTimeAngle(env["T_d"], np.asarray(env["aleph_inf"], dtype=float), env["kappa"])
    with np.errstate(over="ignore"):
        return np.array([np.where(a >= np.pi / 2 - 1e-15, np.inf, np.tan(a)) for a in (np.atleast_1d(ang.value(x)) for x in t)])


def analyse(case: Case, setup, result, metrics) -> StudyAnalysis:
    """The study's analyses of one run (the engine's per-case hook; runs in the worker)."""
    p = case.params
    lost = set(metrics.lost_joints)
    actuated = [i for i, n in enumerate(result.joint_names) if n not in lost]
    windows = {f"{w:g}": _window_stats(result, w, actuated) for w in p["windows"]}
    env = _reference_envelope(result.t, p["envelope"])
    if env.ndim == 1:
        env = np.broadcast_to(env[:, None], result.error.shape)
    outside = np.abs(result.error) >= env
    ratio = np.abs(result.error) / env
    outside_ref = {n: {"samples": int(outside[:, i].sum()), "seconds": float(outside[:, i].sum() * result.dt),
                       "first_time": float(result.t[np.flatnonzero(outside[:, i])[0]]) if outside[:, i].any() else None,
                       "max_ratio": float(np.max(ratio[:, i])) if len(ratio) else 0.0}
                   for i, n in enumerate(result.joint_names)}
    stride = max(1, int(round(1.0 / (PLOT_RATE * result.dt))))
    q_t, q_ref_t = joint_positions(result, setup.robot.model)
    series = {
        "t": result.t[::stride].copy(),
        "error": result.error[::stride].copy(),
        "q": q_t[::stride].copy(),
        "q_ref": q_ref_t[::stride].copy(),
        "commanded_torque": result.commanded_torque[::stride].copy(),
        "applied_torque": result.applied_torque[::stride].copy(),
    }
    if "envelope" in result.signals:
        series["envelope"] = result.signals["envelope"][::stride].copy()
    return StudyAnalysis(
        windows=windows, transient=_transient(result, p["settling_tolerance"], p["first_fault"]),
        tloe=_tloe_analysis(result, setup.plant, setup.robot.model, [d.to_dict() for d in metrics.loss_of_actuation]),
        outside_reference_envelope=outside_ref, series=series, joint_names=list(result.joint_names),
        peak_command=dict(zip(result.joint_names, np.max(np.abs(result.commanded_torque), axis=0).tolist())),
    )


#: what every study run does: the simulation, the assessors and the study's analyses
STUDY_JOB = Job(analyse=analyse)


def run_plan(plan: Plan, workers: int | None = None, progress: bool = True, job: Job = STUDY_JOB) -> dict[str, CaseRecord]:
    """Execute every distinct run, in parallel (at most ``workers`` processes, capped by the CPU count); records by run id."""
    runs = list(plan.runs.values())
    n = workers if workers is not None else plan.study.spec.workers
    n = max(1, min(int(n), os.cpu_count() or 1, len(runs) or 1))
    out: dict[str, CaseRecord] = {}
    with open_pool("process", n) as pool:
        run_cases(runs, job, pool, lambda case, rec: out.__setitem__(case.id, rec),
                  progress=f"study {plan.study.name}" if progress else None, unit="run")
    return out


__all__ = ["PLOT_RATE", "STUDY_JOB", "StudyAnalysis", "analyse", "run_plan"]
