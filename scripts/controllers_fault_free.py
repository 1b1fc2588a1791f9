"""Fault-free check of every campaign controller on its ``--robot`` defaults (issue 17, item 5).

For each arm and controller: derive the ``run --robot`` scenario for that controller, run it
fault-free, and report whether every joint stays inside the task envelope after T_d
(``recovered``, ``excursion_ratio``: the campaign's own assessor) and whether it diverged.

    nice -n 10 python scripts/controllers_fault_free.py [--robots ur5 panda ...] [--controllers pdg ctc ...] [--horizon 8]

Prints one line per run and the wall time; nothing is tuned here, it only measures.
"""

from __future__ import annotations

import argparse
import time

from ppgeneric.campaigns.assessors import recovery, task_envelope
from ppgeneric.campaigns.robot_base import derive_base
from ppgeneric.metrics import Metrics
from ppgeneric.scenario.assembly import build, run_setup
from ppgeneric.scenario.schema import scenario_from_dict

ROBOTS = ["ur5", "panda", "kinova", "z1", "xarm7", "chain:6:1"]
CONTROLLERS = ["pdg", "ctc", "ctc_fdi", "ppftc", "rl_ppftc", "rl_ppftc_fdi"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=ROBOTS)
    ap.add_argument("--controllers", nargs="+", default=CONTROLLERS)
    ap.add_argument("--horizon", type=float, default=8.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    t_all = time.perf_counter()
    for robot in a.robots:
        for kind in a.controllers:
            t0 = time.perf_counter()
            rb = derive_base(robot, ".", {"horizon": a.horizon, "T_d": 2.0, "controller": kind, "seed": a.seed})
            setup = build(scenario_from_dict(rb.data, rb.base_dir, f"{robot} {kind}"))
            res = run_setup(setup)
            m = Metrics.of(res, setup.steady_from)
            r = recovery(setup, res, m)
            ctrl = {k: v for k, v in rb.data["controller"].items() if k != "kind"}
            print(f"{robot:10s} {kind:13s} completed={res.completed!s:5s} recovered={r['recovered']!s:5s} "
                  f"excursion={r['excursion_ratio']:.3g} env={task_envelope(setup)[0]:.3g} "
                  f"wall={time.perf_counter() - t0:.1f}s ctrl={ctrl}", flush=True)
    print(f"total wall time {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
