"""The plant-side measurement model: quantisation, velocity noise, delay, seeding, scenario wiring."""

from __future__ import annotations

import copy

import numpy as np
import pinocchio as pin
import pytest

from conftest import FunctionController
from ppgeneric.api import run_setup
from ppgeneric.errors import ScenarioError
from ppgeneric.scenario.assembly import build
from ppgeneric.scenario.schema import scenario_from_dict
from ppgeneric.sim.sensors import Sensor

SCENARIO = {
    "robot": {"source": "../urdf/two_link.urdf", "locked_joints": [], "gravity": 9.8},
    "reference": {"kind": "paper"},
    "initial": {"q": [0.1, -0.1], "v": [0.0, 0.0]},
    "controller": {"kind": "ctc", "omega": 10.0},
    "simulation": {"horizon": 0.05},
}


def _scenario(**sections):
    d = copy.deepcopy(SCENARIO)
    d.update(sections)
    from conftest import REPO

    return scenario_from_dict(d, REPO / "scenarios")


def test_exact_sensor_returns_the_true_state(two_link):
    s = Sensor(two_link)
    assert s.exact
    q, v = np.array([0.3, -0.2]), np.array([1.0, 2.0])
    qm, vm = s(0.0, q, v)
    np.testing.assert_array_equal(qm, q)
    np.testing.assert_array_equal(vm, v)


def test_quantisation_to_whole_counts(two_link, rng):
    s = Sensor(two_link, counts_per_rev=4096)
    res = 2 * np.pi / 4096
    for k in range(50):
        q = rng.uniform(-3, 3, 2)
        qm, vm = s(k * 1e-3, q, np.zeros(2))
        counts = qm / res
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
        assert np.all(np.abs(qm - q) <= res / 2 + 1e-12)


def test_quantisation_of_a_continuous_joint_is_in_its_angle(kinova, rng):
    """Nq != nv: the angle (tangent coordinate) is quantised, the cos/sin pair stays on the circle."""
    s = Sensor(kinova, counts_per_rev=1024)
    res = 2 * np.pi / 1024
    neutral = pin.neutral(kinova.model)
    q = pin.integrate(kinova.model, neutral, rng.uniform(-2, 2, kinova.nv))
    qm, _ = s(0.0, q, np.zeros(kinova.nv))
    delta = pin.difference(kinova.model, neutral, qm)
    np.testing.assert_allclose(delta / res, np.round(delta / res), atol=1e-6)
    assert np.all(np.abs(pin.difference(kinova.model, q, qm)) <= res / 2 + 1e-9)


def test_velocity_noise_is_seeded_white_and_of_the_given_size(two_link):
    a = Sensor(two_link, velocity_noise=[0.01, 0.02], seed=3)
    b = Sensor(two_link, velocity_noise=[0.01, 0.02], seed=3)
    c = Sensor(two_link, velocity_noise=[0.01, 0.02], seed=4)
    v = np.array([0.5, -0.5])
    na = np.array([a(k * 1e-3, np.zeros(2), v)[1] - v for k in range(4000)])
    nb = np.array([b(k * 1e-3, np.zeros(2), v)[1] - v for k in range(4000)])
    nc = np.array([c(k * 1e-3, np.zeros(2), v)[1] - v for k in range(4000)])
    np.testing.assert_array_equal(na, nb)
    assert not np.allclose(na, nc)
    np.testing.assert_allclose(na.std(axis=0), [0.01, 0.02], rtol=0.05)
    assert abs(np.corrcoef(na[:-1, 0], na[1:, 0])[0, 1]) < 0.05  # white
    a.reset()
    np.testing.assert_array_equal(a(0.0, np.zeros(2), v)[1] - v, na[0])  # reset restarts the noise


def test_delay_of_whole_control_periods(two_link):
    s = Sensor(two_link, delay_steps=3)
    seen = []
    for k in range(10):
        q = np.array([k, -k], dtype=float) * 0.01
        seen.append(s(k * 1e-3, q, q * 10)[0][0])
    # the first sample is repeated until three periods have passed, then the sample of k - 3
    np.testing.assert_allclose(seen, [0.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06])


def test_same_time_returns_the_same_sample_and_an_earlier_time_restarts(two_link):
    s = Sensor(two_link, velocity_noise=0.1, delay_steps=1, seed=0)
    q, v = np.zeros(2), np.zeros(2)
    first = s(0.0, q, v)
    again = s(0.0, q, v)  # simulate() measures t = 0 twice (controller reset, first step)
    np.testing.assert_array_equal(first[1], again[1])
    s(1e-3, q + 1, v)
    s(2e-3, q + 2, v)
    restarted = s(0.0, q, v)  # a new run
    np.testing.assert_array_equal(restarted[1], first[1])


@pytest.mark.parametrize("kwargs", [dict(counts_per_rev=0), dict(velocity_noise=-0.1), dict(delay_steps=-1), dict(delay_steps=1.5)])
def test_invalid_sensor_parameters_are_refused(two_link, kwargs):
    with pytest.raises(ValueError):
        Sensor(two_link, **kwargs)


def test_scenario_sensors_section_feeds_the_controller_measurements_only():
    sc = _scenario(sensors={"encoder_counts": 1024, "velocity_noise": 0.05, "delay_steps": 2, "seed": 5})
    setup = build(sc)
    assert isinstance(setup.sensor, Sensor) and setup.sensor.delay_steps == 2
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    data = setup.robot.model.createData()

    def fn(t, state, ref):  # gravity compensation on the measured state, recording what it saw
        seen.append((state.q.copy(), state.v.copy()))
        return pin.computeGeneralizedGravity(setup.robot.model, data, state.q).copy()

    setup.controller = FunctionController(setup.robot, fn)
    result = run_setup(setup)
    res = 2 * np.pi / 1024
    q_seen = np.array([s[0] for s in seen])  # one per control step
    np.testing.assert_allclose(q_seen / res, np.round(q_seen / res), atol=1e-9)
    # two periods of delay: the controller at step k sees the quantised true q of step k - 2
    true_q = result.q
    quantised = res * np.round(true_q / res)
    np.testing.assert_allclose(q_seen[2:], quantised[:-2], atol=1e-12)
    np.testing.assert_allclose(q_seen[:2], quantised[[0, 0]], atol=1e-12)  # the first sample, repeated
    v_seen = np.array([s[1] for s in seen])
    noise = v_seen[2:] - result.v[:-2]
    assert 0.02 < noise.std() < 0.08
    # the same scenario, run again, gives the same measurements (seeded, reset between runs)
    seen.clear()
    run_setup(setup)
    np.testing.assert_array_equal(np.array([s[1] for s in seen]), v_seen)


def test_scenario_without_sensors_measures_exactly():
    assert build(_scenario()).sensor is None


@pytest.mark.parametrize("bad", [{"velocity_noise": -1.0}, {"delay_steps": -2}, {"encoder_counts": 0}, {"bogus": 1}])
def test_invalid_sensors_section_names_the_key(bad):
    with pytest.raises(ScenarioError, match="sensors"):
        _scenario(sensors=bad)
