"""A policy and the paper's controllers on the same held-out cases, with the metrics of a run.

:func:`evaluate` runs every fault entry of the environment's distribution (or ``episodes``
drawn ones) on each held-out seed, once with the policy and once per baseline controller.
A baseline's episode is the same case (plant, faults, noise: same seed, same entry) in
residual mode on that controller with a zero action, which is that controller's own run
(``tests/test_envs.py`` checks it to 1e-12). Each row holds the episode's return and the
run's metrics (:func:`ppgeneric.metrics.compute_metrics`) and its recovery against the
environment's envelope (:func:`ppgeneric.recovery.recovery`), as a sweep's records do.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Sequence

import numpy as np

from ..metrics import Metrics
from ..recovery import recovery

#: the baselines of the comparison: the paper's controller, its PPFTC baseline and PD + gravity
BASELINES = ("rl_ppftc", "ppftc", "pdg")


def _as_policy(policy) -> Callable[[np.ndarray], np.ndarray]:
    if policy is None:
        return lambda obs: None
    if hasattr(policy, "predict"):  # a Stable-Baselines3 model
        return lambda obs: policy.predict(obs, deterministic=True)[0]
    if callable(policy):
        return policy
    raise TypeError(f"policy must be None, a callable obs -> action or have .predict (an SB3 model), got {type(policy).__name__}")


def run_episode(env, policy=None, seed: int | None = None, options: dict | None = None) -> tuple[float, dict, int]:
    """One episode: ``(return, final info, decisions)``; ``policy=None`` is the zero action."""
    act = _as_policy(policy)
    obs, info = env.reset(seed=seed, options=options)
    zero = np.zeros(env.action_space.shape, dtype=env.action_space.dtype)
    total, steps = 0.0, 0
    while True:
        a = act(obs)
        obs, r, term, trunc, info = env.step(zero if a is None else a)
        total += float(r)
        steps += 1
        if term or trunc:
            return total, info, steps


def _row(method: str, seed: int, env, ret: float, info: dict, steps: int, wall: float) -> dict[str, Any]:
    m = Metrics.from_dict(info["metrics"])
    setup = env.unwrapped.setup
    starts = sorted({float(f.start) for f in setup.plant.faults.faults})
    envelope = np.tan(env.unwrapped.envelope_angle.aleph_inf)  # the environment's (task) envelope, the same for every method
    rec = recovery(env.unwrapped.result, starts, float(setup.scenario.simulation.T_d), envelope, [d.joint for d in m.loss_of_actuation])
    case = info["case"]
    return {
        "method": method,
        "seed": seed,
        "fault_mode": case.get("fault_mode"),
        "fault_joint": case.get("fault_joint"),
        "fault_start": case.get("fault_start"),
        "completed": m.completed,
        "return": ret,
        "steady_RMSE_actuated": m.actuated_joints.window("steady").RMSE,
        "steady_MAE_actuated": m.actuated_joints.window("steady").MAE,
        "steady_RMSE_all": m.all_joints.window("steady").RMSE,
        "recovered": bool(rec.recovered),
        "excursion_ratio": float(rec.excursion_ratio),
        "decisions": steps,
        "wall_s": wall,
    }


def evaluate(policy, env_kwargs: dict | None = None, seeds: Sequence[int] = (10_000, 10_001, 10_002), baselines: Sequence[str] = BASELINES,
             episodes: int | None = None, label: str = "policy", progress: bool = False):
    """The policy beside ``baselines`` on held-out cases: a DataFrame, one row per (method, case).

    Args:
        policy: an SB3 model (``predict``), a callable ``obs -> action``, or ``None`` (zero action).
        env_kwargs: :class:`~ppgeneric.envs.faulty_arm.FaultyArmEnv`'s arguments of the policy's
            environment; the baselines run in the same one with ``base=`` their kind.
        seeds: held-out episode seeds (keep them apart from the training seeds).
        baselines: registered controller kinds.
        episodes: ``None``: every fault entry on every seed (a sweep's cross product);
            else this many drawn cases per seed.
        label: the policy's name in the table.

    """
    import pandas as pd

    from .faulty_arm import FaultyArmEnv

    kw = dict(env_kwargs or {})
    envs = {label: FaultyArmEnv(**kw)}
    for b in baselines:
        envs[b] = FaultyArmEnv(**{**kw, "action": "residual", "base": b})
    rows = []
    n_cases = envs[label].fault_cases if episodes is None else int(episodes)
    for seed in seeds:
        for i in range(n_cases):
            # one seed per case: seed * 1000 + i (entry i when episodes is None, a drawn entry otherwise)
            s = int(seed) * 1000 + i
            opts = {"fault_case": i} if episodes is None else None
            for name, env in envs.items():
                t0 = time.perf_counter()
                ret, info, steps = run_episode(env, policy if name == label else None, s, opts)
                rows.append(_row(name, s, env, ret, info, steps, time.perf_counter() - t0))
            if progress:
                print(f"  seed {seed} case {i + 1}/{n_cases}: " + ", ".join(
                    f"{r['method']} {r['steady_RMSE_actuated']:.4f}" for r in rows[-len(envs):]), flush=True)
    for env in envs.values():
        env.close()
    return pd.DataFrame(rows)


def _fmt(x: float) -> str:
    return "inf" if not math.isfinite(x) else f"{x:.4f}"


def summary_table(df, by: str = "fault_class") -> str:
    """A markdown table per method (and fault class): median / mean steady RMSE over actuated joints,
    recovered and completed shares, mean return, and the cases where each method was best.
    """
    from ..campaigns.sweep import fault_class

    df = df.copy()
    df["fault_class"] = [fault_class(m) for m in df["fault_mode"]]
    key = ["seed", "fault_mode", "fault_joint", "fault_start"]
    best = df.loc[df.groupby(key, dropna=False)["steady_RMSE_actuated"].idxmin(), "method"].value_counts()
    lines = ["| method | " + ("fault class | " if by else "") + "cases | median steady RMSE [rad] | mean steady RMSE [rad] | "
             "recovered | completed | mean return | best RMSE in |",
             "|---|" + ("---|" if by else "") + "---|---|---|---|---|---|---|"]
    methods = list(dict.fromkeys(df["method"]))
    groups = [(m, None) for m in methods] if not by else [(m, c) for m in methods for c in ("none", "PLOE", "TLOE") if ((df["method"] == m) & (df[by] == c)).any()]
    for m, c in groups:
        g = df[(df["method"] == m) & ((df[by] == c) if c is not None else True)]
        if c is None:
            nbest = int(best.get(m, 0))
        else:
            sub = df[df[by] == c]
            nbest = int(sub.loc[sub.groupby(key, dropna=False)["steady_RMSE_actuated"].idxmin(), "method"].eq(m).sum())
        lines.append(f"| {m} | " + (f"{c} | " if by else "") + f"{len(g)} | {_fmt(g['steady_RMSE_actuated'].median())} | "
                     f"{_fmt(g['steady_RMSE_actuated'].mean())} | {g['recovered'].mean():.0%} | {g['completed'].mean():.0%} | "
                     f"{g['return'].mean():.1f} | {nbest} |")
    return "\n".join(lines)


def case_table(df, value: str = "steady_RMSE_actuated", higher_is_better: bool | None = None) -> str:
    """A markdown table with one row per case and one column per method (``value`` of each; best in bold).

    ``higher_is_better``: default true for ``return`` only (errors and ratios: lower is better).
    """
    if higher_is_better is None:
        higher_is_better = value == "return"
    key = ["seed", "fault_mode", "fault_joint", "fault_start"]
    methods = list(dict.fromkeys(df["method"]))
    lines = ["| seed | fault | joint | start [s] | " + " | ".join(methods) + " |", "|---|---|---|---|" + "---|" * len(methods)]
    for k, g in df.groupby(key, dropna=False, sort=False):
        vals = {m: float(g.loc[g["method"] == m, value].iloc[0]) for m in methods}
        finite = [v for v in vals.values() if math.isfinite(v)]
        best = (max(finite) if higher_is_better else min(finite)) if finite else None
        cells = [f"**{_fmt(v)}**" if best is not None and v == best else _fmt(v) for v in vals.values()]
        seed, mode, joint, start = k
        lines.append(f"| {seed} | {mode} | {joint if isinstance(joint, str) else '-'} | "
                     f"{start if isinstance(start, float) and math.isfinite(start) else '-'} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


__all__ = ["BASELINES", "case_table", "evaluate", "run_episode", "summary_table"]
