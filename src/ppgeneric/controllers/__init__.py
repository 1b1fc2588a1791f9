"""Controllers: one module per controller, all behind :class:`Controller`.

Importing this package registers the built-in controllers (each module calls
:func:`~ppgeneric.controllers.registry.register` for itself); the fault-accommodating
kinds (``*_fdi``, the labelled ORACLE) come with :mod:`.accommodated`.
"""

from . import accommodated  # noqa: F401  (registers rl_ppftc_fdi, rl_ppftc_oracle, ctc_fdi)
from . import task_reconfig  # noqa: F401  (registers task_reconfig, task_reconfig_oracle; after accommodated)
from .computed_torque import ComputedTorque
from .controller import Controller, NominalDynamics, State
from .ftc import FTC
from .pd_gravity import PDGravity
from .ppc import PPC
from .ppftc import PPFTC
from .registry import REGISTRY, ControllerSpec, Params, controller_names, register
from .rl_nn import RLNN
from .rl_ppftc import RLPPFTC, RLPPFTCGains

__all__ = ["FTC", "PPC", "PPFTC", "REGISTRY", "RLNN", "RLPPFTC", "ComputedTorque", "Controller", "ControllerSpec", "NominalDynamics",
           "PDGravity", "Params", "RLPPFTCGains", "State", "controller_names", "register"]
