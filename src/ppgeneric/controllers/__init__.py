"""Controllers: one module per controller, all behind :class:`Controller`."""

from .computed_torque import ComputedTorque
from .controller import Controller, NominalDynamics, State
from .pd_gravity import PDGravity
from .rl_ppftc import RLPPFTC, RLPPFTCGains

__all__ = ["ComputedTorque", "Controller", "NominalDynamics", "PDGravity", "RLPPFTC", "RLPPFTCGains", "State"]
