"""meshcat visualisation: scene building, the static HTML animation and the live viewer."""

from .scene import (  # noqa: F401
    BACKGROUND,
    DEFAULT_TIMEOUT,
    FAULT_COLOR,
    GHOST_COLOR,
    GHOST_OPACITY,
    ROOT,
    ViewerSession,
    export_static_html,
    live_viewer,
    replay,
)

__all__ = [
    "ROOT",
    "FAULT_COLOR",
    "GHOST_COLOR",
    "GHOST_OPACITY",
    "BACKGROUND",
    "DEFAULT_TIMEOUT",
    "export_static_html",
    "ViewerSession",
    "live_viewer",
    "replay",
]
