"""Meshcat visualisation: the robot scene, the static HTML animation, the live viewer, results folders.

Modules: :mod:`~ppgeneric.viz.scene` (robot, reference ghost, fault colouring),
:mod:`~ppgeneric.viz.geometry` (Pinocchio's meshcat converters),
:mod:`~ppgeneric.viz.files` (which files a robot may read),
:mod:`~ppgeneric.viz.static` (the self-contained page),
:mod:`~ppgeneric.viz.live` (the server launcher, real-time replay, ``run --viz``),
:mod:`~ppgeneric.viz.results_folder` (a results folder read back).
"""

from .files import IMAGE_SUFFIXES, RefusedFileWarning, RobotFiles
from .live import (
    DEFAULT_TIMEOUT,
    ViewerSession,
    live_viewer,
    open_viewer,
    play_interactively,
    replay,
    run_and_view,
    start_viewer,
)
from .results_folder import load_run, scenario_of
from .scene import BACKGROUND, FAULT_COLOR, GHOST_COLOR, GHOST_OPACITY, ROOT
from .static import export_static_html

__all__ = [
    "ROOT",
    "FAULT_COLOR",
    "GHOST_COLOR",
    "GHOST_OPACITY",
    "BACKGROUND",
    "DEFAULT_TIMEOUT",
    "IMAGE_SUFFIXES",
    "RefusedFileWarning",
    "RobotFiles",
    "export_static_html",
    "ViewerSession",
    "live_viewer",
    "replay",
    "start_viewer",
    "open_viewer",
    "run_and_view",
    "play_interactively",
    "load_run",
    "scenario_of",
]
