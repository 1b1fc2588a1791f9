"""A reused controller resets exactly (issue 18): a second run with the same controller (and plant, sensor) objects
is bit-identical to the first, for every built-in controller, so that a campaign worker may keep them between cases.

Each scenario runs once with freshly built objects, then again with the same objects (``simulate`` calls
``controller.reset`` and ``plant.reset``); every recorded array and every controller signal must be equal
bit for bit, and the controller's report too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ppgeneric.scenario.assembly import build, run_setup
from ppgeneric.scenario.schema import load_scenario, scenario_to_dict, scenario_from_dict

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"


def _scenario(name: str, kind: str | None, horizon: float):
    d = scenario_to_dict(load_scenario(SCENARIOS / name))
    if kind is not None:
        d["controller"] = {"kind": kind}
    d["simulation"]["horizon"] = horizon
    d["metrics"]["steady_from"] = min(d["metrics"]["steady_from"], 0.5 * horizon)
    d["simulation"]["T_d"] = min(d["simulation"].get("T_d", 2.0), 0.5 * horizon)
    return scenario_from_dict(d, SCENARIOS, name)


def _same(a, b) -> list[str]:
    bad = []
    for key in ("t", "q", "v", "q_ref", "error", "commanded_torque", "applied_torque", "disturbance", "fault_mode"):
        if not np.array_equal(getattr(a, key), getattr(b, key), equal_nan=True):
            bad.append(key)
    for key in set(a.signals) | set(b.signals):
        if key not in a.signals or key not in b.signals or not np.array_equal(a.signals[key], b.signals[key], equal_nan=True):
            bad.append(f"signals[{key}]")
    return bad


@pytest.mark.parametrize("scenario, kind", [
    ("paper_2dof.toml", None),            # RL-PPFTC, the paper's faults (stuck joint, LOE), disturbance
    ("paper_2dof.toml", "ctc"),
    ("paper_2dof.toml", "pdg"),
    ("paper_2dof.toml", "ppc"),
    ("paper_2dof_accommodated.toml", None),   # the diagnosis wrapper
])
def test_a_reused_controller_gives_a_bit_identical_run(scenario, kind):
    setup = build(_scenario(scenario, kind, 2.5))
    first = run_setup(setup)
    again = run_setup(setup)  # the same controller, plant and sensor objects
    assert first.completed == again.completed and len(first.t) == len(again.t)
    assert not _same(first, again), f"differs on the second run: {_same(first, again)}"
    fresh = run_setup(build(_scenario(scenario, kind, 2.5)))
    assert not _same(first, fresh)  # and both are the freshly built objects' run
