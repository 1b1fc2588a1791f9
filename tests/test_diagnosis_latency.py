"""Issue 17: the dead-joint declarations the quick campaign's dead cases missed, as closed cases.

Two design flaws of the recommended diagnoser, each shown on a case built here that fails on the code before:

- the residual-noise estimate learnt a dead joint's residual (which moves by minus the command it ignores)
  as noise: on a light joint, whose command winds up slowly, the significance threshold then outran the
  command's move and the joint was never declared (chain:10's last joint, stuck and outage);
- the sensitivity test's |dtau| < 5 % |du| counted an outage's own step of the implied torque (minus the lost
  torque, against the controller's push) as the actuator following: by the time the step had left the
  window the command sat on its limit and no longer moved (xArm7 joint 4, chain:6 j4, chain:3 j2);
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from ppgeneric.controllers.controller import State
from ppgeneric.diagnosis import Diagnoser, DiagnoserGains

DT = 1e-3


def _gains(**kw) -> DiagnoserGains:
    return DiagnoserGains(calibration=0.0, calibration_max=0.0, **kw)


def test_a_slowly_winding_command_on_a_still_dead_joint_is_declared(two_link):
    """The arm is held still (joint 2 dead, its torque not applied); joint 2's command winds up the way a
    controller's does against a dead light joint (exponentially, 0.1 s time constant, to its 3 N m limit).
    The residual moves by minus the command's move: that is the fault, not noise, and the joint is declared
    once the command's move over the window is significant (before: the noise estimate grew with it, the
    threshold stayed above the command's move, and the joint was never declared)."""
    q = np.array([0.3, 0.2])
    d = Diagnoser(two_link, _gains())
    G = d.dyn.gravity(q)
    lim = np.array([200.0, abs(G[1]) + 3.0])  # 3 N m of headroom above what holds the link
    d = Diagnoser(two_link, _gains(), torque_limit=lim)
    d.reset(0.0, State(q, np.zeros(2)), DT)
    t_f = 1.0
    for k in range(1, 2001):
        t = k * DT
        # before t_f the command is what holds the arm (a small move: the residual's own noise); then it winds up
        w = 0.02 * np.sin(2 * np.pi * 3 * t)
        push = 0.0 if t < t_f else min(0.03 * (np.exp((t - t_f) / 0.1) - 1.0), 3.0)
        u = G + np.array([0.0, w + np.sign(G[1]) * push])
        d.update(t, State(q, np.zeros(2)), u)
    assert d.dead[1] and not d.dead[0]
    assert t_f < d.declared_at[1] < t_f + 0.6
    assert np.sqrt(d._noise_dr2[1]) < 0.1  # what r does while the joint is alive, not the fault's move


def _outage(robot, diag: Diagnoser, u2_push, t_f: float, horizon: float):
    """Simulate the arm from rest holding gravity; from t_f joint 2's actuator is out (applies 0) while its
    command (what the diagnoser is told) is gravity plus ``u2_push(t - t_f)``."""
    model, data = robot.model, robot.model.createData()
    q = np.array([0.3, 0.6])
    v = np.zeros(2)
    diag.reset(0.0, State(q.copy(), v.copy()), DT)
    for k in range(1, int(round(horizon / DT)) + 1):
        t = k * DT
        G = pin.computeGeneralizedGravity(model, data, q)
        u = G.copy()
        if t >= t_f:
            u[1] = G[1] + u2_push(t - t_f)
        applied = u.copy()
        if t >= t_f:
            applied[1] = 0.0
        for _ in range(10):  # the plant: semi-implicit Euler at 0.1 ms
            a = pin.aba(model, data, q, v, applied)
            v = v + 1e-4 * a
            q = q + 1e-4 * v
        diag.update(t, State(q.copy(), v.copy()), u)
    return diag


def test_an_outage_whose_command_saturates_at_once_is_declared(two_link):
    """Joint 2 loses its actuator while it holds its link against gravity: the implied torque steps from the
    gravity torque to 0, against the controller's push (which saturates within 30 ms and then stops moving).
    The implied torque's move *along* the command's is negative: dead (before: |dtau| / |du| ~ 0.4 while the
    step was in the window, and no significant move of the command after it: never declared)."""
    lim = np.array([200.0, 40.0])
    d = Diagnoser(two_link, _gains(), torque_limit=lim)
    G2 = pin.computeGeneralizedGravity(two_link.model, two_link.model.createData(), np.array([0.3, 0.6]))[1]
    sign = np.sign(G2)
    push = lambda s: sign * min(lim[1] - abs(G2), 1500.0 * s)  # noqa: E731 - to the limit in 30 ms or less
    _outage(two_link, d, push, t_f=1.0, horizon=1.5)
    assert abs(G2) > 2.0  # a gravity-loaded joint: the step is large
    assert d.dead[1] and not d.dead[0]
    assert 1.0 < d.declared_at[1] < 1.15


def test_a_loss_of_effectiveness_is_not_dead_along_the_command(two_link):
    """The signed test still reads a 20 % effectiveness as alive: the implied torque follows the command's
    move by 0.2 of it, the same way."""
    lim = np.array([200.0, 200.0])
    d = Diagnoser(two_link, _gains(), torque_limit=lim)
    q0 = np.array([0.3, 0.6])
    model, data = two_link.model, two_link.model.createData()
    q, v = q0.copy(), np.zeros(2)
    d.reset(0.0, State(q.copy(), v.copy()), DT)
    for k in range(1, 2001):
        t = k * DT
        G = pin.computeGeneralizedGravity(model, data, q)
        # a command that moves a lot on joint 2 (a 2 Hz wave of 20 N m on top of gravity)
        u = G + np.array([0.0, 20.0 * np.sin(2 * np.pi * 2 * t)])
        applied = u.copy()
        if t >= 1.0:
            applied[1] = 0.2 * u[1]
        for _ in range(10):
            a = pin.aba(model, data, q, v, applied)
            v = v + 1e-4 * a
            q = q + 1e-4 * v
        d.update(t, State(q.copy(), v.copy()), u)
    assert not d.dead.any()



@pytest.mark.parametrize("robot, joint, mode", [("chain:10:1", "j10", "stuck"), ("chain:3:1", "j2", "outage")])
def test_the_campaigns_missed_dead_joints_are_declared_once_off_track(robot, joint, mode):
    """The quick campaign's cases (the ``--robot`` defaults with drives, the fault at 3 s): chain:10's small last
    link, stuck (never declared before), and chain:3's gravity-loaded middle joint, out (0.73-0.78 s after it
    left half its envelope): declared within 0.1 s of the joint's first |e| > 0.1 rad, and no other joint."""
    from ppgeneric.api import run_setup
    from ppgeneric.campaigns.robot_base import derive_base
    from ppgeneric.scenario.assembly import build
    from ppgeneric.scenario.schema import scenario_from_dict

    rb = derive_base(robot, ".", {"horizon": 4.2, "T_d": 2.0})
    data = dict(rb.data)
    data["faults"] = [{"joint": joint, "mode": mode, "start": 3.0}]
    setup = build(scenario_from_dict(data, rb.base_dir, f"{robot} {joint} {mode}"))
    res = run_setup(setup)
    i = setup.robot.joint_names.index(joint)
    k = np.flatnonzero((res.t >= 3.0) & (np.abs(res.error[:, i]) > 0.1))
    assert k.size, "the dead joint never left half its envelope: the case is not the campaign's"
    decl = res.controller_report["diagnosis"]["declarations"]
    assert {d["joint"] for d in decl} == {joint}
    assert 3.0 < decl[0]["t"] <= res.t[k[0]] + 0.1


# ---------------------------------------------------------------------------
# The lock test's floor on light joints (issue 17: the campaign's last jams over 0.1 s)
# ---------------------------------------------------------------------------

CAMPAIGN_SEEDS = (1829338324, 1310344685)  # the arms campaign's two plant seeds (sweep seed 2026)


@pytest.mark.parametrize("seed", CAMPAIGN_SEEDS)
@pytest.mark.parametrize("robot, joint", [("chain:10:1", "j10"), ("chain:3:1", "j3")])
def test_the_campaigns_light_jammed_joints_are_declared_within_a_tenth_of_a_second(robot, joint, seed):
    """The full arms campaign on main 9ac2a1d: every jam within 0.1 s but chain:10's last joint (3 N m, 0.019 kg m^2:
    0.150-0.151 s) and chain:3's (5 N m: 0.105-0.106 s). The lock test asked the residual to move by the absolute
    1 N m (a third of j10's torque limit) plus 3 sigma, and the jam's push took that long to get there; its floor is
    now what a healthy still joint can show (the drive's static friction, the momentum of a joint that reads still).
    Declared locked within 0.1 s of the jam, no other joint declared."""
    from ppgeneric.api import run_setup
    from ppgeneric.campaigns.robot_base import derive_base
    from ppgeneric.scenario.assembly import build
    from ppgeneric.scenario.schema import scenario_from_dict

    rb = derive_base(robot, ".", {"horizon": 3.2, "T_d": 2.0})
    data = dict(rb.data)
    data["faults"] = [{"joint": joint, "mode": "jammed", "start": 3.0}]
    data["plant"] = {**data["plant"], "perturbation": {**data["plant"]["perturbation"], "seed": seed}}
    setup = build(scenario_from_dict(data, rb.base_dir, f"{robot} {joint} jammed seed {seed}"))
    res = run_setup(setup)
    decl = res.controller_report["diagnosis"]["declarations"]
    assert [d["joint"] for d in decl] == [joint]
    assert 3.0 < decl[0]["t"] <= 3.1 and decl[0]["test"] == "lock" and decl[0]["locked"]


def _still_arm(robot, diag: Diagnoser, steps: int, command, v_noise: float, should: int, seed: int = 7):
    """Feed ``diag`` an arm held still at q (its measured velocity white noise, uniform +-``v_noise``) while joint
    ``should``'s reference moves away from it (|e| grows at 0.05 rad/s); ``command(k, G)`` is the command."""
    rng = np.random.default_rng(seed)
    q = np.full(robot.nv, 0.3)
    diag.reset(0.0, State(q, np.zeros(robot.nv)), DT)
    G = diag.dyn.gravity(q)
    v_ref = np.zeros(robot.nv)
    v_ref[should] = 0.05
    locked_at = None
    for k in range(1, steps):
        e = np.zeros(robot.nv)
        e[should] = -0.05 * k * DT  # the reference runs away from the still joint
        diag.set_reference(e, v_ref)
        diag.update(k * DT, State(q, rng.uniform(-v_noise, v_noise, robot.nv)), command(k, G))
        if locked_at is None and diag.locked.any():
            locked_at = k * DT
    return locked_at


@pytest.mark.parametrize("compiled", [False, True])
def test_a_still_healthy_joint_with_velocity_noise_is_not_locked(two_link, compiled):
    """The guard that failed the earlier attempt (a floor of 3 sigma alone: locked at 0.25 s): the two-link arm
    (no drives: no friction) held still from the start, balanced (the command is its gravity), with white velocity
    noise of +-2e-4 rad/s, while joint 2's reference runs away from it. Its residual moves only with the noise
    (K M0 dv: about 0.03 N m), and the noise estimate is still warming up; the floor's momentum term (a joint that reads
    still, |v| < 2e-3 rad/s: 2 K v_s M0_22 / (1 + K dt) = 0.21 N m) covers it. Never locked in 2 s."""
    d = Diagnoser(two_link, _gains(lock_test=True))
    if not compiled:
        d.disable_compiled()
    assert not np.any(d.friction)
    locked_at = _still_arm(two_link, d, 2000, lambda k, G: G, 2e-4, should=1)
    assert locked_at is None and not d.dead.any()
    floor = d._lock_floor()
    assert 0.15 < floor[1] < 0.3  # the momentum term alone (no friction), under the 1 N m cap


def _chain3():
    from ppgeneric.campaigns.robot_base import chain_file
    from ppgeneric.drives import with_drives
    from ppgeneric.model import load_robot

    return with_drives(load_robot(chain_file(3, 1)), "auto")


@pytest.mark.parametrize("compiled", [False, True])
def test_a_still_healthy_light_joint_held_by_its_static_friction_is_not_locked(compiled):
    """chain:3's last joint (5 N m, nominal Coulomb friction F0 = 0.17 N m) is healthy and sticks: its drive's static
    friction, which the nominal model (F0 tanh(v / v_c): 0 at rest) does not hold, keeps it still while the controller's
    push grows to 90 % of F0 (then stays there: the joint has not broken away), its reference running away, white
    velocity noise of +-2e-4 rad/s on every joint. The residual moves by the push (0.15 N m; its noise here is 3e-4 N m):
    what a constraint's torque looks like, but no more than static friction can hold, and the floor is F0 plus the
    momentum term (not locked, by 0.02 N m); a 3 sigma floor alone would lock it (at 0.06 s). A push past F0 (1.5 F0: only a constraint holds
    that still) is locked within the lock time and the residual's lag."""
    robot = _chain3()
    i = robot.nv - 1
    for push, locked in ((0.9, False), (1.5, True)):
        d = Diagnoser(robot, _gains(lock_test=True))
        if not compiled:
            d.disable_compiled()
        F0 = d.friction[i]
        assert 0.1 < F0 < 0.2

        def command(k, G):
            u = G.copy()
            u[i] += push * F0 * min(k * DT / 0.1, 1.0)  # to push x F0 in 0.1 s, then held
            return u

        locked_at = _still_arm(robot, d, 1000, command, 2e-4, should=i)
        if locked:
            assert locked_at is not None and locked_at < 0.25 and d.locked[i] and d.dead[i]
            assert not d.locked[:i].any()
        else:
            assert locked_at is None and not d.dead.any()


def test_the_excitation_floor_is_twice_the_static_friction_below_the_absolute_one(two_link):
    """The sensitivity test's floor per joint: ``min(excitation, 2 F0)`` where the nominal drive has Coulomb
    friction ``F0``, ``excitation`` on a bare joint (no drive data), and the option ``test_excitation_fraction``
    unchanged (a fraction of the limit)."""
    from ppgeneric.drives import Drives

    robot = two_link.copy()
    robot.drives = Drives(list(robot.joint_names), np.zeros(2), np.zeros(2), np.array([0.1, 3.0]), {}, "auto")
    d = Diagnoser(robot, _gains())
    d.reset(0.0, State(np.zeros(2), np.zeros(2)), DT)
    assert np.array_equal(d.test_excitation, [0.2, 1.0])
    bare = Diagnoser(two_link, _gains())
    bare.reset(0.0, State(np.zeros(2), np.zeros(2)), DT)
    assert np.array_equal(bare.test_excitation, [1.0, 1.0])
    frac = Diagnoser(robot, _gains(test_excitation_fraction=0.1), torque_limit=np.array([5.0, 50.0]))
    frac.reset(0.0, State(np.zeros(2), np.zeros(2)), DT)
    assert np.allclose(frac.test_excitation, [0.5, 5.0])


@pytest.mark.parametrize("mode, within", [("outage", 0.5), ("jammed", 0.1)])
def test_a_joint_whose_limit_is_under_one_newton_metre_can_be_declared(mode, within):
    """The Bravo 7's joint 6 (torque limit 0.59 N m, derived: its URDF gives none) in the arms-outside-the-campaign
    check: with the absolute 1 N m floor its command could never move significantly, and its outage and jam were
    never declared. Declared now (the outage within 0.5 s of the fault, the jam within 0.1 s), and no other joint."""
    from ppgeneric.api import run_setup
    from ppgeneric.campaigns.robot_base import derive_base
    from ppgeneric.scenario.assembly import build
    from ppgeneric.scenario.schema import scenario_from_dict

    rb = derive_base("bravo7_no_ee", ".", {"horizon": 3.8, "T_d": 2.0})
    data = dict(rb.data)
    data["faults"] = [{"joint": "joint6", "mode": mode, "start": 3.0}]
    setup = build(scenario_from_dict(data, rb.base_dir, f"bravo7 joint6 {mode}"))
    assert setup.plant.torque_limit[5] < 1.0  # the case: a limit below the absolute floor
    res = run_setup(setup)
    decl = res.controller_report["diagnosis"]["declarations"]
    assert {d["joint"] for d in decl} == {"joint6"}
    assert 3.0 < decl[0]["t"] <= 3.0 + within
