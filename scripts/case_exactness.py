"""CPU per component of campaign cases (best of ``--repeat``), and their result arrays and record compared bitwise.

    python scripts/case_exactness.py save OUT.npz  [--repeat=3] [--cases=138,39,238,0]   # on the code before a change
    python scripts/case_exactness.py cmp  OUT.npz  [--repeat=3] [--cases=...]            # after it: "bitwise equal" or what differs
    python scripts/case_exactness.py time OUT.npz  [--repeat=3]                           # timings only (OUT unused)

Cases are indices into the expanded scenarios/arms_fault_campaign.toml (default: Panda outage of joint 5, UR5
jammed elbow, Kinova stuck joint 2, UR5 fault-free; seed 0). Per case, each repeat builds the setup, simulates,
computes the metrics, times torque_requirement alone, then the feasibility assessor with its per-process verdict
cache cleared (so it is computed), and the recovery assessor: CPU seconds (time.process_time), the best of the
repeats per component. Then execute_case once for the record. Compared: every array of the result (q, v, the
references, error, commanded and applied torque, disturbance, fault modes, telemetry), the record's status,
feasible, feasible_informed, feasibility_margin, recovered, excursion_ratio, and the metrics.
"""
import json
import sys
import time

import numpy as np

from ppgeneric.campaigns import assessors
from ppgeneric.campaigns.engine import _cached_robot, execute_case, local_urdf
from ppgeneric.campaigns.sweep import expand, load_sweep
from ppgeneric.campaigns.sweep_runs import SWEEP_JOB
from ppgeneric.feasibility import torque_requirement
from ppgeneric.metrics import Metrics
from ppgeneric.scenario.assembly import build, run_setup
from ppgeneric.scenario.schema import scenario_from_dict

args = [a for a in sys.argv[1:] if not a.startswith("--")]
opt = dict(a[2:].split("=") for a in sys.argv[1:] if a.startswith("--"))
repeat = int(opt.get("repeat", 3))
ids = [int(x) for x in opt.get("cases", "138,39,238,0").split(",")]
action, path = args[0], args[1]
exp = expand(load_sweep("scenarios/arms_fault_campaign.toml"))
shared = exp.urdf_texts or None
out = {}
rows = []
# warm kernels
w = exp.cases[1]
execute_case(w, SWEEP_JOB, shared)
for i in ids:
    case = exp.cases[i]
    best = {k: 1e9 for k in ("build", "simulate", "metrics", "feasibility", "of_it_torque_req", "recovery", "total")}
    for r in range(repeat):
        c0 = time.process_time()
        scenario, base_dir = local_urdf(case.scenario, case.base_dir, case.urdf_sha256, shared)
        sc = scenario_from_dict(scenario, base_dir, f"case {case.id}")
        setup = build(sc, robot=_cached_robot(sc))
        c1 = time.process_time()
        result = run_setup(setup)
        c2 = time.process_time()
        metrics = Metrics.of(result, setup.steady_from)
        assessors._VERDICTS.clear()
        ct = time.process_time()
        torque_requirement(setup.plant, setup.reference, setup.horizon, setup.control_dt)
        c3 = time.process_time()
        fz = assessors.feasibility(setup, result, metrics)
        c4 = time.process_time()
        rc = assessors.recovery(setup, result, metrics)
        c5 = time.process_time()
        for k, v in (("build", c1 - c0), ("simulate", c2 - c1), ("metrics", ct - c2), ("feasibility", c4 - c3), ("of_it_torque_req", c3 - ct), ("recovery", c5 - c4), ("total", c5 - c0 - (c3 - ct))):
            best[k] = min(best[k], v)
    if action == "time":
        print(f"case {i} {case.axes['robot']} {case.axes['fault_mode']} {case.axes['fault_joint']}: " + " ".join(f"{k}={v:.2f}" for k, v in best.items()), flush=True)
        continue
    assessors._VERDICTS.clear()
    rec = execute_case(case, SWEEP_JOB, shared)
    for f in ("t", "q", "v", "q_ref", "v_ref", "a_ref", "error", "commanded_torque", "applied_torque", "disturbance", "fault_mode"):
        out[f"{i}|{f}"] = getattr(result, f)
    for k, v in result.signals.items():
        out[f"{i}|sig|{k}"] = np.asarray(v)
    d = rec.to_dict()
    recfields = {k: d.get(k) for k in ("status", "feasible", "feasible_informed", "feasibility_margin", "recovered", "excursion_ratio", "error", "assessment_error")}
    recfields.update({"direct_" + k: v for k, v in {**fz, **rc}.items()})
    out[f"{i}|record"] = np.array(json.dumps(recfields, sort_keys=True))
    out[f"{i}|metrics"] = np.array(json.dumps(d.get("metrics"), sort_keys=True, default=repr))
    print(f"case {i} {case.axes['robot']} {case.axes['fault_mode']} {case.axes['fault_joint']}: " +
          " ".join(f"{k}={v:.2f}" for k, v in best.items()) + f" | {recfields}", flush=True)
if action == "time":
    pass
elif action == "save":
    np.savez(path, **out)
else:
    base = np.load(path)
    bad = [k for k in out if k not in base or out[k].shape != base[k].shape or not np.array_equal(out[k], base[k], equal_nan=out[k].dtype.kind == 'f')]
    missing = [k for k in base if k not in out]
    print(f"{len(out)} arrays: " + ("bitwise equal" if not bad and not missing else f"DIFFER: {bad} MISSING: {missing}"))
