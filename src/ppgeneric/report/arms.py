"""The arms fault campaign's summary (issue 11): tables and targets computed from a sweep's ``results.csv``.

:func:`summarize_arms` reads the table of a sweep over ``base_robot`` (a ``robot``
column) and returns a :class:`ArmsSummary` (the numbers) whose
:meth:`~ArmsSummary.markdown` is the report's summary: success (``recovered``) on
feasible cases per arm and per fault mode, the infeasible cases with their
reason, the divergences, the excursion-ratio distribution, the diagnosis layer's
declarations, and the issue's targets met or missed by how much.

A table with several controllers (a sweep with a controller axis, issue 17) gets a
comparison table (one row per controller: recovered / causally feasible, fault-free,
diverged) and a per-arm table for every controller; the detailed sections are then
those of the recommended controller (``rl_ppftc_fdi``; ``controller=`` picks another).
``feasible`` is the causal verdict (the ORACLE told each fault a detection delay
late); ``feasible_informed`` (told at once) is counted beside it.

Nothing here is tuned to a result: every number is counted from the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..recovery import OFF_TRACK as _OFF_TRACK

#: fault modes where the faulty joint is dead (no command reaches it) for the rest of the run
DEAD_MODES = ("stuck", "outage", "jammed")
#: the recommended controller (its sections are the detailed ones of a multi-controller table)
RECOMMENDED = "rl_ppftc_fdi"
#: the issue's targets
TARGET_RECOVERED = 0.98
TARGET_EXCURSION = 5.0
TARGET_DECLARATION_S = 0.5
#: issue 17: a jammed joint is declared within 0.1 s; a stuck or outage joint within 0.5 s in >= 95 % of the
#: cases where it leaves half its envelope (its largest |e| after T_d above OFF_TRACK)
TARGET_JAM_DECLARATION_S = 0.1
TARGET_FREE_DEAD_SHARE = 0.95
#: rl_ppftc_fdi's default dead test is gated by tracking: a joint may be declared dead only while
#: |e| > track_gate (0.5) x its envelope (tan 0.2 rad for the default preset), about 0.1 rad, or while another
#: joint's is and the joint was suspected since before (the diagnoser's arm gate)
OFF_TRACK = _OFF_TRACK


def _bool(s: pd.Series) -> pd.Series:
    return s.map(lambda x: x is True or (isinstance(x, str) and x.lower() == "true") or (isinstance(x, (bool, np.bool_)) and bool(x)))


def case_label(row) -> str:
    mode = str(row["fault_mode"])
    lvl = row.get("fault_level")
    return mode if not isinstance(lvl, str) or not lvl or mode.startswith("intermittent") else f"{mode} {lvl}"


@dataclass
class ArmsSummary:
    """The campaign's numbers (every table a DataFrame)."""

    table: pd.DataFrame
    per_robot: pd.DataFrame
    per_mode: pd.DataFrame
    matrix: pd.DataFrame
    infeasible: pd.DataFrame
    diverged: pd.DataFrame
    failed: pd.DataFrame
    excursion: pd.DataFrame
    diagnosis: dict
    targets: list[dict] = field(default_factory=list)
    controllers: pd.DataFrame | None = None
    per_controller: dict = field(default_factory=dict)
    detailed: str | None = None
    #: with several controllers: the whole table's case count and controllers (``table`` is ``detailed``'s rows)
    all_cases: int | None = None
    all_controllers: list | None = None

    def markdown(self, title: str = "Arms fault campaign: summary") -> str:
        t = self.table
        scope = []
        if self.all_controllers:
            scope = [f"{self.all_cases} cases in results.csv over {len(self.all_controllers)} controllers "
                     f"({', '.join(self.all_controllers)}); the sections after the per-controller tables are "
                     f"{self.detailed}'s, and so are the counts of the next line.", ""]
        L = [f"# {title}", "", *scope,
             f"{len(t)} cases in results.csv: " + ", ".join(f"{n} {k}" for k, n in t["status"].value_counts().items()) + ".",
             f"Controllers: {', '.join(sorted(t['controller'].dropna().astype(str).unique()))}. "
             f"Total wall time of the cases {t['wall_time_s'].sum() / 60:.1f} min (sum over workers).", "",
             "`recovered`: every healthy joint inside the task envelope on t >= T_d, except [t_f, t_f + T_d) after each fault "
             "start t_f (dead joints left out); `excursion_ratio`: the largest |e_i| / envelope there. `feasible`: the feasibility "
             "oracle (torque the healthy joints need vs what they can still give, and the ORACLE controller in closed loop, told "
             "each fault 20 ms after its start: causal); `feasible_informed`: the same with the ORACLE told each fault at once.", ""]
        if self.controllers is not None and len(self.controllers) > 1:
            L += ["## Every controller on the same cases", "",
                  "One row per controller, each on its own `--robot` defaults; `recovered` counts the causally feasible faulty "
                  "cases; `recovered (informed)` the faulty cases the informed ORACLE survives.", "", _md(self.controllers), ""]
            for c, df in self.per_controller.items():
                L += [f"### {c}: per arm", "", _md(df), ""]
            L += [f"The sections below are those of `{self.detailed}` only.", ""]
        L += ["## Targets", "", "| target | measured | verdict |", "|---|---|---|"]
        L += [f"| {x['target']} | {x['measured']} | {x['verdict']} |" for x in self.targets]
        L += ["", "## Success on feasible cases per arm", "", _md(self.per_robot), "",
              "## Success on feasible cases per fault mode", "", _md(self.per_mode), "",
              "## Recovered / feasible, arm x fault mode", "", _md(self.matrix), "",
              "## Excursion ratio (feasible faulty cases that ran)", "", _md(self.excursion), ""]
        L += ["## Infeasible cases", ""]
        if len(self.infeasible):
            L += [f"{len(self.infeasible)} case(s), with the reason: a dead joint (stuck, outage, jammed: the joint gets no command) "
                  "and/or the oracle's margin (< 0: the healthy joints lack the torque, or the ORACLE controller itself leaves the "
                  "envelope).", "", _md(self.infeasible)]
        else:
            L.append("none")
        L += ["", "## Divergences", ""]
        L.append(_md(self.diverged) if len(self.diverged) else "none: no run stopped early.")
        if len(self.failed):
            L += ["", "## Failed cases (errors, not runs)", "", _md(self.failed)]
        d = self.diagnosis
        L += ["", "## Diagnosis declarations (rl_ppftc_fdi: joints declared dead)", ""]
        if not d.get("available"):
            L.append("not available: no case recorded declarations (no controller with a diagnosis layer).")
        else:
            L += [f"- fault-free runs with a (false) declaration: {d['false_fault_free']} of {d['fault_free']}",
                  f"- partial faults (LOE, bias) with a joint declared dead: {d['false_partial']} of {d['partial']}",
                  f"- dead-joint faults (stuck, outage, jammed; permanent): {d['dead']} cases; the faulty joint declared in "
                  f"{d['declared_right']}, within {TARGET_DECLARATION_S:g} s of the fault in {d['within']}; "
                  f"latency median {d['latency_median']}, max {d['latency_max']} s",
                  "", f"rl_ppftc_fdi's default dead test is gated by tracking (a joint may be declared dead only while |e| > 0.5 x "
                  f"its envelope, about {OFF_TRACK:g} rad, or while another joint's is and the joint was suspected since before): "
                  "a dead joint that stays near its reference while the arm tracks is not declared, by design. "
                  "The faulty joint's largest |e| on t >= T_d is steady_MAE[joint] of results.csv; `first_off_track_s` (results "
                  f"from this column on) is when it first left half its envelope (|e| > {OFF_TRACK:g} rad) after the fault, the clock "
                  "of the column 'within ... of leaving half its envelope' (a declaration before that counts as within).", "",
                  _md(d["per_mode"])]
        return "\n".join(L) + "\n"


def _md(df: pd.DataFrame) -> str:
    if df is None or not len(df):
        return "(none)"
    cols = list(df.columns)

    def fmt(x):
        if isinstance(x, float):
            return "" if math.isnan(x) else (f"{x:.3g}" if abs(x) < 1e4 else f"{x:.3e}")
        return str(x)

    out = ["| " + " | ".join(map(str, cols)) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(out)


def _rate(k: int, n: int) -> str:
    return f"{k}/{n} ({100 * k / n:.1f} %)" if n else "0/0"


def _success_rows(df: pd.DataFrame, by: str) -> pd.DataFrame:
    rows = []
    for key, g in df.groupby(by, sort=False):
        ran = g[g["status"].isin(["ok", "diverged"])]
        feas = ran[ran["feasible_b"]]
        inf_ = ran[ran["feasible_informed_b"]]
        rows.append({by: key, "cases": len(g), "feasible": len(feas), "feasible (informed)": len(inf_),
                     "recovered": int(feas["recovered_b"].sum()),
                     "recovered %": 100 * feas["recovered_b"].mean() if len(feas) else float("nan"),
                     "excursion <= 5": int((feas["excursion_ratio"] <= TARGET_EXCURSION).sum()),
                     "infeasible": int((~ran["feasible_b"]).sum()), "diverged": int((g["status"] == "diverged").sum()),
                     "failed": int((g["status"] == "failed").sum())})
    return pd.DataFrame(rows)


def _prepare(t: pd.DataFrame) -> pd.DataFrame:
    if "robot" not in t or t["robot"].isna().all():
        t["robot"] = "base"
    t = t[t["status"] != "missing"].copy()
    t["case"] = t.apply(case_label, axis=1)
    t["feasible_b"] = _bool(t["feasible"])
    # tables written before issue 17 have no informed column: their `feasible` was the informed verdict
    t["feasible_informed_b"] = _bool(t["feasible_informed"]) if "feasible_informed" in t else t["feasible_b"]
    t["recovered_b"] = _bool(t["recovered"])
    t["excursion_ratio"] = pd.to_numeric(t["excursion_ratio"], errors="coerce")
    return t


def controller_rows(t: pd.DataFrame) -> pd.DataFrame:
    """One row per controller: recovered / causally feasible faulty cases, the informed count, fault-free, diverged."""
    rows = []
    for c, g in t.groupby("controller", sort=False):
        ran = g[g["status"].isin(["ok", "diverged"])]
        faulty = ran[ran["fault_mode"] != "normal"]
        feas, inf_ = faulty[faulty["feasible_b"]], faulty[faulty["feasible_informed_b"]]
        free = ran[ran["fault_mode"] == "normal"]
        rows.append({"controller": c, "cases": len(g), "ran": len(ran),
                     "recovered / feasible": _rate(int(feas["recovered_b"].sum()), len(feas)),
                     "recovered / feasible (informed)": _rate(int(inf_["recovered_b"].sum()), len(inf_)),
                     "excursion <= 5 (feasible)": int((feas["excursion_ratio"] <= TARGET_EXCURSION).sum()),
                     "fault-free recovered": _rate(int(free["recovered_b"].sum()), len(free)),
                     "diverged": int((g["status"] == "diverged").sum()), "failed": int((g["status"] == "failed").sum())})
    return pd.DataFrame(rows)


def summarize_arms(results: str | Path | pd.DataFrame, controller: str | None = None) -> ArmsSummary:
    """The summary of a campaign table (a ``results.csv`` path, its folder, or the DataFrame).

    With several controllers in the table: the comparison and per-controller tables, and the
    detailed sections of ``controller`` (default: the recommended one if present, else the first).
    """
    if isinstance(results, pd.DataFrame):
        t = results.copy()
    else:
        p = Path(results)
        t = pd.read_csv(p / "results.csv" if p.is_dir() else p)
    t = _prepare(t)
    comparison, per_controller, detailed = None, {}, None
    names = list(dict.fromkeys(t["controller"].dropna().astype(str))) if "controller" in t else []
    if len(names) > 1:
        comparison = controller_rows(t)
        for c in names:
            g = t[t["controller"].astype(str) == c]
            per_controller[c] = _success_rows(g[g["fault_mode"] != "normal"], "robot")
        detailed = controller or (RECOMMENDED if RECOMMENDED in names else names[0])
        if detailed not in names:
            raise ValueError(f"controller {detailed!r} is not in the table; it has {', '.join(names)}")
        all_cases, all_controllers = len(t), names
        t = t[t["controller"].astype(str) == detailed].copy()
    else:
        all_cases, all_controllers = None, None
    ran = t[t["status"].isin(["ok", "diverged"])]

    per_robot = _success_rows(t[t["fault_mode"] != "normal"], "robot")
    free = ran[ran["fault_mode"] == "normal"]
    ff = free.groupby("robot", sort=False)["recovered_b"].agg(["sum", "count"])
    per_robot.insert(1, "fault-free recovered", [_rate(int(ff.loc[r, "sum"]), int(ff.loc[r, "count"])) if r in ff.index else "-"
                                                 for r in per_robot["robot"]] if len(per_robot) else [])
    per_mode = _success_rows(t, "case")
    faulty_feas = ran[(ran["fault_mode"] != "normal") & ran["feasible_b"]]
    mat = faulty_feas.groupby(["robot", "case"], sort=False)["recovered_b"].agg(["sum", "count"])
    matrix = pd.DataFrame(index=list(dict.fromkeys(t["robot"])), columns=list(dict.fromkeys(t["case"])), dtype=object)
    for (r, c), v in mat.iterrows():
        matrix.loc[r, c] = f"{int(v['sum'])}/{int(v['count'])}"
    matrix = matrix.fillna("-").reset_index().rename(columns={"index": "robot"})

    inf = ran[~ran["feasible_b"]].copy()

    def reason(row):
        parts = []
        if row["fault_mode"] in DEAD_MODES or str(row["fault_mode"]).startswith("intermittent"):
            parts.append(f"{'intermittently ' if str(row['fault_mode']).startswith('intermittent') else ''}dead joint {row['fault_joint']}")
        m = row["feasibility_margin"]
        parts.append(f"margin {m:.3g}" + (" < 0" if m < 0 else ""))
        return "; ".join(parts)

    infeasible = pd.DataFrame({"robot": inf["robot"], "case": inf["case"], "joint": inf["fault_joint"], "sample": inf["sample"],
                               "margin": inf["feasibility_margin"], "reason": inf.apply(reason, axis=1) if len(inf) else [],
                               "recovered": inf["recovered_b"], "excursion": inf["excursion_ratio"]})
    dv = t[t["status"] == "diverged"]
    diverged = pd.DataFrame({"robot": dv["robot"], "case": dv["case"], "joint": dv["fault_joint"], "sample": dv["sample"],
                             "feasible": dv["feasible_b"], "error": dv.get("error", pd.Series(dtype=str)), "case_file": dv.get("case_file")})
    fl = t[t["status"] == "failed"]
    failed = pd.DataFrame({"robot": fl["robot"], "case": fl["case"], "joint": fl["fault_joint"], "error": fl.get("error")})

    ex_rows = []
    faulty_ran = ran[ran["fault_mode"] != "normal"]
    for key, g in [("all", faulty_ran[faulty_ran["feasible_b"]])] + [(r, g[g["feasible_b"]]) for r, g in faulty_ran.groupby("robot", sort=False)]:
        x = g["excursion_ratio"].to_numpy(float)
        if not len(x):
            continue
        ex_rows.append({"robot": key, "n": len(x), "median": float(np.median(x)), "p90": float(np.quantile(x, 0.9, method="inverted_cdf")),
                        "p98": float(np.quantile(x, 0.98, method="inverted_cdf")), "max": float(np.max(x)), "<= 1": int((x <= 1).sum()),
                        "(1, 2]": int(((x > 1) & (x <= 2)).sum()), "(2, 5]": int(((x > 2) & (x <= 5)).sum()), "> 5": int((x > 5).sum())})
    excursion = pd.DataFrame(ex_rows)

    diagnosis: dict = {"available": "declared_dead" in t.columns}
    if diagnosis["available"]:
        dd = ran["declared_dead"].fillna("").astype(str)
        declared = dd != ""
        partial = ran["fault_mode"].isin(["loe", "bias"])
        dead = ran[ran["fault_mode"].isin(DEAD_MODES)]
        right = dead.apply(lambda r: str(r["fault_joint"]) in str(r.get("declared_dead") or "").split(";"), axis=1) if len(dead) else pd.Series(dtype=bool)
        lat = (pd.to_numeric(dead["first_declaration_s"], errors="coerce") - pd.to_numeric(dead["fault_start"], errors="coerce"))[right] if len(dead) else pd.Series(dtype=float)
        within = int((lat <= TARGET_DECLARATION_S).sum())
        pm = []
        own = dead.apply(lambda r: pd.to_numeric(r.get(f"steady_MAE[{r['fault_joint']}]"), errors="coerce"), axis=1) if len(dead) else pd.Series(dtype=float)
        # the causal clock: from when the dead joint first left half its envelope (results from before this column: none)
        off_s = (pd.to_numeric(dead["first_off_track_s"], errors="coerce") if "first_off_track_s" in dead.columns
                 else pd.Series(np.nan, index=dead.index))
        lat_off = (pd.to_numeric(dead["first_declaration_s"], errors="coerce") - off_s)[right] if len(dead) else pd.Series(dtype=float)
        for m, g in dead.groupby("fault_mode"):
            rg = right[g.index]
            lg = lat.reindex(g.index).dropna()
            off = own[g.index] > OFF_TRACK
            pm.append({"mode": m, "cases": len(g), f"faulty joint max abs(e) > {OFF_TRACK:g}": int(off.sum()),
                       "declared (right joint)": int(rg.sum()), "declared when off track": int((rg & off).sum()),
                       f"within {TARGET_JAM_DECLARATION_S:g} s": int((lg <= TARGET_JAM_DECLARATION_S).sum()),
                       f"within {TARGET_DECLARATION_S:g} s": int((lg <= TARGET_DECLARATION_S).sum()),
                       f"within {TARGET_DECLARATION_S:g} s, of off track": int(((lat.reindex(g.index) <= TARGET_DECLARATION_S) & off).sum()),
                       "latency median [s]": float(lg.median()) if len(lg) else float("nan"),
                       "latency max [s]": float(lg.max()) if len(lg) else float("nan"),
                       f"within {TARGET_DECLARATION_S:g} s of leaving half its envelope": int(
                           (off_s[g.index].notna() & (lat_off.reindex(g.index) <= TARGET_DECLARATION_S)).sum()),
                       "left half its envelope": int(off_s[g.index].notna().sum())})
        lat_all = lat.reindex(dead.index) if len(dead) else pd.Series(dtype=float)
        jam = dead["fault_mode"] == "jammed" if len(dead) else pd.Series(dtype=bool)
        free_off = (dead["fault_mode"].isin(["stuck", "outage"]) & (own > OFF_TRACK)) if len(dead) else pd.Series(dtype=bool)
        diagnosis.update({"jammed": int(jam.sum()), "jammed_within": int((jam & (lat_all <= TARGET_JAM_DECLARATION_S)).sum()),
                          "free_off": int(free_off.sum()), "free_off_within": int((free_off & (lat_all <= TARGET_DECLARATION_S)).sum())})
        free_left = (dead["fault_mode"].isin(["stuck", "outage"]) & off_s.notna()) if len(dead) else pd.Series(dtype=bool)
        diagnosis.update({"off_track_column": bool(off_s.notna().any()), "free_left": int(free_left.sum()),
                          "free_left_within": int((free_left & (lat_off.reindex(dead.index) <= TARGET_DECLARATION_S)).sum())})
        diagnosis.update({"fault_free": int((ran["fault_mode"] == "normal").sum()),
                          "false_fault_free": int((declared & (ran["fault_mode"] == "normal")).sum()),
                          "partial": int(partial.sum()), "false_partial": int((declared & partial).sum()),
                          "dead": len(dead), "declared_right": int(right.sum()), "within": within,
                          "latency_median": f"{lat.median():.3g}" if len(lat) else "-", "latency_max": f"{lat.max():.3g}" if len(lat) else "-",
                          "per_mode": pd.DataFrame(pm)})

    targets = []
    n_div = int((t["status"] == "diverged").sum())
    targets.append({"target": "no run diverges", "measured": f"{n_div} of {len(ran)} runs diverged",
                    "verdict": "met" if n_div == 0 else f"MISSED by {n_div} run(s)"})
    k, n = int(free["recovered_b"].sum()), len(free)
    targets.append({"target": "fault-free: 100 % inside the envelope after T_d", "measured": _rate(k, n),
                    "verdict": "no case" if not n else "met" if k == n else f"MISSED by {n - k} run(s)"})
    rec = faulty_feas["recovered_b"]
    k, n = int(rec.sum()), len(faulty_feas)
    frac = k / n if n else float("nan")
    need = math.ceil(TARGET_RECOVERED * n)
    targets.append({"target": f">= {100 * TARGET_RECOVERED:g} % recovered on feasible faults", "measured": _rate(k, n),
                    "verdict": "met" if n and frac >= TARGET_RECOVERED else f"MISSED by {100 * (TARGET_RECOVERED - frac):.1f} points ({need - k} case(s))"})
    k5 = int((faulty_feas["excursion_ratio"] <= TARGET_EXCURSION).sum())
    targets.append({"target": f"excursion_ratio <= {TARGET_EXCURSION:g} on feasible faults", "measured": _rate(k5, n),
                    "verdict": "met" if n and k5 == n else f"MISSED by {n - k5} case(s) (max {faulty_feas['excursion_ratio'].max():.3g})"})
    if diagnosis["available"]:
        ff_false = diagnosis["false_fault_free"]
        targets.append({"target": "no false declaration fault-free", "measured": f"{ff_false} of {diagnosis['fault_free']}",
                        "verdict": "met" if ff_false == 0 else f"MISSED by {ff_false}"})
        kj, nj = diagnosis["jammed_within"], diagnosis["jammed"]
        targets.append({"target": f"jammed joint declared within {TARGET_JAM_DECLARATION_S:g} s",
                        "measured": f"{kj} of {nj}",
                        "verdict": ("no case" if not nj else "met" if kj == nj else f"MISSED by {nj - kj} case(s)")})
        def share_target(label: str, k: int, n: int) -> dict:
            need = math.ceil(TARGET_FREE_DEAD_SHARE * n)
            return {"target": label, "measured": _rate(k, n),
                    "verdict": ("no case" if not n else "met" if k >= need else f"MISSED by {need - k} case(s)")}

        targets.append(share_target(f"stuck/outage joint declared within {TARGET_DECLARATION_S:g} s in >= "
                                    f"{100 * TARGET_FREE_DEAD_SHARE:g} % of the cases where it leaves half its envelope "
                                    f"(its max abs(e) > {OFF_TRACK:g} rad)", diagnosis["free_off_within"], diagnosis["free_off"]))
        if diagnosis["off_track_column"]:
            targets.append(share_target(f"(the same, on the causal clock) stuck/outage joint declared within {TARGET_DECLARATION_S:g} s "
                                        f"of first leaving half its envelope (abs(e) > {OFF_TRACK:g} rad), in >= "
                                        f"{100 * TARGET_FREE_DEAD_SHARE:g} % of the cases where it leaves it",
                                        diagnosis["free_left_within"], diagnosis["free_left"]))
        targets.append({"target": f"(for the record) dead/jammed joint declared within {TARGET_DECLARATION_S:g} s, any excursion",
                        "measured": f"{diagnosis['within']} of {diagnosis['dead']}", "verdict": "-"})
    k_inf = int((ran["feasible_informed_b"] & ~ran["feasible_b"] & (ran["fault_mode"] != "normal")).sum())
    targets.append({"target": "(for the record) faulty cases feasible only for the informed ORACLE", "measured": str(k_inf),
                    "verdict": "not counted as feasible (causal feasibility, docs/physics.md)"})
    return ArmsSummary(t, per_robot, per_mode, matrix, infeasible, diverged, failed, excursion, diagnosis, targets,
                       comparison, per_controller, detailed, all_cases, all_controllers)


def write_arms_summary(out: str | Path, dest: str | Path | None = None) -> Path:
    """Write ``summary.md`` of the sweep in ``out`` (to ``dest``, default ``out/report/summary.md``) atomically."""
    from ..storage import atomic_write_text

    out = Path(out)
    dest = Path(dest) if dest is not None else out / "report" / "summary.md"
    dest.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(dest, summarize_arms(out).markdown())
    return dest


__all__ = ["ArmsSummary", "summarize_arms", "write_arms_summary"]
