"""``task_reconfig`` and its labelled ORACLE: the IK solved again without a lost joint, from the moment it is lost.

Short Panda runs of panda_task_circle_jammed.toml with another joint jammed early. The ORACLE
(told the fault) must reconfigure at the fault's start with that joint held, and name no lost
direction where the reduced arm still holds the pose (joint 3), one where it cannot (joint 4);
the diagnoser-driven variant reconfigures only on its diagnoser's declarations.
"""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import pytest

from ppgeneric.api import run
from ppgeneric.scenario.schema import scenario_from_dict

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
JAMMED = SCENARIOS / "panda_task_circle_jammed.toml"


def _scenario(joint: str, controller: str, start: float = 0.5, horizon: float = 1.2):
    d = copy.deepcopy(tomllib.loads(JAMMED.read_text()))
    d["simulation"]["horizon"] = horizon
    d["faults"] = [{"joint": joint, "mode": "jammed", "start": start}]
    d["controller"] = {"kind": controller}
    return scenario_from_dict(d, SCENARIOS)


@pytest.mark.parametrize("joint, lost", [("panda_joint3", set()), ("panda_joint4", {"x"})])
def test_the_oracle_reconfigures_at_the_fault_and_names_lost_directions(joint, lost):
    r = run(_scenario(joint, "task_reconfig_oracle"), plots=False, html=False)
    rep = r.metrics["controller_report"]["task_reconfiguration"]
    assert rep["oracle"] is True
    (event,) = rep["events"]
    assert event["t"] == pytest.approx(0.5, abs=1e-9) and event["fixed"] == [joint]
    assert set(event["lost_directions"]) >= lost and (lost or not event["lost_directions"])
    if not lost:  # the reduced arm's IK stays on the path after the blend
        assert event["ik_position_error_max_m"] < 2e-4
    assert set(r.metrics["task"]["lost_directions"]) == set(rep["lost_directions"])
    assert r.metrics["task"]["post_fault"][0]["fault_start"] == 0.5


def test_without_a_declaration_the_wrapper_changes_nothing():
    plain = run(_scenario("panda_joint3", "rl_ppftc_fdi", start=0.9, horizon=0.6), plots=False, html=False)
    wrapped = run(_scenario("panda_joint3", "task_reconfig", start=0.9, horizon=0.6), plots=False, html=False)
    assert wrapped.metrics["controller_report"]["task_reconfiguration"]["events"] == []
    assert (wrapped.result.q == plain.result.q).all()


def test_on_a_joint_space_reference_the_wrapper_is_the_inner_controller():
    d = tomllib.loads((SCENARIOS / "panda_wrist_stuck.toml").read_text())
    d["simulation"]["horizon"] = 0.2
    d["faults"] = [{"joint": "panda_joint6", "mode": "stuck", "start": 0.1}]
    runs = {}
    for kind in ("rl_ppftc_fdi", "task_reconfig_oracle"):
        d["controller"] = {"kind": kind}
        runs[kind] = run(scenario_from_dict(copy.deepcopy(d), SCENARIOS), plots=False, html=False)
    rep = runs["task_reconfig_oracle"].metrics["controller_report"]["task_reconfiguration"]
    assert rep["task_reference"] is False and rep["events"] == []
    assert (runs["task_reconfig_oracle"].result.q == runs["rl_ppftc_fdi"].result.q).all()
