"""Drives (ppgeneric.drives): sources, the rule, the nominal model and the plant with armature, damping, friction.

Independent truths: the mass matrix's diagonal grows by exactly the armature;
an unforced, undamped arm with armature conserves ``T + V + 0.5 sum(armature v^2)``;
damping dissipates energy at the rate ``v^T D v``; the compiled loop and the numpy
step agree with drives; the drives of a perturbed plant stay within the perturbation.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from ppgeneric import drives as D
from ppgeneric.dynamics import NominalDynamics
from ppgeneric.model import load_robot, load_urdf
from ppgeneric.sim import Perturbation, Plant
from ppgeneric.synthetic import random_chain


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda", None)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    path = tmp_path_factory.mktemp("chain") / "chain6.urdf"
    path.write_text(random_chain(6, 3))
    return load_urdf(path)


def test_rule_constants_are_the_medians_of_the_cited_joints():
    rows = [c for arm in D.SHIPPED.values() for c in arm.values()]
    acc, speed, frac = D.rule_constants()
    assert acc == pytest.approx(np.median([c.effort / c.armature for c in rows if c.armature]))
    assert speed == pytest.approx(np.median([c.effort / c.damping for c in rows if c.damping]))
    assert frac == pytest.approx(np.median([c.friction / c.effort for c in rows if c.friction]))
    a, d, f = D.rule_drives(np.array([30.0, 60.0]))
    np.testing.assert_allclose(a, [30 / acc, 60 / acc])
    np.testing.assert_allclose(d, [30 / speed, 60 / speed])
    np.testing.assert_allclose(f, [30 * frac, 60 * frac])


def test_sources_in_order(panda):
    dr = D.resolve_drives(panda)
    np.testing.assert_allclose(dr.armature, 0.1)  # Menagerie's panda.xml
    np.testing.assert_allclose(dr.damping, 0.003)  # the URDF's own <dynamics damping> comes first
    assert all("Menagerie" in dr.sources[j]["armature"] for j in dr.joints)
    assert all("URDF" in dr.sources[j]["damping"] for j in dr.joints)
    assert all("rule" in dr.sources[j]["friction"] for j in dr.joints)  # neither gives friction
    np.testing.assert_allclose(dr.friction, D.RULE_FRICTION_FRACTION * panda.effort_limit)
    xarm = D.resolve_drives(load_robot("xarm7", None))
    np.testing.assert_allclose(xarm.damping, [10, 10, 5, 5, 5, 2, 2])
    np.testing.assert_allclose(xarm.friction, 1.0)


def test_srdf_rotor_params_through_pinocchio():
    talos = load_robot("talos_arm", None)
    dr = D.resolve_drives(talos)
    i = talos.joint_index("arm_left_4_joint")
    assert dr.armature[i] == pytest.approx(1e-5 * 100**2)  # rotor inertia x gear ratio^2
    assert "SRDF" in dr.sources["arm_left_4_joint"]["armature"]


def test_urdf_transmission_motor_inertia(tmp_path):
    xml = random_chain(3, 1).replace("</robot>", """
  <transmission name="t2"><type>transmission_interface/SimpleTransmission</type>
    <joint name="j2"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="m2"><mechanicalReduction>50</mechanicalReduction><motorInertia>2e-5</motorInertia></actuator>
  </transmission>
</robot>""")
    robot = load_urdf(_write(tmp_path / "c.urdf", xml))
    dr = D.resolve_drives(robot)
    i = robot.joint_index("j2")
    assert dr.armature[i] == pytest.approx(2e-5 * 50**2)
    assert "transmission" in dr.sources["j2"]["armature"]
    other = [k for k in range(robot.nv) if k != i]
    np.testing.assert_allclose(dr.armature[other], robot.effort_limit[other] / D.RULE_ACCELERATION)


def _write(path, text):
    path.write_text(text)
    return path


def test_bare_is_zero_and_a_missing_effort_is_refused(tmp_path, panda):
    assert D.resolve_drives(panda, "bare").is_bare()
    xml = random_chain(2, 0)
    import re

    xml = re.sub(r'effort="[^"]+"', 'effort="0"', xml)
    robot = load_urdf(_write(tmp_path / "noeffort.urdf", xml))
    from ppgeneric.errors import URDFError

    with pytest.raises(URDFError, match="no drive data and no effort limit"):
        D.resolve_drives(robot)
    dr = D.resolve_drives(robot, effort=np.array([10.0, 5.0]))
    np.testing.assert_allclose(dr.armature, np.array([10.0, 5.0]) / D.RULE_ACCELERATION)
    with pytest.raises(ValueError, match="unknown drives setting"):
        D.resolve_drives(robot, "none")


def test_mass_matrix_diagonal_grows_by_exactly_the_armature(chain):
    rng = np.random.default_rng(0)
    driven = D.with_drives(chain)
    arm = driven.model.armature
    assert np.all(arm > 0)
    bare, nom = NominalDynamics(chain), NominalDynamics(driven)
    for _ in range(5):
        q = pin.randomConfiguration(chain.model)
        v, a = rng.normal(size=chain.nv), rng.normal(size=chain.nv)
        np.testing.assert_allclose(nom.mass(q) - bare.mass(q), np.diag(arm), atol=1e-12)
        np.testing.assert_allclose(nom.inverse_dynamics(q, v, a) - bare.inverse_dynamics(q, v, a), arm * a, atol=1e-10)  # the controllers' inverse dynamics
        np.testing.assert_allclose(nom.gravity(q), bare.gravity(q), atol=1e-12)
        tau = rng.normal(size=chain.nv)
        acc = pin.aba(driven.model, driven.model.createData(), q, v, tau)  # the plant's forward dynamics
        np.testing.assert_allclose(nom.inverse_dynamics(q, v, acc), tau, atol=1e-9)


def _drives_only_armature(robot, damping=0.0):
    out = D.with_drives(robot)
    out.drives.damping[:] = damping
    out.drives.friction[:] = 0.0
    out.drives.apply(out.model)
    return out


def test_unforced_undamped_arm_with_armature_conserves_energy(chain):
    robot = _drives_only_armature(chain)
    plant = Plant(robot, hard_stops=False, torque_limit=np.inf)
    assert np.all(plant.model.armature > 0) and not plant._has_friction
    q = pin.neutral(robot.model) + 0.3
    v = np.linspace(-1, 1, robot.nv)
    e0 = plant.energy(q, v)
    zero = np.zeros(robot.nv)
    for k in range(1000):
        q, v = plant.step(k * 1e-3, q, v, zero, 1e-3)
    assert abs(plant.energy(q, v) - e0) < 1e-7 * max(abs(e0), 1.0)
    # the rotor's share of the energy changed along the way: without it the balance would fail
    rotor0 = 0.5 * np.dot(plant.model.armature, np.linspace(-1, 1, robot.nv) ** 2)
    assert abs(0.5 * np.dot(plant.model.armature, v**2) - rotor0) > 1e-3


def test_damping_dissipates_at_v_D_v(chain):
    robot = _drives_only_armature(chain, damping=0.7)
    plant = Plant(robot, hard_stops=False, torque_limit=np.inf)
    Dv = plant.viscous
    np.testing.assert_allclose(Dv, 0.7)
    q = pin.neutral(robot.model) + 0.2
    v = np.linspace(-1.5, 1.0, robot.nv)
    e0, zero, dt = plant.energy(q, v), np.zeros(robot.nv), 1e-4
    dissipated, p_prev = 0.0, float(v @ (Dv * v))
    for k in range(2000):
        q, v = plant.step(k * dt, q, v, zero, dt)
        p = float(v @ (Dv * v))
        dissipated += 0.5 * dt * (p_prev + p)  # trapezoid of v^T D v
        p_prev = p
    loss = e0 - plant.energy(q, v)
    assert loss > 0.1
    assert loss == pytest.approx(dissipated, rel=1e-5)


def test_plant_perturbs_drives_like_masses_and_keeps_the_link_stream(panda):
    driven = D.with_drives(panda)
    p = Perturbation(random_size=0.2, seed=5)
    plant = Plant(driven, p)
    nom = driven.drives
    ratio = plant.model.armature / nom.armature
    assert np.all((ratio >= 0.8) & (ratio <= 1.2)) and np.std(ratio) > 0
    ratio_d = plant.viscous / nom.damping
    assert np.all((ratio_d >= 0.8) & (ratio_d <= 1.2))
    bare_plant = Plant(panda, p)  # same seed, no drives: the same links
    for j in range(1, panda.model.njoints):
        assert plant.model.inertias[j].mass == bare_plant.model.inertias[j].mass
    # the nominal model knows the nominal drives, not the plant's
    np.testing.assert_allclose(driven.model.armature, nom.armature)
    # plant.urdf carries the plant's damping and friction as <dynamics>
    urdf = D.urdf_drive_data(plant.urdf_xml)
    for i, j in enumerate(driven.joint_names):
        assert urdf[j]["damping"] == pytest.approx(plant.viscous[i], rel=1e-6)
        assert urdf[j]["friction"] == pytest.approx(plant.coulomb[i], rel=1e-6)


def test_compiled_loop_matches_numpy_step_with_drives(panda):
    from ppgeneric.controllers import PDGravity
    from ppgeneric.reference import SinusoidReference
    from ppgeneric.sim import simulate

    driven = D.with_drives(panda)
    home = pin.neutral(driven.model) + 0.1
    ref = SinusoidReference(driven.model, home, np.zeros(driven.nv), [[(0.2, 1.0, 0.0)]] * driven.nv)
    runs = []
    for compiled in (True, False):
        plant = Plant(driven, Perturbation(random_size=0.1, seed=2), hard_stops=False)
        if not compiled:
            plant.step = plant.step  # an instance hook: compiled_step_supported() is False
        assert plant.compiled_step_supported() is compiled
        r = simulate(plant, PDGravity(driven), ref, ref.sample(0.0).q, ref.sample(0.0).v, 0.3, 1e-3)
        runs.append(r)
    np.testing.assert_allclose(runs[0].q, runs[1].q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(runs[0].v, runs[1].v, rtol=0, atol=1e-10)


def test_scenario_drives_setting(tmp_path):
    from ppgeneric.scenario import build, load_scenario
    from ppgeneric.scenario.schema import scenario_from_dict, scenario_to_dict

    REPO = __import__("pathlib").Path(__file__).resolve().parents[1]
    paper = load_scenario(REPO / "scenarios" / "paper_2dof.toml")
    assert paper.robot.drives == "bare"
    setup = build(paper)
    assert not np.any(setup.plant.model.armature) and not setup.plant._has_friction  # the paper's model
    panda = load_scenario(REPO / "scenarios" / "panda_nofault.toml")
    assert panda.robot.drives == "auto"
    s = build(panda)
    np.testing.assert_allclose(s.robot.model.armature, 0.1)
    assert np.all(s.plant.viscous > 0) and np.all(s.plant.model.armature > 0)
    d = scenario_to_dict(panda)
    d["robot"]["drives"] = "bare"
    bare = build(scenario_from_dict(d, panda.base_dir))
    assert not np.any(bare.robot.model.armature) and not np.any(bare.plant.model.armature)
    np.testing.assert_array_equal(bare.plant.viscous, panda.plant.perturbation.viscous)  # the scenario's own friction only
    d["robot"]["drives"] = "stiff"
    from ppgeneric.errors import ScenarioError

    with pytest.raises(ScenarioError, match="robot.drives"):
        scenario_from_dict(d, panda.base_dir)


def test_derived_scenario_records_its_drives():
    from ppgeneric.scenario.derive import derive_scenario

    d = derive_scenario("kinova", horizon=1.0, T_d=0.5)
    dr = d.assumptions["drives"]
    assert dr["setting"] == "auto" and "rule" in dr
    j = d.robot.joint_names[1]
    row = dr["joints"][j]
    lim = np.asarray(d.assumptions["torque_limit"])
    assert row["armature"] == pytest.approx(lim[1] / D.RULE_ACCELERATION)
    assert "rule" in row["source"]["armature"]
    assert "drives (auto)" in d.summary()
    np.testing.assert_allclose(d.robot.model.armature, [r["armature"] for r in dr["joints"].values()])
    assert derive_scenario("kinova", horizon=1.0, T_d=0.5, drives="bare").assumptions["drives"]["setting"] == "bare"
