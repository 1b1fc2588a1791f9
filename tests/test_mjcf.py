"""plant.xml (ppgeneric.sim.mjcf): MuJoCo's mass matrix and bias forces from the exported true plant equal Pinocchio's.

An independent engine as the truth: MuJoCo builds its own tree, composite
inertias and recursive Newton-Euler from the MJCF text alone. Skipped without
mujoco (the ``[mujoco]`` extra; the ``test`` extra installs it).
"""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from ppgeneric.drives import with_drives
from ppgeneric.model import load_robot, load_urdf
from ppgeneric.sim import Perturbation, Plant
from ppgeneric.sim.mjcf import mjcf_qpos
from ppgeneric.synthetic import random_chain

mujoco = pytest.importorskip("mujoco")


def _full_mass(m, d) -> np.ndarray:
    """MuJoCo's dense mass matrix (``mj_fullM`` takes ``(m, d, dst)`` from MuJoCo 4, ``(m, dst, qM)`` before)."""
    M = np.zeros((m.nv, m.nv))
    try:
        mujoco.mj_fullM(m, d, M)
    except TypeError:
        mujoco.mj_fullM(m, M, d.qM)
    return M


def _plant(robot):
    return Plant(with_drives(robot), Perturbation(random_size=0.2, seed=3))


@pytest.fixture(scope="module", params=["panda", "chain7", "kinova"])
def plant(request, tmp_path_factory):
    if request.param == "chain7":
        path = tmp_path_factory.mktemp("mjcf") / "chain7.urdf"
        path.write_text(random_chain(7, 11))
        return _plant(load_urdf(path))
    return _plant(load_robot(request.param, None))


def test_mass_matrix_and_bias_forces_equal_pinocchio(plant):
    m = mujoco.MjModel.from_xml_string(plant.mjcf())
    d = mujoco.MjData(m)
    assert m.nv == plant.model.nv
    np.testing.assert_allclose(m.dof_armature, plant.model.armature, rtol=0, atol=0)
    assert np.all(plant.model.armature > 0)
    np.testing.assert_allclose(m.dof_damping, plant.viscous, rtol=1e-15)
    np.testing.assert_allclose(m.dof_frictionloss, plant.coulomb, rtol=1e-15)
    rng = np.random.default_rng(7)
    pdata = plant.model.createData()
    for _ in range(6):
        q = pin.randomConfiguration(plant.model, -np.pi * np.ones(plant.model.nq), np.pi * np.ones(plant.model.nq)) \
            if plant.flat else pin.randomConfiguration(plant.model)
        v = rng.normal(size=plant.model.nv)
        d.qpos[:] = mjcf_qpos(plant.model, q)
        d.qvel[:] = v
        mujoco.mj_forward(m, d)
        M_mj = _full_mass(m, d)
        M = np.array(pin.crba(plant.model, pdata, q))
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(M_mj, M, rtol=0, atol=1e-9)
        np.testing.assert_allclose(d.qfrc_bias, pin.nonLinearEffects(plant.model, pdata, q, v), rtol=0, atol=1e-9)


def test_limits_and_gravity_are_the_plants(plant):
    m = mujoco.MjModel.from_xml_string(plant.mjcf())
    np.testing.assert_allclose(m.opt.gravity, plant.model.gravity.linear)
    limited = np.asarray(m.jnt_limited, dtype=bool)
    np.testing.assert_array_equal(np.flatnonzero(limited), np.sort(plant.stop_v))
    order = np.argsort(plant.stop_v)
    np.testing.assert_allclose(m.jnt_range[limited, 0], plant.stop_lower[order])
    np.testing.assert_allclose(m.jnt_range[limited, 1], plant.stop_upper[order])
    finite = np.isfinite(plant.torque_limit)
    np.testing.assert_allclose(m.actuator_ctrlrange[finite, 1], plant.torque_limit[finite])


def test_results_folder_keeps_the_replay_files(tmp_path):
    from pathlib import Path

    from ppgeneric.api import run

    REPO = Path(__file__).resolve().parents[1]
    out = tmp_path / "res"
    r = run(REPO / "scenarios" / "panda_nofault.toml", out=out, horizon=0.05, plots=False, html=False)
    for name in ("plant.urdf", "plant_drives.json", "plant.xml"):
        assert (out / name).is_file(), name
    info = json.loads((out / "plant_drives.json").read_text())
    arm = [info["joints"][j]["armature"] for j in r.setup.robot.joint_names]
    np.testing.assert_array_equal(arm, r.setup.plant.model.armature)
    m = mujoco.MjModel.from_xml_path(str(out / "plant.xml"))
    np.testing.assert_allclose(m.dof_armature, arm)
