"""Three RL-PPFTC bugs of issue 14, each pinned by a test that failed before its fix.

1. Step-1 anti-windup must compare the identifier's push with the *saturated side*
   ``sign(alpha_raw - alpha)``, not with ``sign(alpha_raw)`` (they differ when the
   braking window ``[v_d - vb, v_d + vb]`` excludes 0).
2. ``reset()`` must start a run afresh: a second ``simulate`` on one instance gives
   the same result as a fresh instance (weights, robust gain, counters, and the
   compiled path's control period).
3. Braking is per joint: a joint without a finite torque limit must not turn the
   braking limit off on the joints that have one.
"""

from __future__ import annotations

import numpy as np
import pytest

from ppgeneric.controllers import rl_ppftc
from ppgeneric.controllers.controller import State
from ppgeneric.controllers.rl_ppftc import RLPPFTC, RLPPFTCGains
from ppgeneric.reference import RefSample, SinusoidReference
from ppgeneric.sim.loop import simulate
from ppgeneric.sim.plant import Plant

BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(not rl_ppftc._HAVE_NUMBA, reason="numba missing"))]


def _sample(robot, e: np.ndarray, v_d: np.ndarray) -> tuple[RefSample, State]:
    q_d = np.zeros(robot.nq)
    ref = RefSample(q_d, v_d.astype(float), np.zeros(robot.nv))
    return ref, State(q_d + e, v_d.astype(float))


def _braking_window(ctrl: RLPPFTC, robot, q: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Half-width ``vb`` of the braking window, from the nominal model (as the controller computes it)."""
    M = ctrl.dyn.mass(q)
    G = ctrl.dyn.gravity(q)
    a_b = ctrl.gains.braking_margin * np.maximum(ctrl.torque_limit - np.abs(G), 0.0) / np.diag(M)
    return np.sqrt(2.0 * a_b * np.abs(e))


@pytest.mark.parametrize("backend", BACKENDS)
def test_step1_anti_windup_uses_the_saturated_side(two_link, backend):
    """alpha_raw in (0, v_d - vb): saturated at the window's lower edge although alpha_raw > 0.

    With W_U1 = 0 and z1 < 0 the identifier's increment dU has the sign of z1 (< 0), so
    U1 falls and alpha_raw rises, towards the window: that relieves the saturation and
    must not be blocked. The old test (sign(-dU) == sign(alpha_raw)) blocked it.
    The mirror case (alpha_raw above a window, pushed further up) stays blocked.
    """
    robot = two_link
    robot.set_gravity(0.0)
    gains = RLPPFTCGains(actor_critic=False, robust=False, velocity_saturation=False)
    ctrl = RLPPFTC(robot, gains=gains, torque_limit=2.0, backend=backend)
    e = np.array([-0.01, -0.01])
    v_d = np.array([1.5, 1.5])
    ref, state = _sample(robot, e, v_d)
    vb = _braking_window(ctrl, robot, state.q, e)
    assert np.all(vb < 1.0), vb  # the window [v_d - vb, v_d + vb] excludes 0
    ctrl.reset(0.0, state, 1e-3)
    ctrl.compute(0.0, state, ref)
    alpha = ctrl.telemetry()["alpha"]
    np.testing.assert_allclose(alpha, v_d - vb, rtol=1e-9)  # clipped at the lower edge
    assert np.all(ctrl.telemetry()["z1"] < 0)
    assert np.all(np.linalg.norm(ctrl.W_U1, axis=0) > 0), "an adaptation that relieves the saturation was blocked"

    # mirror: alpha_raw > v_d + vb > 0 (e > 0 makes alpha_raw < 0 ... so use v_d < 0 instead):
    # window [-1.5 - vb, -1.5 + vb] excludes 0, alpha_raw > 0 above it; dU has the sign of z1 < 0,
    # alpha_raw rises further above the window: deepening, blocked.
    ctrl2 = RLPPFTC(robot, gains=gains, torque_limit=2.0, backend=backend)
    ref2, state2 = _sample(robot, e, -v_d)
    ctrl2.reset(0.0, state2, 1e-3)
    ctrl2.compute(0.0, state2, ref2)
    np.testing.assert_allclose(ctrl2.telemetry()["alpha"], -v_d + vb, rtol=1e-9)  # clipped at the upper edge
    assert np.all(ctrl2.W_U1 == 0.0), "an adaptation that deepens the saturation was not blocked"


def _closed_loop(robot, ctrl, horizon=0.3, dt=1e-3):
    ref = SinusoidReference(robot.model, np.zeros(robot.nq), np.zeros(robot.nv),
                            [[(0.3, 1.0, 0.0)] for _ in range(robot.nv)])
    plant = Plant(robot)
    r0 = ref.sample(0.0)
    return simulate(plant, ctrl, ref, r0.q + 0.05, r0.v, horizon, dt)


@pytest.mark.parametrize("backend", BACKENDS)
def test_second_simulate_on_one_instance_equals_a_fresh_one(two_link, backend):
    ctrl = RLPPFTC(two_link, backend=backend)
    _closed_loop(two_link, ctrl, dt=2e-3)  # a first run, at another control period
    again = _closed_loop(two_link, ctrl)
    fresh = _closed_loop(two_link, RLPPFTC(two_link, backend=backend))
    np.testing.assert_array_equal(again.commanded_torque, fresh.commanded_torque)
    assert again.controller_report == fresh.controller_report


@pytest.mark.parametrize("backend", BACKENDS)
def test_braking_is_per_joint(two_link, backend):
    """Joint 2 without a torque limit must not switch the braking limit off on joint 1."""
    robot = two_link
    robot.set_gravity(0.0)
    gains = RLPPFTCGains(actor_critic=False, robust=False, velocity_saturation=False)
    e = np.array([-0.01, -0.01])
    v_d = np.array([1.5, 1.5])
    ref, state = _sample(robot, e, v_d)
    both = RLPPFTC(robot, gains=gains, torque_limit=2.0, backend=backend)
    vb = _braking_window(both, robot, state.q, e)
    mixed = RLPPFTC(robot, gains=gains, torque_limit=np.array([2.0, np.inf]), backend=backend)
    for c in (both, mixed):
        c.reset(0.0, state, 1e-3)
        c.compute(0.0, state, ref)
    alpha_both, alpha_mixed = both.telemetry()["alpha"], mixed.telemetry()["alpha"]
    assert alpha_mixed[0] == pytest.approx(v_d[0] - vb[0], rel=1e-9), "joint 1 lost its braking limit"
    assert alpha_mixed[0] == pytest.approx(alpha_both[0], rel=1e-12)
    assert alpha_mixed[1] < v_d[1] - vb[1]  # joint 2 (no limit) is not braked: its raw alpha is used
    assert np.all(np.isfinite(alpha_mixed))
