"""Defaults for an arm nobody wrote a scenario for: one test (or a few) per rule of any_arm_defaults.md."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ppgeneric.api import run
from ppgeneric.model import load_urdf
from ppgeneric.scenario import derive as D
from ppgeneric.scenario.assembly import build
from ppgeneric.storage import atomic_write_json

# ---------------------------------------------------------------------------
# Synthetic arms: a serial chain along +x, joints about -y (a positive angle lifts)
# ---------------------------------------------------------------------------


def chain_urdf(joints: list[dict], name: str = "chain") -> str:
    """Return the URDF text of a serial chain; each joint dict: name, type, lower, upper, effort, velocity, mass, length, axis, point_mass."""
    links = ['<link name="base"/>']
    js = []
    parent = "base"
    for k, j in enumerate(joints):
        child = f"link{k + 1}"
        L, m = j.get("length", 0.5), j.get("mass", 1.0)
        ixx, iyy = (0.0, 0.0) if j.get("point_mass") else (0.001, m * L * L / 12 + 1e-3)
        inertial = "" if m == 0 else (
            f'<inertial><origin xyz="{L / 2} 0 0"/><mass value="{m}"/>'
            f'<inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{iyy}"/></inertial>'
        )
        links.append(f'<link name="{child}">{inertial}</link>')
        attrs = " ".join(f'{a}="{j[a]}"' for a in ("lower", "upper", "effort", "velocity") if a in j)
        lim = f"<limit {attrs}/>" if attrs else ""
        off = 0 if k == 0 else joints[k - 1].get("length", 0.5)
        js.append(
            f'<joint name="{j["name"]}" type="{j.get("type", "revolute")}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{off} 0 0"/><axis xyz="{j.get("axis", "0 -1 0")}"/>{lim}</joint>'
        )
        parent = child
    return f'<?xml version="1.0"?><robot name="{name}">' + "".join(links) + "".join(js) + "</robot>"


def write_chain(tmp_path: Path, joints: list[dict], name: str = "chain") -> Path:
    p = tmp_path / f"{name}.urdf"
    p.write_text(chain_urdf(joints, name))
    return p


def two_link(effort: float = 100.0, lower: float = -2.0, upper: float = 2.0, **kw) -> list[dict]:
    """Return a 2-link arm, 1 kg and 0.5 m per link; gravity at horizontal: G1 = 9.81 (0.25 + 0.5 + 0.25) = 9.81 N m."""
    base = dict(lower=lower, upper=upper, effort=effort, velocity=3.0, **kw)
    return [dict(name="shoulder", **base), dict(name="elbow", **base)]


# ---------------------------------------------------------------------------
# Rule 2: bounded joints, home mid-range / 0
# ---------------------------------------------------------------------------


def test_rule2_bounded_only_with_a_real_range(tmp_path):
    """Joints with lower = upper = 0, +-2 pi and continuous joints are unbounded; [-1, 2] and [-3.1, 3.1] are bounded."""
    path = write_chain(tmp_path, [
        dict(name="ok", lower=-1.0, upper=2.0, effort=10, velocity=1),
        dict(name="zero_zero", lower=0.0, upper=0.0, effort=10, velocity=1),
        dict(name="two_pi", lower=-6.2832, upper=6.2832, effort=10, velocity=1),
        dict(name="cont", type="continuous", effort=10, velocity=1),
        dict(name="almost_2pi", lower=-3.1, upper=3.1, effort=10, velocity=1),
    ])
    robot = load_urdf(path)
    lower, upper, bounded, rng = D.bounded_joints(robot)
    assert bounded.tolist() == [True, False, False, False, True]
    np.testing.assert_allclose(rng[bounded], [3.0, 6.2])
    assert np.all(np.isinf(rng[~bounded]))
    home = D.mid_range_home(robot)
    np.testing.assert_allclose(home, [0.5, 0.0, 0.0, 0.0, 0.0])


def test_rule2_home_is_mid_range_not_pinocchio_neutral(panda):
    """Panda's neutral (all 0) is outside joint4's limits [-3.07, -0.07]; the home is inside, mid-range."""
    lower, upper, bounded, _ = D.bounded_joints(panda)
    neutral_t = np.zeros(panda.nv)
    assert not (lower[3] <= neutral_t[3] <= upper[3])
    home = D.mid_range_home(panda)
    assert bounded.all()
    np.testing.assert_allclose(home, 0.5 * (lower + upper))
    assert lower[3] < home[3] < upper[3]


# ---------------------------------------------------------------------------
# Rule 3: nudge off singular configurations
# ---------------------------------------------------------------------------


def test_rule3_ur5_zero_posture_is_singular_and_nudge_fixes_it(ur5):
    """UR5 at 0 (elbow straight, wrist axes aligned) is singular; each joint is nudged by +-0.3 (unbounded)."""
    home = D.mid_range_home(ur5)
    np.testing.assert_array_equal(home, np.zeros(6))  # every UR5 joint is +-2 pi (or +-pi): unbounded
    cond = D.Conditioning(ur5)
    assert cond(home) > 1e6
    new, info = D.nudge_home(ur5, home)
    np.testing.assert_allclose(np.abs(new - home), 0.3)
    assert info["after"] < 100 and info["patterns_tried"] == 64
    # the kept pattern is the best of all 64
    best = min(cond(home + 0.3 * np.array(signs)) for signs in itertools.product((1.0, -1.0), repeat=6))
    assert info["after"] == pytest.approx(best)


def test_rule3_nudge_size_is_a_tenth_of_a_short_range(tmp_path):
    path = write_chain(tmp_path, two_link(lower=-0.5, upper=0.5) + [dict(name="wrist", lower=-2, upper=2, effort=10, velocity=1)])
    robot = load_urdf(path)
    _, _, _, rng = D.bounded_joints(robot)
    np.testing.assert_allclose(D.nudge_sizes(rng), [0.1, 0.1, 0.3])
    new, _ = D.nudge_home(robot, D.mid_range_home(robot))
    np.testing.assert_allclose(np.abs(new), [0.1, 0.1, 0.3])


def test_rule3_mass_criterion_and_sampled_patterns(panda):
    home = D.mid_range_home(panda)
    new, info = D.nudge_home(panda, home, criterion="mass", max_patterns=16, seed=1)
    assert info["patterns_tried"] == 16 and "M" in info["criterion"]
    assert info["after"] == pytest.approx(np.linalg.cond(D._mass(panda.model, pin.integrate(panda.model, pin.neutral(panda.model), new))))
    with pytest.raises(ValueError, match="criterion"):
        D.Conditioning(panda, "volume")


# ---------------------------------------------------------------------------
# Rule 4: gravity against effort, search for a holdable home
# ---------------------------------------------------------------------------


def test_rule4_weak_arm_gets_a_home_it_can_hold(tmp_path):
    """Efforts 1.3x the horizontal gravity load, limits centred on horizontal: the home is moved up."""
    path = write_chain(tmp_path, two_link(effort=12.0))
    robot = load_urdf(path)
    robot.set_gravity(9.81)
    home = D.mid_range_home(robot)
    ratio = D.gravity_ratio(robot, home)
    assert ratio[0] == pytest.approx(9.81 / 12.0, rel=1e-6)  # horizontal: G1 = 9.81 N m
    margins = np.full(2, 0.35)
    new, info = D.holdable_home(robot, home, margins)
    assert info["searched"] and info["holdable"]
    assert np.nanmax(D.gravity_ratio(robot, new)) <= D.GRAVITY_FRACTION
    assert np.all(np.abs(new) <= 2.0 - 0.35 + 1e-12)  # inside the limits minus the reference margins


def test_rule4_strong_arm_keeps_its_home(tmp_path):
    robot = load_urdf(write_chain(tmp_path, two_link(effort=100.0)))
    home = np.array([0.1, -0.1])
    new, info = D.holdable_home(robot, home, np.full(2, 0.3))
    np.testing.assert_array_equal(new, home)
    assert info["holdable"] and not info["searched"]


def test_rule4_no_holdable_home_is_reported(tmp_path):
    """Joint limits that keep the arm near horizontal and efforts below gravity: nothing to find, and it says so."""
    path = write_chain(tmp_path, two_link(effort=8.0, lower=-0.5, upper=0.5))
    d = D.derive_scenario(path)
    assert not d.assumptions["gravity_check"]["holdable"]
    assert any("may sag" in w for w in d.assumptions["warnings"])
    assert "NOT found" in d.summary()


def test_rule4_without_the_search_the_weak_arm_sags(tmp_path):
    """The derived (searched) home tracks; the mid-range home of the same weak arm does not.

    Efforts 1.1x the nominal horizontal gravity load, the true links up to 20 % heavier. On the bare
    URDF (drives = "bare"), the plant this claim was measured on: the effort rule's drives add a
    Coulomb friction of 3 % of the effort and damping, which hold part of the load and slow the sag.
    """
    path = write_chain(tmp_path, two_link(effort=10.8))
    d = D.derive_scenario(path, horizon=3.0, T_d=1.0, perturbation=0.2, drives="bare")
    assert d.assumptions["gravity_check"]["searched"]
    good = run(d.scenario).metrics
    assert good["completed"] and good["all_joints"]["steady"]["MAE"] < 0.05
    mid = d.scenario.model_copy(update={"reference": d.scenario.reference.model_copy(update={"home": [0.0, 0.0]})})
    bad = run(mid).metrics  # measured: steady RMSE 2.6 rad, both joints pinned at their 10.8 N m limits
    assert (not bad["completed"]) or bad["all_joints"]["steady"]["MAE"] > 0.5


# ---------------------------------------------------------------------------
# Rule 5: reference amplitudes, initial error and velocity
# ---------------------------------------------------------------------------


def test_rule5_amplitudes():
    rng = np.array([1.0, np.inf, np.inf, np.inf, 10.0])
    v_max = np.array([10.0, 0.2, 0.0, np.inf, 0.1])
    omega = np.array([1.0, 1.0, 1.0, 1.0, 0.5])
    np.testing.assert_allclose(D.reference_amplitudes(rng, v_max, omega), [0.2, 0.1, 0.3, 0.3, 0.1])


def test_rule5_reference_stays_inside_limits_initial_error_small(panda_defaults):
    d = panda_defaults
    sc = d.scenario
    robot = d.robot
    setup = build(sc, robot)
    lower, upper, bounded, _ = D.bounded_joints(robot)
    qs = np.array([setup.reference.sample(t).q for t in np.linspace(0, sc.simulation.horizon, 300)])
    tangent = np.array([pin.difference(robot.model, pin.neutral(robot.model), q) for q in qs])
    assert np.all(tangent[:, bounded] >= lower[bounded]) and np.all(tangent[:, bounded] <= upper[bounded])
    e0 = pin.difference(robot.model, setup.reference.sample(0.0).q, setup.q0)
    assert 0.01 <= np.abs(e0).max() <= 0.05
    np.testing.assert_allclose(setup.v0, setup.reference.sample(0.0).v)
    amp = np.array(d.assumptions["reference"]["amplitude"])
    _, _, _, rng = D.bounded_joints(robot)
    np.testing.assert_array_less(amp, np.minimum(0.3, 0.2 * rng) + 1e-12)
    np.testing.assert_array_less(amp * np.array(d.assumptions["reference"]["omega"]), 0.5 * robot.velocity_limit + 1e-12)


# ---------------------------------------------------------------------------
# Rule 6: missing effort limits
# ---------------------------------------------------------------------------


def test_rule6_missing_effort_replaced_from_inverse_dynamics(tmp_path):
    path = write_chain(tmp_path, [dict(name="shoulder", lower=-2, upper=2, effort=0, velocity=3),
                                  dict(name="elbow", lower=-2, upper=2, effort=50, velocity=3)])
    d = D.derive_scenario(path, horizon=5.0)
    eff = d.assumptions["effort_limits"]
    assert list(eff["replaced"]) == ["shoulder"]
    robot = d.robot.copy()
    robot.model.armature[:] = 0.0  # rule 6 runs on the URDF's inertias, before the drives (whose rule scales by this effort)
    home = np.array(d.assumptions["home"])
    tau = D.reference_torques(robot, home, np.array(d.assumptions["reference"]["amplitude"]),
                              np.array(d.assumptions["reference"]["omega"]), 5.0)
    Mii = D._mass(robot.model, pin.integrate(robot.model, pin.neutral(robot.model), home))[0, 0]
    carried = 2.0  # kg: the shoulder carries both 1 kg links
    expected = 2 * np.abs(tau[:, 0]).max() + Mii * D.EFFORT_ACCEL_MARGIN + carried * 9.81 * D.COM_UNCERTAINTY
    assert eff["replaced"]["shoulder"] == pytest.approx(expected)
    assert d.scenario.plant.torque_limit == pytest.approx([expected, 50.0])
    assert "missing effort limits replaced" in d.summary()


def test_rule6_infinite_effort_is_missing_too(ur5):
    robot = ur5.copy()
    robot.model.effortLimit[0] = np.inf
    tau = np.ones((10, 6))
    out, info = D.replace_missing_efforts(robot, tau, np.zeros(6))
    assert list(info["replaced"]) == ["shoulder_pan_joint"] and np.isfinite(out).all()
    np.testing.assert_allclose(out[1:], ur5.effort_limit[1:])


def test_point_mass_link_leaves_the_plant_unperturbed_and_says_so(tmp_path):
    """The plant refuses to perturb a URDF with a zero rotational inertia (a point mass): nominal plant, warning."""
    joints = two_link()
    joints[1]["point_mass"] = True
    d = D.derive_scenario(write_chain(tmp_path, joints), horizon=0.5, T_d=0.25)
    assert d.scenario.plant.perturbation.random_size == 0.0
    assert any("plant not perturbed" in w and "link2" in w for w in d.assumptions["warnings"])
    assert run(d.scenario).metrics["completed"]


# ---------------------------------------------------------------------------
# Rule 7: locked joints
# ---------------------------------------------------------------------------


def test_rule7_grippers_locked_by_name(panda):
    full = pin.buildModelFromXML(panda.urdf_xml)
    names, note = D.joints_to_lock(full)
    assert names == ["panda_finger_joint1", "panda_finger_joint2"] and "locked by name" in note


def test_rule7_not_when_that_locks_most_of_the_robot(tmp_path):
    joints = [dict(name=f"finger_{k}", lower=-1, upper=1, effort=5, velocity=1) for k in range(3)]
    joints.append(dict(name="palm", lower=-1, upper=1, effort=5, velocity=1))
    robot = load_urdf(write_chain(tmp_path, joints, "hand"))
    names, note = D.joints_to_lock(robot.model)
    assert names == [] and "most of the robot" in note
    d = D.derive_scenario(tmp_path / "hand.urdf", horizon=1.0)
    assert d.robot.nv == 4 and "most of the robot" in d.summary()


def test_rule7_z1_gripper_and_massless_joints_locked(tmp_path):
    joints = two_link() + [dict(name="tool_gripper", lower=-1, upper=1, effort=5, velocity=1),
                           dict(name="flange", lower=-1, upper=1, effort=5, velocity=1, mass=0)]
    # gripper named: locked by name; "flange" moves a massless link: M_ii = 0, locked too
    d = D.derive_scenario(write_chain(tmp_path, joints), horizon=1.0)
    assert d.robot.joint_names == ["shoulder", "elbow"]
    lk = d.assumptions["locked_joints"]
    assert set(lk["locked"]) == {"tool_gripper", "flange"} and lk["massless"] == ["flange"]
    assert d.scenario.robot.locked_joints == ["tool_gripper", "flange"]
    assert "move no inertia" in d.summary()


# ---------------------------------------------------------------------------
# Rules 8, 9 and the whole derivation
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def panda_defaults():
    return D.derive_scenario("panda", horizon=4.0)


def test_rule8_gains_are_not_rescaled_per_arm(tmp_path, panda_defaults):
    """RL-PPFTC and CTC multiply by M0: the same default parameters go to every arm."""
    other = D.derive_scenario(write_chain(tmp_path, two_link()), horizon=1.0)
    assert panda_defaults.scenario.controller.params() == other.scenario.controller.params()
    pdg = D.derive_scenario(write_chain(tmp_path, two_link()), controller="pdg", horizon=1.0)
    setup = build(pdg.scenario, pdg.robot)
    D0 = np.diag(D._mass(pdg.robot.model, setup.reference.home))
    from ppgeneric.controllers.registry import comparison_bandwidth

    w = comparison_bandwidth()  # issue 17: omega = 2 pi f_c / 200 (31.4 rad/s at 1 kHz), the same on every arm
    assert w == pytest.approx(2 * np.pi * 1000 / 200, rel=1e-4) and pdg.scenario.controller.params()["omega"] == w
    np.testing.assert_allclose(setup.controller.kp, w**2 * D0)  # PD+G scales by the inertia diagonal itself
    np.testing.assert_allclose(setup.controller.kd, 2 * w * D0)


def test_rule9_assumptions_are_complete_printed_and_saved(panda_defaults, tmp_path):
    a = panda_defaults.assumptions
    for key in ("home", "reference", "effort_limits", "locked_joints", "units", "nudge", "gravity_check", "torque_limit"):
        assert key in a
    assert a["locked_joints"]["locked"] == {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
    text = panda_defaults.summary()
    for word in ("home", "locked joints", "panda_finger_joint1", "A [rad]", "torque limits", "units"):
        assert word in text
    atomic_write_json(tmp_path / "a.json", a)  # strict JSON, no NaN
    assert json.loads((tmp_path / "a.json").read_text())["joints"] == [f"panda_joint{i}" for i in range(1, 8)]


def test_rule9_mixed_units_are_flagged(tmp_path):
    joints = two_link() + [dict(name="slide", type="prismatic", lower=0.0, upper=0.2, effort=50, velocity=0.5, axis="1 0 0")]
    d = D.derive_scenario(write_chain(tmp_path, joints), horizon=1.0)
    assert d.assumptions["units"].startswith("MIXED") and "slide" in d.assumptions["units"]


def test_rule1_kinova_defaults_in_tangent_coordinates():
    """Continuous joints: home is an angle (tangent about neutral) and the error goes through pin.difference."""
    d = D.derive_scenario("kinova", horizon=1.0)
    setup = build(d.scenario, d.robot)
    model = d.robot.model
    q_ref = setup.reference.sample(0.0).q
    assert q_ref.shape == (9,)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nq == 2:
            assert np.hypot(*q_ref[jm.idx_q:jm.idx_q + 2]) == pytest.approx(1.0)
    np.testing.assert_allclose(pin.difference(model, q_ref, setup.q0), d.scenario.initial.error, atol=1e-12)


@pytest.mark.parametrize("controller, drives", [
    ("rl_ppftc", "auto"),
    ("ctc", "bare"),
    ("ctc", "auto"),  # was a strict xfail with drives (MAE 0.105 rad) until CTC's --robot defaults followed the bandwidth rule (issue 17)
])
def test_derived_two_link_runs_inside_its_envelope(tmp_path, controller, drives):
    d = D.derive_scenario(write_chain(tmp_path, two_link()), controller=controller, horizon=2.0, T_d=1.0, drives=drives)
    m = run(d.scenario, out=tmp_path / "out", plots=False).metrics
    assert m["completed"]
    assert m["all_joints"]["steady"]["MAE"] < 0.05
    if controller == "rl_ppftc":
        assert m["envelope"]["steady"]["samples_outside"] == 0


def test_unknown_controller_lists_the_valid_ones(tmp_path):
    with pytest.raises(Exception, match="valid"):
        D.derive_scenario(write_chain(tmp_path, two_link()), controller="lqr")


def test_derived_scenario_as_toml_round_trips(tmp_path):
    """The TOML a user starts a hand-written scenario from validates back to the same scenario."""
    import tomllib

    from ppgeneric.scenario.schema import scenario_from_dict, scenario_to_dict

    joints = [dict(name="shoulder", lower=-2, upper=2, effort=0, velocity=3), dict(name="elbow", lower=-2, upper=2, effort=50, velocity=3)]
    d = D.derive_scenario(write_chain(tmp_path, joints), horizon=2.0)
    text = d.toml()
    assert text.startswith("# Scenario derived by ppgeneric.scenario.derive") and "# " + d.summary().splitlines()[1] in text
    again = scenario_from_dict(tomllib.loads(text))
    assert scenario_to_dict(again) == scenario_to_dict(d.scenario)


def test_a_loader_that_gives_another_robot_is_flagged():
    """example-robot-data 5.0.0: load("ur3") returns the UR5 (ur5_robot.urdf); the defaults say so."""
    d = D.derive_scenario("ur3", horizon=1.0)
    assert any("ur5_robot.urdf" in w for w in d.assumptions["warnings"])
    assert "WARNING" in d.summary() and "ur5_robot.urdf" in d.summary()
