"""The momentum residual models the nominal drive losses (issue 17): checked against independent truths.

The truth: a true plant that *is* the nominal model (no perturbation, no
disturbance, the same drives: armature, damping ``D``, Coulomb friction ``F``
smoothed as ``F tanh(v / 0.01)``), integrated finely (RK4, 0.1 ms) under a known
command, and the diagnoser fed the exact state at 1 kHz with that command.

- With no model error the residual is the actuator's torque error, 0: it stays
  within a small bound (the discretisation of ``C0^T v - G0 - f0(v)`` over a
  control period), while a residual that ignored the losses would read the drive
  friction itself (checked: ``r - loss_filtered`` is what it reads, and that is large).
- A constant torque ``b`` the actuator applies on top of its command (the plant gets
  ``u + b``, the diagnoser is told ``u``): the residual converges to ``b``, at rate ``K_O``.
"""

from __future__ import annotations

import numpy as np
import pytest

from ppgeneric.diagnosis import Diagnoser, DiagnoserGains
from ppgeneric.drives import with_drives
from ppgeneric.dynamics import State
from ppgeneric.sim.plant import Perturbation, Plant


def _run(robot, bias: np.ndarray, seconds: float = 1.5, dt: float = 1e-3, substeps: int = 10, compiled: bool = True):
    """Drive the true (= nominal) arm with gravity compensation plus swinging torques; feed the diagnoser."""
    plant = Plant(robot, Perturbation(), torque_limit=np.full(robot.nv, np.inf), hard_stops=False)
    assert np.array_equal(plant.viscous, robot.drives.damping) and np.array_equal(plant.coulomb, robot.drives.friction)
    d = Diagnoser(robot, DiagnoserGains(calibration=10.0, calibration_max=10.0, dead_test="xi"))  # calibrating: only r (xi: compiled)
    q = robot.model.lowerPositionLimit * 0.0 + np.where(np.isfinite(robot.model.upperPositionLimit),
                                                         0.5 * (robot.model.lowerPositionLimit + robot.model.upperPositionLimit), 0.0)
    v = np.zeros(robot.nv)
    d.reset(0.0, State(q, v), dt)
    if not compiled:
        d.disable_compiled()
    blind = Diagnoser(robot, d.gains)  # the same observer told no drive losses (the residual before issue 17)
    blind.has_losses = False
    blind.reset(0.0, State(q, v), dt)
    n = robot.nv
    w = 2.0 + np.arange(n)  # each joint swings through v = 0 several times: the Coulomb term changes sign
    scale = 20.0 * np.maximum(robot.model.armature, 0.01) + 1.5 * robot.drives.friction  # beyond the Coulomb level: the joints swing
    u = np.zeros(n)
    out = {"r": [], "lf": [], "v": [], "blind": []}
    for k in range(int(round(seconds / dt))):
        t = k * dt
        u = d.dyn.gravity(q) + scale * np.sin(w * t)
        for s in range(substeps):
            q, v = plant.step(t + s * dt / substeps, q, v, u + bias, dt / substeps)
        est = d.update(t + dt, State(q.copy(), v.copy()), u)
        out["r"].append(est.residual)
        out["lf"].append(d.loss_filtered.copy())
        out["v"].append(v.copy())
        out["blind"].append(blind.update(t + dt, State(q.copy(), v.copy()), u).residual)
    return {k: np.array(x) for k, x in out.items()}, d


@pytest.fixture(scope="module")
def panda_drives(_panda):
    robot = with_drives(_panda.copy(), "auto")
    assert np.all(robot.drives.damping > 0) and np.all(robot.drives.friction > 0)
    return robot


def test_residual_of_a_healthy_arm_with_drives_is_zero(panda_drives):
    sig, d = _run(panda_drives, np.zeros(panda_drives.nv))
    assert d.has_losses
    F = panda_drives.drives.friction
    crossings = np.sum(np.abs(np.diff(np.sign(sig["v"]), axis=0)) > 0, axis=0)
    assert np.all(crossings >= 1), crossings  # every joint reversed: its Coulomb friction changed sign
    late = slice(100, None)
    # the drives' loss is large against the bound below: a residual without it would read -f0 (low-passed)
    loss_peak = np.max(np.abs(sig["lf"][late]), axis=0)
    assert np.all(loss_peak > 0.5 * F), (loss_peak, F)
    assert np.all(np.max(np.abs(sig["v"]), axis=0) > 0.1)  # and each moves well beyond the friction's smoothing (0.01 rad/s)
    r_peak = np.max(np.abs(sig["r"][late]), axis=0)
    assert np.all(r_peak < 0.02 * F + 0.01), (r_peak, F)  # bound: 2 % of the Coulomb level (+ 0.01 N m)
    # what the loss-blind residual reads is the low-passed loss: r - loss_filtered, to rounding
    np.testing.assert_allclose(sig["blind"], sig["r"] - sig["lf"], rtol=0, atol=1e-9)
    assert np.all(np.max(np.abs(sig["blind"][late]), axis=0) > 0.5 * F)


def test_residual_converges_to_a_constant_actuator_bias(panda_drives):
    n = panda_drives.nv
    b = np.linspace(-3.0, 2.5, n)  # no zero: each joint has a bias
    sig, d = _run(panda_drives, b)
    K = d.gains.observer_gain
    late = np.arange(len(sig["r"])) * 1e-3 > 10.0 / K  # ten time constants
    err = np.max(np.abs(sig["r"][late] - b), axis=0)
    assert np.all(err < 0.02 * panda_drives.drives.friction + 0.01), err
    # after one time constant it has covered 1 - 1/e of the step (first order at rate K_O)
    k1 = int(round(1.0 / K / 1e-3))
    frac = sig["r"][k1 - 1] / b
    assert np.all(np.abs(frac - (1 - np.exp(-1))) < 0.05), frac


def test_compiled_and_numpy_residual_with_drive_losses_agree(panda_drives):
    b = np.linspace(-3.0, 2.5, panda_drives.nv)
    a, da = _run(panda_drives, b, seconds=0.4, compiled=False)
    c, dc = _run(panda_drives, b, seconds=0.4, compiled=True)
    assert not da._compiled and dc._compiled
    for k in ("r", "lf"):
        np.testing.assert_allclose(c[k], a[k], rtol=0, atol=1e-9 * (1 + np.max(np.abs(a[k]))))


def test_bare_robot_has_no_losses(two_link):
    d = Diagnoser(two_link)
    assert not d.has_losses and np.all(d.loss_filtered == 0)
    np.testing.assert_array_equal(d.drive_loss(np.ones(2)), 0.0)
