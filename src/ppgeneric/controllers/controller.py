"""The controller interface and the nominal dynamics every model-based controller uses.

A controller knows only what a real one would: the nominal
:class:`~ppgeneric.model.Robot`, the measured state, the reference and its
own internal state. It never sees the true plant, the perturbation or the
fault schedule.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from ..model import Robot
from ..reference import RefSample


class State(NamedTuple):
    """Measured state: configuration ``q`` (nq) [rad or m] and velocity ``v`` (nv) [rad/s or m/s]."""

    q: np.ndarray
    v: np.ndarray


def is_flat(model: pin.Model) -> bool:
    """True when every joint is 1-dof revolute or prismatic (``nq == nv``, neutral 0).

    Then ``pin.difference(a, b) == b - a`` and ``pin.integrate(q, d) == q + d``
    exactly, so the hot paths can skip the calls (checked in the tests).
    """
    if model.nq != model.nv:
        return False
    for j in range(1, model.njoints):
        name = model.joints[j].shortname()
        if model.joints[j].nq != 1 or not any(k in name for k in ("RevoluteUnaligned", "RX", "RY", "RZ", "PX", "PY", "PZ", "PrismaticUnaligned")):
            return False
    return bool(np.all(pin.neutral(model) == 0.0))


class NominalDynamics:
    """``M0, C0, G0`` of the nominal model through Pinocchio, with its data reused.

    Every method evaluates one Pinocchio algorithm on the nominal model; none
    allocates a new ``Data``.
    """

    def __init__(self, robot: Robot) -> None:
        self.model = robot.model
        self.data = self.model.createData()
        self.neutral = pin.neutral(self.model)
        #: every joint is a 1-dof revolute or prismatic joint with nq == nv and a zero
        #: neutral configuration: then difference(a, b) = b - a and integrate(q, d) = q + d
        self.flat = is_flat(self.model)

    def mass(self, q: np.ndarray) -> np.ndarray:
        """``M0(q)`` (nv, nv), symmetrised (``crba`` fills the upper triangle)."""
        pin.crba(self.model, self.data, q)
        M = self.data.M
        return np.triu(M) + np.triu(M, 1).T

    def mass_diagonal(self, q: np.ndarray) -> np.ndarray:
        """Diagonal of ``M0(q)`` (nv,) [kg m^2 or kg]."""
        pin.crba(self.model, self.data, q)
        return self.data.M.diagonal().copy()

    def coriolis(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``C0(q, v)`` (nv, nv) with ``M0' = C0 + C0^T``."""
        return pin.computeCoriolisMatrix(self.model, self.data, q, v).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """``G0(q)`` (nv,) [N m]."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def nonlinear(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``C0(q, v) v + G0(q)`` (nv,) [N m] by RNEA."""
        return pin.nonLinearEffects(self.model, self.data, q, v).copy()

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``M0 a + C0 v + G0`` (nv,) [N m] by RNEA."""
        return pin.rnea(self.model, self.data, q, v, a).copy()

    def error(self, q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        """Tangent position error ``q - q_ref`` (``pin.difference``)."""
        if self.flat:
            return q - q_ref
        return pin.difference(self.model, q_ref, q)

    def tangent(self, q: np.ndarray) -> np.ndarray:
        """Tangent coordinates of ``q`` about the neutral configuration (joint angles)."""
        if self.flat:
            return q
        return pin.difference(self.model, self.neutral, q)


class Controller(ABC):
    """Base class: computes a torque command from ``(t, state, reference)``.

    Subclasses implement :meth:`compute`; they may override :meth:`reset`,
    :meth:`telemetry` (signals recorded at every control step, fixed keys and
    shapes) and :meth:`report` (a run summary for ``metrics.json``).

    Args:
        robot: the nominal robot (the only model a controller may use).
        torque_limit: the actuator limits the controller is told [N m]
            (default: the URDF's effort limits; missing ones are infinite).
    """

    #: Short name used in scenario files and reports.
    name: str = "controller"

    def __init__(self, robot: Robot, torque_limit: np.ndarray | float | None = None) -> None:
        self.robot = robot
        self.n = robot.nv
        self.dyn = NominalDynamics(robot)
        if torque_limit is None:
            lim = robot.effort_limit.copy()
            lim[(lim <= 0) | ~np.isfinite(lim)] = np.inf
        else:
            lim = np.broadcast_to(np.asarray(torque_limit, dtype=float), (self.n,)).copy()
        self.torque_limit = lim
        self.dt = 1e-3

    def reset(self, t0: float, state: State, dt: float) -> None:
        """Start a run at ``t0`` from ``state``; ``dt`` is the control period [s]."""
        self.dt = float(dt)

    @abstractmethod
    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        """Torque command ``u`` (nv,) [N m] at time ``t`` [s]."""

    def telemetry(self) -> dict[str, np.ndarray]:
        """Signals of the last :meth:`compute` to record (arrays of fixed shape)."""
        return {}

    #: row of the handed telemetry buffers that the next :meth:`compute` writes (set by the loop)
    telemetry_row: int = 0

    def telemetry_layout(self) -> dict[str, tuple[int, ...]] | None:
        """Names and per-sample shapes of the telemetry, if the controller writes it into handed buffers.

        ``None`` (the default): the loop copies :meth:`telemetry`'s dict at every step instead.
        """
        return None

    def bind_telemetry(self, buffers: dict[str, np.ndarray] | None) -> None:
        """Buffers ``(K, *shape)`` per :meth:`telemetry_layout` entry; each :meth:`compute` fills row
        :attr:`telemetry_row`. ``None`` detaches them (the end of a run)."""

    def report(self) -> dict:
        """Summary of the run for ``metrics.json``."""
        return {}

    def set_effectiveness(self, xi_hat: np.ndarray) -> None:
        """Belief in actuator effectiveness (from a fault estimator); ignored by default."""
