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
The page is served on 127.0.0.1 (this machine only) unless ``--host``
names another address (``0.0.0.0`` for remote viewing). SIGINT, SIGTERM,
SIGHUP or the end of input stop every server the command started (and a
server whose parent dies anyhow, SIGKILL included, sees its stdin close and exits).
A command started with SIGINT ignored (a background job of a script,
``ppgeneric replay DIR &``) keeps it ignored, as Unix programs do, so that Ctrl-C
in the terminal does not reach it; SIGTERM stops it.
A server that cannot start (e.g. ``--port`` in use) is a
:class:`~ppgeneric.errors.VisualizerError`: exit code 2 with the reason.

The library parts live in :mod:`ppgeneric.viz`: reading the results folder
(:func:`~ppgeneric.viz.load_run`, from any current folder), the viewer and
its replay (:mod:`ppgeneric.viz.live`).
"""

from __future__ import annotations

import argparse

from ..errors import PPGenericError
from ..viz import live
from ..viz.results_folder import load_run, load_task


def _is_interactive() -> bool:
    """Whether this terminal may be asked to play again (tests replace it)."""
    return live.is_terminal()


def run_and_view(scenario, viz: bool = False, port: int | None = None, report=None, host: str = live.DEFAULT_HOST, **run_kwargs):
    """``run --viz``: :func:`ppgeneric.viz.run_and_view` with :func:`ppgeneric.api.run` and this terminal."""
    from ..api import run

    return live.run_and_view(scenario, run, viz, port, report, interactive=_is_interactive(), host=host, **run_kwargs)


# --------------------------------------------------------------------------- the command


def cmd_replay(args: argparse.Namespace) -> int:
    if not args.speed > 0:
        raise PPGenericError(f"--speed must be > 0, got {args.speed}")
    if not args.fps > 0:
        raise PPGenericError(f"--fps must be > 0, got {args.fps}")
    robot, a = load_run(args.results_dir)
    run = (a["t"], a["q"], a.get("q_ref"), a.get("fault_mode"))
    task = load_task(args.results_dir)  # a task-space reference: its path and the frame's trace
    if args.html:
        from ..viz.static import export_static_html

        try:
            out = export_static_html(robot, *run[:2], args.html, q_ref=run[2], fault_mode=run[3], fps=args.fps, task=task)
        except ValueError as e:
            raise PPGenericError(f"cannot export {args.results_dir}: {e}") from None
        print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB; opens offline in a browser)")
        return 0
    with live.stop_on_signals():  # SIGTERM, SIGHUP as Ctrl-C: the server below is stopped whatever ends this process
        session = live.start_viewer(robot, args.port, args.host)
        try:
            if task is not None:
                session.draw_task(task)
            live.play_interactively(session, *run, speed=args.speed, fps=args.fps, ask_first=True, interactive=_is_interactive())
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
    s.add_argument("--host", default=live.DEFAULT_HOST, metavar="ADDR",
                   help="address the viewer's page is served on (default 127.0.0.1: this machine only; 0.0.0.0 or :: "
                        "to view it from another machine, which anyone on the network can then open)")
    s.add_argument("--html", metavar="OUT", help="write a self-contained HTML animation to OUT instead (no server)")
    s.add_argument("--fps", type=float, default=30.0, help="frames per second of run time shown (default 30)")
    s.set_defaults(func=cmd_replay)


__all__ = ["add_subparser", "cmd_replay", "run_and_view"]
