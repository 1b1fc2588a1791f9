"""Plug-in controllers: a package outside ppgeneric registers one through the
entry-point group ``ppgeneric.controllers`` and it runs in ``run``, ``study`` and
``sweep`` (on a Dask local cluster too) with no change to ppgeneric.

The plug-in distribution is built and installed by pip (``--target`` a temporary
folder put on ``sys.path`` and ``PYTHONPATH``, so the worker processes find it too),
exactly as a user's ``pip install`` would register it.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import tomllib

from ppgeneric.cli.main import main
from ppgeneric.controllers.registry import (
    REGISTRY,
    ControllerSpec,
    Params,
    PluginError,
    load_plugins,
    register,
)
from ppgeneric.scenario.toml import dumps

REPO = Path(__file__).resolve().parents[1]
BASE = REPO / "scenarios" / "paper_2dof_nofault.toml"

PLUGIN = '''
"""A PD controller with nominal gravity, as an outside package would write it."""

import numpy as np

from ppgeneric.controllers import Controller, Params


class JointPD(Controller):
    """Joint-space PD plus the nominal gravity G0(q)."""

    name = "joint_pd"
    display = "Joint PD (plug-in)"

    class Params(Params):
        kp: float = 400.0
        kd: float = 40.0

    def __init__(self, robot, kp=400.0, kd=40.0, torque_limit=None):
        super().__init__(robot, torque_limit)
        self.kp, self.kd = kp, kd

    def compute(self, t, state, ref):
        e = self.dyn.error(state.q, ref.q)
        u = self.dyn.gravity(state.q) - self.kp * e - self.kd * (state.v - ref.v)
        return np.clip(u, -self.torque_limit, self.torque_limit)
'''


@pytest.fixture(scope="module")
def plugin(tmp_path_factory):
    """pip-install a throwaway plug-in distribution; yield its entry-point name."""
    src = tmp_path_factory.mktemp("plugin_src")
    (src / "ppg_joint_pd").mkdir()
    (src / "ppg_joint_pd" / "__init__.py").write_text(PLUGIN)
    (src / "pyproject.toml").write_text(textwrap.dedent("""
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "ppg-joint-pd"
        version = "0.1.0"

        [project.entry-points."ppgeneric.controllers"]
        joint_pd = "ppg_joint_pd:JointPD"

        [tool.setuptools]
        packages = ["ppg_joint_pd"]
    """))
    target = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
                    "--target", str(target), str(src)], check=True, capture_output=True, timeout=300)
    old_path, old_env = list(sys.path), os.environ.get("PYTHONPATH")
    sys.path.insert(0, str(target))
    os.environ["PYTHONPATH"] = os.pathsep.join([str(target), *([old_env] if old_env else [])])
    importlib.invalidate_caches()
    assert "joint_pd" in load_plugins() or "joint_pd" in REGISTRY
    yield "joint_pd"
    sys.path[:] = old_path
    if old_env is None:
        os.environ.pop("PYTHONPATH", None)
    else:
        os.environ["PYTHONPATH"] = old_env
    dict.pop(REGISTRY, "joint_pd", None)


def test_the_plugin_is_registered_with_its_parameter_model_and_display_name(plugin):
    spec = REGISTRY[plugin]
    assert spec.display == "Joint PD (plug-in)"
    assert set(spec.params.model_fields) == {"kp", "kd"}
    with pytest.raises(Exception, match="kq"):
        spec.params(kq=1.0)  # unknown keys are refused like the built-ins'


def test_run_with_the_plugin_kind_tracks(plugin, tmp_path):
    data = tomllib.loads(BASE.read_text())
    data["controller"] = {"kind": plugin, "kp": 900.0, "kd": 60.0}
    data["robot"]["source"] = str((BASE.parent / data["robot"]["source"]).resolve())
    sc = tmp_path / "pd.toml"
    sc.write_text(dumps(data))
    out = tmp_path / "out"
    rc = main(["run", str(sc), "--out", str(out), "--horizon", "3.0", "--no-progress", "--no-plots", "--no-html"])
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == plugin
    assert m["all_joints"]["steady"]["RMSE"] < 0.05  # a stiff PD + gravity tracks the perturbed arm roughly


def test_run_robot_with_the_plugin_controller(plugin, tmp_path, capsys):
    out = tmp_path / "robot"
    rc = main(["run", "--robot", str(REPO / "urdf" / "two_link.urdf"), "--controller", plugin, "--out", str(out),
               "--horizon", "0.3", "--no-progress", "--no-plots", "--no-html"])
    assert rc == 0
    assert json.loads((out / "metrics.json").read_text())["controller"] == plugin


def test_study_compares_the_plugin_with_a_builtin(plugin, tmp_path):
    study = tmp_path / "study.toml"
    study.write_text(textwrap.dedent(f"""
        name = "plugin_study"
        base = "{REPO / 'scenarios' / 'paper_2dof.toml'}"
        horizon = 3.0   # s: the steady window (t >= T_d = 2 s) is not empty
        workers = 2
        controllers = ["{plugin}", "pdg"]

        [controller_params.{plugin}]
        kp = 900.0

        [[fault_cases]]
        name = "none"
        faults = []

        [comparison]
        q = [-1.3, 0.7]
        fault_case = "none"
    """))
    out = tmp_path / "study_out"
    assert main(["study", str(study), "--out", str(out), "--no-progress"]) == 0
    report = (out / "report.md").read_text()
    assert "Joint PD (plug-in)" in report  # its display name, from its own class
    summary = json.loads((out / "study.json").read_text())
    assert summary["failed"] == 0


def test_sweep_runs_the_plugin_on_a_dask_local_cluster(plugin, tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(textwrap.dedent(f"""
        name = "plugin_sweep"
        base = "{BASE}"

        [override]
        simulation.horizon = 0.2
        simulation.T_d = 0.1
        metrics.steady_from = 0.1

        [grid]
        controllers = ["{plugin}", {{kind = "{plugin}", kp = 100.0, label = "soft"}}]
    """))
    out = tmp_path / "sweep_out"
    assert main(["sweep", str(sweep), "--out", str(out), "--workers", "2", "--no-progress"]) == 0
    csv = (out / "results.csv").read_text().splitlines()
    assert len(csv) == 3  # header + 2 cases
    assert all(",failed," not in row for row in csv[1:])


def test_a_name_registered_twice_is_a_clear_error():
    with pytest.raises(PluginError, match="registered twice"):
        register("ctc", Params, lambda r, p, c: None, "again")
    assert isinstance(REGISTRY["ctc"], ControllerSpec)
