"""Hard stops at the URDF limits and jammed joints in the true plant.

Independent truths: energy of the unforced, undamped arm (never created by a
stop or a lock), the closed-form rebound of a one-joint pendulum, the
momentum condition of an impulse along one joint computed from ``crba``,
Pinocchio's reduced model (``buildReducedModel``) for a jammed joint, a
finer-step reference, and bitwise equality with the stop-less plant where no
stop is reached.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import TWO_LINK_URDF, symmetric_mass
from ppgeneric.controllers.computed_torque import ComputedTorque
from ppgeneric.model import load_robot
from ppgeneric.sim.faults import Fault, FaultSchedule
from ppgeneric.sim.loop import simulate
from ppgeneric.sim.plant import Perturbation, Plant, stop_joints
from ppgeneric.synthetic import write_chain_urdf

DT = 1e-3


def _two_link(lower=(-0.5, -1.0), upper=(0.5, 1.0)):
    robot = load_robot(TWO_LINK_URDF, gravity=9.8)
    robot.model.lowerPositionLimit[:] = lower
    robot.model.upperPositionLimit[:] = upper
    return robot


def _run(plant, q, v, dt, horizon, integrator="rk4", tau=None):
    """Unforced (or constant-torque) run; (q, v, energy) at every step."""
    tau = np.zeros(plant.n) if tau is None else tau
    steps = int(round(horizon / dt))
    Q, V, E = [q.copy()], [v.copy()], [plant.energy(q, v)]
    for k in range(steps):
        q, v = plant.step(k * dt, q, v, tau, dt, integrator)
        Q.append(q.copy())
        V.append(v.copy())
        E.append(plant.energy(q, v))
    return np.array(Q), np.array(V), np.array(E)


# ---------------------------------------------------------------------------
# Which joints get stops
# ---------------------------------------------------------------------------


def test_stop_joints_two_link_and_kinova(two_link, kinova):
    iv, iq, lo, hi = stop_joints(two_link.model)
    assert list(iv) == [0, 1] and np.allclose(lo, -np.pi) and np.allclose(hi, np.pi)
    iv, iq, lo, hi = stop_joints(kinova.model)
    continuous = [kinova.model.joints[j].idx_v for j in range(1, kinova.model.njoints) if kinova.model.joints[j].nq == 2]
    assert len(continuous) == 3
    assert not set(continuous) & set(iv.tolist())  # continuous joints stay free
    assert len(iv) == kinova.nv - 3


def test_continuous_joint_spins_through_without_stop(kinova):
    """A continuous joint under constant torque turns more than a full turn: nothing stops it."""
    plant = Plant(kinova, torque_limit=np.inf)
    kinova.model.gravity.linear[:] = 0.0
    plant.model.gravity.linear[:] = 0.0
    j = [kinova.model.joints[j].idx_v for j in range(1, kinova.model.njoints) if kinova.model.joints[j].nq == 2][0]
    tau = np.zeros(kinova.nv)
    tau[j] = 5.0
    q, v = pin.neutral(plant.model), np.zeros(kinova.nv)
    angle = 0.0
    for k in range(3000):
        q, v = plant.step(k * DT, q, v, tau, DT)
        angle += v[j] * DT
    assert abs(angle) > 2 * np.pi  # more than a turn: no stop on a continuous joint


# ---------------------------------------------------------------------------
# Energy, rest, accuracy
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
@pytest.mark.parametrize("restitution", [0.0, 0.5])
def test_two_link_dropped_onto_stops_never_gains_energy(integrator, restitution):
    plant = Plant(_two_link(), restitution=restitution)
    q, v = np.array([0.3, 0.0]), np.zeros(2)
    Q, V, E = _run(plant, q, v, DT, 4.0, integrator)
    assert plant.impacts >= 2  # both joints reached a stop
    tol = 1e-9 if integrator == "rk4" else 2e-3  # semi-implicit Euler's own O(dt) energy oscillation
    assert np.max(E - E[0]) < tol
    assert E[-1] < E[0] - 1.0  # the impacts dissipated [J]
    lo, hi = plant.stop_lower, plant.stop_upper
    assert np.all(Q >= lo - 1e-12) and np.all(Q <= hi + 1e-12)  # never through a stop


def test_rk4_energy_never_increases_across_an_impact():
    """Step by step: with stops the energy changes only by the integrator's 1e-12 J or a dissipative jump."""
    plant = Plant(_two_link())
    _, _, E = _run(plant, np.array([0.3, 0.0]), np.zeros(2), DT, 3.0)
    assert np.max(np.diff(E)) < 1e-10
    assert np.min(np.diff(E)) < -0.1  # at least one impact took energy away


def test_rests_at_stop_under_gravity_without_creeping():
    plant = Plant(_two_link())
    Q, V, _ = _run(plant, np.array([0.3, 0.0]), np.zeros(2), DT, 6.0)
    rest = Q[-2000:]
    assert np.array_equal(rest, np.tile(Q[-1], (2000, 1)))  # not a single ulp of creep over 2 s
    assert np.all(V[-2000:] == 0.0)
    assert np.all(np.isclose(Q[-1], plant.stop_lower) | np.isclose(Q[-1], plant.stop_upper))


def test_released_from_stop_when_pulled_away():
    """At the stop with v = 0, a torque pulling away releases the joint (the stop never pulls)."""
    plant = Plant(_two_link())
    q = np.array([-0.5, -1.0])
    tau = np.array([300.0, 100.0])
    q1, v1 = plant.step(0.0, q, np.zeros(2), tau, DT)
    assert np.all(q1 > q) and np.all(v1 > 0)


def _pendulum(lower, upper):
    robot = load_robot(write_chain_urdf(_pendulum.tmp / "pendulum.urdf", 1), gravity=9.81)
    robot.model.lowerPositionLimit[:] = lower
    robot.model.upperPositionLimit[:] = upper
    return robot


@pytest.fixture
def pendulum_factory(tmp_path):
    _pendulum.tmp = tmp_path
    return _pendulum


@pytest.mark.parametrize("restitution", [0.0, 0.6])
def test_pendulum_rebound_velocity_matches_closed_form(pendulum_factory, restitution):
    """One joint, constant inertia I: impact speed sqrt(2 (V0 - V_stop) / I), rebound -e times that."""
    robot = pendulum_factory(-1.0, 2.5)  # q = 0: horizontal; it swings down through pi/2 onto the stop at 2.5
    plant = Plant(robot, restitution=restitution)
    q0, v = np.array([0.0]), np.zeros(1)
    inertia = symmetric_mass(plant.model, plant.data, q0)[0, 0]

    def V(q):
        return pin.computePotentialEnergy(plant.model, plant.data, q)

    v_hit = np.sqrt(2 * (V(q0) - V(np.array([2.5]))) / inertia)
    q = q0.copy()
    for k in range(5000):
        v_prev = v
        q, v = plant.step(k * DT, q, v, np.zeros(1), DT)
        if plant.impacts:
            break
    assert plant.impacts == 1
    # v after the step that contains the impact: rebound at -e v_hit, then at most one step of gravity
    g_acc = abs(plant.acceleration(0.0, np.array([2.5]), np.zeros(1), np.zeros(1))[0])
    assert abs(v[0] - (-restitution * v_hit)) <= g_acc * DT * 1.01 + 1e-9
    assert np.isclose(v_prev[0], v_hit, rtol=0, atol=g_acc * DT * 1.01 + 1e-6)  # the run approached at the closed-form speed


def test_impulse_is_along_inverse_mass_column():
    """``M (v+ - v-)`` has only the stop joint's component (checked with crba, not with M^-1)."""
    plant = Plant(_two_link(), restitution=0.3)
    q = np.array([0.5, 0.2])  # joint 1 at its upper stop
    v_minus = np.array([2.0, -1.0])  # moving into it
    v_plus = plant._impact(q, v_minus, np.zeros(0, dtype=int))
    M = symmetric_mass(plant.model, plant.data, q)
    p = M @ (v_plus - v_minus)
    assert np.isclose(v_plus[0], -0.3 * 2.0)
    assert abs(p[1]) < 1e-12 * np.abs(p).max() and p[0] < 0
    def T(v):
        return 0.5 * v @ M @ v

    W = np.linalg.inv(M)
    assert np.isclose(T(v_plus) - T(v_minus), -(1 - 0.3**2) / 2 * v_minus[0] ** 2 / W[0, 0], rtol=1e-10)


@pytest.mark.parametrize("integrator,tol", [("rk4", 1e-6), ("euler", 1e-2)])
def test_matches_finer_step_reference(integrator, tol):
    """1.5 s of bouncing (e = 0.5) on both stops at 1 ms against 0.1 ms: every sample within tol [rad]."""
    plant = Plant(_two_link(), restitution=0.5)
    q0, v0 = np.array([0.3, 0.0]), np.zeros(2)
    Q1, V1, _ = _run(plant, q0.copy(), v0.copy(), 1e-3, 1.5, integrator)
    impacts = plant.impacts
    Q2, V2, _ = _run(plant, q0.copy(), v0.copy(), 1e-4, 1.5, integrator)
    assert impacts >= 8
    err_q = np.abs(Q1 - Q2[::10]).max()
    assert err_q < tol, err_q


def test_no_effect_far_from_limits_bitwise(two_link):
    """The paper's arm with its +-pi stops, swinging inside them: bitwise the stop-less trajectory."""
    a, b = Plant(two_link), Plant(two_link, hard_stops=False)
    q0, v0 = np.array([-1.6, 0.8]), np.zeros(2)
    Qa, Va, _ = _run(a, q0.copy(), v0.copy(), DT, 2.0)
    Qb, Vb, _ = _run(b, q0.copy(), v0.copy(), DT, 2.0)
    assert a.impacts == 0 and np.array_equal(Qa, Qb) and np.array_equal(Va, Vb)
    assert np.abs(Qa).max() < np.pi


def test_closed_loop_far_from_limits_bitwise(panda):
    """A tracking run that stays inside the stops is bitwise the stop-less run."""
    from ppgeneric.reference import SinusoidReference

    lo, hi = panda.model.lowerPositionLimit, panda.model.upperPositionLimit
    q0 = 0.5 * (lo + hi)
    ref = SinusoidReference(panda.model, q0, np.zeros(panda.nv), [[(0.2, 1.0, 0.0)] for _ in range(panda.nv)])
    out = []
    for stops in (True, False):
        plant = Plant(panda, Perturbation(random_size=0.2, seed=3), hard_stops=stops)
        res = simulate(plant, ComputedTorque(panda), ref, q0 + 0.1, np.zeros(panda.nv), 0.5)
        out.append(res)
        assert plant.impacts == 0
    assert np.array_equal(out[0].q, out[1].q) and np.array_equal(out[0].commanded_torque, out[1].commanded_torque)


# ---------------------------------------------------------------------------
# Jammed joints
# ---------------------------------------------------------------------------


def _jam_plant(robot, joint, start, end=None, **kw):
    return Plant(robot, faults=FaultSchedule(robot.nv, [Fault(joint, "jammed", start, end)]), **kw)


def test_jammed_joint_does_not_move_and_release_works(two_link):
    plant = _jam_plant(two_link, 1, 0.3, 1.2)
    Q, V, E = _run(plant, np.array([-1.6, 0.8]), np.zeros(2), DT, 2.0)
    jam = slice(301, 1201)  # states after the steps starting at t in [0.3, 1.2)
    assert np.all(V[jam, 1] == 0.0) and np.all(Q[jam, 1] == Q[301, 1])
    assert np.abs(V[jam, 0]).max() > 0.2  # joint 1 keeps swinging
    assert np.abs(V[1300:, 1]).max() > 0.1  # released
    # energy: conserved while jammed and after, one dissipative jump at the jam's engagement
    assert np.ptp(E[302:1201]) < 1e-9 and np.ptp(E[1202:]) < 1e-9
    assert E[301] < E[300] - 1e-3


def test_jammed_free_joints_follow_pinocchio_reduced_model(panda):
    """Panda, joint 4 jammed from t = 0 at rest, 0.3 s: the other six match ``buildReducedModel`` (RK4 on its ABA)."""
    j = 3
    plant = _jam_plant(panda, j, 0.0, torque_limit=np.inf)
    q0 = 0.5 * (panda.model.lowerPositionLimit + panda.model.upperPositionLimit)
    q0[j] = -1.5
    Q, V, E = _run(plant, q0.copy(), np.zeros(panda.nv), DT, 0.3)
    joint_id = panda.model.getJointId(panda.joint_names[j])
    red = pin.buildReducedModel(plant.model, [joint_id], q0)
    red.armature[:] = np.delete(plant.model.armature, j)
    rd = red.createData()
    free = [i for i in range(panda.nv) if i != j]
    q, v = q0[free].copy(), np.zeros(len(free))
    def f(q_, v_):
        return pin.aba(red, rd, q_, v_, np.zeros(len(free)))

    for k in range(300):
        a1 = f(q, v)
        a2 = f(q + 0.5 * DT * v, v + 0.5 * DT * a1)
        a3 = f(q + 0.5 * DT * (v + 0.5 * DT * a1), v + 0.5 * DT * a2)
        a4 = f(q + DT * (v + 0.5 * DT * a2), v + DT * a3)
        q, v = q + DT / 6 * (v + 2 * (v + 0.5 * DT * a1) + 2 * (v + 0.5 * DT * a2) + v + DT * a3), v + DT / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    assert plant.impacts == 0  # no free joint reached a stop in 0.3 s: the reduced model is the whole truth
    assert np.abs(Q[-1, free] - q).max() < 1e-9
    assert np.abs(V[-1, free] - v).max() < 1e-8
    assert np.abs(V[-1, free]).max() > 0.5  # the free joints did fall
    assert np.all(V[:, j] == 0.0) and np.all(Q[:, j] == q0[j])
    assert np.ptp(E) < 1e-8 * max(abs(E[0]), 1.0)  # unforced free part: energy conserved


def test_jammed_joint_in_closed_loop_has_exactly_zero_velocity(two_link):
    from ppgeneric.reference import paper_reference

    plant = _jam_plant(two_link, 0, 0.5, 1.0)
    ref = paper_reference(two_link.model)
    res = simulate(plant, ComputedTorque(two_link), ref, ref.sample(0.0).q, ref.sample(0.0).v, 1.5)
    assert res.completed
    k0, k1 = 501, 1000
    assert np.all(res.v[k0:k1, 0] == 0.0) and np.all(res.q[k0:k1, 0] == res.q[k0, 0])
    assert np.abs(res.v[1100:, 0]).max() > 0.0


def test_scenario_with_jammed_fault_and_restitution_builds_and_runs():
    """``mode = "jammed"`` and ``[plant] restitution`` from a scenario; the joint is reported as lost."""
    from conftest import SCENARIOS
    from ppgeneric.api import run
    from ppgeneric.scenario import load_scenario

    sc = load_scenario(SCENARIOS / "paper_2dof.toml")
    d = sc.model_dump()
    sc = sc.model_copy(update={
        "faults": [type(sc.faults[0])(joint="joint2", mode="jammed", start=0.3, end=0.6)],
        "plant": sc.plant.model_copy(update={"restitution": 0.2}),
        "simulation": sc.simulation.model_copy(update={"horizon": 1.0}),
    })
    assert d["plant"]["hard_stops"] is True
    out = run(sc)
    res = out.result
    assert out.setup.plant.restitution == 0.2
    assert np.all(res.v[301:600, 1] == 0.0)
    lost = out.metrics["loss_of_actuation"]
    assert lost and lost[0]["joint"] == "joint2" and lost[0]["modes"] == ["jammed"]


def test_initial_state_outside_the_stops_is_refused_naming_the_joint(two_link):
    from ppgeneric.reference import paper_reference

    plant = Plant(_two_link())
    with pytest.raises(ValueError, match=r"joint 'joint2' at 1\.5 is outside its stops \[-1, 1\]"):
        simulate(plant, ComputedTorque(two_link), paper_reference(two_link.model), np.array([0.0, 1.5]), np.zeros(2), 0.1)
    res = simulate(Plant(_two_link(), hard_stops=False), ComputedTorque(two_link), paper_reference(two_link.model),
                   np.array([0.0, 1.5]), np.zeros(2), 0.1)
    assert res.completed


SLIDER = """<?xml version="1.0"?>
<robot name="slider">
  <link name="base"/>
  <joint name="z" type="prismatic">
    <parent link="base"/><child link="carriage"/><axis xyz="0 0 1"/>
    <limit lower="-0.2" upper="0.5" effort="100" velocity="5"/>
  </joint>
  <link name="carriage">
    <inertial><mass value="2.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
</robot>
"""


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_prismatic_joint_falls_onto_its_stop_at_free_fall_speed_and_rests(tmp_path, integrator):
    """A 2 kg carriage dropped 0.5 m: hits at sqrt(2 g h) (e = 0.5: rebounds at half of it), then rests at -0.2 m."""
    path = tmp_path / "slider.urdf"
    path.write_text(SLIDER)
    robot = load_robot(path, gravity=9.81)
    plant = Plant(robot, restitution=0.5)
    assert list(plant.stop_v) == [0]
    q, v = np.array([0.3]), np.zeros(1)
    v_hit = np.sqrt(2 * 9.81 * 0.5)
    vs = []
    for k in range(3000):
        n0 = plant.impacts
        q, v = plant.step(k * DT, q, v, np.zeros(1), DT, integrator)
        if plant.impacts and not n0:
            vs.append(v[0])
    assert abs(vs[0] - 0.5 * v_hit) < 9.81 * DT + (0.05 if integrator == "euler" else 1e-9)
    assert q[0] == -0.2 and v[0] == 0.0


def test_jammed_continuous_joint_kinova(kinova):
    """A continuous joint (nq = 2) can jam too: its velocity is exactly 0 while jammed."""
    j = [kinova.model.joints[i].idx_v for i in range(1, kinova.model.njoints) if kinova.model.joints[i].nq == 2][0]
    plant = _jam_plant(kinova, j, 0.1, 0.4)
    q0 = pin.neutral(plant.model)
    Q, V, E = _run(plant, q0, np.full(kinova.nv, 0.3), DT, 0.5)
    assert np.all(V[101:401, j] == 0.0) and np.abs(V[450:, j]).max() > 0.0
    assert np.max(np.diff(E[102:401])) < 1e-9  # no energy created while jammed
