"""RL-PPFTC's ``saturation_partition`` (issue 17): a joint whose command stays over its limit is planned at what
it can deliver, and the others' torques give them exactly their desired accelerations on the nominal model.

The check is independent of the code under test: Pinocchio's ABA (forward dynamics) of the torque the plant
would apply (each command clipped at its limit, ``xi_hat`` of it delivered).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import random_configuration
from ppgeneric.controllers.accommodated import PartitionedDynamics
from ppgeneric.controllers.controller import NominalDynamics
from ppgeneric.controllers.rl_ppftc import RLPPFTC, RLPPFTCGains


def _controller(robot, limit, xi):
    ctl = RLPPFTC(robot, gains=RLPPFTCGains(), T_d=2.0, torque_limit=limit)
    ctl.set_effectiveness(xi)
    return ctl


def _applied(u, limit, xi, passive=None, tau_p=None):
    """What the nominal plant applies: each command clipped at its limit, xi of it; dead joints their own torque."""
    a = xi * np.clip(u, -limit, limit)
    if passive is not None:
        a[passive] = tau_p
    return a


@pytest.mark.parametrize("trial", range(5))
def test_the_unsaturated_joints_get_exactly_their_accelerations(panda, trial):
    model, data = panda.model, panda.model.createData()
    rng = np.random.default_rng(100 + trial)
    q = random_configuration(model, rng)
    v = rng.uniform(-1.0, 1.0, model.nv)
    w = rng.uniform(-5.0, 5.0, model.nv)
    w[2] = 400.0  # joint 3 demands far more than it has (a faulty joint's demand before its declaration)
    xi = rng.uniform(0.5, 1.0, model.nv)
    xi[2] = 0.05  # ... and is believed nearly ineffective
    u0 = NominalDynamics(panda).inverse_dynamics(q, v, w) / xi
    limit = np.full(model.nv, 1e6)  # every other joint has room
    limit[2] = 0.2 * abs(u0[2])
    ctl = _controller(panda, limit, xi)
    u = ctl._partition_saturated(q, v, w, u0)
    assert u[2] == u0[2]  # its own command is kept (over its limit the plant applies the limit either way)
    A = np.arange(model.nv) != 2
    assert np.all(np.abs(u[A]) <= limit[A])
    a = pin.aba(model, data, q, v, _applied(u, limit, xi))
    np.testing.assert_allclose(a[A], w[A], atol=1e-8, rtol=0)
    # without it, the others' torques carry M0_i3 w_3 for an acceleration joint 3 never reaches
    a0 = pin.aba(model, data, q, v, _applied(u0, limit, xi))
    assert np.max(np.abs(a0[A] - w[A])) > 1.0


def test_a_second_joint_that_saturates_after_the_first_joins_the_set(panda, rng):
    """Joint 3's limited torque leaves joint 2 needing more than before, and more than its limit: both are
    planned at their limits and the other five joints still get exactly their accelerations."""
    model, data = panda.model, panda.model.createData()
    dyn = NominalDynamics(panda)
    xi = np.ones(model.nv)
    for _ in range(50):  # a seeded draw where joint 2 needs more once joint 3 is limited
        q = random_configuration(model, rng)
        v = np.zeros(model.nv)
        w = rng.uniform(-2.0, 2.0, model.nv)
        w[2] = rng.choice([-400.0, 400.0])
        u0 = dyn.inverse_dynamics(q, v, w)
        limit = np.full(model.nv, 1e6)
        limit[2] = 0.1 * abs(u0[2])
        first = PartitionedDynamics(panda, np.arange(model.nv) == 2, np.sign(u0[2]) * limit[2]).inverse_dynamics(q, v, w)
        if abs(first[1]) > 1.5 * abs(u0[1]):
            break
    else:
        pytest.fail("no draw where joint 2 needs more once joint 3 is limited")
    limit[1] = 0.5 * (abs(first[1]) + abs(u0[1]))  # joint 2 fits at first, not once joint 3 is planned at its limit
    ctl = _controller(panda, limit, xi)
    u = ctl._partition_saturated(q, v, w, u0)
    S = np.isin(np.arange(model.nv), [1, 2])
    assert abs(u[1]) > limit[1] and np.all(np.abs(u[~S]) <= limit[~S])
    a = pin.aba(model, data, q, v, _applied(u, limit, xi))
    np.testing.assert_allclose(a[~S], w[~S], atol=1e-8, rtol=0)


def test_a_declared_dead_joint_keeps_its_passive_torque(panda, rng):
    """With the accommodation's partitioned dynamics (joint 6 dead, applying its own torque), a saturated joint 3
    joins the passive set under its limit; the others still get exactly their accelerations."""
    model, data = panda.model, panda.model.createData()
    q = random_configuration(model, rng)
    v = rng.uniform(-1.0, 1.0, model.nv)
    w = rng.uniform(-5.0, 5.0, model.nv)
    w[2] = 400.0
    xi = np.ones(model.nv)
    dead = np.arange(model.nv) == 5
    tau_p = 0.7
    dyn = PartitionedDynamics(panda, dead, tau_p)
    u0 = dyn.inverse_dynamics(q, v, w)
    limit = np.abs(u0) * 3.0 + 1.0
    limit[2] = 0.2 * abs(u0[2])
    ctl = _controller(panda, limit, xi)
    ctl.dyn = dyn
    u = ctl._partition_saturated(q, v, w, u0)
    assert u[5] == 0.0  # the dead joint's command stays unused
    A = ~dead & (np.arange(model.nv) != 2)
    a = pin.aba(model, data, q, v, _applied(u, limit, xi, dead, tau_p))
    np.testing.assert_allclose(a[A], w[A], atol=1e-8, rtol=0)


def test_with_every_actuated_joint_saturated_the_command_is_unchanged(two_link):
    q, v, w = np.array([0.3, 0.2]), np.zeros(2), np.array([500.0, -500.0])
    u0 = NominalDynamics(two_link).inverse_dynamics(q, v, w)
    ctl = _controller(two_link, np.abs(u0) * 0.1, np.ones(2))
    np.testing.assert_array_equal(ctl._partition_saturated(q, v, w, u0), u0)


def test_chain10s_stuck_joint8_no_longer_drags_its_light_last_joint_off_track():
    """The full campaign's chain:10:1 stuck j8 (plant seed 1310344685), the one case PD+G survived and the
    recommended controller did not (excursion 3.54): j8's demand (about 100 rad/s^2 while it swings) reached its
    light last joint j10 (3 N m limit) through M0[j10, j8] as 3-5 N m, and j10 left its envelope by 1.8 rad.
    With j8 planned at what it can deliver, j10 stays inside its envelope once the fault's T_d has passed."""
    from ppgeneric.api import run_setup
    from ppgeneric.campaigns.robot_base import derive_base
    from ppgeneric.scenario.assembly import build
    from ppgeneric.scenario.schema import scenario_from_dict

    rb = derive_base("chain:10:1", ".", {"horizon": 6.0, "T_d": 2.0})
    data = dict(rb.data)
    data["faults"] = [{"joint": "j8", "mode": "stuck", "start": 3.0}]
    data["plant"] = {**data["plant"], "perturbation": {**data["plant"]["perturbation"], "seed": 1310344685}}
    setup = build(scenario_from_dict(data, rb.base_dir, "chain:10:1 j8 stuck"))
    res = run_setup(setup)
    j10 = setup.robot.joint_names.index("j10")
    e = np.abs(res.error[:, j10])
    assert e[(res.t >= 3.0) & (res.t < 5.0)].max() < 0.5  # before: 1.85 rad
    assert e[res.t >= 5.0].max() < np.tan(0.2)  # its settled envelope (before: 0.72 rad)


def test_with_a_drive_loss_feedforward_the_loss_is_taken_out_of_what_the_saturated_joint_applies(panda):
    """``drive_compensation`` adds the nominal loss ``ff`` to every command: the plant applies ``xi clip(u)`` and loses
    ``ff``; the unsaturated joints still get exactly their accelerations."""
    model, data = panda.model, panda.model.createData()
    rng = np.random.default_rng(7)
    q = random_configuration(model, rng)
    v = rng.uniform(-1.0, 1.0, model.nv)
    w = rng.uniform(-5.0, 5.0, model.nv)
    w[2] = 400.0
    xi = np.ones(model.nv)
    ff = rng.uniform(-3.0, 3.0, model.nv)
    u0 = NominalDynamics(panda).inverse_dynamics(q, v, w) + ff
    limit = np.full(model.nv, 1e6)
    limit[2] = 0.2 * abs(u0[2])
    u = _controller(panda, limit, xi)._partition_saturated(q, v, w, u0, ff)
    A = np.arange(model.nv) != 2
    a = pin.aba(model, data, q, v, _applied(u, limit, xi) - ff)
    np.testing.assert_allclose(a[A], w[A], atol=1e-8, rtol=0)
