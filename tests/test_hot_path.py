"""Regression guards for the per-step hot path: Pinocchio calls per step and memory growth.

Not timed tests: they count work, so they fail when the hot path starts doing
more of it, whatever the machine's speed.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pinocchio as pin
import pytest

from conftest import count_pinocchio_calls
from ppgeneric.controllers import RLPPFTC, ComputedTorque
from ppgeneric.model import load_robot
from ppgeneric.reference import SinusoidReference
from ppgeneric.sim.loop import simulate
from ppgeneric.sim.plant import Perturbation, Plant

COUNTED = ("crba", "computeCoriolisMatrix", "computeGeneralizedGravity", "rnea", "nonLinearEffects", "aba",
           "integrate", "difference", "computeAllTerms", "forwardKinematics")


def _setup(name):
    robot = load_robot(name, None)
    lo, hi, b = robot.position_bounds()
    home_t = np.where(b, 0.5 * (np.where(b, lo, 0) + np.where(b, hi, 0)), 0.3)
    home = pin.integrate(robot.model, pin.neutral(robot.model), home_t)
    ref = SinusoidReference(robot.model, home, np.zeros(robot.nv), [[(0.05, 1.0, 0.0)] for _ in range(robot.nv)])
    return robot, ref


def _count_calls(monkeypatch, run):
    return count_pinocchio_calls(monkeypatch, COUNTED, run)[0]


@pytest.mark.parametrize("integrator, aba_per_step", [("rk4", 4), ("euler", 1)])
def test_pinocchio_calls_per_step_flat_arm(monkeypatch, integrator, aba_per_step):
    robot, ref = _setup("panda")
    plant = Plant(robot, Perturbation(random_size=0.1, seed=0))
    ctrl = RLPPFTC(robot)  # URDF torque limits: the braking limit needs crba + gravity
    steps = 200
    r0 = ref.sample(0.0)
    c = _count_calls(monkeypatch, lambda: simulate(plant, ctrl, ref, r0.q, r0.v, steps * 1e-3, integrator=integrator))
    per = {k: v / steps for k, v in c.items()}
    assert per.get("aba", 0) == aba_per_step
    assert per.get("rnea", 0) == 1  # the whole torque law is one RNEA
    assert per.get("crba", 0) <= 1 and per.get("computeGeneralizedGravity", 0) <= 1
    for never in ("computeCoriolisMatrix", "computeAllTerms", "forwardKinematics", "nonLinearEffects"):
        assert per.get(never, 0) == 0, never
    # revolute joints only: integrate and difference are plain additions
    assert per.get("integrate", 0) == 0 and per.get("difference", 0) == 0


def test_pinocchio_calls_per_step_continuous_joints(monkeypatch):
    robot, ref = _setup("kinova")  # nq != nv: the manifold operations are needed
    plant = Plant(robot)
    ctrl = ComputedTorque(robot)
    steps = 100
    r0 = ref.sample(0.0)
    c = _count_calls(monkeypatch, lambda: simulate(plant, ctrl, ref, r0.q, r0.v, steps * 1e-3))
    per = {k: v / steps for k, v in c.items()}
    assert per["aba"] == 4 and per["rnea"] == 1
    assert per["integrate"] == 5  # 4 RK4 stages + the reference's q_d
    assert per["difference"] == 2  # the controller's error + the recorded error


def test_recording_memory_is_proportional_to_what_is_stored():
    robot, ref = _setup("panda")

    def peak(steps):
        plant = Plant(robot)
        ctrl = RLPPFTC(robot)
        simulate(plant, ctrl, ref, ref.sample(0).q, ref.sample(0).v, 0.05)  # warm caches and kernels
        tracemalloc.start()
        res = simulate(plant, ctrl, ref, ref.sample(0).q, ref.sample(0).v, steps * 1e-3)
        _, p = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return p, sum(a.nbytes for a in res.arrays().values())

    p1, s1 = peak(1000)
    p2, s2 = peak(3000)
    extra = (p2 - p1) - (s2 - s1)
    # growth in peak memory is the growth of the recorded arrays, plus at most 20 % slack
    assert extra < 0.2 * (s2 - s1), (p1, p2, s1, s2)
