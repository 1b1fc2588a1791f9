"""Rerun the feasible, unrecovered cases of a campaign's results.csv with a variant of the diagnoser (issue 17).

Each row is rebuilt as the arms campaign builds it (``scenarios/arms_fault_campaign.toml``: the ``--robot``
defaults over 8 s, ``T_d`` 2 s, the row's fault from its start and its plant perturbation seed), the
variant's fields set in the controller's ``diagnosis`` / ``accommodation`` tables, and scored with the
campaign's recovery assessor. Prints per case: recovered, excursion_ratio (and the campaign's), every
declaration; then the count and the wall time. Measures only.

    nice -n 10 python scripts/unrecovered_rerun.py docs/campaigns/arms/full_4f87d02/results.csv [--sensitivity-command demand]
        [--track-gate off] [--test-excitation-fraction F] [--rows feasible_unrecovered|ID,ID,...]
"""

from __future__ import annotations

import argparse
import csv
import time

from ppgeneric.campaigns.assessors import recovery
from ppgeneric.campaigns.robot_base import derive_base
from ppgeneric.metrics import Metrics
from ppgeneric.scenario.assembly import build, run_setup
from ppgeneric.scenario.schema import scenario_from_dict


def build_case(row: dict, sensitivity_command: str | None, track_gate: str | None, test_excitation_fraction: float | None = None):
    rb = derive_base(row["robot"], ".", {"horizon": 8.0, "T_d": 2.0})
    d = dict(rb.data)
    d["faults"] = [{"joint": row["fault_joint"], "mode": row["fault_mode"], "start": float(row["fault_start"])}]
    d["plant"] = {**d["plant"], "perturbation": {**d["plant"]["perturbation"], "seed": int(row["perturbation_seed"])}}
    c = dict(d["controller"])
    if sensitivity_command is not None:
        c["diagnosis"] = {**(c.get("diagnosis") or {}), "sensitivity_command": sensitivity_command}
    if test_excitation_fraction is not None:
        c["diagnosis"] = {**(c.get("diagnosis") or {}), "test_excitation_fraction": test_excitation_fraction}
    if track_gate is not None:
        c["accommodation"] = {**(c.get("accommodation") or {}), "track_gate": track_gate if track_gate == "off" else float(track_gate)}
    d["controller"] = c
    return build(scenario_from_dict(d, rb.base_dir, f"{row['case_id']} {row['robot']} {row['fault_mode']} {row['fault_joint']}"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results")
    ap.add_argument("--rows", default="feasible_unrecovered", help="'feasible_unrecovered' or comma-separated case ids")
    ap.add_argument("--sensitivity-command", choices=("applied", "demand"), default=None)
    ap.add_argument("--track-gate", default=None, help="a fraction of the envelope, or 'off'")
    ap.add_argument("--test-excitation-fraction", type=float, default=None)
    a = ap.parse_args()
    rows = list(csv.DictReader(open(a.results)))
    if a.rows == "feasible_unrecovered":
        rows = [r for r in rows if r["feasible"] == "True" and r["recovered"] == "False"]
    else:
        ids = set(a.rows.split(","))
        rows = [r for r in rows if r["case_id"] in ids]
    t_all = time.perf_counter()
    ok = 0
    for r in rows:
        if r["fault_mode"] not in ("stuck", "outage", "jammed"):  # loe, bias need their level: not rebuilt here
            print(f"{r['case_id']}: fault mode {r['fault_mode']} is not rebuilt by this script, skipped")
            continue
        t0 = time.perf_counter()
        setup = build_case(r, a.sensitivity_command, a.track_gate, a.test_excitation_fraction)
        res = run_setup(setup)
        rec = recovery(setup, res, Metrics.of(res, setup.steady_from))
        ok += bool(rec["recovered"])
        decl = [(x["joint"], round(x["t"] - float(r["fault_start"]), 3), x.get("test", "sensitivity"))
                for x in res.controller_report["diagnosis"]["declarations"]]
        print(f"{r['case_id']} {r['robot']:10s} {r['fault_mode']:7s} {r['fault_joint']:20s} seed {r['perturbation_seed']:>10s}: "
              f"recovered={rec['recovered']!s:5s} excursion_ratio={rec['excursion_ratio']:.3f} (campaign {float(r['excursion_ratio']):.3f}) "
              f"declared (s after the fault)={decl} wall={time.perf_counter() - t0:.1f}s", flush=True)
    print(f"recovered {ok}/{len(rows)}; total wall time {time.perf_counter() - t_all:.0f} s")


if __name__ == "__main__":
    main()
