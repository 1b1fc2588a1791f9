"""PD with nominal gravity compensation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..model import Robot
from ..reference import RefSample
from .controller import Controller, State
from .registry import FloatOrList, Params, _arr, comparison_bandwidth, register


class PDGravity(Controller):
    """``u = -Kp e - Kd e' + G0(q)`` with ``Kp = omega^2 D``, ``Kd = 2 omega D``.

    ``D`` is the diagonal of ``M0`` at the home posture, so that ``omega``
    [rad/s] means what it means for :class:`ComputedTorque`. Decoupled: each
    joint's command depends only on its own error (plus gravity).

    Args:
        robot: nominal robot.
        omega: natural frequency [rad/s], scalar or per joint.
        home: posture at which ``D`` is taken (default: neutral).
    """

    name = "pdg"

    def __init__(self, robot: Robot, omega: float | np.ndarray = 10.0, home: np.ndarray | None = None, torque_limit=None) -> None:
        super().__init__(robot, torque_limit)
        omega = np.broadcast_to(np.asarray(omega, dtype=float), (self.n,)).copy()
        if np.any(omega <= 0):
            raise ValueError(f"PD+G: omega must be > 0 rad/s, got {omega}")
        q_home = pin.neutral(robot.model) if home is None else np.asarray(home, dtype=float)
        D = np.diag(self.dyn.mass(q_home)).copy()
        self.kp = omega**2 * D
        self.kd = 2.0 * omega * D

    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        e = self.dyn.error(state.q, ref.q)
        de = state.v - ref.v
        return -self.kp * e - self.kd * de + self.dyn.gravity(state.q)


# --------------------------------------------------------------------------- registration


class PDGParams(Params):
    """PD + gravity: ``omega`` [rad/s] (scalar or per joint); D from ``M0`` at the reference home."""

    omega: FloatOrList = 10.0


register("pdg", PDGParams, lambda r, p, ctx: PDGravity(r, _arr(p.omega), home=ctx.get("home"), torque_limit=ctx.get("torque_limit")),
         "PD with nominal gravity compensation", display="PD+G",
         robot_defaults=lambda robot, home: {"omega": comparison_bandwidth()})  # Kp = omega^2 M0_ii(home): docs/arms.md
