"""The visualisation wired into the CLI: ``run`` writes animation.html, ``run --viz``, ``ppgeneric replay``.

The pages are decoded as in test_viz.py (meshcat's commands, base64 msgpack)
and checked against the recorded run: the robot's geometry, its ghost, one
animation frame per 1/30 s placed as Pinocchio places the recorded ``q``, and
the faulty link's red copy switched on at the fault's start. The live paths
start real meshcat servers and check they are gone afterwards.
"""

from __future__ import annotations

import json
import re
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

import ppgeneric.cli.replay
import ppgeneric.viz
from conftest import SCENARIOS
from ppgeneric.cli.main import main
from ppgeneric.viz.scene import _node_names
from test_viz import (
    check_keys_cover_run,
    check_pose,
    clips_by_path,
    node,
    objects_by_path,
    page_commands,
    placements,
    track,
)

PAPER = SCENARIOS / "paper_2dof.toml"
HORIZON = 0.3


def _run(out: Path, *extra: str, horizon: float = HORIZON) -> int:
    return main(["run", str(PAPER), "--out", str(out), "--horizon", str(horizon), "--no-progress", "--no-plots", *extra])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _meshcat_children() -> list[psutil.Process]:
    found = []
    for p in psutil.Process().children(recursive=True):
        try:
            if any("ZMQWebSocketBridge" in part for part in p.cmdline()):
                found.append(p)
        except psutil.NoSuchProcess:
            pass
    return found


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """``ppgeneric run scenarios/paper_2dof.toml --horizon 0.3``, once for the module."""
    out = tmp_path_factory.mktemp("paper") / "results"
    assert _run(out) == 0
    return out


@pytest.fixture(scope="module")
def robot(paper_run):
    robot, _ = ppgeneric.viz.load_run(paper_run)
    return robot


@pytest.fixture
def batch(monkeypatch):
    """Not a terminal: play once, never ask."""
    monkeypatch.setattr(ppgeneric.cli.replay, "_is_interactive", lambda: False)


# --------------------------------------------------------------------------- run writes animation.html


def test_run_writes_the_animation_before_metrics(paper_run, robot):
    page, metrics = paper_run / "animation.html", paper_run / "metrics.json"
    assert page.is_file() and metrics.is_file()
    assert page.stat().st_mtime_ns <= metrics.stat().st_mtime_ns  # metrics.json is still the last file written
    assert not list(paper_run.glob(".*.tmp"))
    html = page.read_text(encoding="utf-8")
    assert "MeshCat.Viewer" in html and "<script src" not in html  # self-contained: opens offline
    commands = page_commands(html)
    objects, clips = objects_by_path(commands), clips_by_path(commands)
    names = _node_names(robot.visual_model)
    assert names == ["base_link_0", "link1_0", "link2_0"]
    with np.load(paper_run / "timeseries.npz") as z:
        t, q, q_ref = z["t"], z["q"], z["q_ref"]
    assert t[-1] == pytest.approx(HORIZON - 1e-3)
    for i, name in enumerate(names):
        assert node("robot", name, "visual") in objects  # the robot's geometry
        clip = clips[node("robot", name)]
        keys = check_keys_cover_run(clip, t, 30)  # its frames, the whole run at 30 per second
        assert len(keys) == 10
        sample = [int(round(k["time"] / 30 / 1e-3)) for k in keys]
        for j in (0, len(keys) // 2, -1):
            check_pose(keys, track(clip, ".quaternion"), j, placements(robot, q[sample[j]])[i])
    for name in ("link1_0", "link2_0"):  # the reference ghost, at the recorded q_ref
        ghost = clips[node("ghost", name)]
        check_pose(track(ghost, ".position"), track(ghost, ".quaternion"), -1, placements(robot, q_ref[-1])[names.index(name)])
    assert not [p for p in objects if p.endswith("/fault")]  # the paper's faults start at 1 s


def test_fault_turns_the_link_red_from_its_start(tmp_path):
    out = tmp_path / "r"
    assert _run(out, horizon=1.1) == 0  # joint1 loses effectiveness from 1.0 s
    commands = page_commands((out / "animation.html").read_text(encoding="utf-8"))
    objects, clips = objects_by_path(commands), clips_by_path(commands)
    assert {p for p in objects if p.endswith("/fault")} == {node("robot", "link1_0", "fault")}
    keys = track(clips[node("robot", "link1_0", "fault")], ".visible")
    assert [(k["time"], k["value"]) for k in keys] == [(0.0, False), (pytest.approx(1.0 * 30), True)]


def test_no_html_skips_it_and_removes_a_stale_one(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / "animation.html").write_text("an older run")
    assert _run(out, "--no-html", horizon=0.05) == 0
    assert not (out / "animation.html").exists() and (out / "metrics.json").is_file()


def test_scenario_json_records_where_relative_paths_start(paper_run):
    sc = json.loads((paper_run / "scenario.json").read_text())
    assert sc["robot"]["source"] == "../urdf/two_link.urdf"  # as written in the scenario file
    assert Path(sc["base_dir"]) == SCENARIOS.resolve()


# --------------------------------------------------------------------------- replay --html


def test_replay_html_from_another_folder(paper_run, tmp_path, monkeypatch, capsys):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["replay", str(paper_run), "--html", "out.html"]) == 0
    assert "out.html" in capsys.readouterr().out
    assert sorted(p.name for p in elsewhere.iterdir()) == ["out.html"]
    ours = clips_by_path(page_commands((elsewhere / "out.html").read_text(encoding="utf-8")))
    recorded = clips_by_path(page_commands((paper_run / "animation.html").read_text(encoding="utf-8")))
    assert ours == recorded  # the same run, frame for frame


def test_replay_of_a_folder_without_base_dir(paper_run, tmp_path, monkeypatch):
    """Results written before scenario.json had base_dir: the repository's scenarios/ folder is tried."""
    old = tmp_path / "old"
    shutil.copytree(paper_run, old)
    sc = json.loads((old / "scenario.json").read_text())
    del sc["base_dir"]
    (old / "scenario.json").write_text(json.dumps(sc))
    monkeypatch.chdir(tmp_path)
    assert main(["replay", str(old), "--html", "old.html"]) == 0
    assert (tmp_path / "old.html").stat().st_size > 0


def test_replay_errors_are_clear(paper_run, tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nothing"), "--html", "x.html"]) == 2
    assert "results folder not found" in capsys.readouterr().err
    broken = tmp_path / "broken"
    shutil.copytree(paper_run, broken)
    sc = json.loads((broken / "scenario.json").read_text())
    sc["robot"]["source"] = "../urdf/gone.urdf"
    (broken / "scenario.json").write_text(json.dumps(sc))
    assert main(["replay", str(broken), "--html", str(tmp_path / "x.html")]) == 2
    err = capsys.readouterr().err
    assert "robot.source '../urdf/gone.urdf' not found" in err and str(SCENARIOS.resolve() / "../urdf/gone.urdf") in err
    assert main(["replay", str(paper_run), "--speed", "0"]) == 2
    assert "--speed must be > 0" in capsys.readouterr().err
    assert not (tmp_path / "x.html").exists()


# --------------------------------------------------------------------------- live viewer


def test_replay_with_a_busy_port_exits_2_quickly(paper_run, capsys, batch):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        start = time.monotonic()
        assert main(["replay", str(paper_run), "--port", str(port)]) == 2
        assert time.monotonic() - start < 10
    err = capsys.readouterr().err
    assert re.search(rf"ppgeneric: error: .*port {port}.*in use", err), err
    assert not _meshcat_children()


def test_run_viz_with_a_busy_port_fails_before_simulating(tmp_path, capsys, batch):
    out = tmp_path / "r"
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert _run(out, "--viz", "--viz-port", str(port)) == 2
    assert re.search(rf"port {port}.*in use", capsys.readouterr().err)
    assert not out.exists()  # nothing was simulated


def test_run_viz_replays_live_and_stops_its_server(tmp_path, capsys, batch):
    port = _free_port()
    out = tmp_path / "r"
    start = time.monotonic()
    assert _run(out, "--viz", "--viz-port", str(port)) == 0
    elapsed = time.monotonic() - start
    stdout = capsys.readouterr().out
    assert f"meshcat viewer: http://127.0.0.1:{port}/static/" in stdout
    assert stdout.index("meshcat viewer:") < stdout.index("controller:")  # the URL comes before the simulation
    assert "playing 0.299 s at 1x real time" in stdout
    assert elapsed >= HORIZON - 1e-3  # the replay keeps to the clock
    assert (out / "metrics.json").is_file() and (out / "animation.html").is_file()
    assert not _port_open(port) and not _meshcat_children()


def test_replay_in_a_terminal_plays_until_q(paper_run, monkeypatch, capsys):
    monkeypatch.setattr(ppgeneric.cli.replay, "_is_interactive", lambda: True)
    answers = iter(["", "", "q"])  # play, play again, quit
    monkeypatch.setattr("builtins.input", lambda prompt="": next(answers))
    assert main(["replay", str(paper_run), "--speed", "3"]) == 0
    stdout = capsys.readouterr().out
    assert stdout.count("playing 0.299 s at 3x real time") == 2
    port = int(re.search(r"meshcat viewer: http://127\.0\.0\.1:(\d+)/", stdout).group(1))
    assert not _port_open(port) and not _meshcat_children()
