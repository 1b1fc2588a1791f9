"""Restarting a joint's predefined-time envelope (RL-PPFTC gains ``rearm``), instead of clamping its error.

The envelope starts unbounded (aleph(0) = pi/2), so a restarted one is valid
for any error; it is back at tan(aleph_inf) T_d later. Both backends restart
identically; the paper preset never restarts.
"""

from __future__ import annotations

import numpy as np
import pytest

from ppgeneric.controllers import RLPPFTC, RLPPFTCGains
from ppgeneric.performance import PredefinedTimeTan
from ppgeneric.reference import paper_reference
from ppgeneric.sim.disturbances import PaperDisturbance
from ppgeneric.sim.faults import Fault, FaultSchedule
from ppgeneric.sim.loop import simulate
from ppgeneric.sim.plant import Perturbation, Plant


def test_a_restarted_envelope_is_unbounded_then_shrinks_back_in_T_d():
    tr = PredefinedTimeTan(3, T_d=1.0, aleph_inf=0.1, kappa=2.0)
    np.testing.assert_allclose(tr.envelope(2.0), np.tan(0.1))
    tr.rearm(np.array([False, True, False]), 2.0)
    env = tr.envelope(2.0)
    assert env[1] == np.inf and env[0] == pytest.approx(np.tan(0.1))
    assert tr.envelope(2.5)[1] == pytest.approx(np.tan((np.pi / 2 - 0.1) * 0.25 + 0.1))
    np.testing.assert_allclose(tr.envelope(3.0), np.tan(0.1))
    np.testing.assert_allclose(tr.nominal_envelope(2.0), np.tan(0.1))  # the prescribed one ignores restarts
    out = tr(2.0, np.array([0.0, 5.0, 0.0]))  # any error is inside a fresh envelope
    assert not out.clamped[1] and np.isfinite(out.z1[1])
    assert out.z1[1] == pytest.approx(5.0)  # aleph = pi/2: z1 = tan(arctan e) = e
    tr.reset()
    np.testing.assert_array_equal(tr.t0, 0.0)


def test_restarted_angle_derivative_matches_finite_differences():
    tr = PredefinedTimeTan(2, T_d=1.5, aleph_inf=0.2, kappa=2.5)
    tr.rearm(np.array([True, False]), 0.7)
    t, h = 1.1, 1e-6
    a = lambda s: tr.angle.value(s - tr.t0)  # noqa: E731
    fd = (a(t + h) - a(t - h)) / (2 * h)
    np.testing.assert_allclose(tr.angle.derivative(t - tr.t0), fd, rtol=1e-6)


def _run(robot, backend, gains):
    faults = FaultSchedule(2, [Fault(1, "stuck", 0.5, value=2.0)])
    plant = Plant(robot, Perturbation(random_size=0.2, seed=1), PaperDisturbance(), faults, torque_limit=200.0)
    ctrl = RLPPFTC(robot, gains=gains, torque_limit=200.0, backend=backend, T_d=0.5, aleph_inf=0.05, clamp_fraction=0.8)
    res = simulate(plant, ctrl, paper_reference(robot.model), np.array([-1.3, 0.7]), np.zeros(2), 1.5)
    return res, ctrl.report()


def test_backends_restart_identically_when_a_stuck_joint_leaves_its_envelope(two_link):
    a, ra = _run(two_link, "numpy", RLPPFTCGains())
    b, rb = _run(two_link, "numba", RLPPFTCGains())
    assert ra["envelope"]["rearms"], "the stuck joint should reach its clamp and restart its envelope"
    key = lambda r: [(x["joint"], x["t"]) for x in r["envelope"]["rearms"]]  # noqa: E731
    assert key(ra) == key(rb)
    np.testing.assert_allclose([x["error"] for x in ra["envelope"]["rearms"]], [x["error"] for x in rb["envelope"]["rearms"]], rtol=1e-12)
    assert np.max(np.abs(a.commanded_torque - b.commanded_torque)) <= 1e-9 * np.max(np.abs(a.commanded_torque))
    np.testing.assert_allclose(a.signals["envelope"], b.signals["envelope"], rtol=1e-12)
    # after a restart the controller's own envelope is unbounded at that sample
    first = ra["envelope"]["rearms"][0]
    k = int(round(first["t"] / a.dt))
    j = a.joint_names.index(first["joint"])
    assert a.signals["envelope"][k, j] == np.inf


def test_without_rearm_the_error_is_clamped_and_nothing_restarts(two_link):
    res, rep = _run(two_link, "numba", RLPPFTCGains(rearm=False))
    assert rep["envelope"]["rearms"] == []
    assert sum(rep["envelope"]["clamped_samples"].values()) > 0


def test_the_paper_preset_does_not_restart(two_link):
    ctrl = RLPPFTC.paper(two_link)
    assert ctrl.gains.rearm is False
