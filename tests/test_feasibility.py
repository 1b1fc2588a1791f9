"""The feasibility oracle: ORACLE partitioned CTC, static torque check, verdicts."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from ppgeneric.feasibility import Feasibility, OracleComputedTorque, assess, assess_setup, torque_requirement
from ppgeneric.reference import paper_reference
from ppgeneric.sim.faults import Fault, FaultSchedule
from ppgeneric.sim.loop import simulate
from ppgeneric.sim.plant import Perturbation, Plant
from test_model import closed_form_C, closed_form_G, closed_form_M

ENV, T_D = 0.05, 2.0


def _plant(robot, faults=(), perturbed=True, **kw):
    """The perturbed plant: +-20 % inertials, friction and the paper's disturbance (which the oracle is told)."""
    from ppgeneric.sim.disturbances import PaperDisturbance

    if perturbed:
        pert, dist = Perturbation(random_size=0.2, seed=1, viscous=0.1, coulomb=0.05), PaperDisturbance()
    else:
        pert, dist = Perturbation(), None
    return Plant(robot, pert, dist, faults=FaultSchedule(robot.nv, list(faults)), **kw)


@pytest.mark.parametrize("perturbed", [False, True])
def test_oracle_tracks_two_link_to_1e6(two_link, perturbed):
    plant = _plant(two_link, perturbed=perturbed)
    ref = paper_reference(two_link.model)
    s0 = ref.sample(0.0)
    oracle = OracleComputedTorque(plant)
    res = simulate(plant, oracle, ref, s0.q, s0.v, 5.0)
    assert res.completed and np.abs(res.error).max() < 1e-6
    assert np.abs(res.commanded_torque).max() > 10.0  # it does work against gravity
    assert "ORACLE" in oracle.label


def test_needed_torque_matches_closed_form(two_link):
    """Fault-free, nominal, no friction: needed = |M a + C v + G| of the textbook two-link arm."""
    plant = Plant(two_link)
    ref = paper_reference(two_link.model)
    req = torque_requirement(plant, ref, 2.0, dt=0.01)
    for k in range(0, len(req.t), 17):
        s = ref.sample(req.t[k])
        tau = closed_form_M(s.q) @ s.a + closed_form_C(s.q, s.v) @ s.v + closed_form_G(s.q)
        np.testing.assert_allclose(req.needed[k], np.abs(tau), rtol=1e-9)
        np.testing.assert_allclose(req.margin[k], 1 - np.abs(tau) / 200.0, rtol=1e-9)


def test_feasible_loe(two_link):
    plant = _plant(two_link, [Fault(0, "loe", 1.0, effectiveness=0.7)])
    f = assess(plant, paper_reference(two_link.model), 5.0, ENV, T_D)
    assert isinstance(f, Feasibility)
    assert f.feasible and 0 < f.margin < 1 and f.reason == "feasible"
    assert f.oracle_tracked and f.oracle_ratio < 1e-3
    assert f.dead_joints == ()


def test_loe_005_on_gravity_loaded_joint_is_infeasible(two_link):
    """Joint 1 holds ~50 N m against gravity; 5 % of 200 N m is 10 N m."""
    plant = _plant(two_link, [Fault(0, "loe", 1.0, effectiveness=0.05)], perturbed=False)
    ref = paper_reference(two_link.model)
    f = assess(plant, ref, 5.0, ENV, T_D)
    assert not f.feasible and f.margin < 0
    assert f.limiting_joint == "joint1" and "joint1" in f.reason and f.limiting_time >= 1.0
    # the margin from the closed form: 1 - max |tau_1| / (0.05 x 200) over t >= 1 s
    ts = np.arange(1000, 5000) * 1e-3
    tau1 = []
    for t in ts:
        s = ref.sample(t)
        tau1.append((closed_form_M(s.q) @ s.a + closed_form_C(s.q, s.v) @ s.v + closed_form_G(s.q))[0])
    assert f.margin == pytest.approx(1 - np.max(np.abs(tau1)) / 10.0, rel=1e-9)
    assert f.oracle_tracked is None  # statically infeasible: the closed loop is not run


def test_oracle_respects_torque_limits_when_infeasible(two_link):
    plant = _plant(two_link, [Fault(0, "loe", 1.0, effectiveness=0.05)])
    ref = paper_reference(two_link.model)
    res = simulate(plant, OracleComputedTorque(plant), ref, ref.sample(0).q, ref.sample(0).v, 2.0)
    assert np.all(np.abs(res.commanded_torque) <= plant.torque_limit)
    assert np.abs(res.error[-1, 0]) > ENV  # and it cannot track


def test_stuck_joint_2_leaves_joint_1_feasible(two_link):
    plant = _plant(two_link, [Fault(1, "stuck", 1.5, value=2.0)])
    ref = paper_reference(two_link.model)
    f = assess(plant, ref, 5.0, ENV, T_D)
    assert f.feasible and f.dead_joints == ("joint2",) and f.limiting_joint == "joint1"
    assert f.oracle_tracked and f.oracle_ratio < 0.1
    # the static check's passive joint 2 (Euler at 1 ms) and the ORACLE's closed loop (RK4) agree
    req = torque_requirement(plant, ref, 5.0)
    res = simulate(plant, OracleComputedTorque(plant), ref, ref.sample(0).q, ref.sample(0).v, 5.0)
    k = np.arange(1600, 5000)
    assert np.abs(res.q[k, 1] - res.q[1500, 1]).max() > 0.3  # joint 2 does swing
    np.testing.assert_allclose(req.needed[k, 0], np.abs(res.commanded_torque[k, 0]), rtol=0.02, atol=0.5)


def test_stuck_latched_command_known_to_oracle(two_link):
    """A stuck actuator without a value latches the oracle's command; joint 1 still tracks."""
    plant = _plant(two_link, [Fault(1, "stuck", 1.5)])
    ref = paper_reference(two_link.model)
    res = simulate(plant, OracleComputedTorque(plant), ref, ref.sample(0).q, ref.sample(0).v, 4.0)
    assert res.completed and np.abs(res.error[3600:, 0]).max() < 1e-3
    assert np.ptp(res.applied_torque[1501:, 1]) == 0.0  # held torque


def test_jammed_joint_needed_torque_is_reduced_model_rnea(two_link):
    """Joint 2 jammed at 1 s: joint 1 needs the RNEA of pin.buildReducedModel with joint 2 locked."""
    plant = _plant(two_link, [Fault(1, "jammed", 1.0)], perturbed=False)
    ref = paper_reference(two_link.model)
    req = torque_requirement(plant, ref, 3.0)
    q_lock = ref.sample(1.0).q
    red = pin.buildReducedModel(plant.model, [2], q_lock)
    rd = red.createData()
    for k in (1000, 1700, 2999):
        s = ref.sample(req.t[k])
        tau = pin.rnea(red, rd, s.q[:1], s.v[:1], s.a[:1])
        assert req.needed[k, 0] == pytest.approx(abs(tau[0]), rel=1e-9)
        assert np.isnan(req.needed[k, 1]) and req.dead[k, 1]
    f = assess(plant, ref, 5.0, ENV, T_D)
    assert f.feasible and f.dead_joints == ("joint2",) and f.oracle_ratio < 1e-3


def test_reference_outside_the_stops_is_infeasible(two_link):
    two_link.model.upperPositionLimit[:] = [0.05, 1.0]  # the paper's joint 1 reference reaches 0.08 rad
    plant = Plant(two_link)
    f = assess(plant, paper_reference(two_link.model), 3.0, ENV, T_D)
    assert not f.feasible and f.margin < 0 and "range" in f.reason and f.limiting_joint == "joint1"


def test_assess_setup_on_paper_scenario():
    from conftest import SCENARIOS
    from ppgeneric.scenario import build, load_scenario

    sc = load_scenario(SCENARIOS / "paper_2dof.toml")  # joint 1 LOE 0.7, joint 2 stuck at 2 N m, unlimited torque
    sc = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"horizon": 4.0})})
    f = assess_setup(build(sc))
    assert f.feasible and f.dead_joints == ("joint2",)
    rec = f.as_record()
    assert rec["feasible"] is True and rec["dead_joints"] == "joint2" and rec["feasibility_margin"] == f.margin


# --------------------------------------------------------------------------- issue 17: causal feasibility


def test_known_fault_is_told_the_delay_late():
    from ppgeneric.feasibility import known_fault

    f = Fault(1, "bias", 1.0, end=2.0, value=3.0)
    fs = FaultSchedule(2, [f])
    assert known_fault(fs, 1, 1.0, 0.0) is f and known_fault(fs, 1, 1.0, 0.02) is None
    assert known_fault(fs, 1, 1.019, 0.02) is None and known_fault(fs, 1, 1.02, 0.02) is f
    assert known_fault(fs, 1, 2.01, 0.02) is f and known_fault(fs, 1, 2.02, 0.02) is None  # the end is told late too
    assert known_fault(fs, 0, 1.5, 0.02) is None


def _light_joint_2(two_link):
    """The two-link arm with a very light link 2 (M_22 = 1.1e-4 kg m^2), like a bare wrist joint without drive inertia."""
    two_link.model.inertias[2] = pin.Inertia(0.01, np.array([0.1, 0.0, 0.0]), np.diag([1e-5] * 3))
    return two_link


def test_a_bias_on_a_very_light_joint_is_feasible_only_when_told_at_once(two_link):
    """2 N m of bias on M_22 = 1.1e-4 kg m^2: 20 ms before anyone knows is enough to exceed 200 rad/s.

    The informed ORACLE cancels it from its first sample; the causal ORACLE (told 20 ms late) cannot,
    so the case is infeasible (``feasible``) although ``feasible_informed`` holds.
    """
    robot = _light_joint_2(two_link)
    plant = Plant(robot, faults=FaultSchedule(2, [Fault(1, "bias", 1.0, value=2.0)]), torque_limit=np.array([200.0, 50.0]))
    f = assess(plant, paper_reference(robot.model), 3.0, ENV, 0.5)
    assert f.feasible_informed and f.oracle_ratio_informed < 1e-3
    assert not f.feasible and "20 ms late" in f.reason and "diverged" in f.reason and f.limiting_joint == "joint2"
    assert f.margin > 0  # the static check is satisfied: the torque exists, it is the knowledge that comes too late
    rec = f.as_record()
    assert rec["feasible"] is False and rec["feasible_informed"] is True and rec["detection_delay"] == 0.02
    # told 0 ms late, the causal ORACLE is the informed one
    assert assess(plant, paper_reference(robot.model), 3.0, ENV, 0.5, detection_delay=0.0).feasible


def test_causal_oracle_does_not_matter_for_a_slow_fault_or_no_fault(two_link):
    ref = paper_reference(two_link.model)
    free = assess(_plant(two_link), ref, 3.0, ENV, T_D)
    assert free.feasible and free.feasible_informed and free.oracle_ratio == free.oracle_ratio_informed
    loe = assess(_plant(two_link, [Fault(0, "loe", 1.0, effectiveness=0.7)]), ref, 4.0, ENV, T_D)
    assert loe.feasible and loe.feasible_informed
    assert loe.oracle_ratio_informed <= loe.oracle_ratio < 0.1  # the late one tracks a little worse, inside the envelope
    # a fault that is infeasible when told at once stays infeasible told late
    bad = assess(_plant(two_link, [Fault(0, "loe", 1.0, effectiveness=0.05)]), ref, 3.0, ENV, T_D)
    assert not bad.feasible and not bad.feasible_informed


def test_detection_delay_must_be_a_time():
    from ppgeneric.model import load_robot

    with pytest.raises(ValueError, match="detection_delay"):
        OracleComputedTorque(Plant(load_robot("urdf/two_link.urdf")), detection_delay=-0.1)


def _solve_by_the_formulas(pd, t, q, v, a_H, passive, held, tau_P):
    """``_Partitioned.solve`` as written before its overhead was removed (issue 18): a copy of crba's M mirrored by
    fancy indexing, fresh index arrays and ``np.linalg.solve`` at every call."""
    plant, n = pd.plant, pd.n
    M = np.array(pin.crba(pd.model, pd.model.createData(), q))
    low = np.tril_indices(n, -1)
    M[low] = M.T[low]
    h = pin.nonLinearEffects(pd.model, pd.model.createData(), q, v)
    f = plant.disturbance(t) - h
    if plant._has_friction:
        f = f - plant.friction(v)
    if not (passive.any() or held.any()):
        return M @ a_H - f, a_H.copy(), held.copy()
    held = held.copy()
    while True:
        P, H = np.flatnonzero(passive & ~held), np.flatnonzero(~passive & ~held)
        a = np.zeros(n)
        a[H] = a_H[H]
        if P.size:
            a[P] = np.linalg.solve(M[np.ix_(P, P)], tau_P[P] + f[P] - M[np.ix_(P, H)] @ a_H[H])
            pushed = [int(i) for k, i in enumerate(plant.stop_v) if i in P and (
                (q[plant._stop_q[k]] >= plant.stop_upper[k] and v[i] >= 0 and a[i] > 0)
                or (q[plant._stop_q[k]] <= plant.stop_lower[k] and v[i] <= 0 and a[i] < 0))]
            if pushed:
                held[pushed] = True
                continue
        return M @ a - f, a, held


def test_partitioned_solve_is_bitwise_the_formulas_on_random_splits(panda, rng):
    """The ORACLE's per-step solve (cached splits, LAPACK without its wrapper) gives the plain formulas' numbers, bit for bit,
    on random passive/held splits, some with a passive joint on a stop that pushes it (then held)."""
    from ppgeneric.feasibility import _Partitioned
    from ppgeneric.sim.disturbances import PaperDisturbance

    plant = Plant(panda, Perturbation(random_size=0.2, seed=1, viscous=0.1, coulomb=0.05), PaperDisturbance(n=panda.nv))
    pd = _Partitioned(plant)
    n = panda.nv
    pushed = 0
    for trial in range(60):
        passive = rng.random(n) < 0.3
        held = ~passive & (rng.random(n) < 0.2)
        q = rng.uniform(plant.stop_lower * 0.9, plant.stop_upper * 0.9)
        v = rng.uniform(-1, 1, n)
        if trial % 3 == 0 and passive.any():  # a passive joint resting on a stop
            i = int(rng.choice(np.flatnonzero(passive)))
            k = int(np.flatnonzero(plant.stop_v == i)[0])
            q[plant._stop_q[k]] = plant.stop_upper[k] if trial % 2 else plant.stop_lower[k]
            v[i] = 0.0
        a_H, tau_P, t = rng.uniform(-5, 5, n), rng.uniform(-3, 3, n), float(rng.uniform(0, 5))
        want = _solve_by_the_formulas(pd, t, q, v, a_H, passive, held, tau_P)
        got = pd.solve(t, q, v, a_H, passive, held, tau_P)
        for w, g in zip(want, got, strict=True):
            assert g.tobytes() == w.tobytes()
        pushed += bool((got[2] & ~held).any())
    assert pushed  # the stop branch ran


@pytest.mark.parametrize("robot, faults, substeps", [
    ("ur5", [{"joint": "elbow_joint", "mode": "jammed", "start": 1.0}], 1),
    ("ur5", [{"joint": "wrist_1_joint", "mode": "stuck", "start": 1.0},  # a stuck torque latched at the start, then a second fault
             {"joint": "shoulder_lift_joint", "mode": "bias", "start": 1.3, "end": 1.6, "value": 2.0, "amplitude": 1.0, "omega": 5.0}], 1),
    ("panda", [{"joint": "panda_joint2", "mode": "outage", "start": 0.8}], 1),  # falls into its stop
    ("panda", [{"joint": "panda_joint4", "mode": "stuck", "start": 1.0005}], 2),  # a start between samples, two plant steps each
    ("kinova", [{"joint": "j2s6s200_joint_2", "mode": "stuck", "start": 1.0}], 1),  # continuous joints: the numpy loop
])
def test_causal_oracle_continuing_the_informed_run_is_the_whole_run_bitwise(robot, faults, substeps):
    """The causal ORACLE's run built from the informed one's fault-free samples (issue 18) is its whole run, bit for bit."""
    from ppgeneric.campaigns.robot_base import derive_base
    from ppgeneric.feasibility import DETECTION_DELAY, oracle_simulation, shared_samples
    from ppgeneric.scenario.assembly import build
    from ppgeneric.scenario.schema import scenario_from_dict

    rb = derive_base(robot, ".", {"horizon": 2.0, "T_d": 0.5, "seed": 0})
    d = rb.data
    d["faults"] = faults
    setup = build(scenario_from_dict(d, rb.base_dir, "x"))
    p, dt = setup.plant, setup.control_dt
    args = (p, setup.reference, setup.q0, setup.v0, 2.0, dt, substeps, setup.integrator, 20.0)
    informed = oracle_simulation(*args, 0.0)
    k = shared_samples(informed, p.faults)
    assert k == int(np.floor(faults[0]["start"] / dt + 1e-9))  # the last sample at or before the first start
    continued = oracle_simulation(*args, DETECTION_DELAY, informed)
    whole = simulate(p, OracleComputedTorque(p, 20.0, DETECTION_DELAY), setup.reference, setup.q0, setup.v0, 2.0, dt, substeps,
                     setup.integrator)
    assert continued.completed and whole.completed
    for key in ("t", "q", "v", "q_ref", "v_ref", "a_ref", "error", "commanded_torque", "applied_torque", "disturbance", "fault_mode"):
        assert getattr(continued, key).tobytes() == getattr(whole, key).tobytes(), key
    assert not np.array_equal(informed.commanded_torque, whole.commanded_torque)  # the two ORACLEs do differ after the start


def test_simulate_from_a_later_sample_leaves_the_earlier_ones_nan(two_link):
    plant = _plant(two_link)
    ref = paper_reference(two_link.model)
    s = ref.sample(0.3)
    res = simulate(plant, OracleComputedTorque(plant), ref, s.q, s.v, 0.5, start_step=300)
    assert res.completed and len(res.t) == 500
    assert np.isnan(res.q[:300]).all() and np.isfinite(res.q[300:]).all()
    np.testing.assert_array_equal(res.q[300], s.q)
    with pytest.raises(ValueError, match="start_step"):
        simulate(plant, OracleComputedTorque(plant), ref, s.q, s.v, 0.5, start_step=500)
