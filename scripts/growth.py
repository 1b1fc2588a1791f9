"""Growth with n: steady-window RMSE and cost per simulated second, 2, 6 and 7 joints, RL-PPFTC and CTC.

Usage::

    python scripts/growth.py [--horizon 10] [--repeat 1] [--json docs/data/growth.json]

Two sets of cases, each run with RL-PPFTC and with computed torque (CTC,
omega = 10 rad/s) on the same plant, reference and initial state:

- ``derived``: the scenario ``ppgeneric run --robot`` derives (ppgeneric.scenario.derive)
  for the two-link arm (urdf/two_link.urdf), UR5 and Panda: the same rules on
  every arm, so the rows compare like with like;
- ``file``: the hand-written scenarios ``paper_2dof_nofault``, ``ur5_nofault``
  and ``panda_nofault`` (their own references, perturbations, envelopes).

Timing covers the simulation loop only (not loading or building): wall time
(``perf_counter``) and CPU time of this process (``process_time``) per
simulated second, after a short warm-up run (numba compiles RL-PPFTC's
kernels on first use); with ``--repeat`` the fastest repeat is kept. The header
prints the commit and the machine (CPU, cores, load average), since wall
time on a shared machine depends on what else runs.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(), "system": platform.platform(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO, capture_output=True, text=True).stdout.strip()
        return sha + (" (working tree modified)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def cases(horizon: float) -> list[tuple[str, str, str, object]]:
    """(set, arm label, controller, scenario) for every row."""
    from ppgeneric.scenario.derive import derive_scenario
    from ppgeneric.scenario.schema import load_scenario, scenario_from_dict, scenario_to_dict

    out = []
    for label, source in (("two-link", str(REPO / "urdf" / "two_link.urdf")), ("UR5", "ur5"), ("Panda", "panda")):
        for ctrl in ("rl_ppftc", "ctc"):
            out.append(("derived", label, ctrl, derive_scenario(source, controller=ctrl, horizon=horizon).scenario))
    for label, name in (("two-link", "paper_2dof_nofault"), ("UR5", "ur5_nofault"), ("Panda", "panda_nofault")):
        sc = load_scenario(REPO / "scenarios" / f"{name}.toml")
        sc = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"horizon": horizon})})
        out.append(("file", label, "rl_ppftc", sc))
        d = scenario_to_dict(sc)
        d["controller"] = {"kind": "ctc", "omega": 10.0}
        out.append(("file", label, "ctc", scenario_from_dict(d, base_dir=sc.base_dir)))
    return out


def measure(sc, repeat: int) -> dict:
    from ppgeneric.api import run_setup
    from ppgeneric.report.results import compute_metrics
    from ppgeneric.scenario.assembly import build

    run_setup(build(sc), horizon=0.05)  # warm-up: compiled (numba) kernels, caches
    best = None
    for _ in range(repeat):
        setup = build(sc)
        w0, c0 = time.perf_counter(), time.process_time()
        result = run_setup(setup)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        if best is None or wall < best[1]:
            best = (result, wall, cpu, setup)
    result, wall, cpu, setup = best
    m = compute_metrics(result, setup.steady_from)
    simulated = float(result.t[-1] + result.dt)
    return {
        "n": setup.robot.nv,
        "completed": m["completed"],
        "steady_rmse": m["actuated_joints"]["steady"]["RMSE"],
        "steady_from": setup.steady_from,
        "simulated_s": simulated,
        "wall_per_sim_s": wall / simulated,
        "cpu_per_sim_s": cpu / simulated,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=float, default=10.0, help="simulated time per case [s]")
    ap.add_argument("--repeat", type=int, default=1, help="runs per case; the fastest is kept")
    ap.add_argument("--json", type=Path, help="also write the rows and the machine here")
    args = ap.parse_args()
    info = {"commit": commit(), "machine": machine(), "horizon": args.horizon}
    rows = []
    for kind, label, ctrl, sc in cases(args.horizon):
        r = measure(sc, args.repeat)
        rows.append({"set": kind, "arm": label, "controller": ctrl, "scenario": sc.name, **r})
        print(f"  {kind:8s} {label:9s} {ctrl:9s} n={r['n']} RMSE {r['steady_rmse']:.4g} wall {r['wall_per_sim_s']:.3f} s/s", flush=True)
    info["machine"]["load_average_after"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    m = info["machine"]
    print(f"\ncommit {info['commit']}; {m['cpu']}, {m['cores']} cores, Python {m['python']}; "
          f"load average {m['load_average'][0]:.1f} before, {m['load_average_after'][0]:.1f} after; horizon {args.horizon:g} s\n")
    print("| scenarios | arm | n | controller | steady RMSE [rad] | wall [s per simulated s] | CPU [s per simulated s] |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        done = "" if r["completed"] else " (diverged)"
        print(f"| {r['set']} ({r['scenario']}) | {r['arm']} | {r['n']} | {r['controller']} | {r['steady_rmse']:.3g}{done} "
              f"| {r['wall_per_sim_s']:.3f} | {r['cpu_per_sim_s']:.3f} |")
    if args.json:
        from ppgeneric.storage import atomic_write_json

        atomic_write_json(args.json, {**info, "rows": rows})


if __name__ == "__main__":
    main()
