"""Loading arms into Pinocchio, checked against closed forms and finite differences."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import PANDA_FINGERS, TABLE_II, TWO_LINK_URDF, random_configuration, symmetric_mass
from ppgeneric.dynamics import tangent_error
from ppgeneric.errors import FloatingBaseError, JointNotFound, URDFError
from ppgeneric.model import PAPER_GRAVITY, default_locked_joints, load_robot, lock_joints

# ---------------------------------------------------------------------------
# The paper's two-link arm against its textbook closed form
# ---------------------------------------------------------------------------


def closed_form_M(q: np.ndarray) -> np.ndarray:
    """Textbook M(q) of a planar two-link arm, COM at Lc1/Lc2, J about each COM."""
    p = TABLE_II
    m1, m2, J1, J2, L1, Lc1, Lc2 = p["m1"], p["m2"], p["J1"], p["J2"], p["L1"], p["Lc1"], p["Lc2"]
    c2 = np.cos(q[1])
    m11 = m1 * Lc1**2 + J1 + m2 * (L1**2 + Lc2**2 + 2 * L1 * Lc2 * c2) + J2
    m12 = m2 * (Lc2**2 + L1 * Lc2 * c2) + J2
    m22 = m2 * Lc2**2 + J2
    return np.array([[m11, m12], [m12, m22]])


def closed_form_G(q: np.ndarray) -> np.ndarray:
    """G(q) with positive angles lifting the links (joint axes along -y, gravity along -z)."""
    p = TABLE_II
    m1, m2, L1, Lc1, Lc2, g = p["m1"], p["m2"], p["L1"], p["Lc1"], p["Lc2"], p["g"]
    c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
    return np.array([(m1 * Lc1 + m2 * L1) * g * c1 + m2 * Lc2 * g * c12, m2 * Lc2 * g * c12])


def closed_form_C(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Christoffel-consistent C(q, v) of the planar two-link arm."""
    p = TABLE_II
    h = -p["m2"] * p["L1"] * p["Lc2"] * np.sin(q[1])
    return np.array([[h * v[1], h * (v[0] + v[1])], [-h * v[0], 0.0]])


def test_two_link_loads_with_paper_gravity(two_link):
    assert two_link.joint_names == ["joint1", "joint2"]
    assert (two_link.nq, two_link.nv) == (2, 2)
    assert two_link.gravity == pytest.approx(9.8, abs=0)
    assert PAPER_GRAVITY == 9.8
    np.testing.assert_array_equal(two_link.model.gravity.linear, [0.0, 0.0, -9.8])
    masses = [two_link.model.inertias[j].mass for j in (1, 2)]
    assert masses == [TABLE_II["m1"], TABLE_II["m2"]]


def test_two_link_mass_and_gravity_match_closed_form(two_link, rng):
    model = two_link.model
    data = model.createData()
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, size=2)
        M = symmetric_mass(model, data, q)
        G = pin.computeGeneralizedGravity(model, data, q)
        np.testing.assert_allclose(M, closed_form_M(q), rtol=0, atol=1e-10)
        np.testing.assert_allclose(G, closed_form_G(q), rtol=0, atol=1e-10)


def test_two_link_gravity_sign_positive_angle_lifts(two_link):
    """At q = 0 both links are horizontal: the gravity torque is largest and positive."""
    data = two_link.model.createData()
    G0 = pin.computeGeneralizedGravity(two_link.model, data, np.zeros(2))
    p = TABLE_II
    expected = [(p["m1"] * p["Lc1"] + p["m2"] * (p["L1"] + p["Lc2"])) * p["g"], p["m2"] * p["Lc2"] * p["g"]]
    np.testing.assert_allclose(G0, expected, atol=1e-12)
    # links hanging straight down: no gravity torque
    Gdown = pin.computeGeneralizedGravity(two_link.model, data, np.array([-np.pi / 2, 0.0]))
    np.testing.assert_allclose(Gdown, 0.0, atol=1e-12)


def test_two_link_coriolis_matches_closed_form(two_link, rng):
    model = two_link.model
    data = model.createData()
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, size=2)
        v = rng.normal(scale=2.0, size=2)
        C = pin.computeCoriolisMatrix(model, data, q, v)
        np.testing.assert_allclose(C, closed_form_C(q, v), rtol=0, atol=1e-10)


# ---------------------------------------------------------------------------
# Coriolis matrix against finite differences of M (any arm, on the manifold)
# ---------------------------------------------------------------------------


def _mass_derivatives(model, data, q, h=1e-5):
    """dM/dq_k (nv, nv, nv) by central differences taken with pin.integrate."""
    nv = model.nv
    dM = np.empty((nv, nv, nv))
    for k in range(nv):
        e = np.zeros(nv)
        e[k] = h
        Mp = symmetric_mass(model, data, pin.integrate(model, q, e))
        Mm = symmetric_mass(model, data, pin.integrate(model, q, -e))
        dM[:, :, k] = (Mp - Mm) / (2 * h)
    return dM


def _christoffel_C(dM: np.ndarray, v: np.ndarray) -> np.ndarray:
    """C_ij = sum_k 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i) v_k."""
    # gamma[i, j, k] = 1/2 (dM[i, j, k] + dM[i, k, j] - dM[j, k, i])
    gamma = 0.5 * (dM + np.einsum("ikj->ijk", dM) - np.einsum("jki->ijk", dM))
    return gamma @ v


@pytest.mark.parametrize("arm", ["two_link", "panda", "kinova"])
def test_coriolis_matrix_is_christoffel_of_M(arm, request, rng):
    robot = request.getfixturevalue(arm)
    model = robot.model
    data = model.createData()
    for _ in range(5):
        q = random_configuration(model, rng)
        v = rng.normal(size=model.nv)
        C = pin.computeCoriolisMatrix(model, data, q, v).copy()
        dM = _mass_derivatives(model, data, q)
        scale = max(1.0, np.abs(C).max())
        np.testing.assert_allclose(C, _christoffel_C(dM, v), rtol=0, atol=1e-6 * scale)
        # M' = C + C^T, M' from a central difference along v
        h = 1e-6
        Mdot = (
            symmetric_mass(model, data, pin.integrate(model, q, h * v))
            - symmetric_mass(model, data, pin.integrate(model, q, -h * v))
        ) / (2 * h)
        np.testing.assert_allclose(Mdot, C + C.T, rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("arm", ["two_link", "panda", "kinova"])
def test_coriolis_and_gravity_match_rnea(arm, request, rng):
    robot = request.getfixturevalue(arm)
    model = robot.model
    data = model.createData()
    for _ in range(20):
        q = random_configuration(model, rng)
        v = rng.normal(size=model.nv)
        C = pin.computeCoriolisMatrix(model, data, q, v).copy()
        G = pin.computeGeneralizedGravity(model, data, q).copy()
        tau = pin.rnea(model, data, q, v, np.zeros(model.nv))
        np.testing.assert_allclose(C @ v + G, tau, rtol=0, atol=1e-9 * max(1.0, np.abs(tau).max()))
        # and the mass matrix is what RNEA gives for unit accelerations
        a = rng.normal(size=model.nv)
        M = symmetric_mass(model, data, q)
        tol = 1e-9 * max(1.0, np.abs(M).max())
        np.testing.assert_allclose(M @ a + tau, pin.rnea(model, data, q, v, a), atol=tol)


# ---------------------------------------------------------------------------
# Example-robot-data arms
# ---------------------------------------------------------------------------


def test_panda_fingers_locked_leaves_seven_arm_joints(panda):
    assert panda.nq == panda.nv == 7
    assert panda.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    assert set(panda.locked_joints) == set(PANDA_FINGERS)
    assert np.all(panda.effort_limit > 0)


def test_default_locked_joints_are_panda_fingers(panda):
    full = pin.buildModelFromXML(panda.urdf_xml)
    assert sorted(default_locked_joints(full)) == sorted(PANDA_FINGERS)


def test_kinova_continuous_joints(kinova):
    assert (kinova.nq, kinova.nv) == (9, 6)
    assert len(kinova.joint_names) == 6
    continuous = [j for j in range(1, kinova.model.njoints) if kinova.model.joints[j].nq == 2]
    assert len(continuous) == 3
    lower, upper, bounded = kinova.position_bounds()
    for j in continuous:
        assert not bounded[kinova.model.joints[j].idx_v]


def test_continuous_joint_error_wraps_around(kinova):
    """An angle of pi - 0.1 against -pi + 0.1 is 0.2 apart, not 2 pi - 0.2."""
    model = kinova.model
    jid = next(j for j in range(1, model.njoints) if model.joints[j].nq == 2)
    iv = model.joints[jid].idx_v
    home = pin.neutral(model)
    d_ref = np.zeros(model.nv)
    d_ref[iv] = np.pi - 0.1
    d = np.zeros(model.nv)
    d[iv] = -np.pi + 0.1
    q_ref = pin.integrate(model, home, d_ref)
    q = pin.integrate(model, home, d)
    e = tangent_error(model, q, q_ref)
    expected = np.zeros(model.nv)
    expected[iv] = 0.2
    np.testing.assert_allclose(e, expected, atol=1e-12)
    np.testing.assert_allclose(tangent_error(model, q_ref, q), -expected, atol=1e-12)


def test_floating_base_example_robots_are_refused():
    for name in ("solo12", "talos"):
        with pytest.raises(FloatingBaseError, match="floating base"):
            load_robot(name)


def test_unknown_robot_name_lists_known_names():
    with pytest.raises(URDFError, match="unknown example-robot-data robot 'no_such_arm'.*panda"):
        load_robot("no_such_arm")


# ---------------------------------------------------------------------------
# Bad URDF files
# ---------------------------------------------------------------------------

_INERTIAL = '<inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>'


def test_text_file_is_not_a_urdf(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("these are my notes, not a robot\n")
    with pytest.raises(URDFError, match="not a valid URDF"):
        load_robot(path)


@pytest.mark.parametrize("cut", [30, 400])
def test_malformed_xml_is_reported_as_such(tmp_path, cut):
    """A truncated URDF is malformed XML: say so (not 'no actuated joint', not a Pinocchio error)."""
    text = TWO_LINK_URDF.read_text()
    path = tmp_path / "broken.urdf"
    path.write_text(text[:-cut])
    with pytest.raises(URDFError, match="malformed XML"):
        load_robot(path)


def test_missing_file(tmp_path):
    with pytest.raises(URDFError, match="not found"):
        load_robot(tmp_path / "nowhere.urdf")


def test_only_fixed_joints(tmp_path):
    path = tmp_path / "fixed.urdf"
    path.write_text(
        f'<robot name="f"><link name="a"/><link name="b">{_INERTIAL}</link>'
        '<joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint></robot>'
    )
    with pytest.raises(URDFError, match="no actuated joint"):
        load_robot(path)


def test_floating_joint_urdf(tmp_path):
    path = tmp_path / "float.urdf"
    path.write_text(
        f'<robot name="f"><link name="world"/>'
        f'<link name="b">{_INERTIAL}</link><link name="c">{_INERTIAL}</link>'
        '<joint name="base" type="floating"><parent link="world"/><child link="b"/></joint>'
        '<joint name="j" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>'
    )
    with pytest.raises(FloatingBaseError, match="base"):
        load_robot(path)


def test_unknown_joint_to_lock_lists_valid_names():
    with pytest.raises(JointNotFound) as info:
        load_robot(TWO_LINK_URDF, locked_joints=["elbow"])
    assert info.value.name == "elbow"
    assert info.value.valid == ["joint1", "joint2"]
    assert "joint1, joint2" in str(info.value)
    assert isinstance(info.value, KeyError)


def test_unknown_joint_to_lock_on_panda(panda):
    full = pin.buildModelFromXML(panda.urdf_xml)
    with pytest.raises(JointNotFound) as info:
        lock_joints(full, pin.GeometryModel(), ["panda_finger_joint3"])
    assert "panda_finger_joint1" in info.value.valid and "panda_joint7" in info.value.valid


def test_locking_every_joint_is_refused():
    with pytest.raises(URDFError, match="no actuated joint"):
        load_robot(TWO_LINK_URDF, locked_joints=["joint1", "joint2"])


def test_locked_joint_is_held_at_given_position(two_link):
    robot = load_robot(TWO_LINK_URDF, locked_joints=["joint2"], locked_positions={"joint2": 0.5}, gravity=9.8)
    assert robot.joint_names == ["joint1"]
    assert robot.locked_joints == {"joint2": 0.5}
    # gravity torque on joint 1 with link 2 held at 0.5 rad against the full model at (q1, 0.5)
    q1 = 0.3
    g_reduced = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), np.array([q1]))
    full = two_link.model
    g_full = pin.computeGeneralizedGravity(full, full.createData(), np.array([q1, 0.5]))
    np.testing.assert_allclose(g_reduced, g_full[:1], atol=1e-12)
