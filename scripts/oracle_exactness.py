"""Record / compare the feasibility ORACLE's trajectories (informed and causal, six fault modes, UR5 and chain:3:1) bitwise.

    python scripts/oracle_exactness.py save    # before a change (writes /tmp/oracle_base.npz)
    python scripts/oracle_exactness.py cmp     # after it: prints "bitwise equal" or the runs that differ
"""
import sys, numpy as np, time
from ppgeneric.campaigns.robot_base import derive_base
from ppgeneric.scenario.assembly import build
from ppgeneric.scenario.schema import scenario_from_dict
from ppgeneric.feasibility import OracleComputedTorque
from ppgeneric.sim import simulate
out = {}
t0 = time.process_time()
for robot, joint in (("ur5", "elbow_joint"), ("chain:3:1", None)):
    for mode, extra in (("normal", {}), ("bias", {"value": 5.0}), ("stuck", {}), ("outage", {}), ("jammed", {}), ("loe", {"effectiveness": 0.3})):
        rb = derive_base(robot, ".", {"horizon": 5.0, "T_d": 1.0, "seed": 0})
        d = rb.data
        j = joint or d["reference"]["terms"][0]["joint"]
        if mode != "normal":
            d["faults"] = [{"joint": j, "mode": mode, "start": 2.0, **extra}] + ([{"joint": j, "mode": "bias", "start": 3.5, "end": 4.0, "value": 1.0}] if mode == "loe" else [])
        setup = build(scenario_from_dict(d, rb.base_dir, "x"))
        for delay in (0.0, 0.02):
            res = simulate(setup.plant, OracleComputedTorque(setup.plant, 20.0, delay), setup.reference, setup.q0, setup.v0, 5.0, setup.control_dt, setup.substeps, setup.integrator)
            out[f"{robot}|{mode}|{delay}|q"] = res.q
            out[f"{robot}|{mode}|{delay}|u"] = res.commanded_torque
print("cpu", time.process_time() - t0)
if sys.argv[1] == "save":
    np.savez("/tmp/oracle_base.npz", **out)
else:
    base = np.load("/tmp/oracle_base.npz")
    bad = [k for k in out if not np.array_equal(out[k], base[k])]
    print("bitwise equal" if not bad else f"DIFFER: {bad}")
