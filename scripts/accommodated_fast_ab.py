"""Interleaved A/B of the accommodation wrapper's fast path against its general path (issue 18), one process.

For panda_nofault and two Panda cases of scenarios/arms_fault_campaign.toml (an outage and a jam of
panda_joint7 from 3 s): us per ``controller.compute`` of rl_ppftc, rl_ppftc_fdi (fast, and general with
``Accommodated.fast = False``) and ctc_fdi, CPU time of this process (time.process_time), each variant's
best of ``rounds`` interleaved closed-loop runs; also us per loop step, and rl_ppftc_fdi / rl_ppftc.

Run from the repository root: python scripts/accommodated_fast_ab.py [rounds=3] [horizon=4.0] [nofault]
(``nofault``: panda_nofault only). On a version without the fast path the "general" rows are skipped.
"""
import sys
import time
from pathlib import Path

import numpy as np

from ppgeneric.bench import time_compute
from ppgeneric.campaigns.sweep import expand, load_sweep
from ppgeneric.scenario import build, read_toml, scenario_from_dict
from ppgeneric.scenario.assembly import run_setup

REPO = Path.cwd()
rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 3
horizon = float(sys.argv[2]) if len(sys.argv) > 2 else 4.0
only_nofault = len(sys.argv) > 3
clock = time.process_time


def setups():
    out = []
    path = REPO / "scenarios" / "panda_nofault.toml"
    cases = {"panda_nofault": (read_toml(path), path.parent.resolve())}
    if not only_nofault:
        ex = expand(load_sweep(REPO / "scenarios" / "arms_fault_campaign.toml"))
        for c in ex.cases:
            lab = c.labels
            if lab["robot"] == "panda" and lab["sample"] == 0 and lab["fault_joint"] == "panda_joint7" and lab["fault_mode"] in ("outage", "jammed"):
                cases[f"campaign:{lab['fault_mode']}:{lab['fault_joint']}"] = (c.scenario, c.base_dir)
    for cname, (sd, bdir) in cases.items():
        for kind in ("rl_ppftc", "rl_ppftc_fdi", "ctc_fdi"):
            if kind == "ctc_fdi" and cname != "panda_nofault":
                continue
            ctrl = sd["controller"] if (kind == "rl_ppftc_fdi" and cname != "panda_nofault") else {"kind": kind}
            for variant in (("fast", "general") if kind.endswith("_fdi") else ("",)):
                s = build(scenario_from_dict({**sd, "controller": ctrl}, bdir, kind))
                if variant == "general":
                    if not hasattr(s.controller, "fast"):
                        continue
                    s.controller.fast = False
                out.append((f"{cname} {kind} {variant}".strip(), s))
    return out


timed = []
for name, s in setups():
    c = s.controller
    run_setup(s, horizon=0.05)  # load the kernels
    timed.append((name, s, time_compute(c, clock)))
best = {n: np.inf for n, _, _ in timed}
loop = {n: np.inf for n, _, _ in timed}
for _ in range(rounds):
    for name, s, spent in timed:
        spent[0], spent[1] = 0.0, 0
        t0 = clock()
        run_setup(s, horizon=horizon)
        loop[name] = min(loop[name], (clock() - t0) / max(spent[1], 1) * 1e6)
        best[name] = min(best[name], spent[0] / max(spent[1], 1) * 1e6)
print(f"rounds={rounds} horizon={horizon} s; us per compute (best round); us per loop step")
for name, _, _ in timed:
    print(f"{name:50s} {best[name]:7.2f}  loop {loop[name]:7.2f}")
for cname in dict.fromkeys(n.split()[0] for n, _, _ in timed):
    for v in ("fast", "general"):
        k = f"{cname} rl_ppftc_fdi {v}"
        if k in best:
            print(f"ratio {cname} rl_ppftc_fdi {v} / rl_ppftc = {best[k] / best[f'{cname} rl_ppftc']:.2f}")
