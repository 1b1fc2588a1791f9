"""The controller interface (the nominal dynamics it uses live in :mod:`ppgeneric.dynamics`).

A controller knows only what a real one would: the nominal
:class:`~ppgeneric.model.Robot`, the measured state, the reference and its
own internal state. It never sees the true plant, the perturbation or the
fault schedule.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ..dynamics import NominalDynamics, State, is_flat, torque_limits  # noqa: F401  (re-exported: the controller API)
from ..model import Robot
from ..reference import RefSample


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
        self.torque_limit = torque_limits(robot, torque_limit)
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

    telemetry.records_nothing = True  # type: ignore[attr-defined]  # the loop skips the call for controllers that keep this one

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
