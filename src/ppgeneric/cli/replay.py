"""``ppgeneric replay RESULTS_DIR``: a recorded run in the browser, and the live viewer of ``run --viz``.

``ppgeneric replay DIR`` rebuilds the robot from ``DIR/scenario.json`` and the
run from ``DIR/timeseries.npz``, starts a meshcat viewer, prints its URL and
plays the run at ``--speed`` x real time (the robot, a transparent ghost at
the reference, the links of a faulty joint red from the fault's start). The
run is also loaded as a meshcat animation, so the page's "Open Controls" >
Animations time slider scrubs through it. ``--html OUT`` writes the same
animation as a self-contained page instead (no server).

In a terminal, the viewer stays up after playing (Enter plays again, ``q``
quits); otherwise (scripts, CI) it plays once and stops its server.
A server that cannot start (e.g. ``--port`` in use) is a
:class:`~ppgeneric.errors.VisualizerError`: exit code 2 with the reason.

The robot source recorded in ``scenario.json`` may be a path relative to the
original scenario file; ``scenario.json`` records that file's folder as
``base_dir``, so a replay works from any current folder. Older results
without ``base_dir`` are looked up from the results folder and the
``scenarios/`` folders.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from ..errors import PPGenericError, ScenarioError


def _is_interactive() -> bool:
    try:
        return sys.stdin is not None and sys.stdin.isatty() and sys.stdout.isatty()
    except (AttributeError, ValueError):
        return False


# --------------------------------------------------------------------------- loading a results folder


def _robot_search_dirs(results_dir: Path, base_dir: str | None) -> list[Path]:
    from ..scenario.locate import _repo_scenarios

    dirs = [Path(base_dir)] if base_dir else []
    return dirs + [results_dir.resolve(), *(d.resolve() for d in _repo_scenarios())]


def scenario_of(results_dir: str | Path):
    """Return the :class:`~ppgeneric.scenario.Scenario` of a results folder, its robot source resolved."""
    from ..scenario.schema import resolve_robot_source, scenario_from_dict

    d = Path(results_dir)
    path = d / "scenario.json"
    if not path.is_file():
        raise PPGenericError(f"{d} is not a results folder: no scenario.json (write one with `ppgeneric run`)")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ScenarioError(f"{path} cannot be read: {e}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{path} does not hold a scenario (a JSON object)")
    base_dir = data.pop("base_dir", None)
    tried = []
    for folder in _robot_search_dirs(d, base_dir):
        sc = scenario_from_dict(data, folder, str(path))
        src = resolve_robot_source(sc)
        if src == sc.robot.source and not Path(src).is_absolute():
            return sc  # an example-robot-data name: nothing to look up
        if Path(src).is_file():
            return sc
        tried.append(src)
    raise ScenarioError(f"{path}: robot.source {data['robot']['source']!r} not found; tried {', '.join(dict.fromkeys(tried))}")


def load_run(results_dir: str | Path):
    """Return ``(robot, arrays)`` of a results folder: the robot rebuilt from its scenario, and ``timeseries.npz``."""
    from ..report.results import load_timeseries
    from ..scenario.schema import build_robot

    d = Path(results_dir)
    if not d.is_dir():
        raise PPGenericError(f"results folder not found: {d}")
    if not (d / "timeseries.npz").is_file():
        raise PPGenericError(f"{d} is not a results folder: no timeseries.npz (write one with `ppgeneric run`)")
    if not (d / "metrics.json").is_file():
        warnings.warn(f"{d} has no metrics.json: the run was not finished writing (showing what is there)", stacklevel=2)
    robot = build_robot(scenario_of(d))
    try:
        arrays = load_timeseries(d)
    except (OSError, ValueError) as e:
        raise PPGenericError(f"{d / 'timeseries.npz'} cannot be read: {e}") from None
    for key in ("t", "q"):
        if key not in arrays:
            raise PPGenericError(f"{d / 'timeseries.npz'} has no {key!r} array")
    names = [str(n) for n in arrays.get("joint_names", [])]
    if names and names != list(robot.joint_names):
        raise PPGenericError(
            f"{d}: the recorded joints ({', '.join(names)}) are not the robot's ({', '.join(robot.joint_names)}); "
            "was the robot's URDF changed since the run?"
        )
    return robot, arrays


# --------------------------------------------------------------------------- live viewing


def start_viewer(robot, port: int | None = None):
    """Start a :class:`~ppgeneric.viz.ViewerSession` for ``robot`` and print the URL to open."""
    from ..viz.scene import live_viewer

    session = live_viewer(robot, port=port)
    print(f"meshcat viewer: {session.url}  (open it in a browser)", flush=True)
    return session


def open_viewer(scenario, port: int | None = None):
    """Return ``(scenario, session)`` for ``run --viz``: the scenario's (object or TOML path) robot in a new viewer."""
    from ..scenario.schema import Scenario, build_robot, load_scenario

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    return sc, start_viewer(build_robot(sc), port)


def run_and_view(scenario, viz: bool = False, port: int | None = None, report=None, **run_kwargs):
    """:func:`ppgeneric.api.run`, then ``report(run)``; with ``viz``, live in the browser.

    The viewer starts before simulating (a busy port fails at once, and the
    URL can be opened during the run); the recorded run is replayed in it at
    real time right after ``report``, then the viewer's server is stopped.
    """
    from ..api import run

    if not viz:
        r = run(scenario, **run_kwargs)
        if report is not None:
            report(r)
        return r
    sc, session = open_viewer(scenario, port)
    try:
        r = run(sc, robot=session.robot, **run_kwargs)
        if report is not None:
            report(r)
        play_interactively(session, r.result.t, r.result.q, r.result.q_ref, r.result.fault_mode)
    finally:
        session.close()
    return r


def play_interactively(
    session, t, q, q_ref=None, fault_mode=None, speed: float = 1.0, fps: float = 30, ask_first: bool = False
) -> None:
    """Play a run in ``session`` at ``speed`` x real time; in a terminal, offer to play again until ``q``.

    ``ask_first``: in a terminal, wait for Enter before the first play (time to
    open the URL). Ctrl-C stops playing; the caller closes the session.
    """
    from ..viz.scene import replay

    interactive = _is_interactive()
    span = float(np.asarray(t)[-1] - np.asarray(t)[0]) if len(t) else 0.0
    prompt = f"Enter: play the run ({span:g} s at {speed:g}x real time), q: quit > "
    try:
        if interactive and ask_first and _quit(input(prompt)):
            return
        while True:
            print(f"playing {span:g} s at {speed:g}x real time ...", flush=True)
            replay(session.robot, t, q, q_ref, fault_mode, speed=speed, session=session, fps=fps)
            if not interactive:
                return
            print("done: the page's Open Controls > Animations has a time slider")
            if _quit(input(prompt)):
                return
    except (KeyboardInterrupt, EOFError):
        print()


def _quit(answer: str) -> bool:
    return answer.strip().lower().startswith("q")


# --------------------------------------------------------------------------- the command


def cmd_replay(args: argparse.Namespace) -> int:
    if not args.speed > 0:
        raise PPGenericError(f"--speed must be > 0, got {args.speed}")
    if not args.fps > 0:
        raise PPGenericError(f"--fps must be > 0, got {args.fps}")
    robot, a = load_run(args.results_dir)
    run = (a["t"], a["q"], a.get("q_ref"), a.get("fault_mode"))
    if args.html:
        from ..viz.scene import export_static_html

        try:
            out = export_static_html(robot, *run[:2], args.html, q_ref=run[2], fault_mode=run[3], fps=args.fps)
        except ValueError as e:
            raise PPGenericError(f"cannot export {args.results_dir}: {e}") from None
        print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB; opens offline in a browser)")
        return 0
    session = start_viewer(robot, args.port)
    try:
        play_interactively(session, *run, speed=args.speed, fps=args.fps, ask_first=True)
    finally:
        session.close()
    return 0


def add_subparser(subparsers) -> None:
    s = subparsers.add_parser(
        "replay",
        help="play a results folder in the browser (meshcat) at real time, or write it as a static HTML animation",
        description="Play a recorded run in a meshcat viewer (prints the URL to open): the robot, a transparent "
        "ghost at the reference, faulty links red from the fault's start; the page's Open Controls > Animations "
        "time slider scrubs through the run. In a terminal the viewer stays up (Enter plays again, q quits).",
    )
    s.add_argument("results_dir", help="a results folder written by `ppgeneric run` (scenario.json, timeseries.npz)")
    s.add_argument("--speed", type=float, default=1.0, help="playback rate: 1 is real time, 2 twice as fast (default 1)")
    s.add_argument("--port", type=int, metavar="N", help="web port of the viewer (default: the first free one from 7000)")
    s.add_argument("--html", metavar="OUT", help="write a self-contained HTML animation to OUT instead (no server)")
    s.add_argument("--fps", type=float, default=30.0, help="frames per second of run time shown (default 30)")
    s.set_defaults(func=cmd_replay)


__all__ = ["add_subparser", "cmd_replay", "load_run", "open_viewer", "play_interactively", "run_and_view", "scenario_of", "start_viewer"]
