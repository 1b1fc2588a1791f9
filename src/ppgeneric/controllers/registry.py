"""Controllers by name, for scenario files: each with a validated parameter model.

A controller author adds a module to ``controllers/`` and one :func:`register`
call here; the scenario format, the CLI and the study pick it up.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..model import Robot
from .computed_torque import ComputedTorque
from .controller import Controller
from .ftc import FTC
from .pd_gravity import PDGravity
from .ppc import PPC
from .ppftc import PPFTC, PPFTC_GAINS
from .rl_nn import RLNN
from .rl_ppftc import PAPER_SWITCHES, SPEC_SWITCHES, RLPPFTC, RLPPFTCGains


class _Params(BaseModel):
    model_config = ConfigDict(extra="forbid")


FloatOrList = float | list[float]


class CTCParams(_Params):
    """Computed torque: ``omega`` [rad/s] (scalar or per joint)."""

    omega: FloatOrList = 10.0


class PDGParams(_Params):
    """PD + gravity: ``omega`` [rad/s] (scalar or per joint); D from ``M0`` at the reference home."""

    omega: FloatOrList = 10.0


_GAIN_FIELDS = {f.name for f in fields(RLPPFTCGains)}


class FTCParams(_Params):
    """Fixed-time sliding mode: surface slope, reaching gains and exponents, adaptive gain."""

    lam: float = 10.0
    c1: float = 5.0
    c2: float = 5.0
    p: float = 0.5
    q: float = 1.5
    gamma: float = 5.0
    sigma: float = 0.1
    epsilon: float = 0.05


#: Envelope defaults per preset: ``aleph_inf`` [rad] and ``clamp_fraction``. ``"default"`` is the
#: one set that holds on every arm (docs/arms.md): a steady envelope of tan(0.2) = 0.2 rad, the
#: envelope restarted where the error reaches 70 % of it; ``"spec"`` and ``"paper"``: the paper's
#: tan(0.78) = 0.99 rad, clamped at 90 %.
PRESET_ENVELOPE = {"default": (0.2, 0.7), "spec": (0.78, 0.9), "paper": (0.78, 0.9)}


class RLPPFTCParams(_Params):
    """RL-PPFTC: envelope, presets, gains (any field of :class:`RLPPFTCGains`).

    ``preset``: ``"default"`` (:class:`RLPPFTCGains` as defined, the envelope of
    :data:`PRESET_ENVELOPE`), ``"spec"`` (the spec's choices: clamped error, no
    torque scaling) or ``"paper"`` (the paper's: also scalar ``sign`` robust
    term, no saturation handling). Unset ``aleph_inf`` / ``clamp_fraction``
    come from the preset.
    """

    preset: str = "default"
    T_d: float | None = Field(default=None, description="prescribed time [s]; default the scenario's T_d")
    aleph_inf: FloatOrList | None = None
    kappa: float = 2.0
    clamp_fraction: float | None = None
    effectiveness_belief: FloatOrList | None = None
    xi_min: float = 0.05
    velocity_limit: FloatOrList | None = None
    gains: dict[str, Any] = Field(default_factory=dict)

    @field_validator("preset")
    @classmethod
    def _preset(cls, v: str) -> str:
        if v not in PRESET_ENVELOPE:
            raise ValueError(f"preset must be one of {', '.join(PRESET_ENVELOPE)}, got {v!r}")
        return v

    @field_validator("gains")
    @classmethod
    def _gains(cls, v: dict) -> dict:
        unknown = sorted(set(v) - _GAIN_FIELDS)
        if unknown:
            raise ValueError(f"unknown gain(s) {unknown}; valid gains: {', '.join(sorted(_GAIN_FIELDS))}")
        types = {f.name: f.type for f in fields(RLPPFTCGains)}
        for name, val in v.items():
            want = types[name] if isinstance(types[name], str) else types[name].__name__
            if want == "bool":
                ok = isinstance(val, bool)
            elif want == "str":
                ok = isinstance(val, str)
            elif want == "int":
                ok = isinstance(val, int) and not isinstance(val, bool)
            else:
                ok = isinstance(val, (int, float)) and not isinstance(val, bool)
            if not ok:
                raise ValueError(f"gain {name!r} must be a {want}, got {val!r}")
        try:
            RLPPFTCGains(**v)
        except ValueError as e:
            raise ValueError(str(e)) from None
        return v


@dataclass
class ControllerSpec:
    """A registered controller: its parameter model and a factory."""

    name: str
    params: type[_Params]
    factory: Callable[[Robot, Any, dict], Controller]
    description: str


REGISTRY: dict[str, ControllerSpec] = {}


def register(name: str, params: type[_Params], factory: Callable[[Robot, Any, dict], Controller], description: str) -> None:
    REGISTRY[name] = ControllerSpec(name, params, factory, description)


def _arr(x):
    return None if x is None else np.asarray(x, dtype=float)


def rl_ppftc_gains(p: RLPPFTCParams, **overrides: Any) -> RLPPFTCGains:
    base = dict(PAPER_SWITCHES) if p.preset == "paper" else dict(SPEC_SWITCHES) if p.preset == "spec" else {}
    base.update(overrides)
    base.update(p.gains)
    return RLPPFTCGains(**base)


class PPFTCParams(RLPPFTCParams):
    """PPFTC: the RL-PPFTC parameters plus the funnel's ``rho0`` and ``rate`` (a paper baseline: preset ``spec``)."""

    preset: str = "spec"
    rho0: FloatOrList = 2.1
    rate: float = 3.9


class RLNNParams(RLPPFTCParams):
    """RL-NN: the RL-PPFTC parameters (no envelope is used; a paper baseline: preset ``spec``)."""

    preset: str = "spec"


def _family_kwargs(p: RLPPFTCParams, ctx: dict) -> dict:
    return dict(
        effectiveness_belief=_arr(p.effectiveness_belief),
        xi_min=p.xi_min,
        velocity_limit=_arr(p.velocity_limit),
        torque_limit=ctx.get("torque_limit"),
    )


def _envelope(p: RLPPFTCParams) -> tuple:
    a, c = PRESET_ENVELOPE[p.preset]
    return (a if p.aleph_inf is None else p.aleph_inf), (c if p.clamp_fraction is None else p.clamp_fraction)


def _envelope_kwargs(p: RLPPFTCParams, ctx: dict) -> dict:
    a, c = _envelope(p)
    return dict(T_d=p.T_d if p.T_d is not None else ctx["T_d"], aleph_inf=_arr(a), kappa=p.kappa, clamp_fraction=c)


def _rl_ppftc(robot: Robot, p: RLPPFTCParams, ctx: dict) -> Controller:
    return RLPPFTC(robot, gains=rl_ppftc_gains(p), **_envelope_kwargs(p, ctx), **_family_kwargs(p, ctx))


def _ppc(robot: Robot, p: RLPPFTCParams, ctx: dict) -> Controller:
    return PPC(robot, gains=rl_ppftc_gains(p), **_envelope_kwargs(p, ctx), **_family_kwargs(p, ctx))


def _ppftc(robot: Robot, p: PPFTCParams, ctx: dict) -> Controller:
    a, c = _envelope(p)
    return PPFTC(robot, gains=rl_ppftc_gains(p, **PPFTC_GAINS), rho0=_arr(p.rho0), rate=p.rate, aleph_inf=_arr(a),
                 clamp_fraction=c, **_family_kwargs(p, ctx))


def _rl_nn(robot: Robot, p: RLPPFTCParams, ctx: dict) -> Controller:
    return RLNN(robot, gains=rl_ppftc_gains(p), **_family_kwargs(p, ctx))


register("rl_ppftc", RLPPFTCParams, _rl_ppftc, "RL-PPFTC (spec sections 3-7): predefined-time envelope, identifier-critic-actor, robust fault term")
register("ppc", RLPPFTCParams, _ppc, "PPC: predefined-time envelope + identifiers, no actor-critic, no robust fault term")
register("ppftc", PPFTCParams, _ppftc, "PPFTC: classic exponential funnel + identifiers + robust fault term, no actor-critic")
register("rl_nn", RLNNParams, _rl_nn, "RL-NN: identifier-critic-actor backstepping on the raw error, no envelope, no robust term")
register("ftc", FTCParams, lambda r, p, ctx: FTC(r, **p.model_dump(), torque_limit=ctx.get("torque_limit")),
         "FTC: adaptive fixed-time sliding-mode fault-tolerant control, no envelope")
register("ctc", CTCParams, lambda r, p, ctx: ComputedTorque(r, _arr(p.omega), torque_limit=ctx.get("torque_limit")),
         "computed torque with the nominal model")
register("pdg", PDGParams, lambda r, p, ctx: PDGravity(r, _arr(p.omega), home=ctx.get("home"), torque_limit=ctx.get("torque_limit")),
         "PD with nominal gravity compensation")


def controller_names() -> list[str]:
    return sorted(REGISTRY)
