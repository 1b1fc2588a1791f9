"""The compiled closed loop keeps the plant's hard stops and jammed joints.

The kernels do the free step's arithmetic; a step that ends beyond a stop, or one
with a jammed joint, is redone by ``Plant.step``. The whole run must equal the
generic loop (``Plant.step`` at every step) to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO
from ppgeneric.scenario import build, read_toml, run_setup, scenario_from_dict
from ppgeneric.sim.plant import Plant


def _run(name: str, faults: list[dict], compiled: bool, monkeypatch, horizon: float = 2.5):
    path = REPO / "scenarios" / name
    data = read_toml(path)
    data["faults"] = faults
    data["controller"] = {"kind": "ctc", "omega": 20.0}
    setup = build(scenario_from_dict(data, path.parent.resolve(), name))
    if not compiled:
        monkeypatch.setattr(Plant, "compiled_step_supported", lambda self: False)
    result = run_setup(setup, horizon=horizon)
    monkeypatch.undo()
    return result, setup.plant


@pytest.mark.parametrize("faults", [
    [{"joint": "panda_joint4", "mode": "outage", "start": 0.5}],   # falls onto its lower stop and rests there
    [{"joint": "panda_joint2", "mode": "jammed", "start": 0.5, "end": 1.5}],
])
def test_compiled_loop_equals_the_generic_loop_with_stops_and_locks(faults, monkeypatch):
    a, plant_a = _run("panda_nofault.toml", faults, compiled=True, monkeypatch=monkeypatch)
    b, plant_b = _run("panda_nofault.toml", faults, compiled=False, monkeypatch=monkeypatch)
    assert plant_a.compiled_step_supported()
    assert a.completed and b.completed
    if faults[0]["mode"] == "outage":
        assert plant_a.impacts > 0 and plant_a.impacts == plant_b.impacts  # the stop was really reached
    scale = 1.0 + np.abs(b.q).max()
    assert np.abs(a.q - b.q).max() <= 1e-9 * scale
    assert np.abs(a.v - b.v).max() <= 1e-7 * (1.0 + np.abs(b.v).max())
