"""The baselines of the paper's comparison (spec section 8): each tracks, each shows what sets it apart.

Every test runs the paper's two-link arm with the *nominal* plant (no
perturbation, no disturbance, no fault, no torque limit) so that what is
tested is the controller, not the plant. Bound for the tracking test, stated
after measuring (3 s runs from q(0) = [-1.3, 0.7], i.e. an initial error of
1.38 rad): in the window t >= 2 s every baseline keeps TE = ||q - q_d|| below
2e-3 rad (measured at most 7.9e-4 rad, RL-NN; CTC and FTC reach 1e-7 rad and
below, PD+G 2e-4, PPFTC 3e-4, PPC 6e-4).
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import TWO_LINK_URDF
from ppgeneric.api import build, run, run_setup
from ppgeneric.controllers import FTC, PPC, PPFTC, RLNN, ComputedTorque, PDGravity, State
from ppgeneric.model import load_robot
from ppgeneric.reference import paper_reference
from ppgeneric.scenario.schema import scenario_from_dict

BASELINES = ["ppftc", "ppc", "ftc", "rl_nn", "ctc", "pdg"]
TRACKING_BOUND = 2e-3  # rad, max TE in the steady window t >= 2 s


def nominal(kind: str, horizon: float = 3.0, q0=(-1.3, 0.7), **params):
    """Return the paper's arm with the nominal plant: no perturbation, disturbance, fault, torque limit or drives."""
    return scenario_from_dict({
        "robot": {"source": str(TWO_LINK_URDF), "locked_joints": [], "gravity": 9.8, "drives": "bare"},
        "plant": {"torque_limit": "none"},
        "reference": {"kind": "paper"},
        "initial": {"q": list(q0), "v": [0.0, 0.0]},
        "controller": {"kind": kind, **params},
        "simulation": {"horizon": horizon, "T_d": 2.0},
        "metrics": {"steady_from": 2.0},
    })


@pytest.mark.parametrize("kind", BASELINES)
def test_baseline_tracks_the_nominal_two_link_arm(kind):
    m = run(nominal(kind), plots=False).metrics
    assert m["completed"], m["divergence"]
    assert m["loss_of_actuation"] == []
    assert m["all_joints"]["steady"]["MAE"] < TRACKING_BOUND, m["all_joints"]["steady"]
    assert m["all_joints"]["whole"]["MAE"] > 1.0  # the transient from 1.38 rad is in the whole-run window


# --------------------------------------------------------------------------- PPFTC: the funnel


def _first_step(controller, q, ref_sample):
    controller.reset(0.0, State(q, np.zeros(2)), 1e-3)
    return controller.compute(0.0, State(q, np.zeros(2)), ref_sample)


def test_ppftc_refuses_an_initial_error_outside_its_funnel(two_link):
    ref = paper_reference(two_link.model).sample(0.0)
    ctrl = PPFTC(two_link, rho0=2.1)
    q = ref.q + np.array([0.3, -2.2])  # joint2 starts 2.2 rad off: outside rho0 = 2.1
    with pytest.raises(ValueError, match=r"outside its funnel.*joint2.*2\.2.*rho0 = 2\.1") as info:
        _first_step(ctrl, q, ref)
    assert "joint1" not in str(info.value)  # only the offending joint is named
    # inside the funnel it starts, and its envelope at t = 0 is rho0
    u = _first_step(PPFTC(two_link, rho0=2.1), ref.q + np.array([0.3, -2.0]), ref)
    assert np.all(np.isfinite(u))


def test_ppftc_refusal_stops_a_scenario_run():
    sc = nominal("ppftc", horizon=0.05, q0=(-3.0, 0.7), rho0=2.1)  # e1(0) = -3.08 rad
    with pytest.raises(ValueError, match="joint1"):
        run(sc, plots=False)


def test_ppftc_error_stays_inside_its_exponential_funnel():
    setup = build(nominal("ppftc", horizon=2.0))
    r = run_setup(setup)
    env = r.signals["envelope"]
    t = r.t
    rho = (2.1 - np.tan(0.78)) * np.exp(-3.9 * t) + np.tan(0.78)
    np.testing.assert_allclose(env, np.column_stack([rho, rho]), rtol=1e-12)
    assert np.all(np.abs(r.error) < env)


# --------------------------------------------------------------------------- FTC: fixed-time sliding


def test_ftc_sliding_variable_reaches_zero_within_its_fixed_time_bound():
    setup = build(nominal("ftc", horizon=2.0, lam=10.0, c1=5.0, c2=5.0))
    assert isinstance(setup.controller, FTC)
    T = setup.controller.reaching_time_bound()
    assert T == pytest.approx(1 / (5 * 0.5) + 1 / (5 * 0.5))
    r = run_setup(setup)
    s = r.signals["sliding"]
    assert np.max(np.abs(s[0])) > 1.0  # starts far from the surface (lam * 1.38 rad)
    after = r.t >= T + 0.1
    # practical fixed time: the tanh boundary layer and the 1 kHz hold leave a tiny residue
    assert np.max(np.abs(s[after])) < 1e-3
    # and the bound does not depend on the initial state: from a larger error it still holds
    r2 = run_setup(build(nominal("ftc", horizon=2.0, q0=(-2.5, 2.0), lam=10.0, c1=5.0, c2=5.0)))
    assert np.max(np.abs(r2.signals["sliding"][r2.t >= T + 0.1])) < 1e-3


# --------------------------------------------------------------------------- PPC: no actor-critic, no robust term


def test_ppc_has_no_actor_critic_and_no_robust_term():
    setup = build(nominal("ppc", horizon=1.0))
    ctrl = setup.controller
    assert isinstance(ctrl, PPC)
    assert not ctrl.gains.actor_critic and not ctrl.gains.robust
    r = run_setup(setup)
    for W in (ctrl.W_C1, ctrl.W_A1, ctrl.W_C2, ctrl.W_A2):
        assert np.all(W == 0.0)
    assert np.all(r.signals["robust_gain"] == 0.0)
    norms = r.signals["weight_norms"]  # (K, 6, n): U1, C1, A1, U2, C2, A2
    assert np.all(norms[:, [1, 2, 4, 5], :] == 0.0)
    assert np.any(norms[-1, [0, 3], :] > 0.0)  # the identifiers do learn
    assert np.all(np.isfinite(r.signals["envelope"][-1]))  # and it keeps the predefined-time envelope


# --------------------------------------------------------------------------- RL-NN: no envelope


def test_rl_nn_has_no_envelope_and_no_robust_term():
    setup = build(nominal("rl_nn", horizon=0.5))
    assert isinstance(setup.controller, RLNN)
    r = run_setup(setup)
    assert np.all(np.isinf(r.signals["envelope"]))
    assert np.all(r.signals["robust_gain"] == 0.0)
    np.testing.assert_allclose(r.signals["z1"], r.error, atol=1e-12)  # z1 = e: the raw error


# --------------------------------------------------------------------------- CTC and PD+G


def test_ctc_error_follows_the_critically_damped_closed_form():
    """On the nominal plant computed torque makes e'' + 2 w e' + w^2 e = 0 exactly (up to the 1 kHz hold)."""
    w = 5.0
    setup = build(nominal("ctc", horizon=1.5, q0=(0.08 + 0.1, -0.05 + 0.03), omega=w))
    assert isinstance(setup.controller, ComputedTorque)
    r = run_setup(setup)
    e0, de0 = r.error[0], r.v[0] - r.v_ref[0]
    t = r.t[:, None]
    closed = (e0 + (de0 + w * e0) * t) * np.exp(-w * t)
    np.testing.assert_allclose(r.error, closed, atol=2e-4)


def test_pd_gravity_is_decoupled(two_link):
    """PD+G's command for joint 1 ignores joint 2's error (unlike CTC, which couples through M0)."""
    ref = paper_reference(two_link.model).sample(0.3)
    q = ref.q + np.array([0.05, 0.0])
    state = State(q, np.zeros(2))
    ref_off = ref._replace(q=ref.q + np.array([0.0, 0.4]))  # only joint 2's reference moves
    pdg = PDGravity(two_link, 10.0)
    ctc = ComputedTorque(two_link, 10.0)
    assert pdg.compute(0.3, state, ref)[0] == pytest.approx(pdg.compute(0.3, state, ref_off)[0], abs=1e-12)
    assert abs(ctc.compute(0.3, state, ref)[0] - ctc.compute(0.3, state, ref_off)[0]) > 1e-3


def test_pd_gravity_gains_use_the_home_diagonal_of_m0():
    robot = load_robot(TWO_LINK_URDF, gravity=9.8)
    pdg = PDGravity(robot, 4.0)
    D = np.diag(pdg.dyn.mass(np.zeros(2)))
    np.testing.assert_allclose(pdg.kp, 16.0 * D)
    np.testing.assert_allclose(pdg.kd, 8.0 * D)
