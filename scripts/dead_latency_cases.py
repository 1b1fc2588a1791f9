"""Dead-joint declaration latency on the quick campaign's dead cases, without the campaign's feasibility oracle (issue 17).

The cases of ``docs/campaigns/arms/dead_quick_causal/sweep.toml`` (the ``--robot`` defaults with drives, the fault at
3 s, the campaign's two plant seeds, 8 s): per robot stuck / outage / jammed on the first, middle and last joint, or
``--missed``: only the ten stuck/outage and four jammed cases that the campaign on main 54e15c9 missed. Per run:
the dead joint's first ``|e| > 0.1 rad`` after the fault (the campaign's ``first_off_track_s``), its first
declaration, and any other joint declared. ``--json`` writes the rows; ``--compare`` scores them against the
campaign's results.csv (the same cases, before)::

    nice -n 10 python scripts/dead_latency_cases.py --missed
    nice -n 10 python scripts/dead_latency_cases.py --robots ur5 panda --json OUT.json
    python scripts/dead_latency_cases.py --compare OUT.json [docs/campaigns/arms/dead_quick_causal/results.csv]

Measures only.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

SEEDS = (1829338324, 1310344685)  # the campaign's plant seeds (sweep seed 2026, 2 samples)
MISSED = [("xarm7", "joint4", "outage"), ("chain:3:1", "j2", "outage"), ("chain:6:1", "j4", "outage"),
          ("chain:10:1", "j10", "stuck"), ("chain:10:1", "j10", "outage"), ("chain:3:1", "j3", "jammed"),
          ("chain:10:1", "j10", "jammed")]
START = 3.0


def run_case(rb, robot: str, joint: str, mode: str, seed: int, horizon: float) -> dict:
    from ppgeneric.scenario.assembly import build, run_setup
    from ppgeneric.scenario.schema import scenario_from_dict

    d = dict(rb.data)
    d["faults"] = [{"joint": joint, "mode": mode, "start": START}]
    d["plant"] = {**d["plant"], "perturbation": {**d["plant"]["perturbation"], "seed": int(seed)}}
    d["simulation"] = {**d["simulation"], "horizon": horizon}
    setup = build(scenario_from_dict(d, rb.base_dir, f"{robot} {joint} {mode} seed {seed}"))
    res = run_setup(setup)
    i = setup.robot.joint_names.index(joint)
    k = np.flatnonzero((res.t >= START) & (np.abs(res.error[:, i]) > 0.1))
    decl = res.controller_report["diagnosis"]["declarations"]
    own = [x for x in decl if x["joint"] == joint]
    return dict(robot=robot, mode=mode, joint=joint, seed=int(seed), off=float(res.t[k[0]]) if k.size else None,
                declared=float(own[0]["t"]) if own else None, test=own[0].get("test", "sensitivity") if own else None,
                others=sorted({x["joint"] for x in decl if x["joint"] != joint}), completed=bool(res.completed))


def compare(path: str, csv: str) -> None:
    import pandas as pd

    rows = json.load(open(path))
    b = pd.read_csv(csv)
    key = {(r.robot, r.fault_mode, r.fault_joint, int(r.perturbation_seed)): r for r in b.itertuples()}

    def score(items, label):
        so = [x for x in items if x["mode"] != "jammed" and x["off"] is not None]
        ok = [x for x in so if x["declared"] is not None and x["declared"] - x["off"] <= 0.5]
        jam = [x for x in items if x["mode"] == "jammed"]
        jl = [x["declared"] - START for x in jam if x["declared"] is not None]
        jok = [x for x in jam if x["declared"] is not None and x["declared"] - START <= 0.1]
        print(f"{label}: stuck+outage leaving half the envelope {len(so)}, declared within 0.5 s of it {len(ok)} "
              f"({100 * len(ok) / max(len(so), 1):.1f} %); jammed {len(jam)}, within 0.1 s {len(jok)}"
              + (f" (max {max(jl):.3f} s)" if jl else ""))

    before = []
    for x in rows:
        r = key.get((x["robot"], x["mode"], x["joint"], x["seed"]))
        if r is None:
            continue
        decl = r.first_declaration_s if r.first_declaration_s == r.first_declaration_s else None
        off = r.first_off_track_s if r.first_off_track_s == r.first_off_track_s else None
        before.append(dict(x, declared=decl, off=off))
    score(before, f"before ({csv}, the same {len(before)} cases)")
    score(rows, f"after  ({path}, {len(rows)} cases)")
    print(f"other joints declared (after): {sum(bool(x['others']) for x in rows)} runs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", nargs="+", default=[])
    ap.add_argument("--missed", action="store_true", help="only the campaign's 14 missed cases")
    ap.add_argument("--horizon", type=float, default=8.0)
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--compare", nargs="+", metavar=("ROWS.json", "RESULTS.csv"))
    a = ap.parse_args()
    if a.compare:
        return compare(a.compare[0], a.compare[1] if len(a.compare) > 1 else "docs/campaigns/arms/dead_quick_causal/results.csv")
    from ppgeneric.campaigns.robot_base import derive_base

    cases = []
    if a.missed:
        cases = [(r, j, m) for r, j, m in MISSED]
    for robot in a.robots:
        names = [t["joint"] for t in derive_base(robot, ".", {"horizon": a.horizon, "T_d": 2.0}).data["reference"]["terms"]]
        n = len(names)
        cases += [(robot, names[j], m) for m in ("stuck", "outage", "jammed") for j in sorted({0, n // 2, n - 1})]
    t_all, rows, bases = time.perf_counter(), [], {}
    for robot, joint, mode in cases:
        rb = bases.get(robot) or bases.setdefault(robot, derive_base(robot, ".", {"horizon": a.horizon, "T_d": 2.0}))
        for seed in SEEDS:
            t0 = time.perf_counter()
            row = run_case(rb, robot, joint, mode, seed, a.horizon)
            rows.append(row)
            lat = f"{row['declared'] - START:.3f} s" if row["declared"] is not None else "never"
            off = f"{row['off']:.3f}" if row["off"] is not None else "never"
            print(f"{robot:10s} {joint:20s} {mode:7s} seed {seed}: |e| > 0.1 at {off}, declared after the fault {lat} "
                  f"({row['test']}), others {row['others']}, wall {time.perf_counter() - t0:.1f} s", flush=True)
    if a.json:
        from ppgeneric.storage import atomic_write_text

        atomic_write_text(a.json, json.dumps(rows, indent=1))
    print(f"total wall time {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
