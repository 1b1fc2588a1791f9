"""RL-PPFTC: update laws by hand, the critic-actor decay of spec 7b, closed loops on 2, 6 and 7 joints.

The update laws are compared against a hand computation from the spec's
formulas; the closed loops run the two-link arm, UR5 and Panda.

The closed-loop bounds were set from measured runs (printed with ``pytest -s``);
each is about 2-3x the measured figure so that a regression shows.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import SCENARIOS
from ppgeneric.api import run
from ppgeneric.controllers import rl_ppftc
from ppgeneric.controllers.controller import State
from ppgeneric.controllers.rl_ppftc import RLPPFTC, RLPPFTCGains
from ppgeneric.reference import SinusoidReference, paper_reference
from ppgeneric.scenario.schema import PerturbationSection, load_scenario
from ppgeneric.sim.loop import simulate
from ppgeneric.sim.plant import Perturbation, Plant

HALF_PI = np.pi / 2
#: both implementations of the step: the numpy reference and the compiled kernels (the default when numba is present)
BACKENDS = ["numpy", pytest.param("numba", marks=pytest.mark.skipif(not rl_ppftc._HAVE_NUMBA, reason="numba missing"))]
HORIZON = 7.0  # [s] closed-loop runs: steady window t >= T_d = 2 s, last 2 s = [5, 7) s


def aleph(t: float, T_d: float = 2.0, a_inf: float = 0.78, kappa: float = 2.0) -> float:
    """Spec section 3, written out."""
    return a_inf if t >= T_d else (HALF_PI - a_inf) * ((T_d - t) / T_d) ** kappa + a_inf


def gram(Om_i: np.ndarray, mu: float) -> np.ndarray:
    """Form the explicit r x r matrix ``Omega_i Omega_i^T + mu I`` (tests only)."""
    return np.outer(Om_i, Om_i) + mu * np.eye(len(Om_i))


def _known_state(two_link, t: float):
    ref = paper_reference(two_link.model).sample(t)
    q = ref.q + np.array([0.004, -0.003])  # small: the braking limit sqrt(2 a_b |e|) stays inactive
    v = ref.v + np.array([0.03, -0.05])
    return ref, State(q, v)


def _seed_weights(ctrl: RLPPFTC, rng: np.random.Generator, phi: np.ndarray) -> dict[str, np.ndarray]:
    """Non-trivial weights (so that leakage and the critic-actor coupling matter); returns copies."""
    for name in ("W_U1", "W_C1", "W_A1", "W_U2", "W_C2", "W_A2"):
        W = getattr(ctrl, name)
        W[...] = rng.normal(scale=0.005, size=W.shape)
    ctrl.phi[...] = phi  # in place: the compiled path keeps references to its arrays
    old = {name: getattr(ctrl, name).copy() for name in ("W_U1", "W_C1", "W_A1", "W_U2", "W_C2", "W_A2")}
    old["phi"] = ctrl.phi.copy()
    return old


# ---------------------------------------------------------------------------
# Update laws: one compute() against the spec's formulas
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("robust_gain", ["per_joint", "scalar"])
def test_one_step_matches_the_spec_update_laws(two_link, rng, robust_gain, backend):
    g = RLPPFTCGains(robust_gain=robust_gain)
    ctrl = RLPPFTC(two_link, gains=g, backend=backend)
    assert ctrl.backend == backend
    t, dt = 0.7, 2e-3  # before T_d (so h != 0); a control period other than the default
    ref, state = _known_state(two_link, t)
    ctrl.reset(0.0, state, dt)
    phi0 = [0.3, 0.7] if robust_gain == "per_joint" else [0.5, 0.5]
    old = _seed_weights(ctrl, rng, phi0)

    u = ctrl.compute(t, state, ref)

    rep = ctrl.report()["saturation"]
    assert all(s == 0 for s in rep["alpha_saturated_s"].values()), "test state must not saturate alpha"
    assert all(s == 0 for s in rep["torque_saturated_s"].values()), "test state must not saturate the torque"
    tel = ctrl.telemetry()
    z1, z2 = tel["z1"], tel["z2"]

    # step 1: z1 from eq. 8 and alpha from eq. 23 with the old weights
    e = state.q - ref.q  # revolute joints about neutral 0: the tangent error
    al = aleph(t)
    np.testing.assert_allclose(z1, np.tan(np.pi / (2 * al) * np.arctan(e)), rtol=1e-12)
    X1 = np.column_stack([z1, np.full(2, al), ref.q, ref.v])
    Om1 = ctrl.feat1(X1)
    sec2 = 1.0 / np.cos(np.pi * np.arctan(e) / (2 * al)) ** 2
    varpi = np.pi / (2 * al * (1 + e**2)) * sec2
    A1 = np.array([old["W_A1"][:, i] @ Om1[:, i] for i in range(2)])
    U1 = np.array([old["W_U1"][:, i] @ Om1[:, i] for i in range(2)])
    alpha = -(g.k1 * z1 + 0.5 * A1 + U1) / varpi
    np.testing.assert_allclose(tel["alpha"], alpha, rtol=1e-12)
    np.testing.assert_allclose(z2, state.v - alpha, rtol=1e-12)

    # step 2: the torque of eq. 28 from Pinocchio's M0, C0, G0 directly (xi_hat = 1)
    X2 = np.column_stack([z2, np.full(2, al), state.q, state.v, ref.v])
    Om2 = ctrl.feat2(X2)
    A2 = np.array([old["W_A2"][:, i] @ Om2[:, i] for i in range(2)])
    U2 = np.array([old["W_U2"][:, i] @ Om2[:, i] for i in range(2)])
    w = -g.k2 * z2 - varpi * z1 - 0.5 * A2 - U2 - old["phi"] * np.tanh(z2 / g.epsilon)
    model, data = two_link.model, two_link.model.createData()
    M0 = pin.crba(model, data, state.q)
    M0 = np.triu(M0) + np.triu(M0, 1).T
    C0 = pin.computeCoriolisMatrix(model, data, state.q, state.v)
    G0 = pin.computeGeneralizedGravity(model, data, state.q)
    np.testing.assert_allclose(u, C0 @ state.v + G0 + M0 @ w, rtol=1e-10, atol=1e-10)

    # the six weight laws (eqs. 20-24, 30), explicit Euler over dt, per joint column
    for Om, z, U, C, A in ((Om1, z1, "W_U1", "W_C1", "W_A1"), (Om2, z2, "W_U2", "W_C2", "W_A2")):
        gamma_u = g.gamma_u1 if U == "W_U1" else g.gamma_u2
        for i in range(2):
            dU = gamma_u * (Om[:, i] * z[i] - g.lambda_u * old[U][:, i])
            dC = -g.gamma_c * gram(Om[:, i], g.mu) @ old[C][:, i]
            dA = -gram(Om[:, i], g.mu) @ (g.gamma_a * (old[A][:, i] - old[C][:, i]) + g.gamma_c * old[C][:, i])
            np.testing.assert_allclose(getattr(ctrl, U)[:, i] - old[U][:, i], dt * dU, rtol=1e-9, atol=1e-15)
            np.testing.assert_allclose(getattr(ctrl, C)[:, i] - old[C][:, i], dt * dC, rtol=1e-9, atol=1e-15)
            np.testing.assert_allclose(getattr(ctrl, A)[:, i] - old[A][:, i], dt * dA, rtol=1e-9, atol=1e-15)

    # the robust gain (eq. 28): per joint by default, the paper's scalar fed by ||z2||_1 as an option
    if robust_gain == "per_joint":
        dphi = g.gamma_phi * (np.abs(z2) - g.lambda_phi * old["phi"])
    else:
        dphi = np.full(2, g.gamma_phi * (np.abs(z2).sum() - g.lambda_phi * old["phi"][0]))
        assert ctrl.phi[0] == ctrl.phi[1]
    np.testing.assert_allclose(ctrl.phi - old["phi"], dt * dphi, rtol=1e-9, atol=1e-15)


# ---------------------------------------------------------------------------
# Spec 7b: the critic and actor only decay
# ---------------------------------------------------------------------------


def _short_run(robot, gains: RLPPFTCGains, horizon: float, backend: str = "auto"):
    reference = paper_reference(robot.model)
    plant = Plant(robot, Perturbation(random_size=0.2, seed=1))
    q0 = reference.sample(0.0).q + np.array([-0.5, 0.4])
    return simulate(plant, RLPPFTC(robot, gains=gains, backend=backend), reference, q0, np.zeros(2), horizon)


@pytest.mark.parametrize("backend", BACKENDS)
def test_critic_and_actor_decay_at_least_at_rate_gamma_mu(two_link, backend):
    g = RLPPFTCGains(critic_init=0.5, actor_init=-0.3)
    res = _short_run(two_link, g, 1.0, backend)
    assert res.completed
    W = res.signals["weight_norms"]  # (K, 6, n): U1, C1, A1, U2, C2, A2 after each step
    t = res.t + res.dt  # weights recorded after the update of the step at t
    for C, A, r in ((1, 2, g.r1), (4, 5, g.r2)):
        c0 = 0.5 * np.sqrt(r)  # initial per-joint norms
        d0 = 0.8 * np.sqrt(r)  # ||Theta_A - Theta_C|| at t = 0
        bound_c = c0 * np.exp(-g.gamma_c * g.mu * t)
        # Theta_A - Theta_C obeys its own decay at rate gamma_a mu (spec 7b: the actor follows the critic)
        bound_a = bound_c + d0 * np.exp(-g.gamma_a * g.mu * t)
        for i in range(2):
            assert np.all(W[:, C, i] <= bound_c * (1 + 1e-9)), "critic norm above exp(-Gamma_C mu t)"
            assert np.all(W[:, A, i] <= bound_a * (1 + 1e-9)), "actor norm above its decay bound"
        # after one second both are small: the controller is backstepping + identifiers + robust term
        assert np.all(W[-1, C] < 0.07 * c0)
        assert np.all(W[-1, A] < 0.07 * (c0 + d0))
    # the identifiers, which do see z, grew from zero
    assert np.all(W[-1, 0] > 0) and np.all(W[-1, 3] > 0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_critic_and_actor_started_at_zero_stay_exactly_zero(two_link, backend):
    res = _short_run(two_link, RLPPFTCGains(critic_init=0.0, actor_init=0.0), 0.3, backend)
    W = res.signals["weight_norms"]
    assert res.completed
    np.testing.assert_array_equal(W[:, [1, 2, 4, 5]], 0.0)
    # the step-2 identifiers learn from z2 meanwhile (step 1's of joint 1 is held by anti-windup:
    # its alpha rides the braking limit for the whole 0.3 s)
    assert np.all(W[-1, 3] > 0), "the identifiers learn from z; the critic and actor do not"


class FixedFeatures:
    """Stands in for an :class:`RBFFeatures`: always the same ``Omega``, records its inputs."""

    def __init__(self, Om: np.ndarray) -> None:
        self.Om = Om
        self.inputs: list[np.ndarray] = []

    @property
    def r(self) -> int:
        return self.Om.shape[0]

    def __call__(self, X: np.ndarray) -> np.ndarray:
        self.inputs.append(np.array(X))
        return self.Om.copy()


def test_critic_and_actor_laws_do_not_see_the_error(two_link, rng):
    """Same features, different ``z``: identical critic/actor weights, different identifiers.

    A critic or actor that learned from the error or the cost would fail this.
    """
    g = RLPPFTCGains()
    # the numpy reference path: it evaluates the transformation and features through these objects
    a, b = (RLPPFTC(two_link, gains=g, torque_limit=np.inf, backend="numpy") for _ in range(2))
    reference = paper_reference(two_link.model)
    _, state = _known_state(two_link, 0.0)
    Om1, Om2 = rng.uniform(0, 1, (g.r1, 2)), rng.uniform(0, 1, (g.r2, 2))
    for ctrl in (a, b):
        ctrl.reset(0.0, state, 1e-3)
        ctrl.feat1, ctrl.feat2 = FixedFeatures(Om1), FixedFeatures(Om2)
    inner = b.transformation

    class Shifted:
        """The same transformation with a different ``z1`` (so a different ``alpha`` and ``z2``)."""

        clamp_fraction = inner.clamp_fraction

        def check_initial(self, e0):
            inner.check_initial(e0)

        def envelope(self, t):
            return inner.envelope(t)

        def __call__(self, t, e):
            out = inner(t, e)
            return out._replace(z1=out.z1 + np.array([0.4, -0.3]))

    b.transformation = Shifted()
    for k in range(60):
        t = k * 1e-3
        ref = reference.sample(t)
        st = State(ref.q + np.array([0.05, -0.02]) * np.cos(20 * t), ref.v + np.array([0.1, 0.2]) * np.sin(30 * t))
        a.compute(t, st, ref)
        b.compute(t, st, ref)
        assert not np.allclose(a.telemetry()["z1"], b.telemetry()["z1"])
        assert not np.allclose(a.telemetry()["z2"], b.telemetry()["z2"])
        for name in ("W_C1", "W_A1", "W_C2", "W_A2"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    for name in ("W_U1", "W_U2"):
        diff = np.linalg.norm(getattr(a, name) - getattr(b, name))
        assert diff > 0.1 * np.linalg.norm(getattr(a, name)), f"{name} should depend on z"
    assert not np.allclose(a.phi, b.phi)
    # the features really were evaluated on inputs containing different z
    assert not np.allclose(a.feat1.inputs[-1][:, 0], b.feat1.inputs[-1][:, 0])


@pytest.mark.parametrize("backend", BACKENDS)
def test_two_runs_with_different_errors_same_features_same_critic_and_actor(two_link, backend):
    """With a width so large that every feature is exactly 1, Omega is the same in any state.

    Two closed-loop runs from very different initial errors then have bit-identical
    critic and actor weights at every step, while the identifiers and robust gains differ.
    """
    g = RLPPFTCGains(width=1e12)
    reference = paper_reference(two_link.model)
    runs = []
    for offset in ([-0.5, 0.4], [0.9, -1.2]):
        ctrl = RLPPFTC(two_link, gains=g, backend=backend)
        np.testing.assert_array_equal(ctrl.feat1(np.random.default_rng(0).normal(size=(2, 4))), 1.0)
        q0 = reference.sample(0.0).q + np.array(offset)
        res = simulate(Plant(two_link, Perturbation(random_size=0.2, seed=1)), ctrl, reference, q0, np.zeros(2), 0.3)
        assert res.completed
        runs.append(res)
    a, b = (r.signals["weight_norms"] for r in runs)
    assert not np.allclose(runs[0].signals["z1"], runs[1].signals["z1"])
    np.testing.assert_array_equal(a[:, [1, 2, 4, 5]], b[:, [1, 2, 4, 5]])
    assert not np.allclose(a[:, [0, 3]], b[:, [0, 3]])
    assert not np.allclose(runs[0].signals["robust_gain"], runs[1].signals["robust_gain"])


# ---------------------------------------------------------------------------
# Closed loop on the paper's two-link arm
# ---------------------------------------------------------------------------


def _finite(result) -> bool:
    return all(np.all(np.isfinite(x)) for x in (result.q, result.v, result.commanded_torque, result.applied_torque))


def _inside_envelope(result) -> np.ndarray:
    """Per joint, whether ``|e| < envelope`` at every sample (from the raw arrays)."""
    return np.all(np.abs(result.error) < result.signals["envelope"], axis=0)


def _steady_rmse(result, joint: int | None = None, t_from: float = 2.0) -> float:
    steady = result.t >= t_from
    e = result.error[steady]
    te = np.linalg.norm(e, axis=1) if joint is None else np.abs(e[:, joint])
    return float(np.sqrt(np.mean(te**2)))


def test_fault_free_exact_model_stays_in_envelope_and_tracks():
    sc = load_scenario(SCENARIOS / "paper_2dof_nofault.toml")
    sc = sc.model_copy(update={"plant": sc.plant.model_copy(update={"perturbation": PerturbationSection()})})
    r = run(sc, horizon=HORIZON)
    m, res = r.metrics, r.result
    rmse = m["all_joints"]["steady"]["RMSE"]
    print(f"\n(a) fault-free, unperturbed: steady RMSE {rmse:.3e} rad "
          f"(per joint {[round(v['steady']['RMSE'], 6) for v in m['all_joints']['per_joint'].values()]})")
    assert m["completed"] and _finite(res)
    assert m["envelope"]["whole"]["samples_outside"] == 0
    assert all(p["samples_outside"] == 0 for p in m["envelope"]["whole"]["per_joint"].values())
    assert np.all(_inside_envelope(res))
    assert m["controller_report"]["envelope"]["violations"] == 0
    assert rmse == pytest.approx(_steady_rmse(res), rel=1e-12)
    assert rmse < 5e-3  # measured 1.5e-3 rad
    assert m["all_joints"]["steady"]["MAE"] < 1e-2


def test_main_fault_joint1_tracks_joint2_reported_lost():
    r = run(SCENARIOS / "paper_2dof.toml", horizon=HORIZON)
    m, res = r.metrics, r.result
    j1 = m["all_joints"]["per_joint"]["joint1"]["steady"]
    q2 = res.q[res.t >= 1.5, 1]
    print(f"\n(b) main fault: joint1 steady RMSE {j1['RMSE']:.4f} rad, MAE {j1['MAE']:.4f} rad; "
          f"joint2 after it sticks swings over [{q2.min():.2f}, {q2.max():.2f}] rad")
    assert m["completed"] and _finite(res)
    # joint 1 (LOE 0.7 from 1 s) still tracks, inside its envelope
    assert j1["RMSE"] == pytest.approx(_steady_rmse(res, 0), rel=1e-12)
    assert j1["RMSE"] < 0.1  # the spec's prototype measured 0.069 rad
    assert m["envelope"]["steady"]["per_joint"]["joint1"]["samples_outside"] == 0
    # joint 2 is stuck at 2 N m from 1.5 s: reported, and left out of the actuated-joint metrics
    assert m["loss_of_actuation"] == [{"joint": "joint2", "modes": ["stuck"], "from": 1.5, "until": None}]
    np.testing.assert_array_equal(res.applied_torque[res.t >= 1.5, 1], 2.0)
    act = m["actuated_joints"]
    assert act["joints"] == ["joint1"] and list(act["per_joint"]) == ["joint1"]
    assert act["steady"]["RMSE"] == pytest.approx(j1["RMSE"], rel=1e-12)
    assert m["all_joints"]["steady"]["RMSE"] > act["steady"]["RMSE"]


def test_torque_limited_converges_without_limit_cycle():
    r = run(SCENARIOS / "paper_2dof_limited.toml", horizon=HORIZON)
    m, res = r.metrics, r.result
    np.testing.assert_allclose(res.q[0], [-1.3, 0.7])
    rmse = m["all_joints"]["steady"]["RMSE"]
    last = res.t >= HORIZON - 2.0
    ptp = np.ptp(res.error[last], axis=0)
    sat = m["controller_report"]["saturation"]["torque_saturated_s"]
    print(f"\n(c) +-200 N m: steady RMSE {rmse:.3e} rad; last 2 s peak-to-peak error {ptp} rad; "
          f"torque saturated {sat} s")
    assert m["completed"] and _finite(res)
    assert np.all(np.abs(res.applied_torque) <= 200.0 + 1e-9)
    assert m["envelope"]["steady"]["samples_outside"] == 0
    assert rmse < 3.5e-3  # measured 1.1e-3 rad
    # no limit cycle: the error over the last 2 s is tiny and the actuators are off their limits
    assert np.all(ptp < 1e-2)
    assert np.all(np.abs(res.commanded_torque[last]) < 200.0)


# ---------------------------------------------------------------------------
# The same class on 6- and 7-joint arms
# ---------------------------------------------------------------------------

HOMES = {
    "ur5": [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
    "panda": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
}


@pytest.mark.parametrize("arm", ["ur5", "panda"])
def test_runs_unchanged_on_six_and_seven_joint_arms(arm, request):
    robot = request.getfixturevalue(arm)
    n = robot.nv
    assert n == len(HOMES[arm])
    home = pin.integrate(robot.model, pin.neutral(robot.model), np.array(HOMES[arm]))
    reference = SinusoidReference(robot.model, home, np.zeros(n), [[(0.05, 2.0, 0.3 * i)] for i in range(n)])
    q0 = pin.integrate(robot.model, reference.sample(0.0).q, np.full(n, 0.05))
    ctrl = RLPPFTC(robot, T_d=0.5)
    res = simulate(Plant(robot, Perturbation(random_size=0.1, seed=3)), ctrl, reference, q0, np.zeros(n), 1.0)
    final = np.abs(res.error[-50:]).max(axis=0)
    print(f"\n(d) {arm}: n = {n}, max |e| over the last 50 ms {final.max():.2e} rad")
    assert res.completed and _finite(res)
    assert res.signals["weight_norms"].shape == (1000, 6, n)
    assert ctrl.W_U1.shape == (ctrl.gains.r1, n) and ctrl.W_U2.shape == (ctrl.gains.r2, n)
    assert np.all(_inside_envelope(res))
    assert np.all(final < 0.05 / 5), "every joint's error shrank well below its initial 0.05 rad"
