"""Computed torque with the nominal model: what a robotics engineer tries first."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..model import Robot
from ..reference import RefSample
from .controller import Controller, NominalDynamics, State
from .registry import FloatOrList, Params, _arr, comparison_bandwidth, register

try:  # optional: the numpy expression is the reference
    from ._ctc_kernels import desired_acceleration as _desired
except ImportError:  # pragma: no cover - numba missing
    _desired = None


class ComputedTorque(Controller):
    """``u = M0 (a_d - Kd e' - Kp e) + C0 v + G0`` with ``Kp = omega^2``, ``Kd = 2 omega``.

    Critically damped error dynamics of natural frequency ``omega`` [rad/s] on
    the nominal model; evaluated as one RNEA. It has no robustness of its own:
    model error and faults enter the error dynamics directly.

    Args:
        robot: nominal robot.
        omega: closed-loop natural frequency [rad/s], scalar or per joint.
    """

    name = "ctc"

    def __init__(self, robot: Robot, omega: float | np.ndarray = 10.0, torque_limit=None) -> None:
        super().__init__(robot, torque_limit)
        omega = np.broadcast_to(np.asarray(omega, dtype=float), (self.n,)).copy()
        if np.any(omega <= 0):
            raise ValueError(f"computed torque: omega must be > 0 rad/s, got {omega}")
        self.kp = omega**2
        self.kd = 2.0 * omega
        self._a_star = np.zeros(self.n)

    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        dyn = self.dyn
        if _desired is not None and dyn.flat and type(dyn) is NominalDynamics:
            a_star = self._a_star
            _desired(state.q, state.v, ref.q, ref.v, ref.a, self.kp, self.kd, a_star)
            return pin.rnea(dyn.model, dyn.data, state.q, state.v, a_star)  # a new array
        e = self.dyn.error(state.q, ref.q)
        de = state.v - ref.v
        a_star = ref.a - self.kd * de - self.kp * e
        return self.dyn.inverse_dynamics(state.q, state.v, a_star)


# --------------------------------------------------------------------------- registration


class CTCParams(Params):
    """Computed torque: ``omega`` [rad/s] (scalar or per joint)."""

    omega: FloatOrList = 10.0


register("ctc", CTCParams, lambda r, p, ctx: ComputedTorque(r, _arr(p.omega), torque_limit=ctx.get("torque_limit")),
         "computed torque with the nominal model", display="CTC",
         robot_defaults=lambda robot, home: {"omega": comparison_bandwidth()})  # docs/arms.md
