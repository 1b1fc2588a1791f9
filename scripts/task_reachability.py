"""Which lost joint leaves the task reachable: the rank of the reduced Jacobian along the path (docs/task_space.md).

Kinematics only (no dynamics, no controller). For each arm's task scenario and each joint j:

* along the fault-free IK knots from ``--from`` [s] (every 10th knot), the smallest singular value of
  the frame Jacobian without column j (6 rows for the pose task, the 3 translation rows for the
  position-only task) and the largest share |n_j| of joint j in the unit null vector of the full
  6-row Jacobian (7-joint arms: when n_j = 0 the spare joint's self-motion does not use joint j, so
  removing j drops the rank);
* the reduced IK itself: ``solve_path`` with joint j held where the fault-free knot has it at
  ``--from`` (the jam of the sweep), least squares, from ``--from`` to ``--to``; the largest
  position / orientation error of its knots from 0.5 s after the lock, and the lost directions.

A case is "reachable" when the reduced Jacobian keeps full rank (smallest singular value
>= the IK's singular threshold, 2e-3) at every sampled knot and the reduced IK's knots stay
within the IK's own tolerances (0.2 mm, 2 mrad). Writes OUT/reachability.json and prints a
markdown table.

    python scripts/task_reachability.py --arms panda,xarm7,ur5 --out docs/task_space
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import tomllib

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from task_space_sweep import ARMS  # noqa: E402


def analyse(arm: str, t_lock: float, t_end: float) -> list[dict]:
    import pinocchio as pin

    from ppgeneric.scenario.assembly import build_reference, build_robot
    from ppgeneric.scenario.schema import scenario_from_dict
    from ppgeneric.task.ik import IKOptions, lost_directions, solve_path
    from ppgeneric.task.path import TaskPath  # noqa: F401  (type of ref.path)

    data = tomllib.loads((ROOT / "scenarios" / ARMS[arm][0]).read_text())
    data["simulation"]["horizon"] = t_end
    out = []
    for variant in ("pose", "position"):
        d = json.loads(json.dumps(data))
        if variant == "position":
            d["reference"]["task"]["orientation"] = "free"
        sc = scenario_from_dict(d, ROOT / "scenarios")
        robot = build_robot(sc)
        ref = build_reference(sc, robot)
        model, sol, opts = ref.model, ref.solution, ref.options or IKOptions()
        mdata = model.createData()
        rows = 6 if variant == "pose" else 3
        k_lock = int(np.searchsorted(sol.t, t_lock))
        ks = range(k_lock, len(sol.t), 10)
        jac = []
        for k in ks:
            J = pin.computeFrameJacobian(model, mdata, sol.q[k], ref.frame_id, pin.LOCAL_WORLD_ALIGNED)
            jac.append(J)
        for j, name in enumerate(ARMS[arm][1]):
            jv = model.joints[model.getJointId(name)].idx_v
            smin, null_share = [], []
            for J in jac:
                Jr = np.delete(J[:rows], jv, axis=1)
                # fewer joints than task rows: rank-deficient whatever its singular values (as solve_path counts it)
                smin.append(np.linalg.svd(Jr, compute_uv=False).min() if Jr.shape[1] >= rows else 0.0)
                if J.shape[1] == 7 and variant == "pose":
                    _, _, Vt = np.linalg.svd(J[:6])
                    null_share.append(abs(Vt[-1, jv]))
            smin = np.array(smin)
            lost_now = lost_directions(np.delete(jac[0][:rows], jv, axis=1), opts.singular_threshold)
            t0 = time.perf_counter()
            red = solve_path(model, ref.frame, ref.path, ref.home, t_end, opts, t_start=float(sol.t[k_lock]),
                             q_start=sol.q[k_lock], fixed=(jv,), blend=1e-3, strict=False)
            settled = red.t >= t_lock + 0.5
            pe, oe = red.position_error[settled].max(), red.orientation_error[settled].max()
            full_rank = bool(smin.min() >= opts.singular_threshold)
            within = bool(pe <= opts.position_tolerance and (variant == "position" or oe <= opts.orientation_tolerance))
            out.append({"arm": arm, "variant": variant, "joint": name, "sigma_min_reduced": float(smin.min()),
                        "sigma_min_reduced_median": float(np.median(smin)),
                        "null_share_min": float(min(null_share)) if null_share else None,
                        "null_share_max": float(max(null_share)) if null_share else None,
                        "lost_at_lock": lost_now, "ik_max_position_error": float(pe),
                        "ik_max_orientation_error": float(oe) if variant == "pose" else None,
                        "ik_lost": red.lost, "full_rank": full_rank, "reachable": bool(full_rank and within),
                        "ik_s": time.perf_counter() - t0})
    return out


def table(rows: list[dict]) -> str:
    lines = ["| arm | task | lost joint | min σ of reduced J along the path | share of the joint in the null vector (min–max) | "
             "reduced IK max position error [mm] | max orientation error [rad] | lost directions (IK) | reachable |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ns = "-" if r["null_share_min"] is None else f"{r['null_share_min']:.3f}–{r['null_share_max']:.3f}"
        oe = "-" if r["ik_max_orientation_error"] is None else f"{r['ik_max_orientation_error']:.4f}"
        lost = ", ".join(f"{d} ({t:.2f} s)" for d, t in r["ik_lost"].items()) or "-"
        lines.append(f"| {r['arm']} | {r['variant']} | {r['joint']} | {r['sigma_min_reduced']:.2e} | {ns} | "
                     f"{r['ik_max_position_error'] * 1e3:.3f} | {oe} | {lost} | {'yes' if r['reachable'] else '**no**'} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--arms", default="panda,xarm7,ur5")
    ap.add_argument("--from", dest="t_lock", type=float, default=4.0, help="the time the joint locks [s]")
    ap.add_argument("--to", dest="t_end", type=float, default=8.0, help="end of the path [s]")
    ap.add_argument("--out", default="docs/task_space")
    args = ap.parse_args()
    rows = []
    for arm in args.arms.split(","):
        rows += analyse(arm, args.t_lock, args.t_end)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from ppgeneric.storage import atomic_write_json

    atomic_write_json(out / "reachability.json", rows)
    print(table(rows))


if __name__ == "__main__":
    main()
