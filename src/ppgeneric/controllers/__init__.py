"""Controllers: one module per controller, all behind :class:`Controller`."""

from .computed_torque import ComputedTorque
from .controller import Controller, NominalDynamics, State
from .ftc import FTC
from .pd_gravity import PDGravity
from .ppc import PPC
from .ppftc import PPFTC
from .rl_nn import RLNN
from .rl_ppftc import RLPPFTC, RLPPFTCGains

__all__ = ["FTC", "PPC", "PPFTC", "RLNN", "RLPPFTC", "ComputedTorque", "Controller", "NominalDynamics", "PDGravity", "RLPPFTCGains", "State"]
