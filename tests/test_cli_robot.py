"""``ppgeneric run --robot ARM``: an arm with no scenario runs on derived defaults and says what it assumed."""

from __future__ import annotations

import json

import pytest

from conftest import TWO_LINK_URDF
from ppgeneric.cli.main import main


def test_run_robot_urdf_prints_and_saves_its_assumptions(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["run", "--robot", str(TWO_LINK_URDF), "--horizon", "1.0", "--out", str(out), "--no-progress", "--no-plots"])
    assert code == 0
    text = capsys.readouterr().out
    for words in ("derived one from the model", "home [rad]", "locked joints: none", "A [rad]", "torque limits", "T_d = 0.5 s"):
        assert words in text
    assumptions = json.loads((out / "assumptions.json").read_text())
    assert assumptions["joints"] == ["joint1", "joint2"] and assumptions["source"] == str(TWO_LINK_URDF.resolve())
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"] and metrics["controller"] == "rl_ppftc_fdi"  # issue 11: the recommended controller
    assert metrics["simulated_time"] == pytest.approx(1.0)
    scenario = json.loads((out / "scenario.json").read_text())
    assert scenario["reference"]["home"] == assumptions["home"]
    # the derived scenario as a file to edit: it runs again and gives the same result
    again = tmp_path / "again"
    assert main(["run", str(out / "scenario.toml"), "--out", str(again), "--no-progress", "--no-plots"]) == 0
    assert json.loads((again / "metrics.json").read_text())["all_joints"] == metrics["all_joints"]


def test_run_robot_by_name_with_another_controller(tmp_path, capsys):
    out = tmp_path / "z1"
    assert main(["run", "--robot", "z1", "--controller", "ctc", "--horizon", "0.3", "--out", str(out), "--no-progress", "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "jointGripper" in text and "controller: ctc" in text
    assert json.loads((out / "metrics.json").read_text())["controller"] == "ctc"
    assert json.loads((out / "assumptions.json").read_text())["locked_joints"]["locked"] == {"jointGripper": 0.0}


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "--controller", "ctc"], "--controller goes with --robot"),
        (["run", "paper_2dof", "--robot", "ur5"], "not both"),
        (["run", "--robot", "no_such_robot"], "known names"),
        (["run", "--robot", str(TWO_LINK_URDF), "--controller", "lqr"], "valid"),
    ],
)
def test_run_robot_errors_exit_2_with_a_message(argv, message, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert message in capsys.readouterr().err
