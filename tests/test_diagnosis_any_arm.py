"""The dead-joint test of the recommended controller (issue 11): sensitivity, gated by tracking.

Before issue 11 the diagnoser declared a joint dead once xi_hat < 0.1: on the
Panda, fault-free, it declared joint 1 dead (a command that cancels a slowly
varying disturbance reads, in closed loop, like a dead actuator), and a 2 N m
bias on joint 7 was read as a dead joint too.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO
from ppgeneric.api import run_setup
from ppgeneric.controllers.controller import State
from ppgeneric.diagnosis import Diagnoser, DiagnoserGains
from ppgeneric.scenario import build, load_scenario


def _panda(faults, horizon=3.5, hard_stops=True, drives="auto"):
    sc = load_scenario(REPO / "scenarios" / "panda_nofault.toml")
    sc = sc.model_copy(update={"robot": sc.robot.model_copy(update={"drives": drives})})
    sc = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"horizon": horizon}),
                               "plant": sc.plant.model_copy(update={"hard_stops": hard_stops}),
                               "faults": [type(sc).model_fields["faults"].annotation.__args__[0](**f) for f in faults]})
    setup = build(sc)
    return run_setup(setup), setup


def test_panda_fault_free_and_with_a_bias_declares_nothing_and_stays_inside():
    for faults in ([], [dict(joint="panda_joint7", mode="bias", start=2.0, value=2.0)]):
        result, setup = _panda(faults)
        assert result.completed
        assert result.controller_report["diagnosis"]["declarations"] == [], faults
        env = np.tan(setup.controller.inner.transformation.angle.aleph_inf)
        late = result.t >= 1.0
        if faults:
            late &= ~((result.t >= 2.0) & (result.t < 3.0))  # one T_d after the fault
        assert np.all(np.abs(result.error[late]) < env), faults


@pytest.mark.parametrize("drives", ["bare", "auto"])
def test_panda_outage_is_declared_within_half_a_second(drives):
    """A dead joint swinging freely (no hard stop in its way) is declared within 0.5 s.

    With drives (issue 17) this needs the residual to model the nominal drive losses: joint 4
    falls freely and its Coulomb friction (2.9 N m) and damping, unmodelled, read as a live actuator.
    """
    result, _ = _panda([dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=3.0, hard_stops=False, drives=drives)
    decl = result.controller_report["diagnosis"]["declarations"]
    assert [d["joint"] for d in decl] == ["panda_joint4"]
    assert 2.0 < decl[0]["t"] <= 2.5
    assert not decl[0].get("locked")  # free to swing: a free dead joint, not a locked one (issue 17)
    assert result.controller_report["accommodation"]["repartitions"][-1]["locked"] == []


def test_panda_jammed_joint_is_declared_locked_within_a_tenth_of_a_second():
    """Issue 17: a jammed joint (held where it is, away from its stops) is declared dead and locked within 0.1 s."""
    result, _ = _panda([dict(joint="panda_joint2", mode="jammed", start=2.0)], horizon=2.6, hard_stops=True)
    decl = result.controller_report["diagnosis"]["declarations"]
    assert [d["joint"] for d in decl] == ["panda_joint2"]
    assert 2.0 < decl[0]["t"] <= 2.1 and decl[0]["locked"] and not decl[0]["at_stop"]
    assert result.controller_report["accommodation"]["repartitions"][-1]["locked"] == ["panda_joint2"]


def test_panda_outage_is_declared_within_half_a_second_when_it_rests_on_its_stop():
    """Issue 17: the diagnoser knows the hard stops (the nominal model's limits); joint 4 falls onto its lower stop,
    where the stop's reaction hides the dead actuator from the momentum residual: it is declared dead *and locked*
    (held by the stop) within 0.5 s, and the accommodation holds it (a = 0) instead of letting it swing.

    With the drives' losses in the residual the fall itself (0.37 s) reads as a dead actuator: the joint may be
    declared dead (free) while it falls, then locked once it rests on the stop; both within 0.5 s."""
    result, setup = _panda([dict(joint="panda_joint4", mode="outage", start=2.0)], horizon=3.0, hard_stops=True)
    decl = result.controller_report["diagnosis"]["declarations"]
    assert {d["joint"] for d in decl} == {"panda_joint4"} and 1 <= len(decl) <= 2
    assert 2.0 < decl[0]["t"] <= 2.5
    lock = decl[-1]
    assert lock.get("locked") and lock.get("at_stop") and 2.0 < lock["t"] <= 2.5
    i = setup.robot.joint_names.index("panda_joint4")
    lo = setup.robot.model.lowerPositionLimit[i]
    k = np.searchsorted(result.t, lock["t"])
    assert abs(result.q[k, i] - lo) < 1e-3 and abs(result.v[k, i]) < 0.01  # it rests on its lower stop when locked
    if len(decl) == 2:  # declared dead first while it fell freely, away from the stop
        assert not decl[0].get("locked")
        k0 = np.searchsorted(result.t, decl[0]["t"])
        assert result.q[k0, i] - lo > 0.05 and abs(result.v[k0, i]) > 0.5
    swaps = result.controller_report["accommodation"]["repartitions"]
    assert swaps and swaps[-1]["locked"] == ["panda_joint4"]


def _fed(d, steps, command, off_track=None, q=np.array([0.3, 0.2])):
    """Hold the arm still while the command ramps: the implied torque does not follow (a dead actuator)."""
    for k in range(1, steps):
        d.set_off_track(off_track(k) if callable(off_track) else off_track)
        d.update(k * 1e-3, State(q, np.zeros(2)), command(k))


@pytest.mark.parametrize("gate, declared", [(None, True), (np.array([False, False]), False), (np.array([False, True]), True)])
def test_a_joint_that_tracks_is_never_declared_dead(two_link, gate, declared):
    d = Diagnoser(two_link, DiagnoserGains(calibration=0.0, calibration_max=0.0))
    q = np.array([0.3, 0.2])
    d.reset(0.0, State(q, np.zeros(2)), 1e-3)
    G = d.dyn.gravity(q)
    # joint 2's command steps up by 20 N m (a loop fighting a dead joint) while the arm does not move at
    # all: its torque is not applied
    _fed(d, 900, lambda k: G + np.array([0.0, 20.0 if k > 500 else 0.0]), gate, q)
    assert bool(d.dead[1]) is declared
    assert not d.dead[0]


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("arm_gate, other_off_from, declared", [(True, 650, True), (False, 650, False), (True, 1, False), (True, 500, False)])
def test_a_dead_joint_that_tracks_is_declared_while_another_joint_is_off_track(two_link, compiled, arm_gate, other_off_from, declared):
    """Issue 17 (chain:12:7's stuck j1): a dead joint that stays near its reference is declared while another joint
    is off track with the arm gate (the default), if it was suspected before that joint went off: not with the
    joint's own gate, nor when the other joint was off first (from the start, or from the sample before the
    command's step, the first evidence); numpy and the full kernel alike."""
    d = Diagnoser(two_link, DiagnoserGains(calibration=0.0, calibration_max=0.0, arm_gate=arm_gate))
    d.expect_off_track()
    if not compiled:
        d.disable_compiled()
    q = np.array([0.3, 0.2])
    d.reset(0.0, State(q, np.zeros(2)), 1e-3)
    assert d._full is compiled
    G = d.dyn.gravity(q)
    _fed(d, 900, lambda k: G + np.array([0.0, 20.0 if k > 500 else 0.0]), lambda k: np.array([k >= other_off_from, False]), q)
    assert bool(d.dead[1]) is declared
    assert not d.dead[0]  # off track, but its actuator answers (its command does not move: no evidence)


def test_sensitivity_parameters_are_checked():
    for bad in (dict(dead_sensitivity=0.0), dict(window=0.0), dict(dead_test="guess"), dict(noise_time=0.0)):
        with pytest.raises(ValueError):
            DiagnoserGains(**bad)


@pytest.mark.parametrize("direction, locked", [(-1.0, True), (+1.0, False)])
def test_a_still_joint_is_locked_only_when_its_reference_moves_away(two_link, direction, locked):
    """Issue 17, the UR5's false declaration (fault-free, plant seed 1829338324): its elbow lingered still for
    60 ms at a reversal while the reference came back towards it (e v_ref > 0) and was declared locked. A
    joint held still while its reference moves *away* (|e| grows) and pushed (its residual moves) is locked; one the
    reference approaches is not."""
    d = Diagnoser(two_link, DiagnoserGains(calibration=0.0, calibration_max=0.0, lock_test=True))
    q = np.array([0.3, 0.2])
    d.reset(0.0, State(q, np.zeros(2)), 1e-3)
    G = d.dyn.gravity(q)
    v_ref = np.array([0.0, 0.05])
    for k in range(1, 200):
        t = k * 1e-3
        # joint 2 still at 0.2 while its reference passes: e = q - q_ref, with e v_ref > 0 (approaching) or < 0
        e = np.array([0.0, direction * 0.004])
        d.set_reference(e, v_ref)
        # from 20 ms on the controller pushes joint 2 (5 N m more) and it does not move: a constraint holds it
        d.update(t, State(q, np.zeros(2)), G + np.array([0.0, 5.0 if k > 20 else 0.0]))
    assert bool(d.locked[1]) is locked and bool(d.dead[1]) is locked
    assert not d.locked[0] and not d.dead[0]


def test_a_still_joint_whose_residual_does_not_move_is_not_locked(two_link):
    """A joint that lingers still while its reference moves away, with its torque explained (no push held by a
    constraint: the residual stays where it was), is a lagging healthy joint, not a locked one."""
    d = Diagnoser(two_link, DiagnoserGains(calibration=0.0, calibration_max=0.0, lock_test=True))
    q = np.array([0.3, 0.2])
    d.reset(0.0, State(q, np.zeros(2)), 1e-3)
    G = d.dyn.gravity(q)
    for k in range(1, 200):
        d.set_reference(np.array([0.0, -0.004]), np.array([0.0, 0.05]))
        d.update(k * 1e-3, State(q, np.zeros(2)), G)
    assert not d.locked.any() and not d.dead.any()
