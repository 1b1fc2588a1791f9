"""The closed loop: zero-order hold, recording, divergence, and CTC / PD+G tracking."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import FunctionController
from ppgeneric.controllers.computed_torque import ComputedTorque
from ppgeneric.controllers.pd_gravity import PDGravity
from ppgeneric.metrics import tracking_metrics
from ppgeneric.reference import SinusoidReference, paper_reference
from ppgeneric.sim.disturbances import Disturbance, PaperDisturbance
from ppgeneric.sim.faults import MODE_CODE, Fault, FaultSchedule
from ppgeneric.sim.loop import simulate
from ppgeneric.sim.plant import Perturbation, Plant

DT = 1e-3


def _start(reference) -> np.ndarray:
    """Initial posture 0.1 rad off the reference, at rest."""
    return reference.sample(0.0).q + np.array([0.1, -0.1])


def _steady_rmse(result, t_steady: float = 2.0) -> float:
    return tracking_metrics(result.t, result.error, t_steady, result.joint_names)["steady"]["RMSE"]


# ---------------------------------------------------------------------------
# Tracking: computed torque and PD + gravity on the paper's arm
# ---------------------------------------------------------------------------


def test_computed_torque_exact_model_tracks_to_near_zero(two_link):
    """Exact model, no disturbance, no fault: steady RMSE (t >= 2 s) < 1e-5 rad."""
    reference = paper_reference(two_link.model)
    q0 = _start(reference)
    result = simulate(Plant(two_link), ComputedTorque(two_link), reference, q0, np.zeros(2), 5.0)
    assert result.completed
    assert result.t.shape == (5000,)
    assert np.linalg.norm(result.error[0]) == pytest.approx(np.sqrt(0.02), rel=1e-12)
    assert _steady_rmse(result) < 1e-5
    # the error decays like the critically damped e'' + 20 e' + 100 e = 0: ~0.1 (1 + 10 t) e^(-10 t)
    k = int(0.5 / DT)
    assert np.abs(result.error[k, 0]) == pytest.approx(0.1 * 6 * np.exp(-5), rel=0.05)


def test_computed_torque_perturbed_plant_larger_but_bounded(two_link):
    """Perturbed plant (20 %) plus the paper's disturbance: error grows, stays under 0.05 rad."""
    reference = paper_reference(two_link.model)
    q0 = _start(reference)
    exact = simulate(Plant(two_link), ComputedTorque(two_link), reference, q0, np.zeros(2), 4.0)
    plant = Plant(two_link, Perturbation(random_size=0.2, seed=1), disturbance=PaperDisturbance())
    perturbed = simulate(plant, ComputedTorque(two_link), reference, _start(reference), np.zeros(2), 4.0)
    assert perturbed.completed
    rmse_exact, rmse_perturbed = _steady_rmse(exact), _steady_rmse(perturbed)
    assert rmse_perturbed > 100 * rmse_exact
    assert 1e-4 < rmse_perturbed < 0.05
    assert np.abs(perturbed.error[perturbed.t >= 2.0]).max() < 0.05


def test_pd_gravity_tracks_with_bounded_error(two_link):
    reference = paper_reference(two_link.model)
    nominal = simulate(Plant(two_link), PDGravity(two_link), reference, _start(reference), np.zeros(2), 4.0)
    assert nominal.completed and _steady_rmse(nominal) < 1e-3
    plant = Plant(two_link, Perturbation(random_size=0.2, seed=1), disturbance=PaperDisturbance())
    perturbed = simulate(plant, PDGravity(two_link), reference, _start(reference), np.zeros(2), 4.0)
    assert perturbed.completed and _steady_rmse(perturbed) < 0.03


# ---------------------------------------------------------------------------
# The loop itself
# ---------------------------------------------------------------------------


def _wiggle(t, state, ref):
    """A command that differs at every control sample."""
    return np.array([20.0 + 5.0 * np.sin(300.0 * t), -10.0 * np.cos(170.0 * t)])


def _log_plant_steps(plant, monkeypatch):
    """Record (t, tau, dt) of every plant step the loop takes."""
    log = []
    step = plant.step

    def logged(t, q, v, tau, dt, integrator="rk4"):
        log.append((t, np.array(tau, copy=True), dt))
        return step(t, q, v, tau, dt, integrator)

    monkeypatch.setattr(plant, "step", logged)
    return log


def test_zero_order_hold_within_control_period(two_link, monkeypatch):
    plant = Plant(two_link, torque_limit=np.inf)
    log = _log_plant_steps(plant, monkeypatch)
    controller = FunctionController(two_link, _wiggle)
    reference = paper_reference(two_link.model)
    result = simulate(plant, controller, reference, np.zeros(2), np.zeros(2), 0.05, substeps=4)
    K = 50
    assert len(controller.calls) == K  # one controller call per control period, none per substep
    np.testing.assert_allclose(controller.calls, np.arange(K) * DT, atol=1e-15)
    assert len(log) == 4 * K
    for k in range(K):
        u_k = _wiggle(k * DT, None, None)
        np.testing.assert_array_equal(result.commanded_torque[k], u_k)
        np.testing.assert_array_equal(result.applied_torque[k], u_k)
        for s in range(4):
            t, tau, h = log[4 * k + s]
            assert t == pytest.approx(k * DT + s * DT / 4, abs=1e-15) and h == pytest.approx(DT / 4)
            np.testing.assert_array_equal(tau, u_k)  # held: constant over the period


def test_time_varying_fault_evaluated_at_every_substep_with_held_command(two_link, monkeypatch):
    bias = Fault(1, "bias", 0.02, value=1.0, amplitude=2.0, omega=400.0)
    plant = Plant(two_link, faults=FaultSchedule(2, [bias]), torque_limit=np.inf)
    log = _log_plant_steps(plant, monkeypatch)
    result = simulate(plant, FunctionController(two_link, _wiggle), paper_reference(two_link.model),
                      np.zeros(2), np.zeros(2), 0.04, substeps=2)
    for i, (t, tau, _) in enumerate(log):
        u = _wiggle((i // 2) * DT, None, None)
        expected = u[1] + (1.0 + 2.0 * np.sin(400.0 * t) if t >= 0.02 else 0.0)
        assert tau[0] == u[0]
        assert tau[1] == pytest.approx(expected, abs=1e-12)
    np.testing.assert_array_equal(result.fault_mode[result.t < 0.0195, 1], 0)
    np.testing.assert_array_equal(result.fault_mode[result.t > 0.0205, 1], MODE_CODE["bias"])
    np.testing.assert_array_equal(result.fault_mode[:, 0], 0)


def test_recorded_trajectory_replays_with_held_commands(two_link):
    """Integrating the plant by hand with the recorded commands reproduces the recorded states."""
    perturbation = Perturbation(random_size=0.1, seed=2)
    plant = Plant(two_link, perturbation, disturbance=PaperDisturbance(), torque_limit=np.inf)
    reference = paper_reference(two_link.model)
    q0, v0 = np.array([0.3, -0.2]), np.array([0.1, 0.0])
    result = simulate(plant, PDGravity(two_link), reference, q0, v0, 0.1, substeps=3)
    q, v, h = q0.copy(), v0.copy(), DT / 3
    for k in range(len(result.t)):
        np.testing.assert_array_equal(result.q[k], q)
        np.testing.assert_array_equal(result.v[k], v)
        for s in range(3):
            q, v = plant.step(k * DT + s * h, q, v, result.applied_torque[k], h)
    ref_q = np.array([reference.sample(t).q for t in result.t])
    np.testing.assert_allclose(result.q_ref, ref_q, atol=1e-15)
    np.testing.assert_allclose(result.error, result.q - ref_q, atol=1e-15)
    np.testing.assert_allclose(result.disturbance, [PaperDisturbance()(t) for t in result.t], atol=1e-15)


def test_sensor_is_what_the_controller_sees(two_link):
    seen = []

    def record(t, state, ref):
        seen.append(state.q.copy())
        return np.zeros(2)

    offset = np.array([0.01, -0.02])
    result = simulate(Plant(two_link), FunctionController(two_link, record), paper_reference(two_link.model),
                      np.zeros(2), np.zeros(2), 0.01, sensor=lambda t, q, v: (q + offset, v))
    np.testing.assert_allclose(np.array(seen), result.q + offset, atol=1e-15)


def test_nq_differs_from_nv_on_kinova(kinova):
    model = kinova.model
    home = pin.neutral(model)
    reference = SinusoidReference(model, home, np.zeros(6), [[(0.05, 2.0, 0.0)] for _ in range(6)])
    # Pinocchio's neutral is outside joint 2's URDF range [0.82, 5.46] rad: no stops, or simulate refuses it
    result = simulate(Plant(kinova, hard_stops=False), PDGravity(kinova, omega=5.0), reference, home, np.zeros(6), 0.05)
    assert result.completed
    assert result.q.shape == (50, 9) and result.q_ref.shape == (50, 9)
    assert result.v.shape == result.error.shape == result.applied_torque.shape == (50, 6)
    np.testing.assert_allclose(result.error[0], -np.full(6, 0.05), atol=1e-12)


# ---------------------------------------------------------------------------
# Divergence
# ---------------------------------------------------------------------------


def test_nan_command_stops_run_naming_time_and_joint(two_link):
    def nan_later(t, state, ref):
        return np.array([1.0, np.nan]) if t >= 0.05 - 1e-12 else np.zeros(2)

    controller = FunctionController(two_link, nan_later)
    reference = paper_reference(two_link.model)
    result = simulate(Plant(two_link), controller, reference, np.zeros(2), np.zeros(2), 1.0)
    assert not result.completed
    assert result.divergence.t == pytest.approx(0.05)
    assert result.divergence.joint == "joint2"
    assert "NaN" in result.divergence.reason and "joint2" in str(result.divergence)
    assert result.divergence.cause == "non-finite" and "non-finite" in str(result.divergence)
    assert len(result.t) == 51 and result.t[-1] == pytest.approx(0.05)
    for name, arr in result.arrays().items():
        assert arr.shape[0] == 51, name
    assert np.all(np.isfinite(result.q)) and np.isnan(result.commanded_torque[-1, 1])


def test_huge_torque_runaway_stops_run(two_link):
    def kick(t, state, ref):
        return np.array([0.0, 1e6]) if t >= 0.2 - 1e-12 else np.zeros(2)

    plant = Plant(two_link, torque_limit=np.inf)
    result = simulate(plant, FunctionController(two_link, kick), paper_reference(two_link.model),
                      np.zeros(2), np.zeros(2), 1.0, max_speed=[1e12, 50.0])
    assert not result.completed
    assert result.divergence.joint == "joint2"
    assert result.divergence.t == pytest.approx(0.201)
    assert "runaway" in result.divergence.reason
    assert result.divergence.cause == "controller"  # stops and friction: only the commands drive a runaway
    assert len(result.t) == 201 and np.all(np.isfinite(result.v))
    # with the default limit (20 x the URDF's 10 rad/s) the run also stops, at once
    result = simulate(plant, FunctionController(two_link, kick), paper_reference(two_link.model),
                      np.zeros(2), np.zeros(2), 1.0)
    assert not result.completed and result.divergence.t == pytest.approx(0.201)
    assert result.divergence.joint in ("joint1", "joint2")


def test_nan_state_stops_run(two_link):
    class BrokenDisturbance(Disturbance):
        n = 2

        def __call__(self, t):
            return np.array([np.nan, 0.0]) if t >= 0.3 - 1e-12 else np.zeros(2)

    plant = Plant(two_link, disturbance=BrokenDisturbance())
    reference = paper_reference(two_link.model)
    result = simulate(plant, PDGravity(two_link), reference, np.zeros(2), np.zeros(2), 1.0)
    assert not result.completed
    # RK4's last stage of the step from 0.299 s evaluates d(0.3 s): the state at 0.3 s is NaN
    assert result.divergence.t == pytest.approx(0.3)
    assert result.divergence.joint in result.joint_names  # ABA couples the NaN into both joints
    assert "NaN" in result.divergence.reason and result.divergence.cause == "non-finite"
    assert len(result.t) == 300 and result.t[-1] == pytest.approx(0.299) and np.all(np.isfinite(result.q))


# ---------------------------------------------------------------------------
# Bad arguments
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(horizon=0.0), "horizon"),
        (dict(horizon=-1.0), "horizon"),
        (dict(horizon=float("nan")), "horizon"),
        (dict(control_dt=0.0), "control_dt"),
        (dict(substeps=0), "substeps"),
        (dict(integrator="rk45"), "unknown integrator 'rk45'"),
        (dict(q0=np.array([np.nan, 0.0])), "NaN"),
    ],
)
def test_bad_arguments_raise(two_link, kwargs, match):
    args = dict(q0=np.zeros(2), v0=np.zeros(2), horizon=0.1)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        simulate(Plant(two_link), PDGravity(two_link), paper_reference(two_link.model), **args)


# ---------------------------------------------------------------------------
# The references the loop samples
# ---------------------------------------------------------------------------


def test_paper_reference_is_the_papers_formula(two_link):
    reference = paper_reference(two_link.model)
    for t in np.linspace(0.0, 60.0, 31):
        expected = [0.08 * np.cos(0.2 * t), 0.08 * np.cos(0.28 * t) - 0.1 * np.sin(0.04 * t)]
        np.testing.assert_allclose(reference.sample(t).q, expected, atol=1e-15)


@pytest.mark.parametrize("arm", ["two_link", "kinova"])
def test_reference_derivatives_match_finite_differences(arm, request):
    robot = request.getfixturevalue(arm)
    model = robot.model
    if arm == "two_link":
        reference = paper_reference(model)
    else:
        terms = [[(0.3 + 0.1 * i, 1.0 + 0.5 * i, 0.2 * i), (0.05, 3.0, 1.0)] for i in range(model.nv)]
        reference = SinusoidReference(model, pin.neutral(model), np.full(model.nv, 2.5), terms)
    h = 1e-5
    for t in (0.0, 1.3, 7.9):
        minus, mid, plus = reference.sample(t - h), reference.sample(t), reference.sample(t + h)
        v_fd = pin.difference(model, minus.q, plus.q) / (2 * h)
        a_fd = (plus.v - minus.v) / (2 * h)
        np.testing.assert_allclose(mid.v, v_fd, atol=1e-8)
        np.testing.assert_allclose(mid.a, a_fd, atol=1e-8)
