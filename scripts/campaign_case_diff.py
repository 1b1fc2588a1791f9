"""Compare a sweep's results.csv with another (by default the full arms campaign on main 9ac2a1d), case by case.

    python scripts/campaign_case_diff.py SWEEP_OUT [BEFORE_RESULTS.csv]

Cases are matched by robot, fault mode, joint, level and sample (the case ids differ between sweeps of another
name); prints every case whose declaration, recovery, excursion, RMSE, success or first off-track time moved
(floats beyond 1e-9 relative). Measures only.
"""
import csv
import sys

KEY = ("robot", "fault_mode", "fault_joint", "fault_level", "sample")
COLS = ("first_declaration_s", "declared_dead", "recovered", "excursion_ratio", "steady_RMSE", "success", "first_off_track_s")


def load(p):
    out = {}
    for r in csv.DictReader(open(p)):
        out[tuple(r[k] for k in KEY)] = r
    return out


b = load(sys.argv[2] if len(sys.argv) > 2 else "/work/results/full_9ac2a1d/results.csv")
a = load(sys.argv[1] + "/results.csv")
common = [k for k in a if k in b]
print(f"{len(a)} cases, {len(common)} in the campaign on main")
moved = 0
for k in common:
    x, y = b[k], a[k]
    diffs = []
    for c in COLS:
        u, v = x[c], y[c]
        if u == v:
            continue
        try:
            if abs(float(u) - float(v)) <= 1e-9 * (1 + abs(float(u))):
                continue
        except ValueError:
            pass
        diffs.append(f"{c}: {u} -> {v}")
    if diffs:
        moved += 1
        print(f"{k[0]:10s} {k[1]:20s} {k[2]:22s} {k[3]:5s} s{k[4]} | " + "; ".join(diffs))
print(f"{moved} of {len(common)} cases changed in {COLS} (floats beyond 1e-9 relative)")
