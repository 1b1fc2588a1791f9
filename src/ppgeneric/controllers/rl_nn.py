"""RL-NN baseline: the identifier-critic-actor backstepping on the raw error, no envelope, no robust term."""

from __future__ import annotations

from dataclasses import replace

from ..model import Robot
from ..performance import Identity
from .registry import register
from .rl_ppftc import RLPPFTC, RLPPFTCGains, RLPPFTCParams, _family_kwargs, rl_ppftc_gains


class RLNN(RLPPFTC):
    """Optimised backstepping on the raw error (``z1 = e``, ``varpi = 1``, ``h = 0``).

    The paper's comparison [26] as a stand-in: RL-PPFTC's networks and laws
    with no prescribed-performance envelope (network input ``pi/2`` where
    RL-PPFTC feeds ``aleph``) and without the robust fault term.
    """

    name = "rl_nn"

    def __init__(self, robot: Robot, gains: RLPPFTCGains | None = None, **kw) -> None:
        kw.pop("transformation", None)
        for k in ("T_d", "aleph_inf", "kappa", "clamp_fraction"):
            kw.pop(k, None)
        g = replace(gains or RLPPFTCGains(), robust=False)
        super().__init__(robot, transformation=Identity(robot.nv), gains=g, **kw)


# --------------------------------------------------------------------------- registration


class RLNNParams(RLPPFTCParams):
    """RL-NN: the RL-PPFTC parameters (no envelope is used; a paper baseline: preset ``spec``)."""

    preset: str = "spec"


def _rl_nn(robot: Robot, p: RLNNParams, ctx: dict) -> RLNN:
    return RLNN(robot, gains=rl_ppftc_gains(p), **_family_kwargs(p, ctx))


register("rl_nn", RLNNParams, _rl_nn, "RL-NN: identifier-critic-actor backstepping on the raw error, no envelope, no robust term",
         display="RL-NN")
