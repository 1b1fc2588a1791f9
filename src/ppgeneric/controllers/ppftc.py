"""PPFTC baseline: the classic exponential funnel with a log transformation, identifiers and the robust fault term."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import ScenarioError
from ..model import Robot
from ..performance import ExponentialFunnel
from ..reference import RefSample
from .controller import State
from .registry import FloatOrList, _arr, register
from .rl_ppftc import RLPPFTC, RLPPFTCGains, RLPPFTCParams, _envelope, _family_kwargs, rl_ppftc_gains

#: The paper's PPFTC gains (k1, k2, mu); mu has no effect without the actor-critic.
PPFTC_GAINS = dict(k1=70.0, k2=40.0, mu=7.1)


class PPFTC(RLPPFTC):
    """Funnel-based prescribed-performance fault-tolerant control (Bechlioulis-Rovithakis funnel).

    ``rho(t) = (rho0 - rho_inf) exp(-rate t) + rho_inf`` with ``rho0 = 2.1``,
    ``rate = 3.9`` (the paper's printed values) and ``rho_inf = tan(aleph_inf)``
    (the same steady bound as RL-PPFTC, for a fair comparison); identifiers and
    the robust fault term of RL-PPFTC, no actor-critic. Unlike the
    predefined-time design it needs ``|e(0)| < rho0``: it refuses to start
    otherwise (``ValueError`` naming the joint, at the first step). A stand-in for the cited
    design, not a copy of it.
    """

    name = "ppftc"

    def __init__(
        self,
        robot: Robot,
        gains: RLPPFTCGains | None = None,
        rho0: float | np.ndarray = 2.1,
        rate: float = 3.9,
        aleph_inf: float | np.ndarray = 0.78,
        clamp_fraction: float = 0.9,
        **kw,
    ) -> None:
        g = replace(gains or RLPPFTCGains(**PPFTC_GAINS), actor_critic=False, robust=True)
        funnel = ExponentialFunnel(robot.nv, rho0, np.tan(np.asarray(aleph_inf, dtype=float)), rate, clamp_fraction)
        super().__init__(robot, transformation=funnel, gains=g, **kw)
        self._started = False

    def reset(self, t0: float, state: State, dt: float) -> None:
        super().reset(t0, state, dt)
        self._started = False

    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        if not self._started:
            self._started = True
            e0 = self.dyn.error(state.q, ref.q)
            rho0 = self.transformation.rho0
            bad = np.flatnonzero(np.abs(e0) >= rho0)
            if bad.size:
                names = self.robot.joint_names
                what = ", ".join(f"joint {names[i]!r}: |e(0)| = {abs(e0[i]):.3g} rad >= rho0 = {rho0[i]:.3g} rad" for i in bad)
                raise ScenarioError(f"PPFTC refuses to start: the initial error is outside its funnel ({what}); "
                                 "the classic funnel needs |e(0)| < rho0 (the predefined-time envelope of RL-PPFTC has no such limit)")
        return super().compute(t, state, ref)


# --------------------------------------------------------------------------- registration


class PPFTCParams(RLPPFTCParams):
    """PPFTC: the RL-PPFTC parameters plus the funnel's ``rho0`` and ``rate`` (a paper baseline: preset ``spec``)."""

    preset: str = "spec"
    rho0: FloatOrList = 2.1
    rate: float = 3.9


def _ppftc(robot: Robot, p: PPFTCParams, ctx: dict) -> PPFTC:
    a, c = _envelope(p)
    return PPFTC(robot, gains=rl_ppftc_gains(p, **PPFTC_GAINS), rho0=_arr(p.rho0), rate=p.rate, aleph_inf=_arr(a),
                 clamp_fraction=c, **_family_kwargs(p, ctx))


register("ppftc", PPFTCParams, _ppftc, "PPFTC: classic exponential funnel + identifiers + robust fault term, no actor-critic",
         display="PPFTC")
