"""FTC baseline: adaptive fixed-time sliding-mode fault-tolerant control."""

from __future__ import annotations

import numpy as np

from ..model import Robot
from ..reference import RefSample
from .controller import Controller, State
from .registry import Params, register


def sig(x: np.ndarray, a: float) -> np.ndarray:
    """``|x|^a sign(x)``."""
    return np.abs(x) ** a * np.sign(x)


class FTC(Controller):
    """Adaptive fixed-time sliding mode, per joint (spec section 8).

    ``s = e' + lam e`` and
    ``u = C0 v + G0 + M0 (a_d - lam e' - c1 sig(s)^p - c2 sig(s)^q - k tanh(s/eps))``
    with ``0 < p < 1 < q`` and the adaptive robust gain ``k' = gamma (|s| - sigma k)``.
    On the nominal plant ``s' = -c1 sig(s)^p - c2 sig(s)^q - k tanh(s/eps)``:
    the reaching time is bounded independently of the initial state
    (``T <= 1/(c1 (1-p)) + 1/(c2 (q-1))``) in the ideal case; the tanh
    boundary layer and the leakage make it practical fixed-time only. No envelope.

    Args:
        robot: nominal robot.
        lam: sliding-surface slope [1/s].
        c1, c2: reaching gains; p, q: exponents (0 < p < 1 < q).
        gamma, sigma: adaptation rate and leakage of ``k``.
        epsilon: boundary-layer width [rad/s].
    """

    name = "ftc"

    def __init__(self, robot: Robot, lam: float = 10.0, c1: float = 5.0, c2: float = 5.0, p: float = 0.5, q: float = 1.5,
                 gamma: float = 5.0, sigma: float = 0.1, epsilon: float = 0.05, torque_limit=None) -> None:
        super().__init__(robot, torque_limit)
        if not (0 < p < 1 < q):
            raise ValueError(f"FTC needs 0 < p < 1 < q, got p={p}, q={q}")
        for name, val in (("lam", lam), ("c1", c1), ("c2", c2), ("gamma", gamma), ("epsilon", epsilon)):
            if not val > 0:
                raise ValueError(f"FTC: {name} must be > 0, got {val}")
        if sigma < 0:
            raise ValueError(f"FTC: sigma must be >= 0, got {sigma}")
        self.lam, self.c1, self.c2, self.p, self.q = lam, c1, c2, p, q
        self.gamma, self.sigma, self.epsilon = gamma, sigma, epsilon
        self.k = np.zeros(self.n)
        self._tel: dict[str, np.ndarray] = {}

    def reaching_time_bound(self) -> float:
        """Upper bound on the ideal reaching time [s], independent of the initial state."""
        return 1.0 / (self.c1 * (1 - self.p)) + 1.0 / (self.c2 * (self.q - 1))

    def reset(self, t0: float, state: State, dt: float) -> None:
        super().reset(t0, state, dt)
        self.k = np.zeros(self.n)

    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        e = self.dyn.error(state.q, ref.q)
        de = state.v - ref.v
        s = de + self.lam * e
        a_star = ref.a - self.lam * de - self.c1 * sig(s, self.p) - self.c2 * sig(s, self.q) - self.k * np.tanh(s / self.epsilon)
        u = self.dyn.inverse_dynamics(state.q, state.v, a_star)
        self.k = np.maximum(self.k + self.dt * self.gamma * (np.abs(s) - self.sigma * self.k), 0.0)
        self._tel = {"sliding": s, "robust_gain": self.k.copy()}
        return u

    def telemetry(self) -> dict[str, np.ndarray]:
        return self._tel


# --------------------------------------------------------------------------- registration


class FTCParams(Params):
    """Fixed-time sliding mode: surface slope, reaching gains and exponents, adaptive gain."""

    lam: float = 10.0
    c1: float = 5.0
    c2: float = 5.0
    p: float = 0.5
    q: float = 1.5
    gamma: float = 5.0
    sigma: float = 0.1
    epsilon: float = 0.05


register("ftc", FTCParams, lambda r, p, ctx: FTC(r, **p.model_dump(), torque_limit=ctx.get("torque_limit")),
         "FTC: adaptive fixed-time sliding-mode fault-tolerant control, no envelope", display="FTC")
