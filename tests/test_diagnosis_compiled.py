"""The compiled momentum observer (``_diagnosis_kernels``) against its numpy reference, over arming, a LOE and a stuck joint.

The 0.3 s stored reference runs end before the diagnoser arms (0.5 s of
calibration at least); here a 3 s accommodated run on the paper's arm goes
through calibration, arming, the effectiveness fit and a dead-joint
declaration with both implementations.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import ppgeneric.diagnosis.residual as diagnosis
from ppgeneric.api import run_setup
from ppgeneric.scenario import build, load_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper_2dof_accommodated.toml"


def _run(monkeypatch, compiled: bool):
    if not compiled:
        monkeypatch.setattr(diagnosis, "_DK", None)
    setup = build(load_scenario(SCENARIO))
    res = run_setup(setup, horizon=3.0)
    monkeypatch.undo()
    assert setup.controller.diagnoser._compiled is compiled
    return res


def test_compiled_diagnoser_matches_numpy(monkeypatch):
    a, b = _run(monkeypatch, False), _run(monkeypatch, True)
    assert a.completed and b.completed and len(a.t) == len(b.t) == 3000
    da, db = a.controller_report["diagnosis"], b.controller_report["diagnosis"]
    assert da["armed_at"] == db["armed_at"] and da["armed_at"] is not None
    assert [d["joint"] for d in da["declarations"]] == [d["joint"] for d in db["declarations"]] == ["joint2"]
    assert [d["t"] for d in da["declarations"]] == [d["t"] for d in db["declarations"]]
    for key in ("fdi_residual", "fdi_xi_hat", "fdi_offset"):
        scale = 1.0 + np.max(np.abs(a.signals[key]))
        assert np.max(np.abs(a.signals[key] - b.signals[key])) <= 1e-9 * scale, key
    for key in ("fdi_dead", "fdi_excited", "fdi_armed"):
        np.testing.assert_array_equal(a.signals[key], b.signals[key], err_msg=key)
    assert np.max(np.abs(a.q - b.q)) < 1e-10


def _monitor_setup(name: str):
    from ppgeneric.scenario import read_toml, scenario_from_dict

    path = SCENARIO.parent / name
    data = read_toml(path)
    data["diagnosis"] = {}  # a monitoring-only diagnoser around the scenario's controller
    if name.startswith("panda"):
        data["faults"] = [{"joint": "panda_joint6", "mode": "stuck", "start": 1.0}]
        data["controller"] = {"kind": "rl_ppftc"}  # the arm scenarios now run rl_ppftc_fdi: monitor plain RL-PPFTC here
    return build(scenario_from_dict(data, path.parent.resolve(), name))


def test_compiled_monitor_matches_numpy(monkeypatch):
    """Monitor mode: on the Panda (torque limits) the diagnoser shares RL-PPFTC's M0, G0 and runs after it."""
    for name in ("paper_2dof.toml", "panda_wrist_stuck.toml"):
        runs = []
        for compiled in (False, True):
            if not compiled:
                monkeypatch.setattr(diagnosis, "_DK", None)
            setup = _monitor_setup(name)
            runs.append(run_setup(setup, horizon=3.0))
            monkeypatch.undo()
            assert setup.controller.diagnoser._compiled is compiled
            if compiled and name.startswith("panda"):
                assert setup.controller._share and setup.controller.diagnoser.dyn is setup.controller.inner.dyn
        a, b = runs
        assert a.completed and b.completed
        np.testing.assert_array_equal(a.q, b.q)  # a monitor does not change the run
        da, db = a.controller_report["diagnosis"], b.controller_report["diagnosis"]
        assert da["armed_at"] == db["armed_at"] is not None
        assert [(d["joint"], d["t"]) for d in da["declarations"]] == [(d["joint"], d["t"]) for d in db["declarations"]]
        for key in ("fdi_residual", "fdi_xi_hat", "fdi_offset"):
            scale = 1.0 + np.max(np.abs(a.signals[key]))
            assert np.max(np.abs(a.signals[key] - b.signals[key])) <= 1e-9 * scale, (name, key)
        for key in ("fdi_dead", "fdi_excited", "fdi_armed"):
            np.testing.assert_array_equal(a.signals[key], b.signals[key], err_msg=f"{name} {key}")
