"""chain:10:1, stuck j4, plant seed 0 (case 79d779ad9390e7b0 of ../full/): what decides the full campaign's one lost case.

    python docs/campaigns/arms/saturation_partition/impact_probe.py

Runs the campaign's case (the derived scenario, fault from 3 s, T_d = 2 s) with the recommended controller, with
its envelope restart off (the error clamped instead), and with ``rl_ppftc_oracle`` (the same controller and
accommodation, its diagnoser told the fault, named an oracle: not a causal controller) told at several times.
Prints each run's ``excursion_ratio`` (the campaign's: healthy joints, from 5.0 s), its worst joint and time,
and when j4 reaches its stop.
"""

from __future__ import annotations

import numpy as np

from ppgeneric.api import run_setup
from ppgeneric.campaigns.assessors import task_envelope
from ppgeneric.campaigns.robot_base import derive_base
from ppgeneric.metrics import loss_of_actuation
from ppgeneric.recovery import recovery
from ppgeneric.scenario.assembly import build
from ppgeneric.scenario.schema import scenario_from_dict

SEED = 1829338324  # the campaign's first plant seed (results.csv: perturbation_seed)
START, T_D = 3.0, 2.0


def case(controller: dict) -> tuple[float, str, float, float, str]:
    rb = derive_base("chain:10:1", ".", {"horizon": 8.0, "T_d": T_D})
    data = dict(rb.data)
    data["faults"] = [{"joint": "j4", "mode": "stuck", "start": START}]
    data["plant"] = {**data["plant"], "perturbation": {**data["plant"]["perturbation"], "seed": SEED}}
    c = dict(data["controller"])
    gains = {**c.get("gains", {}), **controller.pop("gains", {})}
    data["controller"] = {**c, **controller, **({"gains": gains} if gains else {})}
    setup = build(scenario_from_dict(data, rb.base_dir, "impact_probe"))
    res = run_setup(setup)
    dead = [d.joint for d in loss_of_actuation(res)]
    r = recovery(res, [START], T_D, task_envelope(setup), dead)
    j = setup.robot.joint_names.index("j4")
    lo, hi = setup.robot.model.lowerPositionLimit[j], setup.robot.model.upperPositionLimit[j]
    at_stop = np.flatnonzero((res.q[:, j] <= lo + 1e-6) | (res.q[:, j] >= hi - 1e-6))
    impact = float(res.t[at_stop[0]]) if at_stop.size else float("nan")
    decl = res.controller_report.get("diagnosis", {}).get("declarations", [])
    first = f"{decl[0]['joint']} at {decl[0]['t']:.3f} s" if decl else "none"
    return r.excursion_ratio, str(r.worst_joint), float(r.worst_time), impact, first


def main() -> None:
    runs = [("rl_ppftc_fdi (the campaign's)", {}), ("rl_ppftc_fdi, envelope restart off", {"gains": {"rearm": False}})]
    for told in (START + 0.02, START + 0.5, START + 1.0, START + 1.5):
        runs.append((f"rl_ppftc_oracle told at {told:.2f} s", {"kind": "rl_ppftc_oracle", "faults": [{"joint": "j4", "mode": "stuck", "start": told}]}))
    print(f"{'run':<40} {'excursion':>9}  worst            j4 at its stop  first declaration")
    for name, ctrl in runs:
        ex, joint, t, impact, first = case(ctrl)
        print(f"{name:<40} {ex:9.3f}  {joint:>4} at {t:.3f} s  {impact:.3f} s         {first}", flush=True)


if __name__ == "__main__":
    main()
