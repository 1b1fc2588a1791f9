"""Controllers: one module per controller, all behind :class:`Controller`."""

from .computed_torque import ComputedTorque
from .controller import Controller, NominalDynamics, State
from .pd_gravity import PDGravity

__all__ = ["ComputedTorque", "Controller", "NominalDynamics", "PDGravity", "State"]
