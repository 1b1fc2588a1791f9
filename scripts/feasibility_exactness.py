"""Time the feasibility check of campaign cases and record / compare all it produces, bitwise.

    python scripts/feasibility_exactness.py save OUT.npz CASE.toml ...   # on the code before a change
    python scripts/feasibility_exactness.py cmp  OUT.npz CASE.toml ...   # on the code after it

Per case: CPU seconds of ``assess_setup`` (as the campaign's ``feasibility`` assessor calls it; best of
``--repeat``, default 2), and every number it produces (the static check's arrays, the verdict's record
and details) compared bitwise. Also the ORACLE's trajectories on scenarios that
``scripts/oracle_exactness.py`` lacks: two faults at once, and a passive joint pushed into its stop.
"""
import sys, time
import numpy as np
from ppgeneric.campaigns.assessors import task_envelope
from ppgeneric.campaigns.robot_base import derive_base
from ppgeneric.feasibility import OracleComputedTorque, assess_setup, torque_requirement
from ppgeneric.scenario import load_scenario
from ppgeneric.scenario.assembly import build
from ppgeneric.scenario.schema import scenario_from_dict
from ppgeneric.sim import simulate

args = [a for a in sys.argv[1:] if not a.startswith("--")]
repeat = int(next((a.split("=")[1] for a in sys.argv[1:] if a.startswith("--repeat=")), 2))
action, path, cases = args[0], args[1], args[2:]
out: dict[str, np.ndarray] = {}


def put(prefix, rec):
    for k, v in rec.items():
        out[f"{prefix}|{k}"] = np.asarray(v if v is not None else np.nan, dtype=object if isinstance(v, str) else None)


for case in cases:
    best = np.inf
    for _ in range(repeat):
        setup = build(load_scenario(case))
        t0 = time.process_time()
        f = assess_setup(setup, envelope=task_envelope(setup))
        best = min(best, time.process_time() - t0)
    print(f"{case}: feasibility cpu {best:.2f} s (best of {repeat}); feasible={f.feasible} informed={f.feasible_informed} "
          f"margin={f.margin!r}", flush=True)
    rec = f.as_record()
    put(case, rec)
    put(case + "|details", {k: v for k, v in f.details.items()})
    req = torque_requirement(setup.plant, setup.reference, setup.horizon, setup.control_dt)
    for k in ("t", "needed", "available", "margin", "out_of_range", "dead"):
        out[f"{case}|req|{k}"] = getattr(req, k)

# ORACLE runs the six-mode script lacks: two faults at once; an outage falling into a stop (panda_joint2 under gravity)
extra = {
    "ur5|two": ("ur5", [{"joint": "elbow_joint", "mode": "stuck", "start": 2.0}, {"joint": "wrist_1_joint", "mode": "jammed", "start": 2.5},
                        {"joint": "shoulder_lift_joint", "mode": "bias", "start": 3.0, "end": 3.5, "value": 2.0, "amplitude": 1.0, "omega": 5.0}]),
    "panda|stop": ("panda", [{"joint": "panda_joint2", "mode": "outage", "start": 1.0}]),
    "panda|stop_stuck": ("panda", [{"joint": "panda_joint4", "mode": "stuck", "start": 1.0, "value": 30.0}]),
}
for name, (robot, faults) in extra.items():
    rb = derive_base(robot, ".", {"horizon": 4.0, "T_d": 1.0, "seed": 0})
    d = rb.data
    d["faults"] = faults
    setup = build(scenario_from_dict(d, rb.base_dir, "x"))
    p = setup.plant
    for delay in (0.0, 0.02):
        res = simulate(p, OracleComputedTorque(p, 20.0, delay), setup.reference, setup.q0, setup.v0, 4.0, setup.control_dt,
                       setup.substeps, setup.integrator)
        out[f"{name}|{delay}|q"], out[f"{name}|{delay}|u"] = res.q, res.commanded_torque
        at_stop = 0
        if p.has_stops:
            qs = res.q[:, p._stop_q]
            at_stop = int(((qs >= p.stop_upper) | (qs <= p.stop_lower)).any(axis=1).sum())
        print(f"{name} delay {delay}: completed={res.completed}, samples with a joint on a stop: {at_stop}", flush=True)
    req = torque_requirement(p, setup.reference, 4.0, setup.control_dt)
    for k in ("needed", "available", "margin", "out_of_range", "dead"):
        out[f"{name}|req|{k}"] = getattr(req, k)

if action == "save":
    np.savez(path, **out)
else:
    import os
    while not os.path.exists(path):  # the "save" run may still be going (run side by side)
        time.sleep(5)
    time.sleep(5)
    base = np.load(path, allow_pickle=True)
    bad = [k for k in out if k not in base or out[k].shape != base[k].shape or not (
        np.array_equal(out[k], base[k], equal_nan=out[k].dtype.kind == "f") if out[k].dtype != object else out[k].tolist() == base[k].tolist())]
    missing = [k for k in base if k not in out]
    print(f"{len(out)} arrays: " + ("bitwise equal" if not bad and not missing else f"DIFFER: {bad} MISSING: {missing}"))
