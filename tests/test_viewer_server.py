"""``ppgeneric replay`` as a server one can trust: bound to 127.0.0.1 unless ``--host`` says otherwise,
and every meshcat server it started gone after SIGTERM, SIGINT, SIGHUP, SIGKILL or the end of input.

Each test starts the real command in a subprocess, finds the meshcat server it started (a child
process) and the ports that server listens on (from the kernel's socket tables), ends the command,
and checks that the server process is gone and no socket listens on those ports any more.
No traffic leaves the machine: the only connections are to 127.0.0.1.
"""

from __future__ import annotations

import os
import pty
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from conftest import SCENARIOS
from ppgeneric.cli.main import main

PAPER = SCENARIOS / "paper_2dof.toml"


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "results"
    assert main(["run", str(PAPER), "--out", str(out), "--horizon", "0.3", "--no-progress", "--no-plots", "--no-html"]) == 0
    return out


def _servers(pid: int) -> list[psutil.Process]:
    found = []
    try:
        children = psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return found
    for p in children:
        try:
            if any("ZMQWebSocketBridge" in part for part in p.cmdline()):
                found.append(p)
        except psutil.NoSuchProcess:
            pass
    return found


def _listening(proc: psutil.Process) -> list[tuple[str, int]]:
    return sorted({(c.laddr.ip, c.laddr.port) for c in proc.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN})


def _ports_listened(ports: set[int]) -> set[int]:
    return {c.laddr.port for c in psutil.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN and c.laddr.port in ports}


#: Start the command as a shell starts a job: SIGINT at its default, whatever the test process inherited.
#: A process started with SIGINT ignored (a background job of a non-interactive shell, ``(cmd &)``, and
#: everything it starts, this test suite included) keeps it ignored across exec, and Python then installs no
#: KeyboardInterrupt handler: the replay would play on, as Unix programs do (see the test below). The full
#: suite run that way is what made the SIGINT case "hang" (it played its 60 s to the end).
_AS_A_JOB = "import os, signal, sys; signal.signal(signal.SIGINT, signal.{}); os.execv(sys.executable, [sys.executable] + sys.argv[1:])"


def _start(results: Path, *extra: str, tty: bool = False, sigint: str = "SIG_DFL"):
    """``ppgeneric replay RESULTS --speed 0.005 ...`` (60 s of replay: still playing when ended); (process, master fd or None).

    ``sigint``: the disposition the command inherits (``SIG_DFL``: a job of a terminal; ``SIG_IGN``: of a script's ``&``).
    """
    cmd = [sys.executable, "-c", _AS_A_JOB.format(sigint), "-m", "ppgeneric.cli", "replay", str(results), "--speed", "0.005", *extra]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    if tty:  # a terminal: the replay asks before playing, and the end of input ends it
        master, slave = pty.openpty()
        proc = subprocess.Popen(cmd, stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True)
        os.close(slave)
        return proc, master
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True)
    return proc, None


def _read_url(proc, master, timeout: float = 60.0) -> str:
    deadline = time.monotonic() + timeout
    text = ""
    while time.monotonic() < deadline:
        if master is not None:
            import select

            r, _, _ = select.select([master], [], [], 0.5)
            if r:
                try:
                    text += os.read(master, 4096).decode(errors="replace")
                except OSError:
                    break
        else:
            line = proc.stdout.readline()
            if not line:
                break
            text += line
        m = re.search(r"meshcat viewer: (http://\S+)", text)
        if m and (master is None or "Enter: play" in text):
            return m.group(1)
    proc.kill()
    raise AssertionError(f"no viewer URL from the replay; it printed: {text!r}")


def _server_of(proc) -> tuple[psutil.Process, list[tuple[str, int]]]:
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        servers = _servers(proc.pid)
        if servers:
            listening = _listening(servers[0])
            if len(listening) >= 2:  # the web page and the ZeroMQ control socket
                return servers[0], listening
        time.sleep(0.1)
    raise AssertionError("the replay's meshcat server was not found listening")


def _sigint_ignored_or_blocked(pid: int) -> bool:
    """Whether the kernel's table says process ``pid`` ignores or blocks SIGINT (False where there is no /proc)."""
    try:
        fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    except OSError:
        return False
    bit = 1 << (signal.SIGINT - 1)
    return any(int(fields.get(k, "0").strip(), 16) & bit for k in ("SigIgn", "SigBlk"))


def _gone(server: psutil.Process, ports: set[int], timeout: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = server.is_running() and server.status() != psutil.STATUS_ZOMBIE
        if not alive and not _ports_listened(ports):
            return True
        time.sleep(0.1)
    return False


#: how long the command may take to end after the signal: generous, because the full suite on 2 cores beside a
#: campaign once took more than 20 s for SIGINT (the assertions are that it ends and frees its ports, not how fast)
EXIT_TIMEOUT = 60


def _end(proc):
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=10)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGKILL],
                         ids=lambda s: s.name)
def test_a_signal_stops_every_server_the_replay_started(results, sig):
    proc, _ = _start(results)
    try:
        url = _read_url(proc, None)
        server, listening = _server_of(proc)
        ports = {p for _, p in listening}
        assert url.startswith("http://127.0.0.1:")
        assert int(url.split(":")[2].split("/")[0]) in ports
        assert not _sigint_ignored_or_blocked(proc.pid)  # the harness: a job as a terminal starts it
        proc.send_signal(sig)
        proc.wait(timeout=EXIT_TIMEOUT)
        if sig in (signal.SIGTERM, signal.SIGHUP):  # an orderly end: the exit status of an interrupted command
            assert proc.returncode == 130, proc.stdout.read()
        elif sig == signal.SIGINT:  # Ctrl-C stops playing, then the command ends as after the last play
            assert proc.returncode in (0, 130), proc.stdout.read()
        assert _gone(server, ports), f"after {sig.name} the server {server.pid} or one of its ports {sorted(ports)} is still there"
    finally:
        _end(proc)


def test_a_sigint_the_command_inherited_as_ignored_stays_ignored_and_sigterm_still_stops_it(results):
    """A script's background job (``ppgeneric replay DIR &``) starts with SIGINT ignored, so that Ctrl-C in the
    terminal does not reach it: the replay keeps it so (it plays on), as Unix programs and Python do, and SIGTERM,
    what a script or a supervisor sends, still stops it and every server it started."""
    proc, _ = _start(results, sigint="SIG_IGN")
    try:
        _read_url(proc, None)
        server, listening = _server_of(proc)
        ports = {p for _, p in listening}
        assert _sigint_ignored_or_blocked(proc.pid) or not Path("/proc").is_dir()
        proc.send_signal(signal.SIGINT)
        with pytest.raises(subprocess.TimeoutExpired):
            proc.wait(timeout=3)  # still playing: 60 s of replay
        assert server.is_running()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=EXIT_TIMEOUT)
        assert proc.returncode == 130, proc.stdout.read()
        assert _gone(server, ports), f"after SIGTERM the server {server.pid} or one of its ports {sorted(ports)} is still there"
    finally:
        _end(proc)


def test_the_page_is_served_on_127_0_0_1_by_default_and_on_host_when_asked(results):
    proc, _ = _start(results)
    try:
        _read_url(proc, None)
        server, listening = _server_of(proc)
        assert {ip for ip, _ in listening} == {"127.0.0.1"}, listening  # nothing on 0.0.0.0 or [::]
    finally:
        proc.send_signal(signal.SIGTERM)
        _end(proc)
    assert _gone(server, {p for _, p in listening})
    proc, _ = _start(results, "--host", "0.0.0.0")
    try:
        url = _read_url(proc, None)
        server, listening = _server_of(proc)
        web_port = int(url.split(":")[2].split("/")[0])
        by_port = {p: ip for ip, p in listening}
        assert by_port[web_port] == "0.0.0.0"  # the page, for remote viewing
        assert all(ip == "127.0.0.1" for ip, p in listening if p != web_port)  # the scene's control socket stays local
    finally:
        proc.send_signal(signal.SIGTERM)
        _end(proc)
    assert _gone(server, {p for _, p in listening})


def test_the_end_of_input_in_a_terminal_stops_the_server(results):
    proc, master = _start(results, tty=True)
    try:
        _read_url(proc, master)  # it waits at "Enter: play the run ..."
        server, listening = _server_of(proc)
        os.write(master, b"\x04")  # Ctrl-D: the end of input
        proc.wait(timeout=EXIT_TIMEOUT)
        assert proc.returncode == 0
        assert _gone(server, {p for _, p in listening})
    finally:
        os.close(master)
        _end(proc)


def test_the_live_viewer_draws_a_task(tmp_path):
    import base64

    import numpy as np
    import umsgpack

    from ppgeneric.model import load_robot
    from ppgeneric.viz import ROOT
    from ppgeneric.viz.live import ViewerSession

    robot = load_robot(Path(__file__).resolve().parents[1] / "urdf" / "two_link.urdf")
    th = np.linspace(0, 2 * np.pi, 50)
    path = np.c_[0.5 + 0.1 * np.cos(th), np.zeros(50), 0.1 * np.sin(th)]
    with ViewerSession(robot) as s:
        s.draw_task({"path": path, "trace": path + 0.01, "trace_t": np.linspace(0, 1, 50), "fault_time": 0.5})
        html = s.static_html()
    cmds = [umsgpack.unpackb(base64.b64decode(b)) for b in re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)]
    drawn = {c["path"]: c for c in cmds if c["type"] == "set_object"}
    for name in ("path", "trace", "trace_after_fault"):
        assert f"/meshcat/{ROOT}/task/{name}" in drawn
    pts = np.frombuffer(drawn[f"/meshcat/{ROOT}/task/path"]["object"]["geometries"][0]["data"]["attributes"]["position"]["array"].data,
                        dtype=np.float32).reshape(-1, 3)
    assert np.allclose(pts, path, atol=1e-6)
