"""Each shipped arm scenario (scenarios/{ur5,panda,kinova,z1}_*.toml) over its full horizon, 2 processes.

Prints one markdown row per scenario: steady RMSE, steady max TE, max joint error, whole-run RMSE,
lost joints, samples outside the envelope after T_d, and the diagnoser's declarations (docs/arms.md).
Run from the repository root: python scripts/arm_scenarios_table.py
"""
import warnings

warnings.simplefilter("ignore")
from concurrent.futures import ProcessPoolExecutor


def one(name):
    from ppgeneric.api import run
    m = run(f"scenarios/{name}.toml").metrics
    act = m["actuated_joints"]
    st = m["envelope"]["steady"]["per_joint"]
    outside = {j: st[j]["samples_outside"] for j in act["joints"] if st[j]["samples_outside"]}
    mj = max(act["per_joint"][j]["steady"]["MAE"] for j in act["joints"])
    decl = [(d["joint"], round(d["t"], 3)) for d in m.get("controller_report", {}).get("diagnosis", {}).get("declarations", [])] if isinstance(m.get("controller_report"), dict) else None
    return f"| {name} | {act['steady']['RMSE']:.4f} | {act['steady']['MAE']:.3f} | {mj:.3f} | {act['whole']['RMSE']:.3f} | {', '.join(d['joint'] for d in m['loss_of_actuation'])} | {outside or 0} | completed={m['completed']} decl={decl}"
if __name__ == "__main__":
    names = [f"{a}_{s}" for a in ("ur5", "panda", "kinova", "z1") for s in ("nofault", "shoulder_loe", "elbow_bias", "wrist_stuck")]
    with ProcessPoolExecutor(2) as ex:
        for r in ex.map(one, names):
            print(r, flush=True)
