"""Train a residual PPO policy on top of RL-PPFTC on the paper's two-link arm, then compare it on held-out cases.

    pip install -e '.[rl]'
    python examples/train_sb3.py --quick            # a time-boxed run: 8 min of training, 1 held-out seed
    python examples/train_sb3.py --minutes 60 --seeds 5

The environment is ``ppgeneric/FaultyArm-v0`` on ``scenarios/paper_2dof_nofault.toml``
(the paper's arm, reference, disturbance and q(0); horizon 8 s as the paper campaign)
under the paper campaign's fault distribution (every Table I mode and no fault, on each
joint, from 1 s or 4 s, at the paper's levels, plant perturbations of 10-30 %). The
policy acts at 100 Hz (``action_every = 10`` control samples of 1 ms) with a residual of
at most 10 % of the 200 N m effort limit on top of RL-PPFTC, which runs at 1 kHz.

Training seeds are drawn by the vectorised environment from ``--train-seed``; the
held-out evaluation uses seeds ``10_000 + k`` (``ppgeneric.envs.evaluate``), each with
every fault entry of the distribution, and runs RL-PPFTC, PPFTC and PD+G on the very
same cases. Writes into ``--out`` (default ``results/rl``): ``model.zip``,
``vecnormalize.pkl``, ``monitor.csv`` (episode returns), ``learning_curve.png``,
``heldout.csv`` and ``heldout.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ENV_KW = {
    "scenario": "paper_2dof_nofault",
    "horizon": 8.0,
    "base": "rl_ppftc",
    "action": "residual",
    "residual_scale": 0.1,
    "action_every": 10,
    "history": 2,
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="8 min of training, 1 held-out seed x every fault entry (about 15 min on a shared 2-core machine)")
    ap.add_argument("--minutes", type=float, default=None, help="wall-clock training budget [min] (default 8 with --quick, else 60)")
    ap.add_argument("--timesteps", type=int, default=2_000_000, help="upper bound of policy steps (the time budget usually ends it first)")
    ap.add_argument("--seeds", type=int, default=None, help="held-out seeds (each runs every fault entry; default 1 with --quick, else 5)")
    ap.add_argument("--n-envs", type=int, default=4)
    ap.add_argument("--train-seed", type=int, default=0)
    ap.add_argument("--out", default="results/rl")
    ap.add_argument("--eval-only", action="store_true", help="no training: evaluate the model saved in --out")
    ap.add_argument("--first-seed", type=int, default=0, help="held-out seeds are 10_000 + first_seed + k")
    ap.add_argument("--analyse", action="store_true",
                    help="no training: replay the training episodes' cases with RL-PPFTC alone (the learning curve relative to it) "
                         "and measure the policy's residual torque on the first held-out seed's cases")
    args = ap.parse_args(argv)
    minutes = args.minutes if args.minutes is not None else (8.0 if args.quick else 60.0)
    n_seeds = args.seeds if args.seeds is not None else (1 if args.quick else 5)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import ppgeneric.envs as envs

    torch.set_num_threads(1)  # the machine is shared; the environments are the cost, not the 64x64 network
    kw = {**ENV_KW, "faults": envs.PAPER_FAULTS, "random": envs.PAPER_RANDOM}

    def make(i):
        def _f():
            return Monitor(envs.FaultyArmEnv(**kw), str(out / f"monitor_{i}"))
        return _f

    if args.analyse:
        return _analyse(out, kw, args)
    if args.eval_only:
        venv = VecNormalize.load(str(out / "vecnormalize.pkl"), DummyVecEnv([lambda: envs.FaultyArmEnv(**kw)]))
        model = PPO.load(out / "model.zip", device="cpu")
        train_s, steps = None, int(model.num_timesteps)
        return _evaluate(model, venv, kw, out, args, n_seeds, train_s, steps)
    venv = VecNormalize(DummyVecEnv([make(i) for i in range(args.n_envs)]), norm_obs=True, norm_reward=True, gamma=0.99)
    venv.seed(args.train_seed)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=256, n_epochs=5, learning_rate=3e-4, gamma=0.99, gae_lambda=0.95,
                clip_range=0.2, ent_coef=0.0, policy_kwargs={"net_arch": [64, 64], "log_std_init": -2.0}, seed=args.train_seed, verbose=0)

    class TimeBox(BaseCallback):
        def __init__(self, seconds):
            super().__init__()
            self.seconds, self.t0 = seconds, time.perf_counter()

        def _on_step(self) -> bool:
            return time.perf_counter() - self.t0 < self.seconds

    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=TimeBox(60 * minutes))
    train_s = time.perf_counter() - t0
    steps = int(model.num_timesteps)
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    print(f"trained {steps} policy steps ({steps * ENV_KW['action_every']} control samples) in {train_s:.0f} s", flush=True)
    curve = _learning_curve(out, args.n_envs)
    _plot(curve, out / "learning_curve.png")
    return _evaluate(model, venv, kw, out, args, n_seeds, train_s, steps)


def _evaluate(model, venv, kw, out: Path, args, n_seeds: int, train_s, steps: int) -> int:
    import ppgeneric.envs as envs

    venv.training = False

    def policy(obs):
        return model.predict(venv.normalize_obs(obs), deterministic=True)[0]

    t1 = time.perf_counter()
    seeds = [10_000 + args.first_seed + k for k in range(n_seeds)]
    df = envs.evaluate(policy, kw, seeds=seeds, label="PPO residual on RL-PPFTC", progress=True)
    eval_s = time.perf_counter() - t1
    tag = "" if not args.eval_only else f"_seeds{seeds[0]}-{seeds[-1]}"
    df.to_csv(out / f"heldout{tag}.csv", index=False)
    table = envs.summary_table(df, by=None) + "\n\n" + envs.summary_table(df) + "\n\n" + envs.case_table(df)
    (out / f"heldout{tag}.md").write_text(table + "\n")
    (out / f"budget{tag}.json").write_text(json.dumps({"train_s": train_s, "policy_steps": steps, "eval_s": eval_s, "heldout_cases": len(df) // 4,
                                                 "n_envs": args.n_envs, "cpu_count": os.cpu_count(), "seeds": seeds,
                                                 "load_average": os.getloadavg(), "env": {k: v for k, v in kw.items()}},
                                                indent=2, default=str))
    print(table)
    print(f"evaluation: {len(df)} episodes in {eval_s:.0f} s; results in {out}")
    return 0


def _analyse(out: Path, kw: dict, args) -> int:
    """The learning curve against RL-PPFTC on the same cases, and the size of the learned residual."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import ppgeneric.envs as envs
    from ppgeneric.envs.evaluate import run_episode

    t0 = time.perf_counter()
    curve = _learning_curve(out, args.n_envs)
    # the training episodes' cases: env i was reset with seed train_seed + i, then without a seed (its own stream)
    base_ret = {}
    for i in range(args.n_envs):
        n_i = int((curve["env"] == i).sum())
        draw = envs.FaultyArmEnv(**kw)
        replay = envs.FaultyArmEnv(**kw)
        draw.reset(seed=args.train_seed + i)
        for j in range(n_i):
            if j:
                draw.reset()
            ret, _, _ = run_episode(replay, None, None, {"case": draw._case})
            base_ret[(i, j)] = (ret, draw._case.axes["fault_mode"])
        draw.close()
        replay.close()
    curve["episode"] = curve.groupby("env").cumcount()
    curve["base_return"] = [base_ret[(i, j)][0] for i, j in zip(curve["env"], curve["episode"])]
    curve["fault_mode"] = [base_ret[(i, j)][1] for i, j in zip(curve["env"], curve["episode"])]
    curve["gain"] = curve["r"] - curve["base_return"]
    curve.to_csv(out / "monitor_vs_base.csv", index=False)
    _plot(curve, out / "learning_curve.png")
    # the residual the deterministic policy applies, held-out cases of the first seed
    venv = VecNormalize.load(str(out / "vecnormalize.pkl"), DummyVecEnv([lambda: envs.FaultyArmEnv(**kw)]))
    venv.training = False
    model = PPO.load(out / "model.zip", device="cpu")
    env = envs.FaultyArmEnv(**kw)
    rows = []
    for c in range(env.fault_cases):
        obs, _ = env.reset(seed=10_000 * 1000 + c, options={"fault_case": c})
        deltas = []
        while True:
            a = model.predict(venv.normalize_obs(obs), deterministic=True)[0]
            obs, r, term, trunc, info = env.step(a)
            deltas.append(env._hook.delta.copy())
            if term or trunc:
                break
        d = np.array(deltas)
        rows.append({"case": c, **env._case.axes, "rms_residual_Nm": np.sqrt(np.mean(d**2, axis=0)).tolist(),
                     "max_residual_Nm": np.abs(d).max(axis=0).tolist()})
    (out / "residual_size.json").write_text(json.dumps(rows, indent=2))
    summary = {"episodes": len(curve), "mean_gain_first_half": float(curve["gain"][: len(curve) // 2].mean()),
               "mean_gain_second_half": float(curve["gain"][len(curve) // 2:].mean()),
               "rms_residual_Nm_median": float(np.median([np.mean(r["rms_residual_Nm"]) for r in rows])),
               "max_residual_Nm": float(max(max(r["max_residual_Nm"]) for r in rows)), "wall_s": time.perf_counter() - t0}
    (out / "analysis.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    return 0


def _learning_curve(out: Path, n_envs: int):
    import pandas as pd

    parts = []
    for i in range(n_envs):
        f = out / f"monitor_{i}.monitor.csv"
        if f.is_file():
            d = pd.read_csv(f, skiprows=1)
            d["env"] = i
            parts.append(d)
    if not parts:
        return None
    d = pd.concat(parts).sort_values("t").reset_index(drop=True)
    d["policy_steps"] = d["l"].cumsum()
    d.to_csv(out / "monitor.csv", index=False)
    return d


def _plot(d, path: Path) -> None:
    if d is None or d.empty:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rel = "gain" in d
    fig, axes = plt.subplots(2 if rel else 1, 1, figsize=(7, 6 if rel else 3.5), sharex=True, squeeze=False)
    ax = axes[0, 0]
    ax.plot(d["policy_steps"], d["r"], ".", ms=4, alpha=0.5, label="episode return (policy)")
    if rel:
        ax.plot(d["policy_steps"], d["base_return"], "x", ms=4, alpha=0.5, label="RL-PPFTC alone, same case")
    w = max(1, len(d) // 10)
    ax.plot(d["policy_steps"], d["r"].rolling(w, min_periods=1).mean(), lw=2, label=f"rolling mean ({w} episodes)")
    ax.set_ylabel("return (8 s episode)")
    ax.set_title("PPO residual on RL-PPFTC, paper arm, paper fault distribution")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if rel:
        ax = axes[1, 0]
        ax.axhline(0.0, color="k", lw=0.8)
        ax.plot(d["policy_steps"], d["gain"], ".", ms=4, alpha=0.6, label="return - RL-PPFTC's return on the same case")
        ax.plot(d["policy_steps"], d["gain"].rolling(w, min_periods=1).mean(), lw=2, label=f"rolling mean ({w} episodes)")
        ax.set_ylabel("gain over RL-PPFTC")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1, 0].set_xlabel("policy steps (100 Hz)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
