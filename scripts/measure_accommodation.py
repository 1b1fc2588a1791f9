"""Measure fault diagnosis and accommodation against the issue's targets (docs/accommodation.md).

    python scripts/measure_accommodation.py table  [--horizon 20] [--out docs/data/accommodation_table.json]
    python scripts/measure_accommodation.py seeds  [--horizon 20] [--seeds 20] [--out docs/data/accommodation_seeds.json]
    python scripts/measure_accommodation.py fault2 [--horizon 8] [--out docs/data/accommodation_fault2.json]
    python scripts/measure_accommodation.py figure [--out docs/img/paper_2dof_accommodated.png]

``table``: every Table IV case (main, fault 0, 1, 2, no fault) x RL-PPFTC,
RL-PPFTC + diagnosis + accommodation, the labelled oracle, CTC and CTC +
accommodation, on scenarios/paper_2dof_accommodated.toml (perturbed plant,
sensor noise on); metrics over the actuated joints, the diagnosis scored
against the plant's truth. ``seeds``: fault-free runs over seeds of the plant
perturbation and of the sensor noise, counting false declarations. ``fault2``:
Table IV fault 2 on the nominal and the perturbed plant, exact sensors. Runs are
sequential (one process), so the numbers do not depend on the machine's load.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np

from ppgeneric.api import run_setup
from ppgeneric.report.results import compute_metrics
from ppgeneric.scenario.assembly import build
from ppgeneric.scenario.schema import load_scenario, scenario_from_dict, scenario_to_dict

REPO = Path(__file__).resolve().parents[1]
BASE = REPO / "scenarios" / "paper_2dof_accommodated.toml"

CASES = {
    "main": [{"joint": "joint1", "mode": "loe", "start": 1.0, "effectiveness": 0.7}, {"joint": "joint2", "mode": "stuck", "start": 1.5, "value": 2.0}],
    "fault0": [{"joint": "joint1", "mode": "loe", "start": 1.0, "effectiveness": 0.5}, {"joint": "joint2", "mode": "stuck", "start": 1.5, "value": 2.0}],
    "fault1": [{"joint": "joint1", "mode": "loe", "start": 1.0, "effectiveness": 0.2}, {"joint": "joint2", "mode": "stuck", "start": 1.5, "value": 2.0}],
    "fault2": [{"joint": "joint1", "mode": "loe", "start": 1.0, "effectiveness": 0.2}, {"joint": "joint2", "mode": "stuck", "start": 1.5, "value": -20.0}],
    "no_fault": [],
}

#: CTC's omega as tuned for the study (scenarios/paper_study.toml), for both CTC rows.
CTC_OMEGA = 40.0
CONTROLLERS = ("rl_ppftc", "rl_ppftc_fdi", "rl_ppftc_oracle", "ctc", "ctc_fdi")


def base_dict() -> dict:
    return scenario_to_dict(load_scenario(BASE))


def scenario_for(base: dict, controller: str, faults: list[dict], horizon: float, seed: int | None = None) -> dict:
    d = copy.deepcopy(base)
    d["faults"] = copy.deepcopy(faults)
    d["simulation"]["horizon"] = horizon
    rl = {k: v for k, v in base["controller"].items() if k != "kind"}
    d["controller"] = {"kind": controller, **(rl if controller.startswith("rl_ppftc") else {"omega": CTC_OMEGA})}
    if seed is not None:
        d["plant"]["perturbation"]["seed"] = seed
        d["sensors"]["seed"] = 1000 + seed
    return d


def run_one(d: dict) -> dict:
    t0 = time.time()
    setup = build(scenario_from_dict(d, REPO / "scenarios"))
    result = run_setup(setup)
    m = compute_metrics(result, setup.steady_from, setup.plant.faults)
    act = m["actuated_joints"]
    out = {
        "controller": result.controller_name,
        "completed": result.completed,
        "divergence": m["divergence"],
        "actuated_joints": act["joints"],
        "actuated_steady": act["steady"],
        "per_joint_steady": {j: v["steady"] for j, v in m["all_joints"]["per_joint"].items()},
        "max_abs_command": dict(zip(result.joint_names, np.abs(result.commanded_torque).max(axis=0).tolist())),
        "wall_s": round(time.time() - t0, 1),
    }
    if "diagnosis" in m:
        out["diagnosis"] = m["diagnosis"]
        out["armed_at"] = result.controller_report["diagnosis"].get("armed_at")
        out["declarations"] = result.controller_report["diagnosis"]["declarations"]
    return out


def cmd_table(args) -> int:
    base = base_dict()
    rows = []
    for case, faults in CASES.items():
        for ctrl in CONTROLLERS:
            row = {"case": case, **run_one(scenario_for(base, ctrl, faults, args.horizon))}
            rows.append(row)
            s = row["actuated_steady"]
            print(f"{case:9s} {ctrl:16s} actuated {','.join(row['actuated_joints']):14s} steady RMSE {s['RMSE']:.3g}  MAE {s['MAE']:.3g}"
                  f"  decl {[(d['joint'], round(d['t'], 3)) for d in row.get('declarations', [])]}  ({row['wall_s']} s)", flush=True)
    write(args.out, {"base": str(BASE.relative_to(REPO)), "horizon": args.horizon, "ctc_omega": CTC_OMEGA, "rows": rows})
    return 0


def cmd_seeds(args) -> int:
    base = base_dict()
    rows = []
    for seed in range(args.seeds):
        row = {"seed": seed, **run_one(scenario_for(base, "rl_ppftc_fdi", [], args.horizon, seed))}
        xi = [iv["mean_xi_hat"] for j in row["diagnosis"]["per_joint"].values() for iv in j["effectiveness_intervals"]]
        row["min_fraction_within"] = min(iv["fraction_within"] for j in row["diagnosis"]["per_joint"].values() for iv in j["effectiveness_intervals"])
        rows.append(row)
        print(f"seed {seed:2d}: declarations {row['declarations']}  armed at {row['armed_at']}  mean xi_hat {np.round(xi, 3).tolist()}"
              f"  steady RMSE {row['actuated_steady']['RMSE']:.3g}  ({row['wall_s']} s)", flush=True)
    false = sum(r["diagnosis"]["false_declarations"] for r in rows)
    print(f"false declarations over {len(rows)} seeds x {args.horizon:g} s: {false}")
    write(args.out, {"base": str(BASE.relative_to(REPO)), "horizon": args.horizon, "false_declarations": false, "rows": rows})
    return 0


def cmd_fault2(args) -> int:
    """Fault 2 on the nominal and on the perturbed plant (sensors exact): is the loss diagnosis, or model error."""
    base = base_dict()
    base.pop("sensors")
    rows = []
    for plant, size in (("nominal", 0.0), ("perturbed", base["plant"]["perturbation"]["random_size"])):
        for ctrl in ("rl_ppftc_oracle", "rl_ppftc_fdi"):
            d = scenario_for(base, ctrl, CASES["fault2"], args.horizon)
            d["plant"]["perturbation"]["random_size"] = size
            setup = build(scenario_from_dict(d, REPO / "scenarios"))
            r = run_setup(setup)
            late = r.t >= setup.steady_from
            xi = r.signals["fdi_xi_hat"][late, 0]
            row = {"plant": plant, "controller": ctrl, "completed": r.completed,
                   "joint1_steady_rmse": float(np.sqrt(np.mean(r.error[late, 0] ** 2))),
                   "xi1_range": [float(xi.min()), float(xi.max())], "xi1_fraction_within_0.1": float(np.mean(np.abs(xi - 0.2) <= 0.1)),
                   "v2_rms": float(np.sqrt(np.mean(r.v[late, 1] ** 2))), "u1_rms": float(np.sqrt(np.mean(r.commanded_torque[late, 0] ** 2)))}
            rows.append(row)
            print(json.dumps(row), flush=True)
    write(args.out, {"base": str(BASE.relative_to(REPO)), "sensors": "exact", "horizon": args.horizon, "rows": rows})
    return 0


def cmd_figure(args) -> int:
    """Joint 1's error without and with diagnosis + accommodation, and the estimates beside the truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ppgeneric.fdi_evaluation import true_fault_signals

    base = base_dict()
    runs = {}
    for ctrl in ("rl_ppftc", "rl_ppftc_fdi"):
        d = scenario_for(base, ctrl, CASES["main"], args.horizon)
        setup = build(scenario_from_dict(d, REPO / "scenarios"))
        runs[ctrl] = (setup, run_setup(setup))
    setup, res = runs["rl_ppftc_fdi"]
    truth = true_fault_signals(res, setup.plant.faults)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 5.6), sharex=True)
    for ctrl, label in (("rl_ppftc", "RL-PPFTC (paper, fault-agnostic)"), ("rl_ppftc_fdi", "RL-PPFTC + diagnosis + accommodation")):
        r = runs[ctrl][1]
        ax.semilogy(r.t, np.maximum(np.abs(r.error[:, 0]), 1e-6), lw=0.9, label=label)
    ax.axvline(1.0, color="grey", ls=":", lw=0.8)
    ax.axvline(1.5, color="grey", ls=":", lw=0.8)
    ax.set_ylim(1e-5, 3)
    ax.set_ylabel("|e₁| [rad]")
    ax.set_title("paper's arm, main fault (ξ₁ = 0.7 from 1 s, joint 2 stuck at 2 N m from 1.5 s), sensor noise on")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    xi = res.signals["fdi_xi_hat"]
    for i, c in ((0, "C0"), (1, "C3")):
        bx.plot(res.t, truth["effectiveness"][:, i], "--", color=c, lw=1.0, label=f"true ξ{i + 1} (plant)")
        bx.plot(res.t, xi[:, i], color=c, lw=1.2, label=f"estimated ξ̂{i + 1}")
    decl = res.controller_report["diagnosis"]["declarations"]
    for dcl in decl:
        bx.axvline(dcl["t"], color="C3", lw=1.0, label=f"{dcl['joint']} declared dead at {dcl['t']:.3f} s")
    bx.set_ylim(-0.05, 1.1)
    bx.set_ylabel("effectiveness [-]")
    bx.set_xlabel("t [s]")
    bx.legend(loc="center right", bbox_to_anchor=(1.0, 0.4), fontsize=8)
    bx.grid(alpha=0.3)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    print(f"wrote {out}")
    return 0


def write(path: str, data: dict) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {p}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("table")
    t.add_argument("--horizon", type=float, default=20.0)
    t.add_argument("--out", default=str(REPO / "docs" / "data" / "accommodation_table.json"))
    t.set_defaults(func=cmd_table)
    s = sub.add_parser("seeds")
    s.add_argument("--horizon", type=float, default=20.0)
    s.add_argument("--seeds", type=int, default=20)
    s.add_argument("--out", default=str(REPO / "docs" / "data" / "accommodation_seeds.json"))
    s.set_defaults(func=cmd_seeds)
    f2 = sub.add_parser("fault2")
    f2.add_argument("--horizon", type=float, default=8.0)
    f2.add_argument("--out", default=str(REPO / "docs" / "data" / "accommodation_fault2.json"))
    f2.set_defaults(func=cmd_fault2)
    f = sub.add_parser("figure")
    f.add_argument("--horizon", type=float, default=20.0)
    f.add_argument("--out", default=str(REPO / "docs" / "img" / "paper_2dof_accommodated.png"))
    f.set_defaults(func=cmd_figure)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
