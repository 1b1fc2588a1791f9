"""Shared fixtures and helpers of the foundation's tests.

Robots from example-robot-data take about a second each to load, so they are
loaded once per session and every test gets its own copy (tests may change a
copy's gravity or armature freely). Helpers are plain functions and classes
imported with ``from conftest import ...``.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from ppgeneric.controllers.controller import Controller, State
from ppgeneric.model import Robot, load_robot
from ppgeneric.reference import RefSample

REPO = Path(__file__).resolve().parents[1]
TWO_LINK_URDF = REPO / "urdf" / "two_link.urdf"
SCENARIOS = REPO / "scenarios"

#: The paper's Table II [kg, kg m^2, m] and gravity [m/s^2].
TABLE_II = dict(m1=1.8, m2=1.6, J1=0.6, J2=0.8, L1=1.7, L2=1.5, Lc1=1.2, Lc2=0.8, g=9.8)

PANDA_FINGERS = ["panda_finger_joint1", "panda_finger_joint2"]


# ---------------------------------------------------------------------------
# Robots
# ---------------------------------------------------------------------------


@pytest.fixture
def two_link() -> Robot:
    """The paper's two-link arm (Table II) with g = 9.8 m/s^2, freshly loaded."""
    return load_robot(TWO_LINK_URDF, gravity=TABLE_II["g"])


@pytest.fixture(scope="session")
def _panda() -> Robot:
    return load_robot("panda", locked_joints=PANDA_FINGERS)


@pytest.fixture(scope="session")
def _ur5() -> Robot:
    return load_robot("ur5")


@pytest.fixture(scope="session")
def _kinova() -> Robot:
    return load_robot("kinova")


@pytest.fixture
def panda(_panda: Robot) -> Robot:
    """Franka Panda, fingers locked (7 arm joints); a copy per test."""
    return _panda.copy()


@pytest.fixture
def ur5(_ur5: Robot) -> Robot:
    """UR5 (6 joints); a copy per test."""
    return _ur5.copy()


@pytest.fixture
def kinova(_kinova: Robot) -> Robot:
    """Kinova Jaco j2s6s200: three continuous joints, nq = 9, nv = 6; a copy per test."""
    return _kinova.copy()


@pytest.fixture
def rng() -> np.random.Generator:
    """Seeded randomness: every test sees the same draws on every run."""
    return np.random.default_rng(20240611)


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------


def count_pinocchio_calls(monkeypatch, names, run) -> tuple[Counter, object]:
    """Run ``run()`` with each of Pinocchio's functions ``names`` counted: the counts by name and what ``run``
    returned (the test's monkeypatches are undone after it)."""
    counts: Counter = Counter()
    for name in names:
        orig = getattr(pin, name)

        def wrapper(*a, _orig=orig, _name=name, **k):
            counts[_name] += 1
            return _orig(*a, **k)

        monkeypatch.setattr(pin, name, wrapper)
    try:
        result = run()
    finally:
        monkeypatch.undo()
    return counts, result


def random_configuration(model: pin.Model, rng: np.random.Generator, spread: float = np.pi) -> np.ndarray:
    """A configuration (nq) from a seeded tangent offset about neutral.

    Joints with finite limits narrower than 2 pi are drawn inside them;
    others (continuous joints, placeholder limits) get ``±spread``. Works for
    ``nq != nv`` since it goes through ``pin.integrate``.
    """
    q0 = pin.neutral(model)
    delta = np.empty(model.nv)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        lo = model.lowerPositionLimit[jm.idx_q]
        hi = model.upperPositionLimit[jm.idx_q]
        if jm.nq == jm.nv == 1 and np.isfinite(lo) and np.isfinite(hi) and 0 < hi - lo < 2 * np.pi:
            q0[jm.idx_q] = 0.0
            delta[jm.idx_v] = rng.uniform(lo, hi)
        else:
            delta[jm.idx_v : jm.idx_v + jm.nv] = rng.uniform(-spread, spread, size=jm.nv)
    return pin.integrate(model, q0, delta)


def symmetric_mass(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """``M(q)`` from ``crba`` (which fills the upper triangle only), symmetrised."""
    M = pin.crba(model, data, q)
    return np.triu(M) + np.triu(M, 1).T


def simulate_free(plant, q: np.ndarray, v: np.ndarray, dt: float, horizon: float, integrator: str = "rk4"):
    """Integrate the plant with zero actuator torque; returns final (q, v) and the energy at every step."""
    steps = int(round(horizon / dt))
    tau = np.zeros(plant.n)
    energy = np.empty(steps + 1)
    energy[0] = plant.energy(q, v)
    for k in range(steps):
        q, v = plant.step(k * dt, q, v, tau, dt, integrator)
        energy[k + 1] = plant.energy(q, v)
    return q, v, energy


class FunctionController(Controller):
    """A controller whose command is ``fn(t, state, ref)``; counts its calls."""

    name = "function"

    def __init__(self, robot: Robot, fn) -> None:
        super().__init__(robot)
        self.fn = fn
        self.calls: list[float] = []

    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        self.calls.append(t)
        return np.asarray(self.fn(t, state, ref), dtype=float)
