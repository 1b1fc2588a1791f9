"""The fault diagnoser: momentum residual, effectiveness and offset estimate, dead-joint declaration.

The closed checks run on the *nominal* plant (the diagnoser's model is then
exact), so the residual must be what was injected; the robustness check runs
the paper's perturbed arm with sensor noise over 20 seeds.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from conftest import REPO
from ppgeneric.api import run_setup
from ppgeneric.controllers.accommodated import Accommodated
from ppgeneric.controllers.computed_torque import ComputedTorque
from ppgeneric.controllers.controller import State
from ppgeneric.diagnosis.residual import Diagnoser, DiagnoserGains, OracleDiagnoser
from ppgeneric.reference import SinusoidReference, paper_reference
from ppgeneric.scenario.assembly import build
from ppgeneric.scenario.schema import load_scenario, scenario_from_dict
from ppgeneric.sim.faults import Fault, FaultSchedule
from ppgeneric.sim.loop import simulate
from ppgeneric.sim.plant import Plant
from ppgeneric.sim.sensors import Sensor

K_O = DiagnoserGains().observer_gain


def _monitored(robot, gains=None):
    """Computed torque (omega = 10) with a monitoring-only diagnoser: the command is CTC's own."""
    return Accommodated(ComputedTorque(robot), Diagnoser(robot, gains), accommodate=False)


def _paper_run(robot, faults=(), horizon=2.0, gains=None, sensor=None):
    reference = paper_reference(robot.model)
    q0 = reference.sample(0.0).q + np.array([0.1, -0.1])
    plant = Plant(robot, faults=FaultSchedule(robot.nv, faults))
    return simulate(plant, _monitored(robot, gains), reference, q0, np.zeros(2), horizon, sensor=sensor)


def _at(result, t):
    return int(round(t / result.dt))


# ---------------------------------------------------------------------------
# The residual
# ---------------------------------------------------------------------------


def test_residual_is_near_zero_on_the_nominal_fault_free_noise_free_plant(two_link):
    result = _paper_run(two_link)
    r = result.signals["fdi_residual"]
    # a 0.1 rad initial error, accelerations of several rad/s^2: RK4 plant vs trapezoidal observer
    assert np.max(np.abs(r)) < 1e-4
    assert np.max(np.abs(r[_at(result, 0.5):])) < 1e-6
    assert not result.signals["fdi_dead"].any()


def test_residual_equals_an_injected_bias_after_its_filter_time_constant(two_link):
    """Bias of 3 N m on joint 1 from 1 s: r1 rises like 3 (1 - exp(-K_O t)), r2 stays 0."""
    result = _paper_run(two_link, [Fault(0, "bias", 1.0, value=3.0)])
    r = result.signals["fdi_residual"]
    assert np.max(np.abs(r[: _at(result, 1.0)])) < 1e-4  # nothing before the fault
    tau = 1.0 / K_O
    assert r[_at(result, 1.0 + tau), 0] == pytest.approx(3.0 * (1 - np.exp(-1)), rel=0.03)
    assert r[_at(result, 1.0 + 3 * tau), 0] == pytest.approx(3.0 * (1 - np.exp(-3)), rel=0.01)
    np.testing.assert_allclose(r[_at(result, 1.0 + 8 * tau):, 0], 3.0, atol=3e-3)
    assert np.max(np.abs(r[:, 1])) < 1e-4  # the bias is on joint 1 only
    # the estimator reads a bias (command-independent) as an offset, not a loss of effectiveness,
    # once the command varies: at least it never declares the joint dead
    assert not result.signals["fdi_dead"].any()


def test_residual_stays_aligned_under_a_known_measurement_delay(two_link):
    """Measurements 2 periods late: paired with the command of 2 periods earlier, r stays near zero."""
    aligned = _paper_run(two_link, gains=DiagnoserGains(delay_steps=2), sensor=Sensor(two_link, delay_steps=2))
    naive = _paper_run(two_link, gains=DiagnoserGains(delay_steps=0), sensor=Sensor(two_link, delay_steps=2))
    late = slice(_at(aligned, 0.05), None)
    e_aligned = np.max(np.abs(aligned.signals["fdi_residual"][late]))
    e_naive = np.max(np.abs(naive.signals["fdi_residual"][late]))
    assert e_aligned < 1e-4  # as without delay
    assert e_naive > 0.1  # misaligned by two periods: the command change shows as a torque


# ---------------------------------------------------------------------------
# The effectiveness and offset estimate
# ---------------------------------------------------------------------------


def _exciting_reference(robot):
    """Sinusoids on both joints: the command varies, so gain and offset are separable."""
    home = np.zeros(robot.nq)
    terms = [[(0.4, 2.0, 0.0), (0.2, 5.0, 1.0)], [(0.3, 3.0, 0.5), (0.15, 7.0, 0.0)]]
    return SinusoidReference(robot.model, home, np.zeros(2), terms)


def test_estimator_converges_to_a_known_loss_of_effectiveness_on_a_scripted_excitation(two_link):
    reference = _exciting_reference(two_link)
    plant = Plant(two_link, faults=FaultSchedule(2, [Fault(0, "loe", 1.0, effectiveness=0.6)]))
    result = simulate(plant, _monitored(two_link), reference, reference.sample(0.0).q, reference.sample(0.0).v, 3.0)
    xi = result.signals["fdi_xi_hat"]
    b = result.signals["fdi_offset"]
    assert np.max(np.abs(xi[: _at(result, 1.0), 0] - 1.0)) < 1e-6  # exact model: nothing to explain
    late = slice(_at(result, 1.8), None)
    np.testing.assert_allclose(xi[late, 0], 0.6, atol=0.02)
    np.testing.assert_allclose(b[late, 0], 0.0, atol=1.0)
    np.testing.assert_allclose(xi[:, 1], 1.0, atol=1e-6)  # the healthy joint
    assert not result.signals["fdi_dead"].any()  # 0.6 is a partial loss


def test_stuck_actuator_is_declared_dead_and_its_torque_estimated(two_link):
    reference = _exciting_reference(two_link)
    # no stops: with them joint 2 hits its -pi stop at 1.95 s and the momentum residual reads the
    # impact's impulse as an actuator offset (50.7 N m at 2 s; the diagnoser does not know the stops)
    plant = Plant(two_link, faults=FaultSchedule(2, [Fault(1, "stuck", 1.0, value=1.5)]), hard_stops=False)
    ctl = _monitored(two_link)
    result = simulate(plant, ctl, reference, reference.sample(0.0).q, reference.sample(0.0).v, 2.0)
    decl = ctl.report()["diagnosis"]["declarations"]
    assert [d["joint"] for d in decl] == ["joint2"]
    assert 1.0 < decl[0]["t"] < 1.5
    xi = result.signals["fdi_xi_hat"]
    assert np.all((xi >= 0) & (xi <= 1))  # projection onto [0, 1]
    assert xi[-1, 1] == 0.0
    # with the exact model the dead joint's offset is its stuck torque (its command through xi = 0 drops out)
    assert result.signals["fdi_offset"][-1, 1] == pytest.approx(1.5, abs=0.05)


def test_no_windup_without_excitation(two_link):
    """A joint held still with no command: the residual is gravity, read as an offset; xi_hat stays 1."""
    d = Diagnoser(two_link, DiagnoserGains(calibration=0.0, calibration_max=0.0))
    q, v = np.array([0.3, 0.2]), np.zeros(2)
    d.reset(0.0, State(q, v), 1e-3)
    for k in range(1, 8000):
        est = d.update(k * 1e-3, State(q, v), np.zeros(2))
    np.testing.assert_array_equal(est.xi_hat, 1.0)
    np.testing.assert_allclose(est.offset, d.dyn.gravity(q), rtol=1e-3)  # b_hat' = gamma_b eps: e^-8 left
    assert not est.dead.any()


def _hold(d, q, command, steps):
    for k in range(1, steps):
        d.update(k * 1e-3, State(q, np.zeros(2)), command)
        assert np.all(d.xi_hat == 1.0)  # held during calibration


def test_calibration_arms_once_the_residual_is_quiet(two_link):
    q = np.array([0.3, 0.2])
    quiet = Diagnoser(two_link, DiagnoserGains(calibration=0.2, quiet_time=0.1))
    quiet.reset(0.0, State(q, np.zeros(2)), 1e-3)
    _hold(quiet, q, quiet.dyn.gravity(q), 250)  # gravity compensated: nothing to explain
    assert quiet.armed and quiet.armed_at == pytest.approx(0.2, abs=2e-3)
    # no command: the residual rises to G0 (50 N m) and the offset has to catch up first
    busy = Diagnoser(two_link, DiagnoserGains(calibration=0.2, quiet_time=0.1, calibration_max=1.0))
    busy.reset(0.0, State(q, np.zeros(2)), 1e-3)
    _hold(busy, q, np.zeros(2), 300)
    assert not busy.armed
    for k in range(300, 1100):
        busy.update(k * 1e-3, State(q, np.zeros(2)), np.zeros(2))
    assert busy.armed and 0.3 < busy.armed_at <= 1.0


@pytest.mark.parametrize("bad", [dict(observer_gain=0.0), dict(dead_threshold=1.0), dict(dwell=-1.0), dict(delay_steps=0.5),
                                 dict(sensitivity_command="uncancelled")])
def test_invalid_gains_are_refused(bad):
    with pytest.raises(ValueError):
        DiagnoserGains(**bad)


@pytest.mark.parametrize("delay", [0, 2])
@pytest.mark.parametrize("compiled", [False, True])
def test_demand_command_is_the_clipped_command_with_its_compensations_taken_out(two_link, delay, compiled):
    """sensitivity_command = "demand": the test's command is divisor (clip(u) + cancelled), paired with the command it
    came with (after the measurement delay), through the low-pass of u_f: a closed form for a held command."""
    d = Diagnoser(two_link, DiagnoserGains(sensitivity_command="demand", delay_steps=delay), torque_limit=50.0)
    if not compiled:
        d.disable_compiled()
    q = np.array([0.3, 0.2])
    d.reset(0.0, State(q, np.zeros(2)), 1e-3)
    u, c, xi = np.array([80.0, -10.0]), np.array([-5.0, 2.0]), np.array([0.5, 0.8])  # u[0] is clipped to 50
    K, dt = d.gains.observer_gain, 1e-3
    for k in range(1, 400):
        d.command_issued(k * dt, u, c, xi)
        d.update(k * dt, State(q, np.zeros(2)), u)
    steps = 399 - delay  # commands that have arrived
    target = xi * (np.clip(u, -50.0, 50.0) + c)
    np.testing.assert_allclose(d.u_test_filtered, target * (1.0 - (1.0 + K * dt) ** -steps), rtol=1e-12)
    np.testing.assert_allclose(d.u_filtered, np.clip(u, -50.0, 50.0) * (1.0 - (1.0 + K * dt) ** -steps), rtol=1e-12)


# ---------------------------------------------------------------------------
# The oracle reports what it is told
# ---------------------------------------------------------------------------


def test_oracle_reports_the_told_faults(two_link):
    told = [
        {"joint": "joint1", "mode": "loe", "start": 1.0, "end": None, "effectiveness": 0.7, "value": None, "amplitude": 0.0, "omega": 0.0},
        {"joint": "joint2", "mode": "stuck", "start": 1.5, "end": None, "effectiveness": 1.0, "value": 2.0, "amplitude": 0.0, "omega": 0.0},
    ]
    d = OracleDiagnoser(two_link, told)
    assert d.oracle
    s = State(np.zeros(2), np.zeros(2))
    d.reset(0.0, s, 1e-3)
    for k, expect_xi, expect_dead in ((500, [1, 1], [0, 0]), (1200, [0.7, 1], [0, 0]), (1600, [0.7, 0], [0, 1])):
        est = d.update(k * 1e-3, s, np.zeros(2))
        np.testing.assert_allclose(est.xi_hat, expect_xi)
        np.testing.assert_array_equal(est.dead, expect_dead)
    assert est.offset[1] == 2.0
    assert d.report()["declarations"][0]["t"] == pytest.approx(1.6)
    with pytest.raises(ValueError, match="unknown joint"):
        OracleDiagnoser(two_link, [{**told[0], "joint": "elbow"}])


# ---------------------------------------------------------------------------
# No false declaration: perturbed plant, sensor noise, 20 seeds
# ---------------------------------------------------------------------------

SEEDS = range(20)


def test_no_false_declaration_fault_free_over_20_seeds_of_perturbation_and_noise():
    """No fault, 20 seeds: nothing declared, xi_hat stays far above the dead threshold.

    The paper's arm (20 % random perturbation), paper disturbance, 16-bit encoders,
    0.01 rad/s velocity noise, 1 ms delay, RL-PPFTC + diagnosis + accommodation. Each run is 3 s (the start transient, calibration and 2 s armed); the full-length
    20 s runs over the same seeds are in docs/accommodation.md.
    """
    base = load_scenario(REPO / "scenarios" / "paper_2dof_accommodated.toml")
    d0 = base.model_dump(mode="json", exclude={"base_dir"})
    d0["controller"] = {"kind": base.controller.kind, **base.controller.params()}
    d0["faults"] = []
    d0["simulation"]["horizon"] = 3.0
    worst = []
    for seed in SEEDS:
        d = copy.deepcopy(d0)
        d["plant"]["perturbation"]["seed"] = seed
        d["sensors"]["seed"] = 1000 + seed
        setup = build(scenario_from_dict(d, REPO / "scenarios"))
        result = run_setup(setup)
        assert result.completed, f"seed {seed}: {result.divergence}"
        report = result.controller_report["diagnosis"]
        assert report["declarations"] == [], f"seed {seed}: false declaration {report['declarations']}"
        armed = result.signals["fdi_armed"].astype(bool)
        assert armed[-1], f"seed {seed}: the diagnoser never armed"
        worst.append(result.signals["fdi_xi_hat"][armed].min())
    # far from the dead threshold (0.1), not just below the dwell time
    assert min(worst) > 0.5, worst
