"""``ppgeneric run [SCENARIO] [--out DIR]`` and ``ppgeneric run --robot ARM [--controller KIND]``.

A scenario file (default: the paper's main case, ``scenarios/paper_2dof.toml``) is
run with a progress bar into a results folder; ``--robot`` runs an arm nobody wrote
a scenario for on a scenario derived by :mod:`ppgeneric.scenario.derive`, printing
and saving what it assumed.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..errors import PPGenericError
from ..scenario.locate import PAPER_SCENARIO, find_scenario


def _print_summary(metrics: dict, out: Path) -> None:
    def row(label: str, m: dict) -> str:
        return f"  {label:<28} RMSE {m['RMSE']:.4g}  ME {m['ME']:.4g}  SD {m['SD']:.4g}  MAE {m['MAE']:.4g}"

    print(f"controller: {metrics['controller']}   completed: {metrics['completed']}")
    if metrics["divergence"]:
        d = metrics["divergence"]
        print(f"  DIVERGED at t = {d['t']:.4f} s in joint {d['joint']}: {d['reason']}")
    allj = metrics["all_joints"]
    print(f"tracking error TE = ||q - q_d|| [rad], steady window {allj['window_steady']}:")
    print(row("all joints, whole run", allj["whole"]))
    print(row("all joints, steady window", allj["steady"]))
    for name, pj in allj["per_joint"].items():
        print(row(f"{name}, steady window", pj["steady"]))
    for lost in metrics["loss_of_actuation"]:
        until = "the end" if lost["until"] is None else f"{lost['until']:.3f} s"
        print(f"  joint {lost['joint']} lost actuation ({'/'.join(lost['modes'])}) from {lost['from']:.3f} s until {until}")
    if metrics["loss_of_actuation"]:
        print(row("actuated joints, steady", metrics["actuated_joints"]["steady"]))
    env = metrics.get("envelope")
    if env:
        print(f"  samples outside the envelope: whole run {env['whole']['samples_outside']}, steady window {env['steady']['samples_outside']}")
    _print_task(metrics)
    print(f"results: {out}")


def _print_task(metrics: dict) -> None:
    """The frame's task-space error (runs with a task-space reference): steady window, before and after each fault."""
    task = metrics.get("task")
    if not task:
        return

    def row(label: str, w: dict) -> str:
        p, o = w["position"], w.get("orientation")
        if not p["samples"]:
            return f"  {label:<36} (no samples: the run ends before it)"
        txt = f"  {label:<36} position RMSE {p['RMSE'] * 1e3:.3f} mm  max {p['max'] * 1e3:.3f} mm"
        if o:
            txt += f"   orientation RMSE {o['RMSE']:.4f} rad  max {o['max']:.4f} rad"
        return txt

    print(f"task-space error of frame {task['frame']!r} ({task['path']}):")
    steady = task["steady"]
    faults = task["post_fault"]
    if faults:
        first = faults[0]["fault_start"]
        before = task.get("before_fault")
        if before:
            print(row(f"before the fault ({before['from']:g} s to {first:g} s)", before))
    else:
        print(row(f"steady window (t >= {steady['from']:g} s)", steady))
    for w in faults:
        s = w["fault_start"]
        print(row(f"after the fault at {s:g} s", w["after_fault"]))
        print(row(f"from {w['after_settle']['from']:g} s (1 s after it)", w["after_settle"]))
    for d, when in task.get("lost_directions", {}).items():
        print(f"  task direction {d} lost from {when:.3f} s (the reduced arm cannot move or reach the frame that way)")
    events = ((metrics.get("controller_report") or {}).get("task_reconfiguration") or {}).get("events", [])
    for e in (e for e in events if e.get("failed")):
        print(f"  the IK could not be solved again at {e['t']:.3f} s ({e['why']}): {e['failed']}; kept {e['kept']}")
    rec = metrics.get("recovered_task") or {}
    if rec.get("per_fault"):
        verdict = rec["recovered"] if rec["recovered"] is not None else "not judged (the run ends too early)"
        print(f"  recovered_task: {verdict} ({rec['rule']})")


def run_and_view(scenario, args: argparse.Namespace, report, **run_kwargs):
    """``api.run`` with ``run``'s --no-html and --viz (a viewer opened before simulating, the run replayed in it after ``report(run)``)."""
    from .replay import run_and_view as run_viewed

    return run_viewed(scenario, getattr(args, "viz", False), getattr(args, "viz_port", None), report,
                      host=getattr(args, "viz_host", "127.0.0.1"), html=not getattr(args, "no_html", False), **run_kwargs)


def cmd_run_robot(args: argparse.Namespace) -> int:
    """``ppgeneric run --robot ARM``: derive a scenario from the model alone, say what it assumed, run it.

    The assumptions are saved as ``assumptions.json`` in the results folder,
    the derived scenario as ``scenario.json`` (as for every run) and as
    ``scenario.toml``, a scenario file to edit and run again.
    """
    from ..scenario.derive import RECOMMENDED_CONTROLLER, derive_scenario
    from ..storage import atomic_write_json, atomic_write_text

    if args.scenario is not None:
        raise PPGenericError(f"give a scenario ({args.scenario!r}) or --robot ({args.robot!r}), not both")
    horizon = args.horizon if args.horizon is not None else 10.0
    derived = derive_scenario(args.robot, controller=args.controller or RECOMMENDED_CONTROLLER, horizon=horizon, T_d=min(2.0, 0.5 * horizon))
    out = Path(args.out) if args.out else Path("results") / derived.scenario.name
    print(derived.summary())
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").unlink(missing_ok=True)  # the folder is incomplete until the run's metrics are written
    atomic_write_json(out / "assumptions.json", derived.assumptions)
    atomic_write_text(out / "scenario.toml", derived.toml())
    r = run_and_view(derived.scenario, args, lambda r: _print_summary(r.metrics, out), out=out, progress=not args.no_progress, plots=not args.no_plots)
    print(f"assumed: {out / 'assumptions.json'}; the derived scenario, to edit and run again: {out / 'scenario.toml'}")
    return 0 if r.result.completed else 3


def cmd_run(args: argparse.Namespace) -> int:
    if getattr(args, "robot", None):
        return cmd_run_robot(args)
    if getattr(args, "controller", None):
        raise PPGenericError("--controller goes with --robot; a scenario file names its controller in [controller]")
    path = find_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("results") / path.stem
    print(f"scenario: {path}")
    r = run_and_view(path, args, lambda r: _print_summary(r.metrics, out), out=out, progress=not args.no_progress, horizon=args.horizon, plots=not args.no_plots)
    return 0 if r.result.completed else 3


def kept_after_disk_full(args: argparse.Namespace) -> str:
    """What a run that hit a full disk kept (for :func:`ppgeneric.cli.main.disk_full_message`)."""
    if args.out:
        out = Path(args.out)
    elif getattr(args, "robot", None):
        out = Path("results") / "<the derived scenario's name>"
    else:
        out = Path("results") / find_scenario(args.scenario).stem
    complete = (out / "metrics.json").is_file()
    state = "complete" if complete else "incomplete (no metrics.json)"
    return (f"0 of 1 run kept: the results folder {out} is {state}; a run does not resume, "
            "running the same command again simulates it again and rewrites the folder")


def _seconds(text: str) -> float:
    """A finite time > 0 [s] (an argparse type)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a finite time > 0 s, got {text}")
    return x


def add_subparser(sub) -> None:
    r = sub.add_parser("run", help="run a scenario and write a results folder")
    r.add_argument("scenario", nargs="?", default=None, help=f"scenario TOML (default: scenarios/{PAPER_SCENARIO})")
    r.add_argument("--robot", metavar="ARM", help="no scenario: a URDF path or example-robot-data name; a scenario is derived "
                   "from the model (default reference, perturbation, controller), what it assumed is printed and saved")
    r.add_argument("--controller", metavar="KIND", help="controller of a --robot run (default: rl_ppftc_fdi, the recommended fault-tolerant controller)")
    r.add_argument("--out", help="results folder (default: results/<scenario name>)")
    r.add_argument("--horizon", type=_seconds, help="override the simulated time [s]")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    r.add_argument("--no-html", action="store_true", help="skip animation.html (the run as a static meshcat animation)")
    r.add_argument("--viz", action="store_true",
                   help="show the run in the browser (meshcat: the robot, a transparent ghost at the reference, "
                        "faulty links red) as it is replayed at real time right after simulating; prints the URL to open")
    r.add_argument("--viz-port", type=int, metavar="N", help="web port of the --viz viewer (default: the first free one from 7000)")
    r.add_argument("--viz-host", default="127.0.0.1", metavar="ADDR",
                   help="address the --viz viewer's page is served on (default 127.0.0.1; 0.0.0.0 for remote viewing)")
    r.set_defaults(func=cmd_run)
