"""The true plant: integration, energy, perturbation, friction, saturation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import TABLE_II, random_configuration, simulate_free, symmetric_mass
from ppgeneric.errors import InvalidInertia, JointNotFound
from ppgeneric.model import lock_joints
from ppgeneric.sim.disturbances import ConstantDisturbance
from ppgeneric.sim.faults import Fault, FaultSchedule
from ppgeneric.sim.plant import LinkPerturbation, Perturbation, Plant, check_inertia

Q_PAPER = np.array([-1.6, 0.8])  # an initial posture of the paper's Figs. 3-4 [rad]


def _link_masses(model: pin.Model) -> dict[str, float]:
    """Mass of the body attached to each joint, by joint name (body masses are lumped per joint)."""
    return {model.names[j]: model.inertias[j].mass for j in range(1, model.njoints)}


# ---------------------------------------------------------------------------
# Energy and integration accuracy
# ---------------------------------------------------------------------------


def test_rk4_conserves_energy_two_link(two_link):
    """Unforced, undamped, fault-free: |E - E0| < 1e-9 J over 5 s at 1 ms (|E0| ~ 57 J)."""
    plant = Plant(two_link)
    _, _, energy = simulate_free(plant, Q_PAPER.copy(), np.zeros(2), 1e-3, 5.0)
    assert abs(energy[0]) > 10.0  # the test means something: a large energy is exchanged
    assert np.ptp(energy) < 1e-9


def test_rk4_state_actually_moves(two_link):
    """Guard for the energy tests: the arm falls and swings (not a trivially static state)."""
    plant = Plant(two_link)
    q, v = Q_PAPER.copy(), np.zeros(2)
    potential0 = pin.computePotentialEnergy(plant.model, plant.data, q)
    max_speed, max_drop = 0.0, 0.0
    for k in range(1000):
        q, v = plant.step(k * 1e-3, q, v, np.zeros(2), 1e-3)
        max_speed = max(max_speed, np.abs(v).max())
        max_drop = max(max_drop, potential0 - pin.computePotentialEnergy(plant.model, plant.data, q))
    assert max_speed > 1.0 and max_drop > 2.0  # [rad/s], [J]: far more than the 1e-9 J tolerance


def test_semi_implicit_euler_energy_error_bounded_first_order(two_link):
    """Semi-implicit Euler: no blow-up, energy error below 0.02 J over 5 s at 1 ms, O(dt)."""
    plant = Plant(two_link)
    _, _, e1 = simulate_free(plant, Q_PAPER.copy(), np.zeros(2), 1e-3, 5.0, "euler")
    _, _, e2 = simulate_free(plant, Q_PAPER.copy(), np.zeros(2), 2e-3, 5.0, "euler")
    err1 = np.abs(e1 - e1[0]).max()
    err2 = np.abs(e2 - e2[0]).max()
    assert err1 < 0.02
    assert 1.6 < err2 / err1 < 2.4  # first order in dt


def test_rk4_global_error_is_fourth_order(two_link):
    plant = Plant(two_link, disturbance=ConstantDisturbance(np.array([3.0, -1.0])))
    q0, v0, T = Q_PAPER.copy(), np.array([0.5, -0.3]), 1.0
    q_ref, v_ref, _ = simulate_free(plant, q0, v0, 1e-4, T)
    dts = np.array([0.04, 0.02, 0.01, 0.005])
    errors = []
    for dt in dts:
        q, v, _ = simulate_free(plant, q0, v0, dt, T)
        errors.append(np.linalg.norm(np.r_[pin.difference(plant.model, q_ref, q), v - v_ref]))
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert 3.5 < slope < 4.5, (slope, errors)


def test_energy_includes_rotor_armature(two_link):
    """ABA uses the armature; the plant's energy must count it too, or it drifts."""
    two_link.model.armature = np.array([0.3, 0.2])
    plant = Plant(two_link, hard_stops=False)  # smooth dynamics: this trajectory reaches a stop (stops: test_stops.py)
    np.testing.assert_array_equal(plant.model.armature, [0.3, 0.2])
    q, v = np.array([0.3, -0.2]), np.array([1.0, -0.5])
    M = symmetric_mass(plant.model, plant.model.createData(), q)
    potential = pin.computePotentialEnergy(plant.model, plant.model.createData(), q)
    assert plant.energy(q, v) == pytest.approx(0.5 * v @ M @ v + potential, abs=1e-12)
    _, _, energy = simulate_free(plant, q, v, 1e-3, 2.0)
    assert np.ptp(energy) < 1e-8


@pytest.mark.parametrize("arm", ["panda", "ur5", "kinova"])
def test_rk4_conserves_energy_bigger_arms(arm, request, rng):
    """On the manifold (kinova: nq = 9, nv = 6): |E - E0| < 1e-6 x energy scale over 1 s at 0.5 ms.

    The energy scale is max(|E0|, largest kinetic energy reached, 1 J): the
    light Kinova wrist spins up to ~15 rad/s from rest-like starts.
    """
    robot = request.getfixturevalue(arm)
    plant = Plant(robot, hard_stops=False)  # smooth dynamics: this trajectory reaches a stop (stops: test_stops.py)
    q0 = random_configuration(robot.model, rng, spread=1.0)
    v0 = rng.normal(scale=0.5, size=robot.nv)
    q, v, energy = simulate_free(plant, q0, v0, 5e-4, 1.0)
    potential0 = pin.computePotentialEnergy(plant.model, plant.data, q0)
    scale = max(abs(energy[0]), np.abs(energy - potential0).max(), 1.0)
    assert np.ptp(energy) < 1e-6 * scale
    assert np.linalg.norm(pin.difference(robot.model, q0, q)) > 0.1  # it moved
    # continuous joints stay on the unit circle
    for j in range(1, robot.model.njoints):
        jm = robot.model.joints[j]
        if jm.nq == 2:
            assert np.hypot(*q[jm.idx_q : jm.idx_q + 2]) == pytest.approx(1.0, abs=1e-12)


def test_rk4_fourth_order_on_kinova_manifold(kinova, rng):
    """nq != nv: the state error against a fine reference still falls as dt^4."""
    plant = Plant(kinova, hard_stops=False)  # smooth dynamics: this trajectory reaches a stop (stops: test_stops.py)
    q0 = random_configuration(kinova.model, rng, spread=1.0)
    v0 = rng.normal(scale=0.5, size=kinova.nv)
    T = 0.5
    q_ref, v_ref, _ = simulate_free(plant, q0, v0, 2.5e-4, T)
    dts = np.array([4e-3, 2e-3, 1e-3])
    errors = []
    for dt in dts:
        q, v, _ = simulate_free(plant, q0, v0, dt, T)
        errors.append(np.linalg.norm(np.r_[pin.difference(kinova.model, q_ref, q), v - v_ref]))
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert 3.5 < slope < 4.5, (slope, errors)


def test_unknown_integrator_raises(two_link):
    plant = Plant(two_link)
    with pytest.raises(ValueError, match="unknown integrator 'leapfrog'"):
        plant.step(0.0, np.zeros(2), np.zeros(2), np.zeros(2), 1e-3, "leapfrog")


def test_acceleration_is_forward_dynamics_of_true_model(two_link, rng):
    """a = M^-1 (tau + d - C v - G) with M, C, G of the true (perturbed) model."""
    d = np.array([0.4, -0.7])
    plant = Plant(two_link, Perturbation(random_size=0.2, seed=4), disturbance=ConstantDisturbance(d))
    data = plant.model.createData()
    for _ in range(10):
        q, v, tau = rng.uniform(-2, 2, 2), rng.normal(size=2), rng.normal(scale=10, size=2)
        M = symmetric_mass(plant.model, data, q)
        nle = pin.rnea(plant.model, data, q, v, np.zeros(2))
        expected = np.linalg.solve(M, tau + d - nle)
        np.testing.assert_allclose(plant.acceleration(0.0, q, v, tau), expected, atol=1e-10)


# ---------------------------------------------------------------------------
# Friction
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("friction", [dict(viscous=[0.5, 0.3]), dict(coulomb=0.4, viscous=0.1)])
def test_friction_dissipates_energy_monotonically(two_link, friction):
    two_link.set_gravity(0.0)
    plant = Plant(two_link, Perturbation(**friction), hard_stops=False)  # smooth dynamics: this trajectory reaches a stop (stops: test_stops.py)
    q, v = np.array([0.2, 0.5]), np.array([2.0, -3.0])
    dt, steps = 1e-3, 3000
    energy, power = [plant.energy(q, v)], [v @ plant.friction(v)]
    for k in range(steps):
        q, v = plant.step(k * dt, q, v, np.zeros(2), dt)
        energy.append(plant.energy(q, v))
        power.append(v @ plant.friction(v))
    energy, power = np.array(energy), np.array(power)
    assert np.all(np.diff(energy) < 0)
    assert energy[-1] < 0.9 * energy[0]
    # the energy lost is the work of friction (trapezoid rule, O(dt^2))
    dissipated = np.sum(0.5 * (power[1:] + power[:-1])) * dt
    assert energy[0] - energy[-1] == pytest.approx(dissipated, rel=1e-4)


def test_friction_force_law(two_link):
    plant = Plant(two_link, Perturbation(viscous=[0.5, 0.2], coulomb=[1.0, 0.0], coulomb_velocity=0.01))
    v = np.array([0.3, -2.0])
    np.testing.assert_allclose(plant.friction(v), [0.5 * 0.3 + np.tanh(30.0), 0.2 * -2.0], atol=1e-14)


# ---------------------------------------------------------------------------
# Perturbation
# ---------------------------------------------------------------------------


def test_random_perturbation_changes_masses_validly(two_link):
    plant = Plant(two_link, Perturbation(random_size=0.2, seed=7))
    nominal, true = _link_masses(two_link.model), _link_masses(plant.model)
    for name in nominal:
        assert true[name] > 0
        assert true[name] != nominal[name]
        assert 0.8 * nominal[name] <= true[name] <= 1.2 * nominal[name]
    for j in range(1, plant.model.njoints):
        Y = plant.model.inertias[j]
        check_inertia(plant.model.names[j], Y.mass, Y.inertia)
    # the nominal robot is untouched
    assert [two_link.model.inertias[j].mass for j in (1, 2)] == [TABLE_II["m1"], TABLE_II["m2"]]


def test_same_seed_same_plant_other_seed_other_plant(two_link):
    a = Plant(two_link, Perturbation(random_size=0.2, seed=11))
    b = Plant(two_link, Perturbation(random_size=0.2, seed=11))
    c = Plant(two_link, Perturbation(random_size=0.2, seed=12))
    for j in (1, 2):
        pa, pb, pc = (x.model.inertias[j].toDynamicParameters() for x in (a, b, c))
        np.testing.assert_array_equal(pa, pb)
        assert not np.allclose(pa, pc)
    assert a.urdf_xml == b.urdf_xml != c.urdf_xml


def test_explicit_link_perturbation_is_exact(two_link):
    lp = LinkPerturbation(mass_scale=1.5, com_offset=(0.1, 0.0, 0.0), inertia_scale=2.0)
    plant = Plant(two_link, Perturbation(links={"link1": lp}))
    Y1, Y2 = plant.model.inertias[1], plant.model.inertias[2]
    assert Y1.mass == pytest.approx(1.5 * TABLE_II["m1"], rel=1e-15)
    np.testing.assert_allclose(Y1.lever, [1.3, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.diag(Y1.inertia), [0.02, 1.2, 1.2], atol=1e-15)
    assert Y2.mass == TABLE_II["m2"]  # other link unchanged
    np.testing.assert_allclose(Y2.lever, [TABLE_II["Lc2"], 0, 0], atol=1e-15)
    # the perturbed plant's gravity is the nominal one and G follows the new parameters
    G = pin.computeGeneralizedGravity(plant.model, plant.data, np.zeros(2))
    g, m2 = TABLE_II["g"], TABLE_II["m2"]
    expected = (1.5 * TABLE_II["m1"] * 1.3 + m2 * (TABLE_II["L1"] + TABLE_II["Lc2"])) * g
    assert G[0] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    "link",
    [
        LinkPerturbation(mass_scale=0.0),
        LinkPerturbation(mass_scale=-1.0),
        LinkPerturbation(inertia_scale=0.0),
        LinkPerturbation(inertia_scale=-0.5),
    ],
)
def test_invalid_link_perturbation_raises(two_link, link):
    with pytest.raises(InvalidInertia, match="link1"):
        Plant(two_link, Perturbation(links={"link1": link}))


def test_unknown_link_raises_listing_links(two_link):
    with pytest.raises(JointNotFound) as info:
        Plant(two_link, Perturbation(links={"forearm": LinkPerturbation(mass_scale=1.1)}))
    assert info.value.name == "forearm"
    assert set(info.value.valid) == {"base_link", "link1", "link2"}


def test_massless_link_cannot_be_perturbed(two_link):
    with pytest.raises(InvalidInertia, match="base_link"):
        Plant(two_link, Perturbation(links={"base_link": LinkPerturbation(mass_scale=1.1)}))


@pytest.mark.parametrize("size", [-0.1, 1.0, 1.5])
def test_random_size_out_of_range(two_link, size):
    with pytest.raises(InvalidInertia, match="random perturbation size"):
        Plant(two_link, Perturbation(random_size=size))


def test_check_inertia():
    check_inertia("ok", 1.0, np.diag([1.0, 1.0, 1.5]))  # 1 + 1 >= 1.5
    check_inertia("rod", 1.0, np.diag([1e-6, 1.0, 1.0]))  # thin rod: limit case accepted
    with pytest.raises(InvalidInertia, match="triangle inequality"):
        check_inertia("bad", 1.0, np.diag([0.1, 0.2, 0.5]))  # 0.1 + 0.2 < 0.5
    R = pin.rpy.rpyToMatrix(0.3, -0.7, 1.1)  # also in a rotated frame
    with pytest.raises(InvalidInertia, match="triangle inequality"):
        check_inertia("bad", 1.0, R @ np.diag([0.1, 0.2, 0.5]) @ R.T)
    with pytest.raises(InvalidInertia, match="positive definite"):
        check_inertia("flat", 1.0, np.diag([0.0, 1.0, 1.0]))
    with pytest.raises(InvalidInertia, match="mass must be positive"):
        check_inertia("light", 0.0, np.eye(3))
    with pytest.raises(InvalidInertia, match="symmetric"):
        check_inertia("skew", 1.0, np.array([[1.0, 0.1, 0], [0, 1, 0], [0, 0, 1]]))


# ---------------------------------------------------------------------------
# The perturbed plant's URDF
# ---------------------------------------------------------------------------


def test_perturbed_urdf_reloads_with_same_masses(two_link, tmp_path):
    plant = Plant(two_link, Perturbation(random_size=0.2, seed=3, viscous=[0.1, 0.2], coulomb=0.05))
    assert isinstance(plant.urdf_xml, str)
    reloaded = pin.buildModelFromXML(plant.urdf_xml)
    for j in range(1, plant.model.njoints):
        expected = plant.model.inertias[j].toDynamicParameters()
        np.testing.assert_allclose(reloaded.inertias[j].toDynamicParameters(), expected, rtol=1e-12)
    np.testing.assert_allclose(reloaded.damping, [0.1, 0.2])
    np.testing.assert_allclose(reloaded.friction, [0.05, 0.05])
    # written to disk and read back: the same document
    path = tmp_path / "plant.urdf"
    plant.write_urdf(path)
    assert path.read_text() == plant.urdf_xml
    from_file = pin.buildModelFromUrdf(str(path))
    assert [from_file.inertias[j].mass for j in (1, 2)] == [plant.model.inertias[j].mass for j in (1, 2)]


def test_friction_only_urdf_has_dynamics(two_link, tmp_path):
    plant = Plant(two_link, Perturbation(viscous=0.3))
    assert isinstance(plant.urdf_xml, str)
    assert plant.urdf_xml.count("<dynamics") == 2
    reloaded = pin.buildModelFromXML(plant.urdf_xml)
    np.testing.assert_allclose(reloaded.damping, [0.3, 0.3])
    assert [reloaded.inertias[j].mass for j in (1, 2)] == [TABLE_II["m1"], TABLE_II["m2"]]
    plant.write_urdf(tmp_path / "plant.urdf")
    assert (tmp_path / "plant.urdf").read_text() == plant.urdf_xml


def test_unperturbed_plant_urdf_is_the_nominal_document(two_link):
    plant = Plant(two_link)
    assert plant.urdf_xml == two_link.urdf_xml
    assert "<dynamics" not in plant.urdf_xml


def test_perturbed_panda_keeps_locked_fingers_and_reloads(panda):
    plant = Plant(panda, Perturbation(random_size=0.1, seed=5))
    assert plant.model.nv == 7
    assert [plant.model.names[j] for j in range(1, 8)] == panda.joint_names
    full = pin.buildModelFromXML(plant.urdf_xml)
    reduced, _, _ = lock_joints(full, pin.GeometryModel(), list(panda.locked_joints), panda.locked_joints)
    for j in range(1, plant.model.njoints):
        assert reduced.inertias[j].mass == pytest.approx(plant.model.inertias[j].mass, rel=1e-12)
    nominal = [panda.model.inertias[j].mass for j in range(1, 8)]
    true = [plant.model.inertias[j].mass for j in range(1, 8)]
    assert all(m > 0 for m in true) and not np.allclose(true, nominal)
    np.testing.assert_array_equal(plant.model.effortLimit, panda.model.effortLimit)
    np.testing.assert_array_equal(plant.model.gravity.linear, panda.model.gravity.linear)


# ---------------------------------------------------------------------------
# Saturation
# ---------------------------------------------------------------------------


def test_saturation_uses_urdf_effort_limits(two_link):
    plant = Plant(two_link)
    np.testing.assert_array_equal(plant.torque_limit, [200.0, 200.0])
    np.testing.assert_array_equal(plant.actuate(0.0, np.array([250.0, -1e4])), [200.0, -200.0])
    np.testing.assert_array_equal(plant.actuate(0.0, np.array([150.0, -3.0])), [150.0, -3.0])


def test_saturation_before_faults(two_link):
    faults = FaultSchedule(2, [Fault(0, "loe", 0.0, effectiveness=0.5), Fault(1, "bias", 0.0, value=3.0)])
    plant = Plant(two_link, faults=faults, torque_limit=5.0)
    np.testing.assert_allclose(plant.actuate(0.1, np.array([100.0, 100.0])), [2.5, 8.0])
    np.testing.assert_allclose(plant.actuate(0.1, np.array([-100.0, -100.0])), [-2.5, -2.0])
    np.testing.assert_allclose(plant.actuate(0.1, np.array([4.0, 1.0])), [2.0, 4.0])


def test_infinite_limit_disables_saturation(two_link):
    plant = Plant(two_link, torque_limit=np.inf)
    np.testing.assert_array_equal(plant.actuate(0.0, np.array([1e9, -1e9])), [1e9, -1e9])


@pytest.mark.parametrize("limit", [0.0, -1.0, [5.0, 0.0]])
def test_nonpositive_torque_limit_raises(two_link, limit):
    with pytest.raises(ValueError, match="torque limits must be positive"):
        Plant(two_link, torque_limit=limit)
