"""A run as one self-contained HTML page that opens offline: meshcat's ``set_animation`` and ``static_html``.

The meshes are embedded (only files the robot may read,
:mod:`ppgeneric.viz.files`), the run is a meshcat animation (play / pause /
time slider in the page's "Open Controls" panel), the reference ``q_ref`` is
a transparent green ghost, and faults are shown in red
(:mod:`ppgeneric.viz.scene`). No server, port or network is involved:
meshcat's own server logic runs in-process.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import VisualizerError
from ..storage import atomic_path
from .scene import _check_run, _corners, _frame_indices, _meshcat, _Scene, _set_camera, draw_task


class _RecordingWindow:
    """A meshcat window without a server: meshcat's own server logic, run in-process.

    Commands go through ``ZMQWebSocketBridge.handle_zmq`` into a scene tree
    exactly as the meshcat server would store them, and ``get_scene`` is the
    server's ``static_html`` answer: no process, no port, no network.
    """

    class _Reply:
        def __init__(self) -> None:
            self.data = b""

        def send(self, data: bytes) -> None:
            self.data = data

    def __init__(self) -> None:
        _meshcat()
        from meshcat.servers.tree import SceneTree
        from meshcat.servers.zmqserver import ZMQWebSocketBridge

        self._handle = ZMQWebSocketBridge.handle_zmq
        self.tree = SceneTree()
        self.websocket_pool: set = set()
        self.zmq_socket = self._Reply()
        self.server_proc = None
        self.zmq_url = None
        self.web_url = None

    def forward_to_websockets(self, frames) -> None:  # no browser is connected
        pass

    def send(self, command) -> None:
        import umsgpack

        data = command.lower()
        self._handle(self, [data["type"].encode("utf-8"), data["path"].encode("utf-8"), umsgpack.packb(data)])
        if self.zmq_socket.data != b"ok":
            raise VisualizerError(f"meshcat rejected a {data['type']} command: {self.zmq_socket.data!r}")

    def get_scene(self) -> str:
        self._handle(self, [b"get_scene"])
        return self.zmq_socket.data.decode("utf-8")


def export_static_html(
    robot,
    t: np.ndarray,
    q: np.ndarray,
    path: str | os.PathLike,
    q_ref: np.ndarray | None = None,
    fault_mode: np.ndarray | None = None,
    fps: float = 30,
    loop: bool = True,
    task: dict | None = None,
) -> Path:
    """Write a self-contained HTML animation of a run that opens offline in a browser.

    Args:
        robot: the :class:`~ppgeneric.model.Robot` that ran.
        t: (K,) sample times [s], non-decreasing.
        q: (K, nq) configurations [rad or m].
        path: the HTML file to write (written atomically; parent folders created).
        q_ref: (K, nq) reference configurations, drawn as a transparent green ghost.
        fault_mode: (K, nv) fault mode codes (:data:`ppgeneric.sim.faults.MODES`);
            the links of a joint are red while any of its codes is non-zero.
        fps: animation frames per second of run time [1/s]; the run is
            subsampled to the samples nearest to ``t0 + k / fps`` plus the last.
        loop: repeat the animation forever (else it plays once). Large meshes
            take seconds to load in the browser while the animation already
            runs, so a single play may be over before the robot appears.
        task: a task-space reference's ``{"path": (P, 3), "trace": (K, 3), "fault_time": s or None}``
            [m, world]: the target path is drawn in green, the frame's actual trace in blue, red
            from ``fault_time`` on (:func:`ppgeneric.viz.scene.draw_task`); the camera frames them too.

    Returns:
        The path written. The animation plays on opening, at real time (key
        ``time`` values are frames: seconds from ``t[0]`` times ``fps``);
        "Open Controls" > Animations has play / pause / reset and a time slider.

    """
    meshcat = _meshcat()
    t, q, q_ref, fault_mode = _check_run(robot, t, q, q_ref, fault_mode, fps)
    vis = meshcat.Visualizer(window=_RecordingWindow())
    scene = _Scene(vis, robot, live=False)
    scene.set_background()
    scene.draw_robot()
    if q_ref is not None:
        scene.draw_ghost()
    # the animation alone places and colours the nodes (see _Scene)
    anim = scene.animation(t, q, q_ref, fault_mode, fps)
    idx = _frame_indices(t, fps)
    corners = _corners(robot, (scene.place(q[k]) for k in idx[:: max(1, len(idx) // 50)]), scene.drawn)
    if task is not None:
        corners = np.vstack([corners, draw_task(vis, task["path"], task.get("trace"), task.get("trace_t"), task.get("fault_time"))])
    _set_camera(vis, corners)
    vis.set_animation(anim, play=True, repetitions=float("inf") if loop else 1)
    html = vis.static_html()
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(html.encode("utf-8"))
        os.chmod(tmp, 0o644)
    return path


__all__ = ["export_static_html"]
