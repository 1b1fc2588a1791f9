"""Declaration latency of the recommended controller's diagnoser per fault mode (issue 17, item 4).

For each arm, mode (jammed, stuck, outage) and joint (first, middle, last), run ``rl_ppftc_fdi`` on the
``ppgeneric run --robot`` defaults with that fault from ``--start`` and record: when (if) the faulty joint was
declared dead, whether it was declared locked, whether it left half its envelope (``max |e| > 0.5 tan(0.2)``
after the fault: the cases the issue's stuck/outage target counts), and any other joint declared.
Targets (issue 17): jammed declared within 0.1 s; stuck/outage within 0.5 s in >= 95 % of the cases where
the joint leaves half its envelope.

    nice -n 10 python scripts/declaration_latency.py [--robots panda ur5 z1] [--horizon 4.5]

Measures only; prints one line per run, the per-mode summary and the wall time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ppgeneric.campaigns.assessors import task_envelope
from ppgeneric.campaigns.robot_base import derive_base
from ppgeneric.scenario.assembly import build, run_setup
from ppgeneric.scenario.schema import scenario_from_dict

MODES = ("jammed", "stuck", "outage")
TARGET = {"jammed": 0.1, "stuck": 0.5, "outage": 0.5}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=["panda", "ur5", "z1"])
    ap.add_argument("--modes", nargs="+", default=list(MODES))
    ap.add_argument("--horizon", type=float, default=4.5)
    ap.add_argument("--start", type=float, default=3.0)
    a = ap.parse_args()
    t_all = time.perf_counter()
    rows = []
    for robot in a.robots:
        rb = derive_base(robot, ".", {"horizon": a.horizon, "T_d": 2.0})
        names = [t["joint"] for t in rb.data["reference"]["terms"]]
        n = len(names)
        for mode in a.modes:
            for j in sorted({0, n // 2, n - 1}):
                t0 = time.perf_counter()
                d = dict(rb.data)
                d["faults"] = [{"joint": names[j], "mode": mode, "start": a.start}]
                setup = build(scenario_from_dict(d, rb.base_dir, f"{robot} {mode} {names[j]}"))
                res = run_setup(setup)
                env = task_envelope(setup)[j]
                i = setup.robot.joint_names.index(names[j])
                after = res.t >= a.start
                left_half = bool(np.nanmax(np.abs(res.error[after, i])) > 0.5 * env) if after.any() else False
                decl = res.controller_report["diagnosis"]["declarations"]
                own = [x for x in decl if x["joint"] == names[j]]
                lat = own[0]["t"] - a.start if own else float("nan")
                locked = bool(own and own[0].get("locked"))
                others = sorted({x["joint"] for x in decl if x["joint"] != names[j]})
                rows.append(dict(robot=robot, mode=mode, joint=names[j], latency=lat, locked=locked, left_half=left_half,
                                 completed=res.completed, others=others))
                print(f"{robot:8s} {mode:7s} {names[j]:22s} declared={'%.3f s' % lat if own else 'no':>9s} locked={locked!s:5s} "
                      f"left_half_envelope={left_half!s:5s} completed={res.completed!s:5s} other_declared={others} "
                      f"wall={time.perf_counter() - t0:.1f}s", flush=True)
    print("\nper mode (target: jammed <= 0.1 s in every case; stuck/outage <= 0.5 s in >= 95 % of the cases leaving half the envelope)")
    for mode in a.modes:
        g = [r for r in rows if r["mode"] == mode]
        lim = TARGET[mode]
        base = g if mode == "jammed" else [r for r in g if r["left_half"]]
        ok = [r for r in base if r["latency"] <= lim]
        lat = np.array([r["latency"] for r in g if np.isfinite(r["latency"])])
        print(f"  {mode:7s}: {len(g)} runs, declared {len(lat)}, locked {sum(r['locked'] for r in g)}; counted {len(base)}, "
              f"within {lim:g} s {len(ok)} ({100 * len(ok) / len(base):.0f} %)" if base else f"  {mode}: none counted",
              f"latency median {np.median(lat):.3f} s, max {lat.max():.3f} s" if lat.size else "", 
              f"; runs with another joint declared: {sum(bool(r['others']) for r in g)}")
    print(f"total wall time {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
