"""Rerun chosen cases of the arms campaign on this checkout and compare them with a finished campaign.

    python scripts/campaign_subset.py IDS --against docs/campaigns/arms/full/results.csv [--out OUT.json]

``IDS``: a file of case ids (``case_id`` of results.csv), one per line. The cases run through the campaign
engine as ``ppgeneric sweep`` runs them, on 2 local worker processes, without the two feasibility-ORACLE runs
per case (the verdicts are taken from ``--against``: they do not depend on the controller). What a design
change to the recommended controller does to the cases it is meant to fix, and to those it might break,
in a few minutes instead of a full campaign's ten; the full campaign still decides.

Prints, against ``--against``: the stuck and outage declarations within 0.5 s of leaving half the envelope
(and from the fault), the feasible cases recovered, the partial faults read as dead, and every case whose
verdict, declaration or excursion moved.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ppgeneric.campaigns.engine import open_pool, run_cases
from ppgeneric.campaigns.sweep import expand, load_sweep
from ppgeneric.campaigns.sweep_runs import SWEEP_JOB

REPO = Path(__file__).resolve().parents[1]
FIELDS = ("declared_dead", "first_declaration_s")


def run(ids: list[str], sweep: Path) -> dict[str, dict]:
    """``{case_id: {excursion_ratio, recovered, status, declared_dead, first_declaration_s}}`` of the cases run here."""
    exp = expand(load_sweep(sweep))
    todo = [c for c in exp.cases if c.id in set(ids)]
    missing = sorted(set(ids) - {c.id for c in todo})
    if missing:
        raise SystemExit(f"campaign_subset: {len(missing)} case ids are not cases of {sweep.name}: {', '.join(missing[:5])} ...")
    job = dataclasses.replace(SWEEP_JOB, assessors=tuple(a for a in SWEEP_JOB.assessors if not a.endswith(":feasibility")))
    out: dict[str, dict] = {}

    def keep(case, rec):
        s = rec.summary or {}
        out[case.id] = {"excursion_ratio": rec.excursion_ratio, "recovered": rec.recovered, "status": rec.status,
                        **{k: s.get(k) for k in FIELDS}}

    t0 = time.perf_counter()
    with open_pool("process", 2) as pool:
        run_cases(todo, job, pool, keep, shared=exp.urdf_texts or None, progress="subset")
    print(f"{len(out)} cases in {time.perf_counter() - t0:.0f} s")
    return out


def compare(base: pd.DataFrame, new: dict[str, dict]) -> pd.DataFrame:
    """Print the declaration, recovery and misreading counts of ``new`` against ``base``; return the cases that moved."""
    n = pd.DataFrame.from_dict(new, orient="index")
    j = base.join(n.add_suffix("_new"), how="inner")
    for c in ("declared_dead", "declared_dead_new"):
        j[c] = j[c].fillna("").astype(str)
    so = j[j.fault_mode.isin(["stuck", "outage"])]
    leave = np.maximum(so.first_off_track_s, so.fault_start)
    for label, col in (("before", "first_declaration_s"), ("after", "first_declaration_s_new")):
        print(f"stuck/outage ({len(so)}), {label}: declared within 0.5 s of leaving half the envelope "
              f"{int(((so[col] - leave) <= 0.5 + 1e-9).sum())}, within 0.5 s of the fault {int(((so[col] - so.fault_start) <= 0.5 + 1e-9).sum())}")
    fe = j[j.feasible.astype(bool) & (j.fault_mode != "normal")]
    print(f"feasible faulty ({len(fe)}): recovered before {int(fe.recovered.sum())}, after {int(fe.recovered_new.astype(bool).sum())}; "
          f"excursion max before {fe.excursion_ratio.max():.3f}, after {fe.excursion_ratio_new.max():.3f}")
    pa = j[j.fault_mode.isin(["loe", "bias"])]
    print(f"partial faults ({len(pa)}) read as dead: before {int((pa.declared_dead != '').sum())}, after {int((pa.declared_dead_new != '').sum())}")
    moved = j[(j.recovered.astype(bool) != j.recovered_new.astype(bool)) | (j.declared_dead != j.declared_dead_new)
              | ((j.first_declaration_s - j.first_declaration_s_new).abs() > 0.02)]
    print(f"bit-equal excursions: {int((j.excursion_ratio == j.excursion_ratio_new).sum())} of {len(j)}; cases that moved: {len(moved)}")
    return moved


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("ids", type=Path)
    ap.add_argument("--against", type=Path, default=REPO / "docs/campaigns/arms/full/results.csv")
    ap.add_argument("--sweep", type=Path, default=REPO / "scenarios/arms_fault_campaign.toml")
    ap.add_argument("--out", type=Path, default=None, help="write the new figures as JSON here")
    a = ap.parse_args()
    ids = [x.strip() for x in a.ids.read_text().splitlines() if x.strip()]
    new = run(ids, a.sweep)
    if a.out:
        a.out.write_text(json.dumps(new, indent=1, default=float))
    base = pd.read_csv(a.against).set_index("case_id")
    moved = compare(base, new)
    cols = ["robot", "fault_mode", "fault_level", "fault_joint", "perturbation_seed", "feasible", "excursion_ratio",
            "excursion_ratio_new", "declared_dead", "declared_dead_new", "first_off_track_s", "first_declaration_s", "first_declaration_s_new"]
    with pd.option_context("display.width", 250, "display.max_columns", 20):
        print(moved[cols].to_string())


if __name__ == "__main__":
    main()
