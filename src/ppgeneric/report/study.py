"""The report folder of a study: Markdown report, PNG figures, CSV tables, JSON summaries.

Layout of ``OUT/``::

    report.md                   the report (written last: a folder with report.md is complete)
    study.json                  run counts, wall time, settings summary
    results.json                every run's metrics and analyses (no time series)
    cases.csv                   one row per case (group, case, controller) with its headline numbers
    table_v_<case>.csv          Table V for every controller of a fault case: whole run and steady
                                window, all joints and actuated joints; the paper's claims as
                                separate rows ("paper claim") for the case the paper tabulates
    loss_of_actuation.csv       every joint that lost actuation: when, and what it did
    initial_conditions.csv      the initial-condition group
    T_d_sweep.csv               the T_d sweep
    figures/*.png               the paper's figures, on our runs

Every file is written atomically (:mod:`ppgeneric.storage`).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from .. import __version__  # noqa: E402
from ..campaigns.engine import CaseRecord  # noqa: E402
from ..campaigns.study import Entry as Case  # noqa: E402
from ..campaigns.study import (  # noqa: E402
    Plan,
    StudyAnalysis,
    controller_params,
    fault_case_label,
    varied_fields,
)
from ..controllers.registry import REGISTRY, display_name  # noqa: E402
from ..metrics import LossOfActuation, Metrics  # noqa: E402
from ..storage import atomic_write_json, atomic_write_text, to_jsonable  # noqa: E402
from .paper_claims import METRICS, PAPER_REDUCTIONS, PAPER_TABLE_V  # noqa: E402,F401
from .study_figures import (  # noqa: E402
    _COLOURS,
    fig_abs_errors,
    fig_signed_errors,
    fig_table_v,
    fig_torques,
    fig_tracking,
)


def name_of(ctrl: str) -> str:
    return display_name(ctrl)


def fmt(x: Any, digits: int = 4) -> str:
    """Numbers for tables: 4 decimals (small values in scientific notation); NaN/None as a dash."""
    if x is None:
        return "–"
    x = float(x)
    if not math.isfinite(x):
        return "–" if math.isnan(x) else ("∞" if x > 0 else "-∞")
    if x != 0 and abs(x) < 10 ** -(digits - 1):
        return f"{x:.1e}"
    if abs(x) >= 1000:
        return f"{x:.3g}"
    return f"{x:.{digits}f}"


def _csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow(["" if v is None else (f"{v:.6g}" if isinstance(v, float) else v) for v in r])
    atomic_write_text(path, buf.getvalue())


class _View:
    """Lookups over a plan and its outcomes."""

    def __init__(self, plan: Plan, outcomes: dict[str, CaseRecord]) -> None:
        self.plan = plan
        self.out = outcomes
        self.study = plan.study
        self.colour = {c: _COLOURS[k % len(_COLOURS)] for k, c in enumerate(self._controllers())}

    def _controllers(self) -> list[str]:
        seen: list[str] = []
        for c in self.plan.cases:
            if c.controller not in seen:
                seen.append(c.controller)
        return seen

    def o(self, case: Case) -> CaseRecord | None:
        return self.out.get(case.run_key)

    def ok(self, case: Case) -> bool:
        o = self.o(case)
        return o is not None and o.ran

    def m(self, case: Case) -> Metrics | None:
        o = self.o(case)
        return o.metrics if o is not None and o.ran else None

    def completed(self, case: Case) -> bool:
        m = self.m(case)
        return m is not None and m.completed

    def group_cases(self, group: str) -> dict[str, list[Case]]:
        out: dict[str, list[Case]] = {}
        for c in self.plan.cases_of(group):
            out.setdefault(c.case, []).append(c)
        return out

    def status(self, case: Case) -> str:
        o = self.o(case)
        if o is None:
            return "not run"
        if not o.ran:
            return "FAILED: " + (o.error or "").splitlines()[0]
        d = o.metrics.divergence
        return "completed" if d is None else f"DIVERGED at t = {d.t:.3f} s ({d.joint}: {d.reason})"

    def actuated(self, case: Case) -> list[str]:
        m = self.m(case)
        return list(m.actuated_joints.joints) if m else []

    def lost(self, case: Case) -> list[LossOfActuation]:
        m = self.m(case)
        return list(m.loss_of_actuation) if m else []

    def stat(self, case: Case, joints: str, window: str, metric: str) -> float:
        m = self.m(case)
        if m is None:
            return float("nan")
        return float(getattr(m.joint_set(joints).window(window), metric))

    def joint_stat(self, case: Case, joint: str, window: str, metric: str) -> float:
        m = self.m(case)
        if m is None or joint not in m.all_joints.per_joint:
            return float("nan")
        return float(getattr(m.all_joints.per_joint[joint].window(window), metric))

    def joint_names(self) -> list[str]:
        for o in self.out.values():
            if o.ran:
                return o.analysis.joint_names
        from ..scenario.assembly import build_robot

        return list(build_robot(self.study.base).joint_names)  # no run ran: the base robot's joints, every figure keeps its panels

    def fault_starts(self, fault_case: str) -> list[tuple[float, str]]:
        faults = self.plan.runs[next(c.run_key for c in self.plan.cases if c.fault_case == fault_case)].scenario.get("faults", [])
        return [(float(f["start"]), f"{f['joint']} {f['mode']}") for f in faults]


def _table_v_rows(v: _View, cases: list[Case], paper: bool) -> list[list[Any]]:
    rows = []
    for c in cases:
        m = v.m(c)
        div = m.divergence.t if m and m.divergence else None
        for joints in ("all", "actuated"):
            used = m.joint_set(joints).joints if m else []
            for window in ("whole", "steady"):
                wdef = f"0 <= t < {v.plan.horizon:g} s" if window == "whole" else f"t >= {c.steady_from:g} s"
                st = m.joint_set(joints).window(window).to_dict() if m else {}
                rows.append(["ours", c.controller, joints, " ".join(used), window, wdef] + [st.get(k, float("nan")) for k in METRICS]
                            + [st.get("samples", 0), v.status(c).split(":")[0].split(" at")[0].lower(), div])
        if paper and c.controller in PAPER_TABLE_V:
            p = PAPER_TABLE_V[c.controller]
            rows.append(["paper claim", c.controller, "all", "joint1 joint2", "not stated (steady assumed)", "", *[p[k] for k in METRICS], "", "", ""])
    return rows


TABLE_V_HEADER = ["source", "controller", "joints", "joints_used", "window", "window_definition", *METRICS, "samples", "status", "diverged_at_s"]


def table_v_markdown(v: _View, cases: list[Case], window: str, paper: bool) -> str:
    """One Markdown Table V: every controller, all joints and actuated joints (and the paper's claims)."""
    act = sorted({j for c in cases for j in v.actuated(c)})
    all_j = v.joint_names()
    act_label = "actuated joints" + (f" ({', '.join(act)})" if act and act != all_j else " (= all)")
    head = ["method", *[f"{k} all" for k in METRICS], *[f"{k} act." for k in METRICS]]
    if paper:
        head += [f"{k} paper" for k in METRICS]
    lines = [f"| {' | '.join(head)} |", "|" + "---|" * len(head)]
    for c in cases:
        row = [name_of(c.controller) + ("" if v.completed(c) else " (†)")]
        row += [fmt(v.stat(c, "all", window, k)) for k in METRICS]
        row += [fmt(v.stat(c, "actuated", window, k)) for k in METRICS]
        if paper:
            p = PAPER_TABLE_V.get(c.controller)
            row += [fmt(p[k]) if p else "" for k in METRICS]
        lines.append(f"| {' | '.join(row)} |")
    wdef = f"t ≥ {cases[0].steady_from:g} s" if window == "steady" else f"0 ≤ t < {v.plan.horizon:g} s"
    note = (f"\nTE = ‖q − q_d‖ [rad] over the joints named; window {wdef}. \"all\": both joints; \"act.\": {act_label}."
            + (" \"paper\": the paper's claimed Table V (window not stated), printed beside ours, not a target." if paper else "")
            + (" (†) diverged or failed: statistics over the samples before it stopped." if any(not (v.completed(c)) for c in cases) else ""))
    return "\n".join(lines) + "\n" + note + "\n"


# --------------------------------------------------------------------------- report sections


def _settings_section(v: _View, wall_s: float, workers: int) -> list[str]:
    from ..scenario.assembly import build

    plan, st = v.plan, v.study
    base = st.base
    L = ["## 1. Settings: identical in every run (the fair harness)", ""]
    L.append(f"Every run is the base scenario `{_rel(st.base_path)}` with only these fields replaced: "
             f"**{', '.join(varied_fields(plan))}** (checked by `ppgeneric.campaigns.study.varied_fields`; anything else differing would stop the study).")
    L.append("")
    p = base.plant.perturbation
    lim = base.plant.torque_limit
    L += [
        "| setting | value |", "|---|---|",
        f"| robot | `{base.robot.source}` ({', '.join(v.joint_names())}), gravity {base.robot.gravity:g} m/s² |",
        f"| actuator torque limit | {('none (the paper runs unsaturated)' if lim == 'none' else ('the URDF effort limits' if lim == 'urdf' else lim))} |",
        f"| plant perturbation | masses, inertias, centres of mass ±{100 * p.random_size:g} %, seed {p.seed}; viscous friction {p.viscous}, Coulomb {p.coulomb} |",
        f"| disturbance | {', '.join(_disturbance_text(d) for d in base.disturbance) or 'none'} |",
        f"| reference | {base.reference.kind}{'' if base.reference.offset is None else f', offset {base.reference.offset}'} |",
        f"| initial velocity | {base.initial.v} |",
        f"| horizon | {plan.horizon:g} s |",
        f"| control | {base.simulation.control_rate:g} Hz, zero-order hold; plant {base.simulation.integrator}, {base.simulation.substeps} substep(s) per control period |",
        f"| T_d | {base.simulation.T_d:g} s (T_d sweep: the swept value) |",
        f"| metric windows | whole run 0 ≤ t < {plan.horizon:g} s; steady window t ≥ {base.steady_from:g} s (T_d sweep: t ≥ T_d, and a common window t ≥ {max(plan.runs[next(iter(plan.runs))].params['windows']):g} s) |",
        "| tracking error | TE = ‖q − q_d‖ per sample [rad]; RMSE = √mean TE², ME = mean TE, SD = std TE, MAE = max TE (spec section 9) |",
        "| actuated joints | the joints whose actuator was never stuck or out during the run; their metrics leave the dead joints out |",
        f"| settling | a joint has settled at the first time after which \\|e\\| < {st.spec.settling_tolerance:g} rad for the rest of the run |",
        f"| runs | {len(plan.runs)} distinct runs for {len(plan.cases)} cases (identical scenarios run once), {workers} worker process(es), wall time {wall_s:.0f} s |",
        "",
    ]
    try:
        setup = build(base)
        L += ["True plant (what the controllers do not know) against the nominal model (what they use):", "",
              "| link | nominal mass [kg] | true mass [kg] | nominal CoM [m] | true CoM [m] | nominal inertia diag [kg m²] | true inertia diag [kg m²] |",
              "|---|---|---|---|---|---|---|"]
        nom, true = setup.robot.model, setup.plant.model
        for k in range(1, nom.njoints):
            a, b = nom.inertias[k], true.inertias[k]
            L.append(f"| {nom.names[k]} | {a.mass:.3f} | {b.mass:.3f} | {_v3(a.lever)} | {_v3(b.lever)} | {_v3(np.diag(a.inertia))} | {_v3(np.diag(b.inertia))} |")
        L.append("")
    except Exception as e:  # noqa: BLE001 - the table is informative only
        L += [f"(could not tabulate the perturbed plant: {e})", ""]
    L += ["Controllers (gains: the paper's for RL-PPFTC, PPC, PPFTC; RL-PPFTC's for RL-NN; tuned for FTC, CTC, PD+G with "
          "`scripts/tune_baselines.py`, see `docs/baselines.md`):", "",
          "| controller | what it is | parameters in every run |", "|---|---|---|"]
    for ctrl in v._controllers():
        params = controller_params(st, ctrl)
        ptxt = ", ".join(f"{k} = {val}" for k, val in params.items()) or "registry defaults"
        L.append(f"| {name_of(ctrl)} (`{ctrl}`) | {REGISTRY[ctrl].description} | {ptxt} |")
    L += ["", "Fault cases (the paper's Table IV and main case; faults act on the actuator, after saturation):", "",
          "| case | faults |", "|---|---|"]
    shown = []
    for c in plan.cases:
        if c.fault_case in shown:
            continue
        shown.append(c.fault_case)
        faults = plan.runs[c.run_key].scenario.get("faults", [])
        L.append(f"| `{c.fault_case}` | {fault_case_label(st, c.fault_case)}: {'; '.join(_fault_text(f) for f in faults) or 'none'} |")
    L.append("")
    if plan.notes:
        L += ["Notes: " + "; ".join(plan.notes) + ".", ""]
    return L


def _rel(p: Path) -> str:
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def _v3(x) -> str:
    return "[" + ", ".join(f"{float(a):.3g}" for a in np.ravel(x)) + "]"


def _disturbance_text(d) -> str:
    if d.kind == "paper":
        return f"the paper's d(t) = [{d.scale:g}(sin({d.omega}t) + 1), {d.scale:g}(cos({d.omega}t) + 1)] N m"
    return f"{d.kind}"


def _fault_text(f: dict) -> str:
    t = f"{f['joint']} {f['mode']} from {f['start']:g} s" + (f" to {f['end']:g} s" if f.get("end") is not None else "")
    if f["mode"] == "loe":
        t += f" (τ = {f.get('effectiveness', 1.0):g} u)"
    elif f["mode"] == "stuck":
        t += f" (τ = {f['value']:g} N m)" if f.get("value") is not None else " (τ held at u at the start)"
    elif f["mode"] == "bias":
        t += f" (+{f.get('value', 0)} N m)"
    return t


def _tloe_rows(v: _View, cases: list[Case]) -> list[list[Any]]:
    rows = []
    for c in cases:
        o = v.o(c)
        if o is None or not o.ran:
            continue
        for d in o.analysis.tloe:
            rows.append([c.group, c.case, c.controller, d["joint"], "/".join(d["modes"]), d["from"], d["applied_torque"], d["kind"],
                         d["angle_at_fault"], d["mean_angle_last"], d["min_angle_last"], d["max_angle_last"], d["final_angle"],
                         d["revolutions"], d["balance_angle_nearest"], d["gravity_balance"]["max_gravity_torque"], d["final_error"], d["behaviour"]])
    return rows


TLOE_HEADER = ["group", "case", "controller", "joint", "modes", "from_s", "applied_torque_Nm", "kind", "angle_at_fault_rad",
               "mean_angle_last_rad", "min_angle_last_rad", "max_angle_last_rad", "final_angle_rad", "revolutions",
               "gravity_balance_angle_rad", "max_gravity_torque_Nm", "final_error_rad", "behaviour"]


def _tloe_section(v: _View, tloe_csv: str) -> list[str]:
    L = ["## 4. Total loss of effectiveness: which joints lost actuation, from when, and what the arm then did", ""]
    cases = [c for c in v.plan.cases if v.lost(c)]
    if not cases:
        return L + ["No run had a stuck or dead actuator.", ""]
    L.append("A joint whose actuator is stuck or out cannot track anything: it applies its stuck torque (or none) whatever "
             "the controller commands, and moves as gravity, the disturbance and the rest of the arm let it. The metrics "
             "are therefore given twice: over all joints (the paper's TE) and over the joints that keep actuation.")
    L.append("")
    # one summary line per (fault case, joint): what every controller's run did
    by_fc: dict[tuple[str, str], list[tuple[Case, dict]]] = {}
    for c in cases:
        for d in (v.o(c).analysis.tloe if v.ok(c) else []):
            by_fc.setdefault((c.fault_case, d["joint"]), []).append((c, d))
    for (fc, joint), items in by_fc.items():
        counts = {k: sorted({name_of(c.controller) for c, d in items if d["kind"] == k}) for k in ("spins", "swings", "hangs")}
        kinds = [f"{k} under {', '.join(n)}" for k, n in counts.items() if n]
        d0 = items[0][1]
        starts = sorted({round(d["from"], 6) for _, d in items})
        L.append(f"- **`{fc}`, {joint}** ({'/'.join(d0['modes'])} from t = {', '.join(f'{s:g}' for s in starts)} s, applying "
                 f"{d0['applied_torque']:.3g} N m), {len(items)} run(s): it **{'; '.join(kinds)}**. "
                 + _tloe_summary(items))
    L += ["", f"Every run and joint: [`{tloe_csv}`]({tloe_csv}). The comparison case, per controller:", "",
          "| case | controller | joint | from [s] | applied τ [N m] | what it did | final angle [rad] | revolutions | final error [rad] |",
          "|---|---|---|---|---|---|---|---|---|"]
    for c in v.plan.cases_of("comparison"):
        o = v.o(c)
        if o is None or not o.ran:
            continue
        for d in o.analysis.tloe:
            L.append(f"| `{c.case}` | {name_of(c.controller)} | {d['joint']} | {d['from']:g} | {d['applied_torque']:.3g} | {d['behaviour']} | "
                     f"{d['final_angle']:.3f} | {d['revolutions']:.2f} | {d['final_error']:.3f} |")
    L.append("")
    return L


def _tloe_summary(items: list[tuple[Case, dict]]) -> str:
    spins = [d for _, d in items if d["kind"] == "spins"]
    swings = [d for _, d in items if d["kind"] != "spins"]
    parts = []
    if swings:
        centres = [d["centre_angle_last"] for d in swings]
        bal = [d["balance_angle_nearest"] for d in swings if d["balance_angle_nearest"] is not None]
        span = [d["max_angle_last"] - d["min_angle_last"] for d in swings]
        parts.append(f"In {len(swings)} run(s) it falls under gravity and swings (the plant has no friction) about {min(centres):.2f} to {max(centres):.2f} rad "
                     f"({min(span):.2f}–{max(span):.2f} rad peak to peak over the last seconds)"
                     + (f"; the true plant's gravity balances the applied torque plus the disturbance at {min(bal):.2f} to {max(bal):.2f} rad" if bal else "")
                     + ".")
    if spins:
        revs = [abs(d["revolutions"]) for d in spins]
        tau = spins[0]["applied_torque"] + spins[0]["disturbance_last"]
        maxg = spins[0]["gravity_balance"]["max_gravity_torque"]
        why = (f"the applied torque ({tau:.3g} N m with the disturbance) exceeds the largest gravity torque the joint can meet ({maxg:.3g} N m)"
               if abs(tau) > maxg else "gravity alone could balance the stuck torque, but the healthy joint's motion (driven by a controller "
               "that couples the joints through M0) throws it over the top")
        parts.append(f"In {len(spins)} run(s) it spins: {min(revs):.1f}–{max(revs):.1f} revolutions by the end, because {why}. "
                     "Its error in rad grows with every revolution.")
    return " ".join(parts)


def _ranking(v: _View, cases: list[Case], joints: str, metric: str) -> list[tuple[str, float]]:
    vals = [(c.controller, v.stat(c, joints, "steady", metric)) for c in cases if v.completed(c)]
    return sorted([x for x in vals if math.isfinite(x[1])], key=lambda x: x[1])


def _disagreements(v: _View) -> list[str]:
    """Plain statements of where our runs and the paper's claims differ (all computed from the runs)."""
    L: list[str] = []
    cmp_cases = v.plan.cases_of("comparison")
    by = {c.controller: c for c in cmp_cases}
    # the paper's own table
    inc = []
    for ctrl, p in PAPER_TABLE_V.items():
        implied = math.sqrt(max(p["RMSE"] ** 2 - p["ME"] ** 2, 0.0))
        if abs(implied - p["SD"]) > 0.2 * max(p["SD"], 1e-9):
            inc.append(f"{name_of(ctrl)} (RMSE {p['RMSE']}, ME {p['ME']} imply SD ≈ {implied:.4f}, printed {p['SD']})")
    if inc:
        L.append("**The paper's Table V is not self-consistent.** For any sample RMSE² = ME² + SD², which fails for "
                 + "; ".join(inc) + ". Its MAE of 0.0137 rad for RL-PPFTC also cannot include the ≈1.4 rad initial error, so it is at best a steady-window figure.")
    if cmp_cases:
        c0 = cmp_cases[0]
        lost = v.lost(c0)
        lost_txt = ", ".join(f"{d.joint} ({'/'.join(d.modes)} from {d.t_from:g} s)" for d in lost)
        parts = []
        for ctrl in PAPER_TABLE_V:
            c = by.get(ctrl)
            if c is None or not v.ok(c):
                continue
            a, b, p = v.stat(c, "all", "steady", "RMSE"), v.stat(c, "actuated", "steady", "RMSE"), PAPER_TABLE_V[ctrl]["RMSE"]
            flag = "" if v.m(c).completed else f" (diverged at {v.m(c).divergence.t:.2f} s)"
            parts.append(f"{name_of(ctrl)}{flag} {fmt(a)} over all joints and {fmt(b)} over the actuated joints (paper: {p})")
        if parts:
            L.append(f"**Magnitudes (Table V, `{c0.case}`, steady window t ≥ {c0.steady_from:g} s).** Our steady-window RMSE is "
                     + "; ".join(parts) + "."
                     + (f" Over all joints every controller is dominated by {lost_txt}, which has lost actuation and cannot track: "
                        "the paper's small all-joint numbers are not what this plant does under that fault." if lost else ""))
        # ranking
        rank = _ranking(v, cmp_cases, "actuated", "RMSE")
        if rank:
            paper_set = [x for x in rank if x[0] in PAPER_TABLE_V]
            pos = [x[0] for x in paper_set].index("rl_ppftc") + 1 if any(x[0] == "rl_ppftc" for x in paper_set) else None
            order = " < ".join(f"{name_of(k)} {fmt(x)}" for k, x in rank)
            verdict = ("This agrees with the paper's ranking among its four methods." if pos == 1
                       else f"This **disagrees** with the paper: among the paper's four methods RL-PPFTC ranks {pos} of {len(paper_set)}.")
            if rank[0][0] != "rl_ppftc":
                verdict += f" The best controller overall is {name_of(rank[0][0])}" + (", a plain baseline the paper does not show." if rank[0][0] in ("ctc", "pdg") else ".")
            dropped = [name_of(c.controller) for c in cmp_cases if not (v.completed(c))]
            if dropped:
                verdict += f" Not ranked because the run diverged or failed: {', '.join(dropped)} (see the failures section)."
            L.append(f"**Ranking by steady-window RMSE over the actuated joints:** {order}. {verdict}")
        # claimed reductions
        rl = by.get("rl_ppftc")
        if rl is not None and v.ok(rl):
            red = []
            for ctrl in ("ppftc", "ppc", "ftc"):
                c = by.get(ctrl)
                if c is None or not v.ok(c):
                    continue
                vals = []
                for k in ("RMSE", "ME", "SD", "MAE"):
                    a, b = v.stat(rl, "actuated", "steady", k), v.stat(c, "actuated", "steady", k)
                    vals.append(f"{k} {100 * (1 - a / b):+.0f} %" if b > 0 and math.isfinite(a) and math.isfinite(b) else f"{k} –")
                flag = "" if v.m(c).completed else f" (diverged at {v.m(c).divergence.t:.2f} s: statistics before it)"
                red.append(f"vs {name_of(ctrl)}{flag}: " + ", ".join(vals))
            if red:
                L.append("**Claimed improvements.** The paper claims RL-PPFTC reduces RMSE by 81–85 %, ME by 50–68 %, MAE by 85–88 % and SD "
                         "by more than 97 % against PPFTC, PPC and FTC. Ours (actuated joints, steady window; positive = RL-PPFTC better): "
                         + "; ".join(red) + ".")
    # fault cases: bounded and converging within T_d?
    f_cases = v.plan.cases_of("faults") + v.plan.cases_of("comparison")
    rl_cases = [c for c in f_cases if c.controller == "rl_ppftc" and v.ok(c)]
    bad = []
    for c in rl_cases:
        for d in v.o(c).analysis.tloe:
            bad.append(f"`{c.case}`: {d['joint']} {d['kind']} (steady-window RMSE {fmt(v.joint_stat(c, d['joint'], 'steady', 'RMSE'))} rad)")
    if bad:
        L.append("**Fault cases (Fig. 7).** The paper says that under every fault case \"the errors remain bounded and converge within the "
                 "predefined time\". Ours: the stuck joint does not converge under any controller; RL-PPFTC: " + "; ".join(dict.fromkeys(bad)) + ".")
    viol = []
    for c in rl_cases:
        env = v.m(c).envelope
        if env is not None:
            for j, d in env.steady.per_joint.items():
                if d.samples_outside:
                    viol.append(f"`{c.case}` {j} ({d.samples_outside} samples from t = {d.first_time:.2f} s, up to {d.max_ratio:.3g}× the bound)")
    if rl_cases:
        L.append("**Prescribed envelope.** RL-PPFTC's error leaves its own envelope ±tan ℵ(t) in the steady window: "
                 + ("; ".join(viol) if viol else "never") + ". A dead joint's error cannot be held inside any envelope.")
    # RL-NN exceeds the bound, RL-PPFTC does not (paper's Fig. 7 text)
    nn = [c for c in f_cases if c.controller == "rl_nn" and v.ok(c)]
    if nn:
        act_out = []
        for c in nn + rl_cases:
            o = v.o(c)
            act = v.actuated(c)
            secs = sum(o.analysis.outside_reference_envelope[j]["seconds"] for j in act)
            act_out.append((c.controller, c.case, secs))
        nn_out = sum(x[2] for x in act_out if x[0] == "rl_nn" and x[1] != "no_fault")
        verdict = ("RL-NN does leave the envelope in the fault cases, as the paper says." if nn_out > 0
                   else "RL-NN's actuated joints **never** leave it: the paper's claim is not reproduced (the steady envelope tan ℵ∞ is about 1 rad, far looser than any of these errors).")
        L.append("**RL-NN and the envelope (Fig. 7).** The paper says RL-NN's error exceeds the prescribed bounds in the fault cases while RL-PPFTC's "
                 "stays inside. Time the actuated joints spend outside the predefined-time envelope tan ℵ(t) (the run's T_d): "
                 + ", ".join(f"{name_of(k)} `{c}` {x:.2f} s" for k, c, x in act_out) + ". " + verdict)
    # severity ordering
    sev = [c for c in v.plan.cases_of("faults") if c.controller == "rl_ppftc" and v.ok(c)]
    if len(sev) >= 2:
        jn = v.joint_names()[0]
        peaks = [v.joint_stat(c, jn, "steady", "MAE") for c in sev]
        faulty = [(c, x) for c, x in zip(sev, peaks) if v.lost(c) or v.plan.runs[c.run_key].scenario.get("faults")]
        grows = len(faulty) >= 2 and all(b >= a for (_, a), (_, b) in zip(faulty, faulty[1:]))
        L.append(f"**Fault severity.** The paper says peak errors grow from fault 0 to fault 2. RL-PPFTC's largest |e| of {jn} (actuated in every case) "
                 "in the steady window: " + ", ".join(f"`{c.case}` {fmt(x)} rad" for c, x in zip(sev, peaks)) + ". "
                 + ("" if len(faulty) < 2 else ("It grows with severity in the order listed: agrees (for the actuated joint)." if grows
                                                else "It does **not** grow in the order listed.")))
    # T_d trade-off
    td = [c for c in v.plan.cases_of("T_d_sweep") if c.controller == "rl_ppftc" and v.ok(c)]
    if len(td) >= 2:
        jn = v.joint_names()[0]
        reach = [v.o(c).analysis.transient[jn]["reach_time"] for c in td]
        ov = [v.o(c).analysis.transient[jn]["overshoot_pre_fault"] for c in td]
        ratio = max(v.o(c).analysis.outside_reference_envelope[jn]["max_ratio"] for c in td)
        tol = v.study.spec.settling_tolerance

        def trend(xs: list, what: str, claim_increasing: bool) -> str:
            if any(x is None for x in xs):
                return f"{what}: not defined for every T_d."
            spread = max(xs) - min(xs)
            if spread <= 0.05 * max(abs(max(xs)), 1e-9):
                return f"{what} barely changes with T_d (spread {spread:.3g}): the claimed trade-off is not visible."
            inc = all(b >= a - 1e-12 for a, b in zip(xs, xs[1:]))
            dec = all(b <= a + 1e-12 for a, b in zip(xs, xs[1:]))
            if (inc and claim_increasing) or (dec and not claim_increasing):
                return f"{what} {'grows' if claim_increasing else 'falls'} with T_d: agrees."
            return f"{what} is **not** {'increasing' if claim_increasing else 'decreasing'} in T_d: disagrees."

        L.append(f"**T_d trade-off (Fig. 5).** The paper says a smaller T_d converges faster with a larger overshoot. RL-PPFTC, {jn}: first time |e| < {tol:g} rad "
                 + ", ".join(f"T_d = {c.T_d:g} s: {fmt(s, 3) if s is not None else 'never'}" for c, s in zip(td, reach))
                 + " s; overshoot before the first fault " + ", ".join(f"{fmt(x, 3)}" for x in ov) + " rad. "
                 + trend(reach, "Convergence time", True) + " " + trend(ov, "Overshoot", False)
                 + f" Over all these runs |e| of {jn} never exceeds {100 * ratio:.0f} % of the envelope tan ℵ(t): with the paper's gains the error "
                 "converges long before T_d and the envelope, the only place T_d enters, never binds.")
    ic = [c for c in v.plan.cases_of("initial_conditions") if c.controller == "rl_ppftc" and v.ok(c)]
    if len(ic) >= 2:
        s0 = v.o(ic[0]).analysis.series
        late = s0["t"] >= 1.0
        diff = max(float(np.max(np.abs(v.o(c).analysis.series["error"][late] - s0["error"][late]))) if np.any(late) and len(v.o(c).analysis.series["t"]) == len(s0["t"]) else float("nan")
                   for c in ic[1:])
        L.append(f"**Initial conditions and transient peaks (Fig. 4).** From t = 1 s on, RL-PPFTC's errors from the {len(ic)} initial conditions differ by at most {fmt(diff)} rad: "
                 "the initial condition only shapes the first fraction of a second, so the paper's claim that larger initial deviations give higher "
                 "transient peaks is true only of the initial error itself (which is the peak).")
    if ic:
        L.append("**Initial conditions (Figs. 3–4).** The paper says RL-PPFTC tracks accurately from every initial condition. Ours, steady-window RMSE over "
                 "all joints / actuated joints: " + ", ".join(f"{c.label}: {fmt(v.stat(c, 'all', 'steady', 'RMSE'))} / {fmt(v.stat(c, 'actuated', 'steady', 'RMSE'))}" for c in ic)
                 + (" — the joint that lost actuation does not track from any of them." if any(v.lost(c) for c in ic) else "."))
    # unsaturated commands
    if cmp_cases:
        peaks = [(c.controller, max(v.o(c).analysis.peak_command.values())) for c in cmp_cases if v.ok(c)]
        if peaks:
            L.append("**Torque.** The paper's runs (and this study's base scenario) are unsaturated. The largest commanded |u| in the comparison: "
                     + ", ".join(f"{name_of(k)} {x:.3g} N m" for k, x in peaks)
                     + "; gravity needs about 60 N m. Real actuators would saturate (see `scenarios/paper_2dof_limited.toml`).")
    return L


# --------------------------------------------------------------------------- the report


def write_report(out_dir: str | Path, plan: Plan, outcomes: dict[str, CaseRecord], wall_s: float = 0.0, workers: int = 1,
                 command: str | None = None) -> Path:
    """Write the whole report folder; returns the path of ``report.md``."""
    out = Path(out_dir)
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    v = _View(plan, outcomes)
    st = plan.study
    failed = [k for k, o in outcomes.items() if not o.ran]
    diverged = [k for k, o in outcomes.items() if o.ran and not o.metrics.completed]
    L: list[str] = [f"# {st.name}: the paper's comparative study on our plant", ""]
    if st.spec.description:
        L += [st.spec.description + ".", ""]
    L += [f"Generated by `{command or 'ppgeneric study ' + _rel(st.path)}` with ppgeneric {__version__}: {len(plan.runs)} runs "
          f"({len(failed)} failed, {len(diverged)} diverged), {wall_s:.0f} s wall time on {workers} worker(s). "
          "Everything below is computed from these runs; the paper's numbers appear only where labelled as its claims.", ""]
    L += _settings_section(v, wall_s, workers)

    # ---- Table V
    sec = 2
    cmp_groups = v.group_cases("comparison")
    table_files: dict[str, str] = {}
    tables_for: list[tuple[str, str, list[Case]]] = []
    for name, cases in cmp_groups.items():
        tables_for.append(("comparison", name, cases))
    for name, cases in v.group_cases("faults").items():
        tables_for.append(("faults", name, cases))
    for group, name, cases in tables_for:
        fname = f"table_v_{name}.csv" if name not in table_files else f"table_v_{group}_{name}.csv"
        table_files[f"{group}/{name}"] = fname
        _csv(out / fname, TABLE_V_HEADER, _table_v_rows(v, cases, paper=(group == "comparison")))
    L += [f"## {sec}. Table V: every controller on the comparison case", ""]
    for name, cases in cmp_groups.items():
        c0 = cases[0]
        f11, f12 = "figures/fig11_errors_comparison.png", "figures/fig12_table_v.png"
        fig_abs_errors(out / f11, v, [(f"{c0.case}, q(0) = {_vec(c0.q0)}", cases)], f"Fig. 11: tracking errors of every controller, {c0.label}")
        fig_table_v(out / f12, v, cases, f"Fig. 12 / Table V: steady window t ≥ {c0.steady_from:g} s, {c0.label}")
        L += [f"Case `{name}`: {c0.label}, q(0) = {_vec(c0.q0)}, v(0) = 0. "
              f"Lost actuation: {', '.join(d.joint + ' from ' + format(d.t_from, 'g') + ' s' for d in v.lost(c0)) or 'none'}.", "",
              f"### Steady window (t ≥ {c0.steady_from:g} s)", "", table_v_markdown(v, cases, "steady", paper=True),
              "### Whole run", "", table_v_markdown(v, cases, "whole", paper=False),
              f"CSV: [`{table_files['comparison/' + name]}`]({table_files['comparison/' + name]}).", "",
              f"![Fig. 11]({f11})", "", f"![Fig. 12]({f12})", ""]
    # ---- fault cases
    sec += 1
    f_groups = v.group_cases("faults")
    if f_groups:
        L += [f"## {sec}. Fault cases (Table IV; Figs. 7–8)", ""]
        rows = [(f"{name}", cases) for name, cases in f_groups.items()]
        for name, cases in cmp_groups.items():
            if name not in f_groups:
                rows.append((name, cases))
        f7, f8 = "figures/fig07_errors_fault_cases.png", "figures/fig08_torques_fault_cases.png"
        fig_abs_errors(out / f7, v, rows, "Fig. 7: tracking errors under each fault case")
        first = st.spec.faults.controllers[0] if st.spec.faults and st.spec.faults.controllers else st.spec.controllers[0]
        trows = [(name, next(c for c in cases if c.controller == first)) for name, cases in rows if any(c.controller == first for c in cases)]
        fig_torques(out / f8, v, trows, f"Fig. 8: commanded and applied torques of {name_of(first)} under each fault case")
        for name, cases in f_groups.items():
            L += [f"### `{name}`: {cases[0].label}", "", table_v_markdown(v, cases, "steady", paper=False),
                  f"Whole run and steady window, all and actuated joints: [`{table_files['faults/' + name]}`]({table_files['faults/' + name]}).", ""]
        L += [f"![Fig. 7]({f7})", "", f"![Fig. 8]({f8})", ""]
    # ---- TLOE
    sec += 1
    tloe_csv = "loss_of_actuation.csv"
    _csv(out / tloe_csv, TLOE_HEADER, _tloe_rows(v, plan.cases))
    L += [s.replace("## 4.", f"## {sec}.", 1) for s in _tloe_section(v, tloe_csv)]
    # ---- initial conditions
    ic = v.group_cases("initial_conditions")
    if ic:
        sec += 1
        L += [f"## {sec}. Initial conditions (Figs. 3–4)", ""]
        first = st.spec.initial_conditions.controllers[0] if st.spec.initial_conditions.controllers else st.spec.controllers[0]
        lines = [(cases[0].label, next(c for c in cases if c.controller == first)) for cases in ic.values() if any(c.controller == first for c in cases)]
        f3, f4, f4b = "figures/fig03_tracking_initial_conditions.png", "figures/fig04_errors_initial_conditions.png", "figures/fig04b_errors_initial_conditions_all.png"
        fig_tracking(out / f3, v, lines, f"Fig. 3: {name_of(first)} tracking from each initial condition ({ic[next(iter(ic))][0].fault_case} faults)")
        fig_signed_errors(out / f4, v, [(name_of(first), lines)], f"Fig. 4: {name_of(first)} tracking errors from each initial condition")
        fig_abs_errors(out / f4b, v, [(cases[0].label, cases) for cases in ic.values()], "Tracking errors of every controller from each initial condition")
        header = ["case", "q0", "controller", "status", "whole_RMSE_all", "steady_RMSE_all", "steady_RMSE_actuated", "steady_MAE_actuated"]
        jn = v.joint_names()
        header += [f"settling_time_{j}_s" for j in jn] + [f"overshoot_{j}_rad" for j in jn]
        rows_csv, md = [], ["| q(0) | controller | whole RMSE all | steady RMSE all | steady RMSE act. | steady MAE act. | " + " | ".join(f"settling {j} [s]" for j in jn) + " |",
                            "|---|---|---|---|---|---|" + "---|" * len(jn)]
        for name, cases in ic.items():
            for c in cases:
                o = v.o(c)
                tr = o.analysis.transient if o is not None and o.ran else {}
                settle = [tr.get(j, {}).get("settling_time") for j in jn]
                over = [tr.get(j, {}).get("overshoot") for j in jn]
                vals = [v.stat(c, "all", "whole", "RMSE"), v.stat(c, "all", "steady", "RMSE"), v.stat(c, "actuated", "steady", "RMSE"), v.stat(c, "actuated", "steady", "MAE")]
                rows_csv.append([name, _vec(c.q0), c.controller, v.status(c)] + vals + settle + over)
                md.append(f"| {_vec(c.q0)} | {name_of(c.controller)} | " + " | ".join(fmt(x) for x in vals) + " | "
                          + " | ".join("never" if (s is None and tr) else fmt(s, 3) for s in settle) + " |")
        _csv(out / "initial_conditions.csv", header, rows_csv)
        L += md + ["", f"\"never\": not settled to {st.spec.settling_tolerance:g} rad by the end. CSV: [`initial_conditions.csv`](initial_conditions.csv).", "",
                   f"![Fig. 3]({f3})", "", f"![Fig. 4]({f4})", "", f"![errors from each initial condition]({f4b})", ""]
    # ---- T_d sweep
    td = v.group_cases("T_d_sweep")
    if td:
        sec += 1
        L += [f"## {sec}. Prescribed time T_d (Fig. 5)", ""]
        ctrls = []
        for cases in td.values():
            for c in cases:
                if c.controller not in ctrls:
                    ctrls.append(c.controller)
        cols = [(name_of(k), [(f"T_d = {c.T_d:g} s", c) for cases in td.values() for c in cases if c.controller == k]) for k in ctrls]
        f5, f5b = "figures/fig05_errors_T_d_sweep.png", "figures/fig05b_errors_T_d_sweep_all.png"
        fig_signed_errors(out / f5, v, cols, "Fig. 5: tracking errors for each prescribed time T_d")
        fig_abs_errors(out / f5b, v, [(cases[0].label, cases) for cases in td.values()], "Tracking errors for each T_d (dashed: t = T_d)")
        common = max(c.T_d for cases in td.values() for c in cases)
        jn = v.joint_names()
        header = ["T_d_s", "controller", "status", "steady_from_s", "steady_RMSE_all", "steady_RMSE_actuated", f"common_window_RMSE_actuated_t>={common:g}s"]
        header += [f"settling_time_{j}_s" for j in jn] + [f"overshoot_{j}_rad" for j in jn] + [f"outside_own_envelope_{j}_samples_steady" for j in jn]
        rows_csv = []
        md = ["| T_d [s] | controller | steady RMSE all (t ≥ T_d) | steady RMSE act. (t ≥ T_d) | RMSE act. t ≥ " + f"{common:g} s | "
              + " | ".join(f"settling {j} [s]" for j in jn) + " | " + " | ".join(f"overshoot {j} [rad]" for j in jn) + " |",
              "|---|---|---|---|---|" + "---|" * (2 * len(jn))]
        for cases in td.values():
            for c in cases:
                o = v.o(c)
                ok = o is not None and o.ran
                tr = o.analysis.transient if ok else {}
                cw = o.analysis.windows.get(f"{common:g}", {}).get("actuated", {}).get("RMSE", float("nan")) if ok else float("nan")
                env = o.metrics.envelope.steady.per_joint if ok and o.metrics.envelope is not None else {}
                settle = [tr.get(j, {}).get("settling_time") for j in jn]
                over = [tr.get(j, {}).get("overshoot") for j in jn]
                rows_csv.append([c.T_d, c.controller, v.status(c), c.steady_from, v.stat(c, "all", "steady", "RMSE"), v.stat(c, "actuated", "steady", "RMSE"), cw]
                                + settle + over + [env[j].samples_outside if j in env else None for j in jn])
                md.append(f"| {c.T_d:g} | {name_of(c.controller)} | {fmt(v.stat(c, 'all', 'steady', 'RMSE'))} | {fmt(v.stat(c, 'actuated', 'steady', 'RMSE'))} | {fmt(cw)} | "
                          + " | ".join("never" if (s is None and tr) else fmt(s, 3) for s in settle) + " | " + " | ".join(fmt(x, 3) for x in over) + " |")
        _csv(out / "T_d_sweep.csv", header, rows_csv)
        L += md + ["", f"The steady window of each run starts at its own T_d; the common window t ≥ {common:g} s compares them on equal terms. "
                   "CSV: [`T_d_sweep.csv`](T_d_sweep.csv).", "", f"![Fig. 5]({f5})", "", f"![errors for each T_d]({f5b})", ""]
    # ---- disagreements
    sec += 1
    L += [f"## {sec}. Where our results disagree with the paper", ""]
    L += [f"- {s}" for s in _disagreements(v)] + [""]
    # ---- failures
    sec += 1
    L += [f"## {sec}. Failed and diverged runs", ""]
    bad_cases = [c for c in plan.cases if v.status(c) != "completed"]
    if not bad_cases:
        L += ["None: every run completed.", ""]
    else:
        L += ["| group | case | controller | status |", "|---|---|---|---|"]
        L += [f"| {c.group} | {c.case} | {name_of(c.controller)} | {v.status(c)} |" for c in bad_cases] + [""]
    # ---- run times
    sec += 1
    L += [f"## {sec}. Run times", "",
          "CPU time of the simulation and analysis in the worker (wall times on a shared machine vary with its load; the study's wall time is above).", "",
          "| controller | runs | mean CPU time per run [s] | CPU time per simulated second [s] | mean wall time per run [s] |", "|---|---|---|---|---|"]
    for ctrl in v._controllers():
        os_ = [outcomes[k] for k in {c.run_key for c in plan.cases if c.controller == ctrl} if k in outcomes]
        if not os_:
            continue
        sim = sum(o.metrics.simulated_time for o in os_ if o.ran)
        cpu = sum(o.cpu_time_s for o in os_ if o.ran)
        L.append(f"| {name_of(ctrl)} | {len(os_)} | {np.mean([o.cpu_time_s for o in os_]):.2f} | {cpu / sim if sim > 0 else float('nan'):.3f} | "
                 f"{np.mean([o.wall_time_s for o in os_]):.2f} |")
    L.append("")
    # ---- cases.csv, results.json, study.json
    jn = v.joint_names()
    _csv(out / "cases.csv",
         ["group", "case", "label", "controller", "fault_case", "q0", "T_d_s", "steady_from_s", "status", "lost_actuation", "wall_s",
          "whole_RMSE_all", "steady_RMSE_all", "whole_RMSE_actuated", "steady_RMSE_actuated"] + [f"peak_command_{j}_Nm" for j in jn],
         [[c.group, c.case, c.label, c.controller, c.fault_case, _vec(c.q0), c.T_d, c.steady_from, v.status(c),
           " ".join(d.joint for d in v.lost(c)), v.o(c).wall_time_s if v.o(c) else None,
           v.stat(c, "all", "whole", "RMSE"), v.stat(c, "all", "steady", "RMSE"), v.stat(c, "actuated", "whole", "RMSE"), v.stat(c, "actuated", "steady", "RMSE")]
          + [v.o(c).analysis.peak_command.get(j) if v.ok(c) else None for j in jn] for c in plan.cases])
    _write_compact_json(out / "results.json", {
        "study": st.name,
        "runs": {k: {"scenario": plan.runs[k].scenario["name"], "ok": o.ran, "error": None if o.ran else "\n".join(x for x in (o.error, o.traceback) if x), "wall_s": o.wall_time_s, "cpu_s": o.cpu_time_s, "metrics": _trim(o.metrics),
                     "windows": o.analysis.windows if o.ran else {}, **(o.analysis.to_dict() if o.ran else StudyAnalysis().to_dict())}
                 for k, o in outcomes.items()},
        "cases": [{"group": c.group, "case": c.case, "controller": c.controller, "run": c.run_key} for c in plan.cases],
    })
    atomic_write_json(out / "study.json", {
        "study": st.name, "command": command, "ppgeneric_version": __version__, "runs": len(plan.runs), "cases": len(plan.cases),
        "failed": len(failed), "diverged": len(diverged), "wall_s": wall_s, "workers": workers, "horizon": plan.horizon,
        "varied_fields": varied_fields(plan), "notes": plan.notes,
    })
    sec += 1
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file() and not p.name.startswith(".") and p.name != "report.md")
    L += [f"## {sec}. Files", ""] + [f"- [`{f}`]({f})" for f in files] + [""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(L))
    return path


def _vec(q) -> str:
    return "[" + ", ".join(f"{x:g}" for x in q) + "]"


def _trim(metrics: Metrics | None) -> dict | None:
    """Metrics without the controller's gains (the report's settings list them)."""
    if metrics is None:
        return None
    m = metrics.to_dict()
    m["controller_report"] = {k: v for k, v in (m.get("controller_report") or {}).items() if k != "gains"}
    return m


def _write_compact_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(to_jsonable(obj), separators=(",", ":"), allow_nan=False) + "\n")


__all__ = ["PAPER_TABLE_V", "TABLE_V_HEADER", "fmt", "table_v_markdown", "write_report"]
