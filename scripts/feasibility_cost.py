"""Cost of the feasibility oracle against one simulation of the scenario's own controller.

Usage::

    python scripts/feasibility_cost.py [scenario ...] [--horizon 5]

For each scenario (default: paper_2dof, panda_nofault, panda_wrist_stuck,
ur5_wrist_stuck), after a warm-up run: the wall time (``perf_counter``) of
``assess_setup`` split into the static check and the ORACLE closed loop, and
of one ``run_setup`` of the scenario's controller, then their ratio, and the
verdict. The header prints the load average: on a shared machine only the
ratio is meaningful.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from ppgeneric.api import build, load_scenario, run_setup
from ppgeneric.feasibility import assess_setup

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=["paper_2dof", "panda_nofault", "panda_wrist_stuck", "ur5_wrist_stuck"])
    ap.add_argument("--horizon", type=float, default=5.0, help="simulated time per run [s]")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}, {os.cpu_count()} cores; horizon {args.horizon} s")
    print(f"{'scenario':22s} {'static[s]':>9s} {'oracle[s]':>9s} {'sim[s]':>7s} {'ratio':>6s}  verdict")
    for name in args.scenarios:
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        sc = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"horizon": args.horizon})})
        setup = build(sc)
        run_setup(setup, horizon=min(0.2, args.horizon))  # warm-up (numba kernels)
        t0 = time.perf_counter()
        f = assess_setup(setup)
        t_assess = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_setup(setup)
        t_sim = time.perf_counter() - t0
        verdict = f"feasible={f.feasible} margin={f.margin:.3f} oracle_ratio={f.oracle_ratio:.3g} ({f.reason})"
        print(f"{name:22s} {f.wall_time[0]:9.2f} {f.wall_time[1]:9.2f} {t_sim:7.2f} {t_assess / t_sim:6.2f}  {verdict}")


if __name__ == "__main__":
    main()
