"""Fair tuning of the baseline gains the paper does not give (spec section 8).

Every tuned controller gets the same budget: five values of one scale factor
``s`` applied to its free gains, run on the same plant -- the paper's two-link
arm, fault-free, perturbed (+-20 %, seed 1), with the paper's disturbance and
the URDF's +-200 N m torque limits (``scenarios/paper_2dof_limited.toml``; without
limits a stiffness-only criterion always picks the stiffest gains). The value
with the lowest steady-window RMSE (t >= T_d) wins; a diverged run counts as
infinitely bad.

    FTC   lam, c1, c2 = s * (10, 5, 5)      (p = 0.5, q = 1.5, gamma, sigma, epsilon at their defaults)
    CTC   omega = s * 10 rad/s
    PD+G  omega = s * 10 rad/s

RL-PPFTC, PPC and PPFTC use the paper's gains and are not tuned; RL-NN uses
RL-PPFTC's. Usage::

    python scripts/tune_baselines.py [--horizon 20] [--base scenarios/paper_2dof_limited.toml]

It prints a Markdown table (for docs/baselines.md) and the chosen values (for
the study file's ``[controller_params]``).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import tomllib

from ppgeneric.api import run
from ppgeneric.scenario.schema import scenario_from_dict

REPO = Path(__file__).resolve().parents[1]
SCALES = (0.25, 0.5, 1.0, 2.0, 4.0)

#: controller -> gains at s = 1, scaled together
NOMINAL = {
    "ftc": {"lam": 10.0, "c1": 5.0, "c2": 5.0},
    "ctc": {"omega": 10.0},
    "pdg": {"omega": 10.0},
}


def candidates(kind: str) -> list[dict]:
    return [{k: v * s for k, v in NOMINAL[kind].items()} for s in SCALES]


def evaluate(base: dict, base_dir: Path, kind: str, params: dict, horizon: float) -> dict:
    data = dict(base)
    data["controller"] = {"kind": kind, **params}
    data["simulation"] = {**base.get("simulation", {}), "horizon": horizon}
    sc = scenario_from_dict(data, base_dir, f"tuning {kind}")
    t0 = time.perf_counter()
    r = run(sc)
    m = r.metrics
    steady = m["all_joints"]["steady"]["RMSE"] if m["completed"] else math.inf
    return {"steady_rmse": steady, "whole_rmse": m["all_joints"]["whole"]["RMSE"], "completed": m["completed"],
            "saturated_s": sum(m["torque_differs_from_command_s"].values()), "wall_s": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default=str(REPO / "scenarios" / "paper_2dof_limited.toml"))
    ap.add_argument("--horizon", type=float, default=20.0)
    args = ap.parse_args(argv)
    base_path = Path(args.base)
    base = tomllib.loads(base_path.read_text())
    base.pop("faults", None)
    base.pop("intermittent_faults", None)
    print(f"base: {base_path} (faults removed), horizon {args.horizon:g} s, scales {SCALES}\n")
    print("| controller | s | gains | steady RMSE [rad] | whole RMSE [rad] | time saturated [s, sum over joints] | chosen |")
    print("|---|---|---|---|---|---|---|")
    chosen = {}
    for kind in NOMINAL:
        rows = [(s, p, evaluate(base, base_path.parent.resolve(), kind, p, args.horizon)) for s, p in zip(SCALES, candidates(kind))]
        best = min(rows, key=lambda r: r[2]["steady_rmse"])
        chosen[kind] = best[1]
        for s, p, res in rows:
            gains = ", ".join(f"{k} = {v:g}" for k, v in p.items())
            steady = f"{res['steady_rmse']:.3g}" if res["completed"] else "diverged"
            mark = "**yes**" if p is best[1] else ""
            print(f"| {kind} | {s:g} | {gains} | {steady} | {res['whole_rmse']:.3g} | {res['saturated_s']:.2f} | {mark} |", flush=True)
    print("\nchosen (for [controller_params] of the study file):")
    for kind, p in chosen.items():
        print(f"[controller_params.{kind}]\n" + "\n".join(f"{k} = {v:g}" for k, v in p.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
