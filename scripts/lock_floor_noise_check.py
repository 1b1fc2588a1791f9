"""The lock test with measured-velocity noise, closed loop (issue 17: the lock test's floor on light joints).

    nice -n 10 python scripts/lock_floor_noise_check.py [--noise 2e-4] [--seeds 5] [--robots chain:3:1 ...]

On the ``--robot`` defaults (drives ``auto``) of the arms whose lock-test floor is under 1 N m somewhere (chain:3 j3,
chain:6 j6, chain:10 j9-j10, Panda joints 5-7, Kinova joints 4-6, the UR5's wrists), with white noise of std
``--noise`` rad/s on every measured velocity (``[sensors] velocity_noise``, seed 0): fault-free runs over plant seeds
0..N-1 (8 s; any declaration is false) and the last (lightest) joint jammed at 3 s on the campaign's two plant
seeds (3.5 s; the declaration's latency). Run it with main's sources on ``PYTHONPATH`` for the before. Measures only.
"""

from __future__ import annotations

import argparse
import time

from ppgeneric.campaigns.robot_base import derive_base
from ppgeneric.scenario.assembly import build, run_setup
from ppgeneric.scenario.schema import scenario_from_dict

SEEDS = (1829338324, 1310344685)


def run(rb, robot, faults, seed, horizon, noise):
    d = dict(rb.data)
    d["faults"] = faults
    d["plant"] = {**d["plant"], "perturbation": {**d["plant"]["perturbation"], "seed": int(seed)}}
    d["simulation"] = {**d["simulation"], "horizon": horizon}
    d["sensors"] = {"velocity_noise": noise, "seed": 0}
    setup = build(scenario_from_dict(d, rb.base_dir, f"{robot} {faults} seed {seed}"))
    res = run_setup(setup)
    return [(x["joint"], round(x["t"], 3), x.get("test", "sensitivity")) for x in res.controller_report["diagnosis"]["declarations"]], res.completed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["chain:3:1", "chain:6:1", "chain:10:1", "panda", "kinova", "ur5"])
    ap.add_argument("--noise", type=float, default=2e-4)
    ap.add_argument("--seeds", type=int, default=5)
    a = ap.parse_args()
    t0 = time.perf_counter()
    false, jams = 0, []
    for robot in a.robots:
        rb = derive_base(robot, ".", {"horizon": 8.0, "T_d": 2.0})
        names = [t["joint"] for t in rb.data["reference"]["terms"]]
        for seed in range(a.seeds):
            decl, ok = run(rb, robot, [], seed, 8.0, a.noise)
            false += bool(decl)
            print(f"{robot:10s} fault-free seed {seed}: declared={decl} completed={ok}", flush=True)
        for seed in SEEDS:
            decl, ok = run(rb, robot, [{"joint": names[-1], "mode": "jammed", "start": 3.0}], seed, 3.5, a.noise)
            own = [d for d in decl if d[0] == names[-1]]
            lat = own[0][1] - 3.0 if own else None
            jams.append(lat)
            print(f"{robot:10s} {names[-1]} jammed seed {seed}: declared={decl} latency={lat if lat is None else round(lat, 3)} "
                  f"completed={ok}", flush=True)
    within = sum(x is not None and x <= 0.1 for x in jams)
    print(f"\nvelocity noise {a.noise:g} rad/s: fault-free {false} of {len(a.robots) * a.seeds} runs with a (false) declaration; "
          f"last joint jammed: within 0.1 s {within} of {len(jams)}, max "
          f"{max((x for x in jams if x is not None), default=float('nan')):.3f} s; wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
