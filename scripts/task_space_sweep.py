"""The task-space sweep of docs/task_space.md: one joint lost at 4 s, every joint, on the Panda, the xArm7 and the UR5.

For each case (``--modes``: ``jammed``, ``stuck``, ``outage``) it runs the recommended
controller with joint-space accommodation alone (``rl_ppftc_fdi``), the task
reconfiguration driven by its diagnoser (``task_reconfig``) and the labelled ORACLE
(``task_reconfig_oracle``, told the fault), and writes one JSON line per run to
OUT/records.jsonl (rerunning skips the runs already there), then the plots of path and
trace. Small on purpose (2 cores shared): a shortened horizon (``--horizon``, default
8 s: 4 s before the fault, 4 s after). ``--variant position`` runs the same scenario with
``orientation = "free"`` (the position-only task, a documented option).

    python scripts/task_space_sweep.py --out docs/task_space [--workers 2] [--horizon 8] \
        [--arms panda,xarm7,ur5] [--modes jammed,stuck] [--variant pose|position]
"""

from __future__ import annotations

import argparse
import copy
import json
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARMS = {"panda": ("panda_task_circle.toml", [f"panda_joint{i}" for i in range(1, 8)]),
        "xarm7": ("xarm7_task_circle.toml", [f"joint{i}" for i in range(1, 8)]),
        "ur5": ("ur5_task_circle.toml", ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                                         "wrist_2_joint", "wrist_3_joint"])}
CONTROLLERS = ("rl_ppftc_fdi", "task_reconfig", "task_reconfig_oracle")


def one(job: dict) -> dict:
    """One run's record; a run that raises is recorded with its error (the sweep goes on)."""
    try:
        return _one(job)
    except Exception as e:  # noqa: BLE001 - record it, never lose the other runs
        rec = {k: job.get(k) for k in ("arm", "joint", "mode", "controller", "horizon", "variant")}
        rec["error"] = f"{type(e).__name__}: {e}"
        return rec


def _one(job: dict) -> dict:
    from ppgeneric.api import run
    from ppgeneric.scenario.schema import scenario_from_dict

    data = tomllib.loads((ROOT / "scenarios" / ARMS[job["arm"]][0]).read_text())
    data = copy.deepcopy(data)
    data["simulation"]["horizon"] = job["horizon"]
    data["faults"] = [] if job["joint"] is None else [{"joint": job["joint"], "mode": job["mode"], "start": 4.0}]
    data["controller"] = {"kind": job["controller"]}
    if job.get("dead_joint", "fixed") != "fixed" and job["controller"].startswith("task_reconfig"):
        data["controller"]["dead_joint"] = job["dead_joint"]
    if job["controller"].startswith("task_reconfig"):  # always said: the controller's default changed (issue 19)
        data["controller"]["lost_priority"] = job.get("lost_priority", "pose")
    if job.get("variant", "pose") == "position":
        data["reference"]["task"]["orientation"] = "free"
    sc = scenario_from_dict(data, ROOT / "scenarios")
    t0 = time.perf_counter()
    r = run(sc, plots=False, html=False)
    wall = time.perf_counter() - t0
    m = r.metrics
    rec = {k: job[k] for k in ("arm", "joint", "mode", "controller", "horizon")}
    rec["variant"] = job.get("variant", "pose")
    rec["dead_joint"] = job.get("dead_joint", "fixed")
    rec["lost_priority"] = job.get("lost_priority", "pose")
    rec.update(wall_s=wall, completed=m["completed"], task=m["task"], recovered_task=m["recovered_task"],
               reconfiguration=m["controller_report"].get("task_reconfiguration"),
               declarations=m["controller_report"].get("diagnosis", {}).get("declarations"))
    if job.get("trace"):
        import numpy as np

        from ppgeneric.task.metrics import frame_trace

        ref = r.setup.reference
        p, _ = frame_trace(r.setup.robot.model, ref.frame_id, r.result.q)
        p_d, _ = ref.path.positions(r.result.t)
        out = Path(job["trace"])
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out, t=r.result.t, p=p, p_d=p_d)
    return rec


def _key(r: dict) -> tuple:
    return (r["arm"], r["joint"], r["mode"], r["controller"], r["horizon"], r.get("variant", "pose"), r.get("dead_joint", "fixed"),
            r.get("lost_priority", "pose"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="docs/task_space")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--horizon", type=float, default=8.0)
    ap.add_argument("--arms", default="panda,ur5")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--modes", default="jammed", help="comma-separated fault modes (jammed, stuck, outage)")
    ap.add_argument("--variant", default="pose", choices=("pose", "position"),
                    help="pose: the scenario's task; position: the same path with orientation = 'free'")
    ap.add_argument("--lost-priority", default="pose", choices=("pose", "position"),
                    help="task_reconfig's lost_priority option (where a direction is lost: pose alike, or position first)")
    ap.add_argument("--dead-joint", default="fixed", choices=("fixed", "passive"),
                    help="task_reconfig's dead_joint option (a free dead joint held fixed, or passive)")
    ap.add_argument("--report", action="store_true", help="only write OUT/table.md and the plots from OUT/records.jsonl")
    ap.add_argument("--no-plots", action="store_true", help="with --report: the table only")
    ap.add_argument("--plot-glob", default="*.npz", help="with --report: plot only the traces matching this pattern")
    args = ap.parse_args()
    out = Path(args.out)
    if args.report:
        (out / "table.md").write_text(report(out, plots=not args.no_plots, pattern=args.plot_glob) + "\n")
        print((out / "table.md").read_text())
        return
    out.mkdir(parents=True, exist_ok=True)
    rec_path = out / "records.jsonl"
    done = set()
    if rec_path.exists():
        for line in rec_path.read_text().splitlines():
            r = json.loads(line)
            done.add(_key(r))
    jobs = []
    v = args.variant
    tag = "" if v == "pose" else f"_{v}"
    for arm in args.arms.split(","):
        joints = ARMS[arm][1]
        jobs.append({"arm": arm, "joint": None, "mode": "none", "controller": "rl_ppftc_fdi", "horizon": args.horizon,
                     "variant": v, "trace": str(out / "traces" / f"{arm}_nofault{tag}.npz")})
        for mode in args.modes.split(","):
            for j in joints:
                for c in args.controllers.split(","):
                    jobs.append({"arm": arm, "joint": j, "mode": mode, "controller": c, "horizon": args.horizon, "variant": v,
                                 "dead_joint": args.dead_joint if c.startswith("task_reconfig") else "fixed",
                                 "lost_priority": args.lost_priority if c.startswith("task_reconfig") else "pose",
                                 "trace": str(out / "traces" / f"{arm}_{j}_{mode}_{c}{tag}"
                                              f"{'_passive' if args.dead_joint == 'passive' and c.startswith('task_reconfig') else ''}"
                                              f"{'_posfirst' if args.lost_priority == 'position' and c.startswith('task_reconfig') else ''}"
                                              ".npz")})
    jobs = [j for j in jobs if _key(j) not in done]
    print(f"{len(jobs)} runs on {args.workers} workers", flush=True)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as ex:
        for rec in ex.map(one, jobs):
            with rec_path.open("a") as f:
                f.write(json.dumps(rec) + "\n")
            if "error" in rec:
                print(f"{time.perf_counter() - t0:7.1f} s  {rec['arm']} {rec['joint']} {rec['mode']} {rec['controller']}: {rec['error']}", flush=True)
                continue
            pf = rec["task"]["post_fault"]
            pos = pf[0]["after_settle"]["position"]["RMSE"] if pf else rec["task"]["steady"]["position"]["RMSE"]
            print(f"{time.perf_counter() - t0:7.1f} s  {rec['arm']:6} {str(rec['joint']):20} {rec['mode']:7} {rec['variant']:8} {rec['controller']:22} "
                  f"pos RMSE {pos * 1e3:8.3f} mm  lost {(rec['reconfiguration'] or {}).get('lost_directions')}  ({rec['wall_s']:.0f} s)",
                  flush=True)
    print(f"wall {time.perf_counter() - t0:.0f} s")



# --------------------------------------------------------------------------- report: tables and plots


def report(out: Path, plots: bool = True, pattern: str = "*.npz") -> str:
    """Markdown tables of OUT/records.jsonl and the path/trace plots of every traced run (OUT/img/*.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    recs = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    lines = ["| arm | lost joint | mode | task | controller | reconfigured at [s] | position RMSE from 1 s after [mm] | max [mm] | "
             "orientation RMSE [rad] | recovered_task (5 mm) | lost directions (from) | kept-axes RMSE [mm] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    order = {c: i for i, c in enumerate(CONTROLLERS)}
    modes = {"none": 0, "jammed": 1, "stuck": 2, "outage": 3}
    for r in sorted(recs, key=lambda r: (r["arm"], r.get("variant", "pose"), modes.get(r["mode"], 9), str(r["joint"]),
                                         order.get(r["controller"], 9))):
        opts = [o for o in (r.get("dead_joint") == "passive" and "passive", r.get("lost_priority") == "position" and "position first") if o]
        head = [r["arm"], r["joint"] or "(none)", r["mode"], r.get("variant", "pose"),
                r["controller"] + (f" ({', '.join(opts)})" if opts else "")]
        if "error" in r:
            lines.append("| " + " | ".join(head + [f"run failed: {r['error'][:120]}"] + [""] * 6) + " |")
            continue
        pf = r["task"]["post_fault"]
        w = pf[0]["after_settle"] if pf else r["task"]["steady"]
        rc = r.get("reconfiguration") or {}
        lost = rc.get("lost_directions") or {}
        when = ", ".join(f"{e['t']:.3f}" for e in rc.get("events") or []) or "-"
        kept = w.get("position_kept_directions")
        o = w.get("orientation") or {}
        cells = head + [when, f"{w['position']['RMSE'] * 1e3:.2f}", f"{w['position']['max'] * 1e3:.2f}",
                        f"{o.get('RMSE', float('nan')):.4f}" if o else "-", str(r["recovered_task"]["recovered"]) if pf else "-",
                        ", ".join(f"{d} ({t:.2f} s)" for d, t in lost.items()) or "-",
                        f"{kept['RMSE'] * 1e3:.2f} ({kept['axes']})" if kept else "-"]
        lines.append("| " + " | ".join(cells) + " |")
    if not plots:
        return "\n".join(lines)
    img = out / "img"
    img.mkdir(exist_ok=True)
    for f in sorted((out / "traces").glob(pattern)):
        z = np.load(f)
        t, p, p_d = z["t"], z["p"], z["p_d"]
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        a1.plot(p_d[:, 1], p_d[:, 2], "g-", lw=3, alpha=0.4, label="target path")
        before, after = t < 4.0, t >= 4.0
        a1.plot(p[before, 1], p[before, 2], "b-", lw=1, label="trace before the fault")
        a1.plot(p[after, 1], p[after, 2], "r-", lw=1, label="trace after the fault (4 s)")
        a1.set_xlabel("y [m]")
        a1.set_ylabel("z [m]")
        a1.set_aspect("equal")
        a1.legend(fontsize=7)
        a1.set_title(f.stem, fontsize=8)
        a2.semilogy(t, np.maximum(np.linalg.norm(p - p_d, axis=1), 1e-6) * 1e3)
        a2.axvline(4.0, color="r", lw=0.5)
        a2.axhline(5.0, color="k", lw=0.5, ls="--")
        a2.set_xlabel("t [s]")
        a2.set_ylabel("position error [mm]")
        fig.tight_layout()
        fig.savefig(img / f"{f.stem}.png", dpi=80)
        plt.close(fig)
    return "\n".join(lines)


if __name__ == "__main__":
    main()
