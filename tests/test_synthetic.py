"""Seeded random serial chains (ppgeneric.synthetic.random_chain): they load, are physically valid, reproducible."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from ppgeneric.model import load_urdf
from ppgeneric.sim.plant import check_inertia
from ppgeneric.synthetic import random_chain, write_random_chain


@pytest.mark.parametrize("n", [1, 3, 6, 10, 20])
def test_random_chain_loads_with_n_revolute_joints_and_valid_inertias(tmp_path, n):
    path = write_random_chain(tmp_path / f"c{n}.urdf", n, seed=7)
    robot = load_urdf(path)
    assert robot.nq == robot.nv == n
    assert robot.is_revolute().all()
    model = robot.model
    for j in range(1, model.njoints):
        inert = model.inertias[j]
        check_inertia(f"link{j}", inert.mass, inert.inertia)  # raises on an invalid inertia
    lower, upper, bounded = robot.position_bounds()
    assert bounded.all() and np.all(lower < -1.9) and np.all(upper > 1.9)
    assert np.all(robot.velocity_limit > 0)
    # M is symmetric positive definite at random configurations
    data = model.createData()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(lower, upper)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("n", [3, 10])
def test_effort_limits_are_generous_against_gravity_everywhere(tmp_path, n):
    """Gravity never uses more than 1/effort_margin (here 1/3) of an effort limit, over random configurations."""
    robot = load_urdf(write_random_chain(tmp_path / "c.urdf", n, seed=3))
    model, data = robot.model, robot.model.createData()
    lower, upper, _ = robot.position_bounds()
    rng = np.random.default_rng(1)
    worst = max(np.max(np.abs(pin.computeGeneralizedGravity(model, data, rng.uniform(lower, upper))) / robot.effort_limit) for _ in range(200))
    assert worst <= 1.0 / 3.0 + 1e-9


def test_same_seed_same_chain_other_seed_other_chain():
    assert random_chain(6, 11) == random_chain(6, 11)
    assert random_chain(6, 11) != random_chain(6, 12)
    assert random_chain(4, 0, name="arm") != random_chain(4, 0)  # the name is part of the text


def test_axes_alternate_yaw_then_pitch_and_roll():
    text = random_chain(5, 0)
    axes = [line.split('axis xyz="')[1].split('"')[0] for line in text.splitlines() if "axis xyz" in line]
    assert axes == ["0 0 1", "0 1 0", "1 0 0", "0 1 0", "1 0 0"]


def test_bad_size_is_refused():
    with pytest.raises(ValueError, match="n_links"):
        random_chain(0, 0)
