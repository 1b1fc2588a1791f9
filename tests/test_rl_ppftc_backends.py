"""The compiled (numba) RL-PPFTC step agrees with the pure-numpy reference implementation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from ppgeneric.controllers import RLPPFTC, RLPPFTCGains
from ppgeneric.model import load_robot
from ppgeneric.reference import SinusoidReference, paper_reference
from ppgeneric.sim.disturbances import PaperDisturbance
from ppgeneric.sim.faults import Fault, FaultSchedule
from ppgeneric.sim.loop import simulate
from ppgeneric.sim.plant import Perturbation, Plant

OPTIONS = [
    ({}, np.inf),
    ({}, 200.0),
    (dict(robust_fn="sign", robust_gain="scalar", velocity_saturation=False, anti_windup=False, braking_limit=False), np.inf),
    (dict(command_filter=0.01, exact_feedforward=True), 200.0),
    (dict(actor_critic=False, robust=False), 200.0),
    (dict(torque_scaling=True), 150.0),
]


def _pair(robot, plant_factory, ref, q0, v0, horizon, gains, lim, **kw):
    out = {}
    for backend in ("numpy", "numba"):
        ctrl = RLPPFTC(robot, gains=RLPPFTCGains(**gains), torque_limit=lim, backend=backend, **kw)
        assert ctrl.backend == backend
        out[backend] = (simulate(plant_factory(), ctrl, ref, q0, v0, horizon), ctrl.report())
    return out


@pytest.mark.parametrize("gains, lim", OPTIONS)
def test_backends_agree_on_the_paper_arm_under_faults(two_link, gains, lim):
    def plant():
        faults = FaultSchedule(2, [Fault(0, "loe", 0.3, effectiveness=0.7), Fault(1, "stuck", 0.5, value=2.0)])
        return Plant(two_link, Perturbation(random_size=0.2, seed=1), PaperDisturbance(), faults, torque_limit=lim)

    out = _pair(two_link, plant, paper_reference(two_link.model), np.array([-1.3, 0.7]), np.zeros(2), 1.5, gains, lim, clamp_fraction=0.8)
    a, b = out["numpy"][0], out["numba"][0]
    assert len(a.t) == len(b.t) == 1500
    scale = np.max(np.abs(a.commanded_torque))
    assert np.max(np.abs(a.commanded_torque - b.commanded_torque)) <= 1e-9 * scale
    assert np.max(np.abs(a.q - b.q)) < 1e-10
    for key in ("z1", "z2", "alpha", "weight_norms", "robust_gain", "index1", "index2"):
        assert np.allclose(a.signals[key], b.signals[key], rtol=1e-9, atol=1e-12), key
    ra, rb = out["numpy"][1], out["numba"][1]
    assert ra["saturation"] == rb["saturation"]
    assert ra["envelope"]["clamped_samples"] == rb["envelope"]["clamped_samples"]
    assert ra["envelope"]["violations"] == rb["envelope"]["violations"]


def test_backends_agree_on_panda():
    robot = load_robot("panda", None)
    lo, hi, bnd = robot.position_bounds()
    home = np.where(bnd, 0.5 * (np.where(bnd, lo, 0) + np.where(bnd, hi, 0)), 0.0)
    ref = SinusoidReference(robot.model, home, np.zeros(7), [[(0.1, 1.0 + 0.2 * i, 0.0)] for i in range(7)])
    out = _pair(robot, lambda: Plant(robot, Perturbation(random_size=0.1, seed=3)), ref, ref.sample(0).q + 0.05, ref.sample(0).v, 0.5, {}, None)
    a, b = out["numpy"][0], out["numba"][0]
    assert np.max(np.abs(a.commanded_torque - b.commanded_torque)) <= 1e-9 * np.max(np.abs(a.commanded_torque))


def test_auto_backend_compiles_the_three_transformations_and_refuses_others(two_link):
    """PPFTC's funnel and RL-NN's identity are compiled too (issue 13); any other transformation runs in numpy."""
    from ppgeneric.controllers import PPFTC, RLNN
    from ppgeneric.performance import PredefinedTimeTan

    class Custom(PredefinedTimeTan.__mro__[1]):  # a Transformation the kernels do not know
        clamp_fraction = 0.9

    assert RLPPFTC(two_link).backend == "numba"
    assert PPFTC(two_link).backend == "numba"
    assert RLNN(two_link).backend == "numba"
    assert RLPPFTC(two_link, transformation=Custom()).backend == "numpy"
    with pytest.raises(ValueError, match="numba"):
        RLPPFTC(two_link, transformation=Custom(), backend="numba")
    _ = pin  # noqa: F841


@pytest.mark.parametrize("kind", ["ppftc", "rl_nn"])
def test_baseline_backends_agree_on_the_paper_arm_under_faults(two_link, kind):
    from ppgeneric.controllers import PPFTC, RLNN

    cls = PPFTC if kind == "ppftc" else RLNN
    runs = {}
    for backend in ("numpy", "numba"):
        faults = FaultSchedule(2, [Fault(0, "loe", 0.3, effectiveness=0.7), Fault(1, "stuck", 0.5, value=2.0)])
        plant = Plant(two_link, Perturbation(random_size=0.2, seed=1), PaperDisturbance(), faults, torque_limit=200.0)
        ctrl = cls(two_link, torque_limit=200.0, backend=backend)
        assert ctrl.backend == backend
        runs[backend] = (simulate(plant, ctrl, paper_reference(two_link.model), np.array([-1.3, 0.7]), np.zeros(2), 1.5), ctrl.report())
    a, b = runs["numpy"][0], runs["numba"][0]
    assert len(a.t) == len(b.t) == 1500
    assert np.max(np.abs(a.commanded_torque - b.commanded_torque)) <= 1e-9 * np.max(np.abs(a.commanded_torque))
    assert np.max(np.abs(a.q - b.q)) < 1e-10
    for key in ("z1", "z2", "alpha", "envelope", "weight_norms", "robust_gain", "clamped"):
        assert np.allclose(a.signals[key], b.signals[key], rtol=1e-9, atol=1e-12, equal_nan=True), key
    ra, rb = runs["numpy"][1]["envelope"], runs["numba"][1]["envelope"]
    assert ra["violations"] == rb["violations"] and ra["clamped_samples"] == rb["clamped_samples"]
    for ea, eb in zip(ra["episodes"], rb["episodes"]):
        assert ea["joint"] == eb["joint"] and ea["t_start"] == eb["t_start"] and ea["t_end"] == eb["t_end"]
        assert ea["max_ratio"] == pytest.approx(eb["max_ratio"], rel=1e-9)
    assert runs["numpy"][1]["saturation"] == runs["numba"][1]["saturation"]
