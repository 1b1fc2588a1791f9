"""The ``ppgeneric run`` command: exit codes, the results folder, strict JSON, atomic writing."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import ppgeneric.report.plots
from conftest import REPO, SCENARIOS
from ppgeneric.cli.main import main

PAPER = SCENARIOS / "paper_2dof.toml"
HORIZON = 0.5
PLOTS = ["tracking.png", "errors.png", "torques.png", "weights.png", "performance_index.png"]
STATS = ("RMSE", "ME", "SD", "MAE")


def _strict_json(path: Path):
    """``json.loads`` that refuses the non-standard NaN / Infinity literals."""

    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name} in {path.name}")

    return json.loads(path.read_text(), parse_constant=refuse)


def _short_scenario(tmp_path: Path, steady_from: float) -> Path:
    """Write the paper's scenario with an absolute URDF path and a steady window inside a short run."""
    text = PAPER.read_text().replace('source = "../urdf/two_link.urdf"', f'source = "{REPO / "urdf" / "two_link.urdf"}"')
    text = text.replace("steady_from = 2.0", f"steady_from = {steady_from}")
    path = tmp_path / "short.toml"
    path.write_text(text)
    return path


def _stats(te: np.ndarray) -> dict[str, float]:
    return {"RMSE": np.sqrt(np.mean(te**2)), "ME": np.mean(te), "SD": np.std(te), "MAE": np.max(te)}


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    """``ppgeneric run scenarios/paper_2dof.toml --horizon 0.5``, once for the module."""
    out = tmp_path_factory.mktemp("paper")
    code = main(["run", str(PAPER), "--out", str(out), "--horizon", str(HORIZON), "--no-progress"])
    return code, out


def test_run_exits_zero_and_writes_every_file(paper_run):
    code, out = paper_run
    assert code == 0
    for name in ["metrics.json", "timeseries.csv", "timeseries.npz", "scenario.json", "plant.urdf", *PLOTS]:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for name in PLOTS:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert not list(out.glob(".*.tmp")), "temporary files left behind"


def test_metrics_json_is_strict_and_labelled(paper_run):
    _, out = paper_run
    m = _strict_json(out / "metrics.json")
    assert m["completed"] is True and m["divergence"] is None
    assert m["simulated_time"] == pytest.approx(HORIZON)
    for group in ("all_joints", "actuated_joints"):
        g = m[group]
        assert g["joints"] == ["joint1", "joint2"]
        assert g["window_steady"] == "t >= 2 s"
        for window in ("whole", "steady"):
            assert set(STATS) <= set(g[window])
            for name in ("joint1", "joint2"):
                assert set(STATS) <= set(g["per_joint"][name][window])
    # the whole-run figures are numbers; the steady window (t >= 2 s) is empty in a 0.5 s run
    assert all(isinstance(m["all_joints"]["whole"][s], float) for s in STATS)
    assert m["all_joints"]["steady"]["samples"] == 0
    assert "rad" in m["units"]


def test_timeseries_csv_and_npz(paper_run):
    _, out = paper_run
    csv = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    assert len(csv) == round(HORIZON * 1000.0)  # horizon x control rate
    with np.load(out / "timeseries.npz") as z:
        t, err, u = z["t"], z["error"], z["commanded_torque"]
        assert list(z["joint_names"]) == ["joint1", "joint2"]
        assert "signal.weight_norms" in z.files and "signal.envelope" in z.files
    assert t.shape == (500,) and err.shape == (500, 2)
    np.testing.assert_allclose(t, np.arange(500) * 1e-3, atol=1e-12)
    np.testing.assert_allclose(csv["t"], t, atol=1e-9)
    # genfromtxt drops the dot of "error.joint1"
    np.testing.assert_allclose(csv["errorjoint1"], err[:, 0], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(csv["commanded_torquejoint2"], u[:, 1], rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(err[0], [-1.3 - 0.08, 0.7 - 0.08], atol=1e-12)  # q(0) - q_d(0)


def test_scenario_json_and_plant_urdf(paper_run):
    _, out = paper_run
    sc = _strict_json(out / "scenario.json")
    assert sc["simulation"]["horizon"] == HORIZON  # as run, not as written in the file
    assert sc["controller"]["kind"] == "rl_ppftc" and sc["initial"]["q"] == [-1.3, 0.7]
    plant = pin.buildModelFromXML((out / "plant.urdf").read_text())
    nominal = pin.buildModelFromUrdf(str(REPO / "urdf" / "two_link.urdf"))
    assert (plant.nq, plant.nv) == (2, 2)
    masses = [plant.inertias[j].mass for j in (1, 2)]
    nominal_masses = [nominal.inertias[j].mass for j in (1, 2)]
    assert nominal_masses == pytest.approx([1.8, 1.6])
    # the true plant is perturbed (random_size = 0.2): every mass moved, by at most 20 %
    for m_true, m0 in zip(masses, nominal_masses):
        assert m_true != pytest.approx(m0, rel=1e-6)
        assert abs(m_true / m0 - 1) <= 0.2 + 1e-12


def test_metrics_values_match_the_recorded_errors(tmp_path):
    path = _short_scenario(tmp_path, steady_from=0.25)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--horizon", "0.4", "--no-progress", "--no-plots"]) == 0
    m = _strict_json(out / "metrics.json")
    with np.load(out / "timeseries.npz") as z:
        t, err = z["t"], z["error"]
    steady = t >= 0.25 - 1e-12
    expect = {
        ("whole", None): _stats(np.linalg.norm(err, axis=1)),
        ("steady", None): _stats(np.linalg.norm(err[steady], axis=1)),
    }
    for i, name in enumerate(["joint1", "joint2"]):
        expect[("whole", name)] = _stats(np.abs(err[:, i]))
        expect[("steady", name)] = _stats(np.abs(err[steady, i]))
    a = m["all_joints"]
    assert a["window_steady"] == "t >= 0.25 s"
    for (window, joint), stats in expect.items():
        got = a[window] if joint is None else a["per_joint"][joint][window]
        for s in STATS:
            assert got[s] == pytest.approx(stats[s], rel=1e-12), (window, joint, s)
    assert a["steady"]["samples"] == int(steady.sum()) == 150
    assert not (out / "tracking.png").exists()  # --no-plots


def test_bad_scenario_exits_2_with_message_on_stderr(tmp_path, capsys):
    path = _short_scenario(tmp_path, 2.0)
    path.write_text(path.read_text().replace("horizon = 20.0", "horizont = 20.0"))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "simulation.horizont" in err and "unknown key" in err
    assert not (out / "metrics.json").exists()


def test_missing_scenario_exits_2(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    assert "nope.toml" in capsys.readouterr().err


def test_plotting_failure_leaves_no_metrics_json(tmp_path, monkeypatch, capsys):
    path = _short_scenario(tmp_path, 2.0)
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text('{"stale": true}\n')  # a previous, complete run's metrics
    real_tracking = ppgeneric.report.plots.plot_tracking

    def plot_all_then_fail(out_dir, result, steady_from, model=None):
        real_tracking(Path(out_dir) / "tracking.png", result, model)  # one plot written, then a crash midway
        raise RuntimeError("plotting crashed")

    monkeypatch.setattr(ppgeneric.report.plots, "plot_all", plot_all_then_fail)
    monkeypatch.delenv("PPGENERIC_TRACEBACK", raising=False)
    # issue 14: an unexpected exception is no bare traceback: a one-line message, exit 1, the traceback in a file
    assert main(["run", str(path), "--out", str(out), "--horizon", "0.2", "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "RuntimeError: plotting crashed" in err and "full traceback: " in err
    written = Path(err.split("full traceback: ")[1])
    assert written.parent == out and "plot_all_then_fail" in written.read_text()
    written.unlink()
    assert not (out / "metrics.json").exists(), "an incomplete results folder must not have a metrics.json"
    assert (out / "tracking.png").is_file() and (out / "timeseries.csv").is_file()
    assert not list(out.glob(".*.tmp"))
