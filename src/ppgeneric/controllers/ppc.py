"""PPC baseline: the predefined-time envelope with identifiers, no actor-critic, no robust fault term."""

from __future__ import annotations

from dataclasses import replace

from ..model import Robot
from .registry import register
from .rl_ppftc import (
    RLPPFTC,
    ROBOT_DEFAULTS,
    RLPPFTCGains,
    RLPPFTCParams,
    _envelope_kwargs,
    _family_kwargs,
    rl_ppftc_gains,
)


class PPC(RLPPFTC):
    """Prescribed-performance control: RL-PPFTC with the actor-critic and the robust term off.

    A stand-in for the paper's PPC comparison (which it only cites): same
    envelope, transformation and identifiers as RL-PPFTC, paper gains
    ``k1 = 30, k2 = 20``. It is not the cited paper's exact design.
    """

    name = "ppc"

    def __init__(self, robot: Robot, gains: RLPPFTCGains | None = None, **kw) -> None:
        g = replace(gains or RLPPFTCGains(), actor_critic=False, robust=False)
        super().__init__(robot, gains=g, **kw)


# --------------------------------------------------------------------------- registration


def _ppc(robot: Robot, p: RLPPFTCParams, ctx: dict) -> PPC:
    return PPC(robot, gains=rl_ppftc_gains(p), **_envelope_kwargs(p, ctx), **_family_kwargs(p, ctx))


register("ppc", RLPPFTCParams, _ppc, "PPC: predefined-time envelope + identifiers, no actor-critic, no robust fault term",
         display="PPC", robot_defaults=ROBOT_DEFAULTS)
