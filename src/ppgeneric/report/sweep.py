"""A sweep's table and summary report, rebuilt from its case files.

``results.csv``: one row per case of the sweep (in run order), with the case's
axis values, status, error, the flat Table V metrics of
:func:`ppgeneric.campaigns.sweep.summarize`, success and wall time
(``pandas.read_csv(OUT / "results.csv")``).

``report/``: ``report.md`` (counts, success definition, tables of steady RMSE
and success rate per controller and fault mode), ``rmse_box.png`` (steady
RMSE per controller, one panel per fault class), ``success_rate.png``
(controller x fault mode), the worst cases and every failed case with the
command that reruns it alone (their scenarios copied to ``report/cases/`` so
that the report stays runnable when ``cases/`` is not kept).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from ..campaigns.engine import ASSESSMENT_FIELDS
from ..campaigns.sweep_folder import case_dir, store_of, write_case_toml
from ..storage import atomic_path, atomic_write_text

AXES = ["robot", "controller", "controller_kind", "fault_mode", "fault_class", "fault_joint", "fault_level", "fault_start", "T_d", "initial", "sample",
        "perturbation_seed", "perturbation_size", "disturbance_seed", "intermittent_seed"]
FAULT_CLASS_ORDER = ["none", "PLOE", "TLOE", "base"]


def _num(x):
    """JSON's non-finite strings back to floats."""
    if x == "NaN":
        return np.nan
    if x == "Infinity":
        return np.inf
    if x == "-Infinity":
        return -np.inf
    return x


def build_table(out: str | os.PathLike, write: bool = True) -> pd.DataFrame:
    """One row per case of the sweep in ``out`` (from ``sweep.json`` and the case records); written to ``results.csv``.

    The assessment columns (:data:`~ppgeneric.campaigns.engine.ASSESSMENT_FIELDS`) are
    always there, empty for cases where no assessor computed them.
    """
    out = Path(out)
    meta = json.loads((out / "sweep.json").read_text())
    store = store_of(out)
    rows = []
    for order, c in enumerate(meta["cases"]):
        rec = store.read(c["id"])  # refuses an id that is not a case id (a tampered sweep.json)
        row = {"case_id": c["id"], "order": order, **{k: c["axes"].get(k) for k in AXES}}
        if rec is None:
            row["status"] = "missing"
        else:
            row["status"] = rec.status
            row["error"] = " ".join(x.strip() for x in rec.error.splitlines()) if rec.error else None
            row.update({k: _num(v) for k, v in rec.summary.items()})
            row.update(rec.assessment())
            row["wall_time_s"] = rec.wall_time_s
            row["reruns"] = rec.reruns  # times the case was started again after its worker died
            row["ppgeneric_version"] = rec.ppgeneric_version
            row["source_revision"] = rec.extra.get("source_revision")
            row["session"] = rec.extra.get("session")
            row["finished_at"] = rec.finished_at
            row["case_file"] = f"cases/{c['id']}.toml" if rec.extra.get("case_toml") else None
        rows.append(row)
    table = pd.DataFrame(rows)
    for k in ASSESSMENT_FIELDS:
        if k not in table:
            table[k] = None
    if write:
        with atomic_path(out / "results.csv") as tmp:
            table.to_csv(tmp, index=False)
    return table


# --------------------------------------------------------------------------- report


def _fault_label(row) -> str:
    if row["fault_mode"] in ("normal", "base"):
        return str(row["fault_mode"])
    return f"{row['fault_mode']}@{row['fault_joint']}"


def _md_table(df: pd.DataFrame, floatfmt: str = "{:.4g}") -> str:
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join([df.index.name or ""] + cols) + " |", "|" + "---|" * (len(cols) + 1)]
    for idx, r in df.iterrows():
        cells = []
        for v in r.values:
            if isinstance(v, (float, np.floating)):
                cells.append("" if np.isnan(v) else floatfmt.format(v))
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join([str(idx)] + cells) + " |")
    return "\n".join(lines)


def _rel(path: Path) -> str:
    """``path`` relative to the current folder when it is under it (commands people copy), else absolute."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path.resolve())


def _box_plot(ran: pd.DataFrame, controllers: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    classes = [c for c in FAULT_CLASS_ORDER if c in set(ran["fault_class"])]
    fig, axes = plt.subplots(1, len(classes), figsize=(4.2 * len(classes) + 1, 4.2), sharey=True, squeeze=False)
    for ax, fc in zip(axes[0], classes):
        sub = ran[ran["fault_class"] == fc]
        data = [sub.loc[sub["controller"] == c, "steady_RMSE"].dropna().to_numpy() for c in controllers]
        pos = [i for i, d in enumerate(data) if d.size]
        if pos:
            ax.boxplot([data[i] for i in pos], positions=pos, widths=0.6, showfliers=True, flierprops={"markersize": 3})
            rng = np.random.default_rng(0)
            for i in pos:
                ax.plot(i + rng.uniform(-0.18, 0.18, data[i].size), data[i], ".", ms=2.5, alpha=0.5, color="tab:blue")
        ax.set_xticks(range(len(controllers)), controllers, rotation=45, ha="right")
        ax.set_xlim(-0.6, len(controllers) - 0.4)
        ax.set_title(f"fault class: {fc}  ({len(sub)} runs)")
        ax.set_yscale("log")
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[0][0].set_ylabel("steady-window RMSE of ||e|| [rad]")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _success_plot(panels: list[tuple[pd.DataFrame, str]], path: Path) -> None:
    """Heat maps of success rates [%] (controller x fault), one panel per ``(rate, title)``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, cols = panels[0][0].shape
    fig, axes = plt.subplots(1, len(panels), figsize=(len(panels) * (0.75 * cols + 2.5) + 1, 0.42 * rows + 2.2), squeeze=False)
    im = None
    for k, (ax, (rate, title)) in enumerate(zip(axes[0], panels)):
        im = ax.imshow(rate.to_numpy(dtype=float), vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
        ax.set_xticks(range(rate.shape[1]), rate.columns, rotation=45, ha="right")
        ax.set_yticks(range(rate.shape[0]), rate.index if k == 0 else [""] * rate.shape[0])
        for i in range(rate.shape[0]):
            for j in range(rate.shape[1]):
                v = rate.iat[i, j]
                if np.isfinite(v):
                    ax.text(j, i, f"{v:.0f}", ha="center", va="center", fontsize=7)
        ax.set_title(title, fontsize=9)
    fig.colorbar(im, ax=list(axes[0]), label="success rate [%]", shrink=0.8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight")
    plt.close(fig)


def _rerun(out: Path, report_dir: Path, case_id: str) -> str:
    """Copy a case's scenario next to the report and return the command that reruns it."""
    rec = store_of(out).read(case_id)
    if rec is None or "scenario" not in rec.extra:
        return ""
    target = report_dir / "cases" / f"{case_id}.toml"
    try:
        write_case_toml(target, rec.extra["scenario"], rec.extra["base_dir"], f"ppgeneric sweep case {case_id}: {json.dumps(rec.labels)}")
    except Exception:  # noqa: BLE001 - e.g. a URDF moved away since the sweep: point at the original copy
        target = case_dir(out) / f"{case_id}.toml"
    return f"ppgeneric run {_rel(target)}"


def _bound_origin(meta: dict) -> str:
    success = (meta.get("sweep") or {}).get("success") or {}
    if success.get("bound") is not None:
        return "the sweep's [success] bound"
    return f"tan(aleph_inf) with the sweep's [success] aleph_inf = {success.get('aleph_inf', 0.78):g} rad"


def _is_true(x) -> bool | None:
    """``True``/``False`` of a table cell (``None`` when not assessed)."""
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return None
    if isinstance(x, str):
        return x.strip().lower() == "true"
    return bool(x)


def _feasibility_section(ran: pd.DataFrame, controllers: list[str]) -> list[str]:
    """Success rates split into feasible and infeasible cases, when an assessor filled the ``feasible`` column.

    ``feasible`` is the causal verdict (the ORACLE told each fault a detection delay late);
    cases only the informed ORACLE (``feasible_informed``, told at once) survives get their own column.
    """
    if "feasible" not in ran or not ran["feasible"].notna().any():
        return []
    causal = ran["feasible"].map(_is_true)
    informed = ran["feasible_informed"].map(_is_true) if "feasible_informed" in ran else pd.Series([None] * len(ran), index=ran.index)

    def kind_of(c, i):
        if c is None:
            return "not assessed"
        if c:
            return "feasible"
        return "informed only" if i else "infeasible"

    kind = pd.Series([kind_of(c, i) for c, i in zip(causal, informed)], index=ran.index)
    sub = ran.assign(feasibility=kind)
    cols = [c for c in ("feasible", "informed only", "infeasible", "not assessed") if c in set(kind)]
    rate = sub.pivot_table(index="controller", columns="feasibility", values="success",
                           aggfunc=lambda s: 100.0 * np.mean(s.astype(bool))).reindex(index=controllers, columns=cols)
    n = sub.pivot_table(index="controller", columns="feasibility", values="case_id", aggfunc="count").reindex(index=controllers, columns=cols)
    for c in cols:
        rate[f"{c} runs"] = n[c].fillna(0).astype(int)
    rate.index.name = "controller"
    n_inf_only = int((kind == "informed only").sum())
    return ["## Feasible and infeasible cases", "",
            f"{int((kind == 'feasible').sum())} case(s) assessed feasible, {int((kind == 'infeasible').sum()) + n_inf_only} infeasible "
            f"(the `feasible` column of `results.csv`: whether the task can be done at all within the plant's limits by the ORACLE "
            f"told each fault a detection delay after its start, docs/physics.md); {n_inf_only} of the infeasible ones are feasible "
            "for the informed ORACLE told each fault at once (`feasible_informed`; column `informed only`). "
            "Success rate [%] per controller, feasible and infeasible cases apart:", "", _md_table(rate, "{:.0f}"), ""]


#: The task-space columns of results.csv (:mod:`ppgeneric.campaigns.task_columns`) the report shows.
TASK_COLUMNS = ("task_steady_position_RMSE", "task_steady_orientation_RMSE", "task_post_fault_position_RMSE",
                "task_post_fault_orientation_RMSE", "recovered_task", "task_lost_directions")


def _task_section(ran: pd.DataFrame, controllers: list[str]) -> list[str]:
    """Task-space error per controller and fault, when the cases have a task-space reference (issue 19).

    Empty when no case has the task columns (a joint-space reference has none of them).
    """
    if "task_steady_position_RMSE" not in ran or not ran["task_steady_position_RMSE"].notna().any():
        return []
    sub = ran[ran["task_steady_position_RMSE"].notna()].copy()
    faults = list(dict.fromkeys(sub["fault"]))

    def pivot(col: str, scale: float, agg="median") -> pd.DataFrame:
        v = pd.to_numeric(sub[col], errors="coerce") * scale
        t = sub.assign(_v=v).pivot_table(index="controller", columns="fault", values="_v", aggfunc=agg)
        t = t.reindex(index=[c for c in controllers if c in set(sub["controller"])], columns=faults)
        t.index.name = "controller"
        return t

    lines = ["## Task-space error", "",
             f"{len(sub)} case(s) with a task-space reference. Position error of the task frame [mm], median over the cases "
             "of each controller and fault (`mode@joint`); steady window (`t >= T_d`):", "",
             _md_table(pivot("task_steady_position_RMSE", 1e3), "{:.2f}"), ""]
    post = sub["task_post_fault_position_RMSE"] if "task_post_fault_position_RMSE" in sub else None
    if post is not None and pd.to_numeric(post, errors="coerce").notna().any():
        lines += ["From 1 s after the first fault to the next fault or the end (RMSE [mm]):", "",
                  _md_table(pivot("task_post_fault_position_RMSE", 1e3), "{:.2f}"), ""]
        if "task_post_fault_orientation_RMSE" in sub and pd.to_numeric(sub["task_post_fault_orientation_RMSE"], errors="coerce").notna().any():
            lines += ["Orientation error there (RMSE [rad]; pose tasks only):", "",
                      _md_table(pivot("task_post_fault_orientation_RMSE", 1.0), "{:.4f}"), ""]
    if "recovered_task" in sub:
        rec = sub["recovered_task"].map(_is_true)
        judged = sub.assign(_r=rec)[rec.notna()]
        if len(judged):
            rate = judged.assign(_r=judged["_r"].astype(float) * 100.0).pivot_table(
                index="controller", columns="fault", values="_r", aggfunc="mean")
            rate = rate.reindex(index=[c for c in controllers if c in set(judged["controller"])],
                                columns=[f for f in faults if f in set(judged["fault"])])
            rate.index.name = "controller"
            lines += ["`recovered_task` [%] (the position within 5 mm from 1 s after each fault to the end of its window; "
                      "cases where it is not judged left out):", "", _md_table(rate, "{:.0f}"), ""]
    if "task_lost_directions" in sub:
        lost = sub[sub["task_lost_directions"].fillna("").astype(str).str.len() > 0]
        if len(lost):
            lines += ["Task directions a reconfigured IK reported lost (`direction@time [s]`):", "",
                      "| case | controller | fault | lost directions |", "|---|---|---|---|"]
            for _, r in lost.head(50).iterrows():
                lines.append(f"| `{r['case_id']}` | {r['controller']} | {r['fault']} | {r['task_lost_directions']} |")
            lines.append("")
    return lines


def write_report(out: str | os.PathLike, table: pd.DataFrame | None = None) -> Path:
    """Write ``report/report.md`` and its plots for the sweep in ``out``; returns the report path."""
    out = Path(out)
    table = build_table(out) if table is None else table
    meta = json.loads((out / "sweep.json").read_text())
    rdir = out / "report"
    rdir.mkdir(parents=True, exist_ok=True)
    n_worst = int(meta.get("worst", 10))
    counts = table["status"].value_counts().to_dict()
    controllers = list(dict.fromkeys(table["controller"]))
    lines = [f"# Campaign `{meta['name']}`", ""]
    if meta.get("description"):
        lines += [meta["description"], ""]
    sizes = " x ".join(f"{n} {k}" for k, n in meta["axis_sizes"].items())
    lines += [
        f"- cases: **{len(table)}** ({sizes}); " + ", ".join(f"{counts.get(s, 0)} {s}" for s in ("ok", "diverged", "failed", "lost", "missing") if counts.get(s)),
        f"- base scenario: `{_rel(Path(meta['base_scenario']))}`; sweep file: `{_rel(Path(meta['sweep_file']))}`" if meta.get("sweep_file") else f"- base scenario: `{_rel(Path(meta['base_scenario']))}`",
        f"- success: the run completed and every joint kept `|e_i| < {meta['success_bound']:.4g} rad` on `t >= T_d` "
        f"({_bound_origin(meta)}); the same bound for every controller",
        "- table: `results.csv` (one row per case; `pandas.read_csv`)",
    ]
    if "ppgeneric_version" in table and table["ppgeneric_version"].notna().any():
        vers = sorted(set(table["ppgeneric_version"].dropna()))
        revs = sorted(set(table["source_revision"].dropna())) if "source_revision" in table else []
        lines.append(f"- ppgeneric {', '.join(vers)}" + (f" (source {', '.join(revs)})" if revs else ""))
    if "wall_time_s" in table and table["wall_time_s"].notna().any():
        lines.append(f"- compute: {table['wall_time_s'].sum() / 60:.1f} worker-minutes, median {table['wall_time_s'].median():.2f} s per case")
    if "reruns" in table and (table["reruns"].fillna(0) > 0).any():
        again = table[table["reruns"].fillna(0) > 0]
        lines.append(f"- {len(again)} case(s) run again after their worker died (SIGKILL, out of memory), each recorded once: "
                     + ", ".join(f"`{r.case_id}` ({r.status}, {int(r.reruns)} rerun(s))" for r in again.itertuples()))
    lines.append("")

    ran = table[table["status"].isin(["ok", "diverged"])].copy()
    if len(ran):
        ran["fault"] = ran.apply(_fault_label, axis=1)
        fault_cols = list(dict.fromkeys(ran["fault"]))
        if "steady_RMSE" in ran:
            _box_plot(ran, controllers, rdir / "rmse_box.png")
            med = ran.pivot_table(index="controller", columns="fault_class", values="steady_RMSE", aggfunc="median").reindex(controllers)
            med = med[[c for c in FAULT_CLASS_ORDER if c in med.columns]]
            med.index.name = "controller"
            lines += ["## Steady-window RMSE", "", "![steady RMSE per controller and fault class](rmse_box.png)", "",
                      "Median steady-window RMSE of `||e||` [rad] per controller and fault class:", "", _md_table(med), ""]
        rate = ran.pivot_table(index="controller", columns="fault", values="success", aggfunc=lambda s: 100.0 * np.mean(s.astype(bool)))
        rate = rate.reindex(index=controllers, columns=fault_cols)
        rate["all"] = ran.groupby("controller")["success"].apply(lambda s: 100.0 * np.mean(s.astype(bool))).reindex(controllers)
        rate.index.name = "controller"
        counts_by = table.groupby("controller")["status"]
        ran_n = counts_by.apply(lambda s: int(s.isin(["ok", "diverged"]).sum())).reindex(controllers)
        failed_n = counts_by.apply(lambda s: int(s.isin(["failed", "lost"]).sum())).reindex(controllers)
        lines += ["## Success rate", "", "![success rate per controller and fault mode](success_rate.png)", "",
                  "Success rate [%] per controller and fault mode (`mode@joint`) over the runs that ran "
                  "(`runs`; `failed`: cases that raised, not counted):", "",
                  _md_table(rate.assign(runs=ran_n, failed=failed_n), "{:.0f}"), ""]
        bound = meta["success_bound"]
        panels = [(rate, f"all joints: |e_i| < {bound:.3g} rad on t >= T_d")]
        if "success_actuated" in ran:
            ract = ran.pivot_table(index="controller", columns="fault", values="success_actuated",
                                   aggfunc=lambda s: 100.0 * np.mean(s.astype(bool))).reindex(index=controllers, columns=fault_cols)
            ract["all"] = ran.groupby("controller")["success_actuated"].apply(lambda s: 100.0 * np.mean(s.astype(bool))).reindex(controllers)
            ract.index.name = "controller"
            panels.append((ract, "joints that keep actuation only"))
            lines += ["Counting only the joints that keep actuation (a stuck or dead joint excluded from the check; "
                      "right panel of the figure):", "", _md_table(ract, "{:.0f}"), ""]
        _success_plot(panels, rdir / "success_rate.png")
        lines += _feasibility_section(ran, controllers)
        lines += _task_section(ran, controllers)

        def fault_text(r) -> str:
            return r["fault"] + (f" from {r['fault_start']:g} s" if pd.notna(r["fault_start"]) else "")

        completed = ran[ran["status"] == "ok"]
        worst = completed.sort_values("steady_RMSE", ascending=False, na_position="first").head(n_worst)
        if len(worst):
            lines += [f"## Worst {len(worst)} completed cases (largest steady-window RMSE)", "",
                      "| case | controller | fault | T_d | initial | sample | steady RMSE [rad] | max steady \\|e_i\\| [rad] | rerun alone |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for _, r in worst.iterrows():
                lines.append(f"| `{r['case_id']}` | {r['controller']} | {fault_text(r)} | {r['T_d']:g} | {r['initial']} | {r['sample']} "
                             f"| {r['steady_RMSE']:.4g} | {r.get('steady_max_error', np.nan):.4g} | `{_rerun(out, rdir, r['case_id'])}` |")
            lines.append("")
        diverged = ran[ran["status"] == "diverged"]
        if len(diverged):
            lines += [f"## Diverged cases ({len(diverged)})", "", "Runs stopped early (state NaN or runaway velocity); they count as unsuccessful:", "",
                      "| case | controller | fault | sample | why | rerun alone |", "|---|---|---|---|---|---|"]
            for _, r in diverged.head(50).iterrows():
                lines.append(f"| `{r['case_id']}` | {r['controller']} | {fault_text(r)} | {r['sample']} | {r['error']} | `{_rerun(out, rdir, r['case_id'])}` |")
            if len(diverged) > 50:
                lines.append(f"| ... | {len(diverged) - 50} more in results.csv | | | | |")
            lines.append("")
    failed = table[table["status"].isin(["failed", "lost"])]
    if len(failed):
        lines += [f"## Failed cases ({len(failed)})", "", "Cases that raised (their error and traceback are in `cases/<id>.json`):", "",
                  "| case | controller | fault | error | rerun alone |", "|---|---|---|---|---|"]
        for _, r in failed.head(50).iterrows():
            err = str(r.get("error") or "").replace("|", "\\|")
            lines.append(f"| `{r['case_id']}` | {r['controller']} | {_fault_label(r)} | {err[:200]} | `{_rerun(out, rdir, r['case_id'])}` |")
        if len(failed) > 50:
            lines.append(f"| ... | {len(failed) - 50} more in results.csv | | | |")
        lines.append("")
    missing = counts.get("missing", 0)
    if missing:
        lines += [f"**{missing} case(s) not run yet**: rerun the same `ppgeneric sweep` command into this folder to run them.", ""]
    path = rdir / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


__all__ = ["build_table", "write_report"]
