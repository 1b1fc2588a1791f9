"""The arm scenarios (UR5, Panda, Kinova, Z1): they load as they say and run a short horizon in CI.

Each arm has a fault-free case and three fault cases (shoulder LOE, elbow
bias, stuck wrist) in ``scenarios/<arm>_<situation>.toml``. Here each runs
over 2 s (the files' own T_d = 1 s, faults moved from 4 s to 1.2 s so that
they act inside the run): no NaN, every actuated joint inside its
prescribed envelope after T_d, metrics written.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import tomllib

from conftest import REPO
from ppgeneric.api import run_setup
from ppgeneric.report.results import save_results
from ppgeneric.scenario.assembly import build, build_robot
from ppgeneric.scenario.schema import load_scenario, scenario_to_dict

SCENARIOS = REPO / "scenarios"
SITUATIONS = ("nofault", "shoulder_loe", "elbow_bias", "wrist_stuck")

#: What each arm's scenarios say: joints, locked joints, effort limits [N m] of the URDF,
#: configuration size, and the joints the faults act on.
ARMS = {
    "ur5": dict(
        joints=["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"],
        locked={}, effort=[150, 150, 150, 28, 28, 28], nq=6,
        faults={"shoulder_loe": "shoulder_lift_joint", "elbow_bias": "elbow_joint", "wrist_stuck": "wrist_1_joint"},
    ),
    "panda": dict(
        joints=[f"panda_joint{i}" for i in range(1, 8)],
        locked={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}, effort=[87, 87, 87, 87, 12, 12, 12], nq=7,
        faults={"shoulder_loe": "panda_joint2", "elbow_bias": "panda_joint4", "wrist_stuck": "panda_joint6"},
    ),
    "kinova": dict(
        joints=[f"j2s6s200_joint_{i}" for i in range(1, 7)],
        locked={}, effort=[40, 80, 40, 20, 20, 20], nq=9,
        faults={"shoulder_loe": "j2s6s200_joint_2", "elbow_bias": "j2s6s200_joint_3", "wrist_stuck": "j2s6s200_joint_5"},
    ),
    "z1": dict(
        joints=[f"joint{i}" for i in range(1, 7)],
        locked={"jointGripper": 0.0}, effort=[30, 60, 30, 30, 30, 30], nq=6,
        faults={"shoulder_loe": "joint2", "elbow_bias": "joint3", "wrist_stuck": "joint5"},
    ),
}
NAMES = [f"{arm}_{s}" for arm in ARMS for s in SITUATIONS]

HORIZON = 2.0  # [s]
FAULT_AT = 1.2  # [s]


# ---------------------------------------------------------------------------
# Helpers: robots loaded once per arm, short runs cached for the checks that share them
# ---------------------------------------------------------------------------

_robots: dict[str, object] = {}
_runs: dict[str, tuple] = {}


def _robot(sc):
    key = sc.robot.source
    if key not in _robots:
        _robots[key] = build_robot(sc)
    robot = _robots[key].copy()
    robot.set_gravity(sc.robot.gravity)
    return robot


def shortened(sc, horizon: float = HORIZON, fault_at: float = FAULT_AT):
    """Return the scenario over ``horizon`` seconds with its faults starting at ``fault_at``."""
    faults = [f.model_copy(update={"start": fault_at}) for f in sc.faults]
    return sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"horizon": horizon}), "faults": faults})


def short_run(name: str, out: Path):
    if name not in _runs:
        sc = shortened(load_scenario(SCENARIOS / f"{name}.toml"))
        setup = build(sc, _robot(sc))
        result = run_setup(setup)
        save_results(out, result, setup.steady_from, scenario_to_dict(sc), setup.plant.urdf_xml, plots=False)
        _runs[name] = (sc, setup, result, out)
    return _runs[name]


# ---------------------------------------------------------------------------
# The files
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("arm", list(ARMS))
def test_fault_files_differ_from_the_fault_free_case_only_in_their_faults(arm):
    base = tomllib.loads((SCENARIOS / f"{arm}_nofault.toml").read_text())
    assert "faults" not in base
    for situation in SITUATIONS[1:]:
        data = tomllib.loads((SCENARIOS / f"{arm}_{situation}.toml").read_text())
        assert data["name"] == f"{arm}_{situation}"
        (fault,) = data.pop("faults")
        assert fault["joint"] == ARMS[arm]["faults"][situation]
        assert fault["mode"] == {"shoulder_loe": "loe", "elbow_bias": "bias", "wrist_stuck": "stuck"}[situation]
        same = lambda d: {k: v for k, v in d.items() if k not in ("name", "description")}  # noqa: E731
        assert same(data) == same(base)


@pytest.mark.parametrize("arm", list(ARMS))
def test_arm_scenarios_say_what_the_issue_asks(arm):
    sc = load_scenario(SCENARIOS / f"{arm}_nofault.toml")
    assert sc.plant.torque_limit == "urdf"
    assert sc.plant.perturbation.random_size > 0
    assert sc.reference.terms and len(sc.reference.waypoints) >= 2  # sinusoids and quintic moves
    # issue 11: the recommended controller on its own defaults, no per-arm controller numbers in the file
    assert sc.controller.kind == "rl_ppftc_fdi" and sc.controller.params() == {}


# ---------------------------------------------------------------------------
# Loading each arm
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("arm", list(ARMS))
def test_loading_each_arm(arm):
    """Joint names, locked joints and limits are what the scenario says; the reference respects the limits."""
    spec = ARMS[arm]
    sc = load_scenario(SCENARIOS / f"{arm}_nofault.toml")
    robot = _robot(sc)
    assert robot.joint_names == spec["joints"]
    assert robot.locked_joints == spec["locked"]
    assert sorted(robot.locked_joints) == sorted(sc.robot.locked_joints)
    assert (robot.nq, robot.nv) == (spec["nq"], len(spec["joints"]))
    np.testing.assert_array_equal(robot.effort_limit, spec["effort"])
    setup = build(sc, robot)
    np.testing.assert_array_equal(setup.plant.torque_limit, spec["effort"])  # torque_limit = "urdf"
    np.testing.assert_array_equal(setup.controller.torque_limit, spec["effort"])
    lower, upper, bounded = robot.position_bounds()
    model = robot.model
    ts = np.linspace(0.0, sc.simulation.horizon, 600)
    samples = [setup.reference.sample(t) for t in ts]
    tangent = np.array([pin.difference(model, pin.neutral(model), s.q) for s in samples])
    assert np.all(tangent[:, bounded] > lower[bounded]) and np.all(tangent[:, bounded] < upper[bounded])
    speed = np.abs(np.array([s.v for s in samples])).max(axis=0)
    np.testing.assert_array_less(speed, robot.velocity_limit)


# ---------------------------------------------------------------------------
# Every arm scenario, short horizon
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_arm_scenario_short_horizon(name, tmp_path):
    sc, setup, result, out = short_run(name, tmp_path)
    assert result.completed, result.divergence
    assert len(result.t) == int(round(HORIZON * sc.simulation.control_rate))
    for arr in (result.q, result.v, result.error, result.commanded_torque, result.applied_torque):
        assert np.all(np.isfinite(arr))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["completed"]
    lost = {d["joint"] for d in metrics["loss_of_actuation"]}
    arm, situation = name.split("_", 1)
    assert lost == ({ARMS[arm]["faults"]["wrist_stuck"]} if situation == "wrist_stuck" else set())
    actuated = metrics["actuated_joints"]["joints"]
    assert set(actuated) == set(result.joint_names) - lost
    steady = metrics["envelope"]["steady"]
    assert steady["from"] == sc.simulation.T_d
    outside = {j: steady["per_joint"][j] for j in actuated if steady["per_joint"][j]["samples_outside"]}
    assert not outside, f"actuated joints outside their envelope after T_d: {outside}"
    assert metrics["actuated_joints"]["steady"]["samples"] == int(round((HORIZON - sc.simulation.T_d) * sc.simulation.control_rate))


def test_kinova_tracks_through_plus_minus_pi(tmp_path):
    """Kinova's continuous joint_1 crosses +-pi in the run: the error goes through pin.difference, no 2 pi jump."""
    sc, setup, result, _ = short_run("kinova_nofault", tmp_path)
    model = setup.robot.model
    j = model.getJointId("j2s6s200_joint_1")
    iq, iv = model.joints[j].idx_q, model.joints[j].idx_v
    assert model.joints[j].nq == 2  # cos/sin
    angle_ref = np.arctan2(result.q_ref[:, iq + 1], result.q_ref[:, iq])
    angle = np.arctan2(result.q[:, iq + 1], result.q[:, iq])
    assert angle_ref.max() > 3.0 and angle_ref.min() < -3.0  # the reference wraps from +pi to -pi
    naive = angle - angle_ref
    assert np.abs(naive).max() > 6.0  # a naive angle difference jumps by about 2 pi
    expected = np.array([pin.difference(model, qr, q) for qr, q in zip(result.q_ref, result.q)])
    np.testing.assert_allclose(result.error, expected, atol=1e-12)
    steady = result.t >= sc.simulation.T_d
    bound = np.tan(0.05)
    assert np.abs(result.error[steady, iv]).max() < bound
    assert np.abs(result.error[:, iv]).max() < 0.1  # no jump anywhere, transient included
