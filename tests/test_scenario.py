"""Scenario files: every kind of bad input is refused with a ScenarioError naming the key and the problem."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import tomllib

from conftest import REPO, SCENARIOS
from ppgeneric.errors import PPGenericError, ScenarioError
from ppgeneric.scenario.assembly import build
from ppgeneric.scenario.schema import load_scenario, scenario_from_dict, scenario_to_dict

PAPER = SCENARIOS / "paper_2dof.toml"


@pytest.fixture
def base() -> dict:
    """Load the paper's main scenario as a dict, its URDF path made absolute."""
    data = tomllib.loads(PAPER.read_text())
    data["robot"]["source"] = str(REPO / "urdf" / "two_link.urdf")
    return data


def _refused(data: dict, *fragments: str, at_build: bool = False) -> str:
    """Validate (and optionally build) ``data``; return the ScenarioError's message after checking fragments."""
    with pytest.raises(ScenarioError) as info:
        sc = scenario_from_dict(data, SCENARIOS)
        if at_build:
            build(sc)
        else:
            pytest.fail("validation accepted a bad scenario")
    msg = str(info.value)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in the message:\n{msg}"
    return msg


def _set(data: dict, path: str, value) -> dict:
    d = data
    keys = path.split(".")
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d.setdefault(k, {})
    if isinstance(d, list):
        d[int(keys[-1])] = value
    else:
        d[keys[-1]] = value
    return data


# ---------------------------------------------------------------------------
# Refused at validation (scenario_from_dict / load_scenario)
# ---------------------------------------------------------------------------

BAD_AT_VALIDATION = [
    # (dotted path, value, fragments the message must contain)
    ("colour", "red", ["colour", "unknown key"]),
    ("simulation.horizont", 3.0, ["simulation.horizont", "unknown key"]),
    ("plant.perturbation.links.link1.mass_scal", 2.0, ["plant.perturbation.links.link1.mass_scal", "unknown key"]),
    ("controller.foo", 1, ["controller.foo", "unknown key"]),
    ("controller.gains", {"k9": 1.0}, ["controller.gains", "unknown gain", "k9", "k1"]),
    ("simulation.horizon", "long", ["simulation.horizon", "valid number", "'long'"]),
    ("initial.q", "up", ["initial.q", "valid list"]),
    ("simulation.T_d", 0.0, ["simulation.T_d", "must be > 0 s"]),
    ("simulation.T_d", -1.0, ["simulation.T_d", "must be > 0 s", "-1.0"]),
    ("simulation.horizon", -5.0, ["simulation.horizon", "must be > 0 s"]),
    ("plant.perturbation.links", {"link1": {"mass_scale": -1.0}}, ["plant.perturbation.links.link1.mass_scale", "must be > 0"]),
    ("plant.perturbation.links", {"link2": {"inertia_scale": 0.0}}, ["plant.perturbation.links.link2.inertia_scale", "must be > 0"]),
    ("plant.torque_limit", -3.0, ["plant.torque_limit", "must be > 0"]),
    ("controller.kind", "mpc", ["controller.kind", "unknown controller 'mpc'", "rl_ppftc", "ctc"]),
    ("faults.0.mode", "broken", ["faults.0.mode", "unknown fault mode 'broken'", "loe", "stuck"]),
    ("faults.0.effectiveness", 1.5, ["faults.0", "loe effectiveness", "(0, 1)"]),
    ("faults.1.start", -1.0, ["faults.1", "start must be >= 0"]),
    ("disturbance.0.kind", "wind", ["disturbance.0.kind", "'wind'"]),
    ("simulation.integrator", "leapfrog", ["simulation.integrator", "'rk4'", "'euler'"]),
]


@pytest.mark.parametrize("path, value, fragments", BAD_AT_VALIDATION, ids=[f"{p}={v!r}" for p, v, _ in BAD_AT_VALIDATION])
def test_bad_value_refused_naming_key_and_problem(base, path, value, fragments):
    _refused(_set(base, path, value), *fragments)


def test_missing_required_section_refused(base):
    del base["robot"]
    _refused(base, "robot", "required key is missing")
    data = tomllib.loads(PAPER.read_text())
    del data["controller"]["kind"]
    _refused(data, "controller.kind", "required key is missing")


def test_every_problem_is_listed_at_once(base):
    _set(base, "simulation.horizont", 3.0)
    _set(base, "simulation.T_d", -2.0)
    msg = _refused(base, "simulation.horizont", "simulation.T_d")
    assert msg.count("\n  ") == 2


def test_scenario_error_is_a_value_error_and_a_ppgeneric_error(base):
    with pytest.raises(ValueError):
        scenario_from_dict(_set(base, "colour", "red"))
    with pytest.raises(PPGenericError):
        scenario_from_dict(_set(base, "colour", "red"))


# ---------------------------------------------------------------------------
# Refused when built (they need the robot: joint and link names, sizes)
# ---------------------------------------------------------------------------

BAD_AT_BUILD = [
    ("faults.0.joint", "elbow", ["faults[0].joint", "unknown joint 'elbow'", "joint1, joint2"]),
    ("plant.perturbation.links", {"forearm": {"mass_scale": 1.1}}, ["plant.perturbation.links.forearm", "unknown link 'forearm'", "links are", "link1"]),
    ("initial.q", [-1.3, 0.7, 0.1], ["initial.q", "expected 2 values", "got 3"]),
    ("initial.q", [-1.3], ["initial.q", "expected 2 values", "got 1"]),
    ("initial.v", [0.0, 0.0, 0.0], ["initial.v", "expected 2 values"]),
    ("controller.T_d", -1.0, ["controller", "T_d must be > 0"]),
    ("controller.T_d", 0.0, ["controller", "T_d must be > 0"]),
    ("controller.kappa", 1.0, ["controller", "kappa must be > 1"]),
    ("controller.aleph_inf", 2.0, ["controller", "aleph_inf", "(0, pi/2)"]),
    ("controller.gains", {"k1": -1.0}, ["controller", "k1", "must be > 0"]),
    ("robot.source", "/nonexistent/arm.urdf", ["robot", "not found", "/nonexistent/arm.urdf"]),
]


@pytest.mark.parametrize("path, value, fragments", BAD_AT_BUILD, ids=[f"{p}={v!r}" for p, v, _ in BAD_AT_BUILD])
def test_bad_value_refused_at_build_naming_key_and_problem(base, path, value, fragments):
    _refused(_set(base, path, value), *fragments, at_build=True)


def test_gain_of_wrong_type_is_a_scenario_error_not_a_type_error(base):
    _set(base, "controller.gains", {"k1": "big"})
    _refused(base, "controller", at_build=True)


# ---------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------


def _scenario_file(tmp_path: Path, text: str) -> Path:
    text = text.replace('source = "../urdf/two_link.urdf"', f'source = "{REPO / "urdf" / "two_link.urdf"}"')
    path = tmp_path / "case.toml"
    path.write_text(text)
    return path


def test_bad_toml_syntax(tmp_path):
    path = _scenario_file(tmp_path, PAPER.read_text().replace("horizon = 20.0", "horizon = = 20.0"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    msg = str(info.value)
    assert "not valid TOML" in msg and str(path) in msg and "line" in msg


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="scenario file not found") as info:
        load_scenario(tmp_path / "nope.toml")
    assert "nope.toml" in str(info.value)


def test_file_error_names_the_file_and_key(tmp_path):
    path = _scenario_file(tmp_path, PAPER.read_text().replace("horizon = 20.0", "horizont = 20.0"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(path) in str(info.value) and "simulation.horizont: unknown key" in str(info.value)


def test_relative_urdf_is_resolved_from_the_scenario_folder(tmp_path):
    # the repo file names its URDF relative to scenarios/; a copy elsewhere must fail to find it, saying where it looked
    copy_path = tmp_path / "paper.toml"
    copy_path.write_text(PAPER.read_text())
    sc = load_scenario(copy_path)
    with pytest.raises(ScenarioError, match="robot") as info:
        build(sc)
    assert str(tmp_path / ".." / "urdf" / "two_link.urdf") in str(info.value)


# ---------------------------------------------------------------------------
# The repo's scenarios: load, build, round-trip
# ---------------------------------------------------------------------------

#: scenario files (study files in the same folder, with no robot or controller, are not scenarios)
REPO_SCENARIOS = [p for p in sorted(SCENARIOS.glob("*.toml")) if {"robot", "controller"} <= set(tomllib.loads(p.read_text()))]


def test_repo_has_the_paper_scenarios():
    names = {p.name for p in REPO_SCENARIOS}
    assert {"paper_2dof.toml", "paper_2dof_nofault.toml", "paper_2dof_limited.toml"} <= names


@pytest.mark.parametrize("path", REPO_SCENARIOS, ids=[p.stem for p in REPO_SCENARIOS])
def test_repo_scenario_round_trips_through_scenario_to_dict(path):
    sc = load_scenario(path)
    d = scenario_to_dict(sc)
    again = scenario_from_dict(json.loads(json.dumps(d, allow_nan=False)), sc.base_dir)  # as scenario.json stores it
    assert again == sc
    assert scenario_to_dict(again) == d
    # defaults are filled in: the dict is the scenario exactly as run
    assert d["simulation"]["horizon"] == sc.simulation.horizon and "control_rate" in d["simulation"]
    assert d["controller"]["kind"] == sc.controller.kind


def test_round_trip_keeps_non_default_values(base):
    _set(base, "controller.gains", {"gamma_u1": 7.5, "robust_gain": "scalar"})
    _set(base, "plant.perturbation.links", {"link2": {"mass_scale": 1.3, "com_offset": [0.01, 0.0, -0.02]}})
    sc = scenario_from_dict(copy.deepcopy(base), SCENARIOS)
    d = scenario_to_dict(sc)
    assert d["controller"]["gains"] == {"gamma_u1": 7.5, "robust_gain": "scalar"}
    assert d["plant"]["perturbation"]["links"]["link2"]["com_offset"] == [0.01, 0.0, -0.02]
    assert scenario_from_dict(json.loads(json.dumps(d)), SCENARIOS) == sc


@pytest.mark.parametrize("path", [p for p in REPO_SCENARIOS if p.stem.startswith("paper_2dof")], ids=lambda p: p.stem)
def test_paper_scenarios_build(path):
    setup = build(load_scenario(path))
    assert setup.robot.nv == 2
    assert setup.horizon == 20.0 and setup.control_dt == pytest.approx(1e-3) and setup.steady_from == 2.0
    assert list(setup.q0) == [-1.3, 0.7]
    assert setup.robot.gravity == 9.8
