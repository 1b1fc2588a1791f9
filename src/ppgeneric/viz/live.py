"""The live viewer: a meshcat server launched with timeouts, real-time replays, and ``run --viz``.

- :class:`ViewerSession` (or :func:`live_viewer`) starts its own meshcat
  server (a subprocess that prints its addresses; it must start within
  ``timeout``), talks to it with a timeout on every request (a dead server
  raises :class:`~ppgeneric.errors.VisualizerError`, never hangs), and stops
  it on :meth:`ViewerSession.close`; :meth:`ViewerSession.display` shows a
  configuration during a run.
- :func:`replay` plays a recorded run at ``speed`` x real time (dropping the
  frames it cannot show in time) and loads the same run as a meshcat
  animation for the browser's slider; :func:`play_interactively` offers to
  play again in a terminal.
- :func:`start_viewer`, :func:`open_viewer` and :func:`run_and_view` are the
  viewer of ``ppgeneric run --viz`` and ``ppgeneric replay``.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import tempfile
import time
import weakref
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np
import pinocchio as pin

from ..errors import VisualizerError
from .scene import ROOT, _active_joints, _check_run, _corners, _meshcat, _Scene, _set_camera, draw_task

log = logging.getLogger(__name__)

#: Default seconds to wait for a meshcat server to start or answer.
DEFAULT_TIMEOUT = 10.0

#: Default address the viewer's web page is served on: this machine only (``--host`` for remote viewing).
DEFAULT_HOST = "127.0.0.1"

# The meshcat server, as a subprocess. Its web server listens on `host` only (meshcat's own
# listens on every interface); its ZeroMQ socket, which controls the scene, on 127.0.0.1 always.
# It exits when its stdin reaches end of file: when the process that started it ends, however it
# ends (SIGKILL included), the pipe closes and the server goes with it.
_SERVER_SCRIPT = """
import os, sys, threading
from meshcat.servers.zmqserver import ZMQWebSocketBridge
port = None if sys.argv[1] == "-" else int(sys.argv[1])
host = sys.argv[2]

def _watch_parent():  # the raw file descriptor: a buffered reader's lock would stall the interpreter's shutdown
    try:
        while os.read(0, 4096):
            pass
    except OSError:
        pass
    os._exit(0)

threading.Thread(target=_watch_parent, daemon=True).start()

class Bridge(ZMQWebSocketBridge):
    def make_app(self):
        app = super().make_app()
        listen = app.listen
        app.listen = lambda port, **kw: listen(port, address=host, **kw)
        return app

bridge = Bridge(port=port, host="127.0.0.1")
shown = "[" + host + "]" if ":" in host else host
print("zmq_url=" + bridge.zmq_url, flush=True)
print("web_url=" + bridge.web_url.replace("//127.0.0.1:", "//" + shown + ":", 1), flush=True)
try:
    bridge.run()
except KeyboardInterrupt:
    pass
"""


def _stop_process(proc: subprocess.Popen | None, logs: Sequence[str] = ()) -> None:
    if proc is not None and proc.stdin is not None:
        try:
            proc.stdin.close()
        except OSError:
            pass
    if proc is not None and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    for f in logs:
        try:
            os.unlink(f)
        except OSError:
            pass


def _start_server(port: int | None, timeout: float, host: str = DEFAULT_HOST) -> tuple[subprocess.Popen, str, str, list[str]]:
    """Start a meshcat server serving its page on ``host``; (process, zmq_url, web_url, log files) or VisualizerError."""
    if not isinstance(host, str) or not host or any(c.isspace() for c in host):
        raise VisualizerError(f"--host must be an address such as 127.0.0.1, 0.0.0.0 or ::, got {host!r}")
    meshcat = _meshcat()
    out_fd, out_path = tempfile.mkstemp(prefix="ppgeneric-meshcat-", suffix=".out")
    err_fd, err_path = tempfile.mkstemp(prefix="ppgeneric-meshcat-", suffix=".err")
    env = dict(os.environ)
    meshcat_root = str(Path(meshcat.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (meshcat_root, env.get("PYTHONPATH", "")) if p)
    try:
        proc = subprocess.Popen(
            [sys.executable, "-u", "-c", _SERVER_SCRIPT, "-" if port is None else str(int(port)), host],
            stdin=subprocess.PIPE,
            stdout=out_fd,
            stderr=err_fd,
            env=env,
        )
    finally:
        os.close(out_fd)
        os.close(err_fd)
    logs = [out_path, err_path]
    deadline = time.monotonic() + timeout
    while True:
        lines = Path(out_path).read_text(errors="replace").splitlines()
        urls = dict(line.split("=", 1) for line in lines if line.startswith(("zmq_url=", "web_url=")))
        if "zmq_url" in urls and "web_url" in urls:
            return proc, urls["zmq_url"], urls["web_url"], logs
        if proc.poll() is not None:
            err = Path(err_path).read_text(errors="replace").strip().splitlines()
            _stop_process(proc, logs)
            reason = err[-1] if err else f"exit code {proc.returncode}"
            where = f"on {host} port {port}" if port is not None else f"on a free port of {host}"
            raise VisualizerError(f"the meshcat server could not start {where}: {reason}")
        if time.monotonic() > deadline:
            _stop_process(proc, logs)
            raise VisualizerError(f"the meshcat server did not start within {timeout:g} s")
        time.sleep(0.02)


def _window_class():
    _meshcat()
    from meshcat.visualizer import ViewerWindow

    class _LiveWindow(ViewerWindow):
        """meshcat's window, with timeouts on every request (a dead server raises, never hangs)."""

        def __init__(self, zmq_url: str, timeout: float) -> None:
            self.server_proc = None
            self.zmq_url = zmq_url
            self.web_url = None
            self.zmq_socket = None
            self.timeout_ms = max(1, int(timeout * 1000))
            self.connect_zmq()

        def connect_zmq(self) -> None:
            import zmq

            if self.zmq_socket is not None:
                self.zmq_socket.close(linger=0)
            self.zmq_socket = self.context.socket(zmq.REQ)
            self.zmq_socket.setsockopt(zmq.LINGER, 0)
            self.zmq_socket.setsockopt(zmq.RCVTIMEO, self.timeout_ms)
            self.zmq_socket.setsockopt(zmq.SNDTIMEO, self.timeout_ms)
            self.zmq_socket.connect(self.zmq_url)

        def close(self) -> None:
            if self.zmq_socket is not None:
                self.zmq_socket.close(linger=0)
                self.zmq_socket = None

    return _LiveWindow


class ViewerSession:
    """A live meshcat viewer showing a robot and a transparent ghost of its reference.

    Starts its own meshcat server (a subprocess) unless ``zmq_url`` points to a
    running one (``meshcat-server``). Open :attr:`url` in a browser; call
    :meth:`display` during a run; :meth:`close` (or a ``with`` block) stops the
    server this session started.

    Args:
        robot: the :class:`~ppgeneric.model.Robot` to show.
        zmq_url: a running meshcat server's ZeroMQ address (``tcp://127.0.0.1:6000``);
            ``None`` starts a new server.
        port: web port for the new server (``None``: the first free one from 7000).
        timeout: seconds to wait for the server to start or answer any request.
        open: open the viewer in the default web browser.
        host: address the new server's web page listens on (default 127.0.0.1: this machine
            only; ``0.0.0.0`` or ``::`` for viewing from other machines). Its ZeroMQ control
            socket listens on 127.0.0.1 whatever ``host`` is.

    Raises:
        VisualizerError: the server could not start (e.g. ``port`` in use) or
            did not answer within ``timeout``.

    """

    def __init__(
        self,
        robot,
        zmq_url: str | None = None,
        port: int | None = None,
        timeout: float = DEFAULT_TIMEOUT,
        open: bool = False,
        host: str = DEFAULT_HOST,
    ) -> None:
        import zmq

        meshcat = _meshcat()
        if zmq_url is not None and port is not None:
            raise ValueError("give zmq_url (an existing server) or port (for a new server), not both")
        if not timeout > 0:
            raise ValueError(f"timeout must be > 0 [s], got {timeout}")
        self.robot = robot
        self.timeout = float(timeout)
        self.server_proc: subprocess.Popen | None = None
        self._logs: list[str] = []
        self._closed = False
        if zmq_url is None:
            self.server_proc, zmq_url, web_url, self._logs = _start_server(port, self.timeout, host)
        self._finalizer = weakref.finalize(self, _stop_process, self.server_proc, list(self._logs))
        self.window = _window_class()(zmq_url, self.timeout)
        self.window.server_proc = self.server_proc
        try:
            if self.server_proc is None:
                web_url = self.window.request_web_url()
                self.window.connect_zmq()  # as meshcat does: reconnect after asking for the URL
            self.window.web_url = web_url
            self.vis = meshcat.Visualizer(window=self.window)
            self.scene = _Scene(self.vis, robot, live=True)
            self.vis[ROOT].delete()
            self.scene.set_background()
            self.scene.draw_robot()
            self.scene.draw_ghost()
            self.scene.set_ghost_visible(False)
            self.scene.set_pose(pin.neutral(robot.model))
            _set_camera(
                self.vis, _corners(robot, [self.scene.place(q) for q in _sample_configurations(robot)], self.scene.drawn)
            )
        except zmq.Again as e:
            self.close()
            raise VisualizerError(
                f"the meshcat server at {zmq_url} did not answer within {self.timeout:g} s"
            ) from e
        except zmq.ZMQError as e:
            self.close()
            raise VisualizerError(f"cannot talk to the meshcat server at {zmq_url}: {e}") from e
        log.info("meshcat viewer: %s", self.url)
        if open:
            self.window.open()

    # ------------------------------------------------------------------ info
    @property
    def url(self) -> str:
        """The viewer's web address (open it in a browser)."""
        return self.window.web_url

    @property
    def zmq_url(self) -> str:
        return self.window.zmq_url

    @property
    def closed(self) -> bool:
        return self._closed

    # --------------------------------------------------------------- drawing
    def _send(self, fn, *args):
        import zmq

        if self._closed:
            raise VisualizerError("this viewer session is closed")
        try:
            return fn(*args)
        except zmq.Again as e:
            raise VisualizerError(
                f"the meshcat server at {self.zmq_url} did not answer within {self.timeout:g} s"
            ) from e
        except zmq.ZMQError as e:
            raise VisualizerError(f"lost the meshcat server at {self.zmq_url}: {e}") from e

    def _joint_ids(self, faulty_joints: Iterable[int | str]) -> list[int]:
        model = self.robot.model
        ids = []
        for j in faulty_joints:
            if isinstance(j, str):
                self.robot.joint_index(j)  # JointNotFound with the valid names
                ids.append(model.getJointId(j))
            else:
                j = int(j)
                if not 0 <= j < model.nv:
                    raise ValueError(
                        f"faulty joint index {j} out of range 0..{model.nv - 1} (tangent indices)"
                    )
                ids.append(
                    next(
                        k
                        for k in range(1, model.njoints)
                        if model.joints[k].idx_v <= j < model.joints[k].idx_v + model.joints[k].nv
                    )
                )
        return ids

    def display(
        self, q: np.ndarray, q_ref: np.ndarray | None = None, faulty_joints: Iterable[int | str] = ()
    ) -> None:
        """Show configuration ``q`` [rad or m], its reference ghost and faulty links.

        Args:
            q: (nq,) configuration [rad or m].
            q_ref: (nq,) reference, drawn as the ghost; ``None`` hides the ghost.
            faulty_joints: joints whose links are drawn red: names, or tangent
                indices as in ``fault_mode`` columns. Links of other joints
                get their own colour back.

        """
        nq = self.robot.model.nq
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (nq,):
            raise ValueError(f"q must have nq = {nq} entries, got {q.shape[0]}")
        red = self.scene.geometries_of(self._joint_ids(faulty_joints))

        def draw():
            self.scene.set_pose(q)
            if q_ref is not None:
                qr = np.asarray(q_ref, dtype=float).reshape(-1)
                if qr.shape != (nq,):
                    raise ValueError(f"q_ref must have nq = {nq} entries, got {qr.shape[0]}")
                self.scene.set_pose(qr, ghost=True)
            self.scene.set_ghost_visible(q_ref is not None)
            self.scene.set_red(red)

        self._send(draw)

    def animate(self, t, q, q_ref=None, fault_mode=None, fps: float = 30, play: bool = True) -> None:
        """Load a run as a meshcat animation in the viewer (the browser's play button and time slider)."""
        t, q, q_ref, fault_mode = _check_run(self.robot, t, q, q_ref, fault_mode, fps)

        def send():
            self.scene.set_ghost_visible(q_ref is not None)
            anim = self.scene.animation(t, q, q_ref, fault_mode, fps)
            self.vis.set_animation(anim, play=play, repetitions=1)

        self._send(send)

    def draw_task(self, task: dict) -> None:
        """Draw a task (``{"path", "trace", "trace_t", "fault_time"}``, :func:`ppgeneric.viz.scene.draw_task`) and frame the camera on it too."""

        def send():
            pts = draw_task(self.vis, task["path"], task.get("trace"), task.get("trace_t"), task.get("fault_time"))
            robot_pts = _corners(self.robot, [self.scene.place(q) for q in _sample_configurations(self.robot)], self.scene.drawn)
            _set_camera(self.vis, np.vstack([robot_pts, pts]))

        self._send(send)

    def static_html(self) -> str:
        """Return the current scene as a self-contained HTML page (meshcat's ``static_html``)."""
        return self._send(self.vis.static_html)

    # --------------------------------------------------------------- closing
    def close(self) -> None:
        """Disconnect and stop the meshcat server this session started (if any)."""
        if self._closed:
            return
        self._closed = True
        window = getattr(self, "window", None)
        if window is not None:
            window.close()
        self._finalizer()

    def __enter__(self) -> "ViewerSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else self.url
        return f"<ViewerSession {self.robot.source or 'robot'} at {state}>"


def _sample_configurations(robot, n: int = 12) -> list[np.ndarray]:
    """Neutral plus seeded random configurations (for framing the camera on the workspace)."""
    model = robot.model
    rng = np.random.default_rng(0)
    qs = [pin.neutral(model)]
    lo, hi, bounded = robot.position_bounds()
    for _ in range(n):
        delta = np.where(
            bounded,
            rng.uniform(np.where(bounded, lo, -np.pi), np.where(bounded, hi, np.pi)),
            rng.uniform(-np.pi, np.pi, model.nv),
        )
        qs.append(pin.integrate(model, pin.neutral(model), delta))
    return qs


def live_viewer(robot, zmq_url: str | None = None, port: int | None = None, **kwargs) -> ViewerSession:
    """Open a :class:`ViewerSession` for ``robot`` (starts a meshcat server unless ``zmq_url`` is given)."""
    return ViewerSession(robot, zmq_url=zmq_url, port=port, **kwargs)


def replay(
    robot,
    t: np.ndarray,
    q: np.ndarray,
    q_ref: np.ndarray | None = None,
    fault_mode: np.ndarray | None = None,
    speed: float = 1.0,
    session: ViewerSession | None = None,
    fps: float = 30,
) -> ViewerSession:
    """Play a recorded run in a live viewer at ``speed`` x real time, then leave it on the last frame.

    The run is also loaded as a (paused) meshcat animation, so the browser's
    time slider scrubs through it afterwards. Frames that cannot be shown in
    time are dropped, so the replay keeps to the clock.

    Args:
        robot: the :class:`~ppgeneric.model.Robot` that ran.
        t: (K,) sample times [s], non-decreasing.
        q: (K, nq) configurations [rad or m].
        q_ref: (K, nq) reference configurations (the ghost), optional.
        fault_mode: (K, nv) fault mode codes; links of faulty joints are red.
        speed: playback rate (2: twice real time), > 0.
        session: the viewer to use; ``None`` starts one (with :func:`live_viewer`).
        fps: display and animation frames per second [1/s].

    Returns:
        The session used, left open: close it when done.

    """
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    t, q, q_ref, fault_mode = _check_run(robot, t, q, q_ref, fault_mode, fps)
    if session is not None and (session.robot.model.nq, session.robot.model.nv) != (robot.nq, robot.nv):
        raise ValueError(
            f"the session shows a robot with (nq, nv) = ({session.robot.model.nq}, {session.robot.model.nv}); "
            f"this run has ({robot.nq}, {robot.nv})"
        )
    own = session is None
    session = session or live_viewer(robot)
    try:
        session.animate(t, q, q_ref, fault_mode, fps=fps, play=False)
        active = None if fault_mode is None else _active_joints(robot, fault_mode)
        span = float(t[-1] - t[0])
        n = int(np.floor(span / speed * fps + 1e-9))
        wall = np.append(np.arange(n + 1) / fps, span / speed)
        start = time.monotonic()
        for i, tau in enumerate(wall):
            now = time.monotonic() - start
            if i + 1 < len(wall) and now > wall[i + 1]:
                continue  # behind the clock: drop this frame
            if tau > now:
                time.sleep(tau - now)
            k = int(np.clip(np.searchsorted(t, t[0] + tau * speed), 0, len(t) - 1))
            if i == len(wall) - 1:
                k = len(t) - 1
            faulty = [] if active is None else [j for j in range(1, active.shape[1]) if active[k, j]]
            session.display(q[k], None if q_ref is None else q_ref[k], _tangent_indices(robot, faulty))
    except BaseException:
        if own:
            session.close()
        raise
    return session


def _tangent_indices(robot, joint_ids: Iterable[int]) -> list[int]:
    return [robot.model.joints[j].idx_v for j in joint_ids]


# ---------------------------------------------------------------------------
# The viewer of ``ppgeneric run --viz`` and ``ppgeneric replay``
# ---------------------------------------------------------------------------


class _Stopped(KeyboardInterrupt):
    """A termination signal, raised in the main thread so that every ``finally`` (and server) is closed."""


def stop_on_signals():
    """Context manager: SIGTERM and SIGHUP raise :class:`KeyboardInterrupt` (as SIGINT does) while it is active.

    Python's default SIGTERM ends the process without unwinding, leaving a server it
    started behind; raised as an exception, the caller's ``finally`` stops it.
    """
    import contextlib
    import signal
    import threading

    @contextlib.contextmanager
    def guard():
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        def handler(signum, frame):
            raise _Stopped(f"signal {signal.Signals(signum).name}")

        old = {}
        for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
            if sig is not None:
                old[sig] = signal.signal(sig, handler)
        try:
            yield
        finally:
            for sig, h in old.items():
                signal.signal(sig, h)

    return guard()


def is_terminal() -> bool:
    """Whether stdin and stdout are a terminal (then a replay asks before playing again)."""
    try:
        return sys.stdin is not None and sys.stdin.isatty() and sys.stdout.isatty()
    except (AttributeError, ValueError):
        return False


def start_viewer(robot, port: int | None = None, host: str = DEFAULT_HOST) -> ViewerSession:
    """Start a :class:`ViewerSession` for ``robot`` (its page on ``host``) and print the URL to open."""
    session = live_viewer(robot, port=port, host=host)
    print(f"meshcat viewer: {session.url}  (open it in a browser)", flush=True)
    return session


def open_viewer(scenario, port: int | None = None, host: str = DEFAULT_HOST):
    """Return ``(scenario, session)``: the scenario's (object or TOML path) robot in a new viewer."""
    from ..scenario.assembly import build_robot
    from ..scenario.schema import Scenario, load_scenario

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    return sc, start_viewer(build_robot(sc), port, host)


def run_and_view(
    scenario,
    run: Callable,
    viz: bool = False,
    port: int | None = None,
    report: Callable | None = None,
    interactive: bool | None = None,
    host: str = DEFAULT_HOST,
    **run_kwargs,
):
    """``run(scenario, **run_kwargs)``, then ``report(result)``; with ``viz``, live in the browser (page on ``host``).

    ``run`` simulates and writes the results (:func:`ppgeneric.api.run`; the
    viz layer does not import the API). With ``viz`` the viewer starts before
    simulating (a busy port fails at once, and the URL can be opened during
    the run), the run is simulated on the viewer's robot (``robot=``), and the
    recorded run is replayed in it at real time right after ``report``
    (:func:`play_interactively`), then the viewer's server is stopped.
    """
    if not viz:
        r = run(scenario, **run_kwargs)
        if report is not None:
            report(r)
        return r
    with stop_on_signals():
        sc, session = open_viewer(scenario, port, host)
        try:
            r = run(sc, robot=session.robot, **run_kwargs)
            if report is not None:
                report(r)
            res = r.result
            if run_kwargs.get("out") is not None:  # a task-space reference: its path and the frame's trace
                from .results_folder import load_task

                task = load_task(run_kwargs["out"])
                if task is not None:
                    session.draw_task(task)
            play_interactively(session, res.t, res.q, res.q_ref, res.fault_mode, interactive=interactive)
        finally:
            session.close()
    return r


def play_interactively(
    session: ViewerSession,
    t,
    q,
    q_ref=None,
    fault_mode=None,
    speed: float = 1.0,
    fps: float = 30,
    ask_first: bool = False,
    interactive: bool | None = None,
) -> None:
    """Play a run in ``session`` at ``speed`` x real time; in a terminal, offer to play again until ``q``.

    ``interactive``: whether to ask (``None``: when stdin and stdout are a
    terminal). ``ask_first``: when interactive, wait for Enter before the first
    play (time to open the URL). Ctrl-C stops playing; the caller closes the session.
    """
    interactive = is_terminal() if interactive is None else interactive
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
    except _Stopped:
        raise  # SIGTERM or SIGHUP: the caller stops its servers and the process ends
    except (KeyboardInterrupt, EOFError):  # Ctrl-C, or the end of input: stop playing
        print()


def _quit(answer: str) -> bool:
    return answer.strip().lower().startswith("q")


__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_TIMEOUT",
    "stop_on_signals",
    "ViewerSession",
    "is_terminal",
    "live_viewer",
    "open_viewer",
    "play_interactively",
    "replay",
    "run_and_view",
    "start_viewer",
]
