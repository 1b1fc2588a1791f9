"""Prescribed performance: envelopes and the error transformations behind them.

A :class:`Transformation` maps the tracking error ``e`` (per joint) to an
unconstrained error ``z1`` with ``z1' = varpi * e' - h`` and gives the envelope
``|e| < bound(t)`` it guarantees:

- :class:`PredefinedTimeTan` -- the paper's predefined-time angle ``aleph(t)``
  (eq. 6) and ``z1 = tan(pi/(2 aleph) arctan e)`` (eqs. 7-10), spec sections 3-4;
- :class:`ExponentialFunnel` -- the classic Bechlioulis-Rovithakis funnel with a
  log transformation (the PPFTC baseline);
- :class:`Identity` -- no envelope (``z1 = e``; the RL-NN baseline).

An error that reaches its envelope makes the transformation undefined. Here it
never produces NaN or inf: ``|e|`` is clamped to ``clamp_fraction`` of the
envelope, and the sample is flagged so that the controller can record the
violation (time, joint, size).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .errors import ScenarioError

HALF_PI = 0.5 * np.pi


class Transformed(NamedTuple):
    """One evaluation of a transformation, per joint.

    Attributes:
        z1: transformed error (paper's rho_1).
        varpi: ``dz1/de``.
        h: ``-dz1/dt`` at fixed ``e`` (so ``z1' = varpi e' - h``).
        bound: the envelope ``|e| < bound`` [rad or m] (inf: unbounded).
        angle: the network input standing for the envelope (``aleph``, ``arctan rho`` or ``pi/2``).
        clamped: True where ``|e|`` exceeded ``clamp_fraction * bound`` and was clamped.
        violated: True where ``|e| >= bound``.
    """

    z1: np.ndarray
    varpi: np.ndarray
    h: np.ndarray
    bound: np.ndarray
    angle: np.ndarray
    clamped: np.ndarray
    violated: np.ndarray


class Transformation:
    """Base class of error transformations (per joint, vectorised)."""

    clamp_fraction: float = 0.9

    def envelope(self, t: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, t: float, e: np.ndarray) -> Transformed:  # pragma: no cover - abstract
        raise NotImplementedError

    def check_initial(self, e0: np.ndarray) -> None:
        """Raise ``ValueError`` if the initial error is outside the envelope at t = 0."""


def _check_fraction(f: float) -> float:
    if not 0.0 < f < 1.0:
        raise ValueError(f"clamp_fraction must be in (0, 1), got {f}")
    return float(f)


@dataclass
class PredefinedTimeAngle:
    """The performance angle ``aleph(t)`` of the paper's eq. 6, per joint.

    ``aleph(t) = (pi/2 - aleph_inf) ((T_d - t)/T_d)^kappa + aleph_inf`` for
    ``t < T_d``, ``aleph_inf`` after: monotone, ``aleph(0) = pi/2``, C^1 at
    ``T_d`` because ``kappa > 1``.

    Args:
        T_d: prescribed time [s] (> 0).
        aleph_inf: steady angle per joint [rad], in (0, pi/2); the steady
            envelope is ``tan(aleph_inf)``.
        kappa: shape exponent (> 1).
    """

    T_d: float
    aleph_inf: np.ndarray | float
    kappa: float = 2.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.T_d) and self.T_d > 0):
            raise ValueError(f"T_d must be > 0 s, got {self.T_d}")
        if not self.kappa > 1:
            raise ValueError(f"kappa must be > 1 for a C^1 envelope (paper eq. 6), got {self.kappa}")
        a = np.asarray(self.aleph_inf, dtype=float)
        if np.any(a <= 0) or np.any(a >= HALF_PI):
            raise ValueError(f"aleph_inf must be in (0, pi/2) rad, got {a}")
        self.aleph_inf = a

    def evaluate(self, t: float, value: np.ndarray, derivative: np.ndarray) -> None:
        """``aleph(t)`` and ``aleph'(t)`` written into the given arrays (no allocation)."""
        if t >= self.T_d:
            value[:] = self.aleph_inf
            derivative[:] = 0.0
            return
        s = (self.T_d - max(t, 0.0)) / self.T_d
        gap = HALF_PI - self.aleph_inf
        sk1 = s ** (self.kappa - 1)
        np.multiply(gap, sk1 * s, out=value)
        value += self.aleph_inf
        np.multiply(gap, -self.kappa * sk1 / self.T_d, out=derivative)

    def value(self, t: float | np.ndarray) -> np.ndarray:
        """``aleph`` at ``t`` [s]; ``t`` may be per joint (time since each joint's envelope started)."""
        s = np.clip((self.T_d - np.maximum(t, 0.0)) / self.T_d, 0.0, 1.0)
        return (HALF_PI - self.aleph_inf) * s**self.kappa + self.aleph_inf

    def derivative(self, t: float | np.ndarray) -> np.ndarray:
        """``aleph'`` at ``t`` [rad/s] (0 from ``T_d`` on); ``t`` may be per joint."""
        s = np.clip((self.T_d - np.maximum(t, 0.0)) / self.T_d, 0.0, 1.0)
        return -self.kappa * (HALF_PI - self.aleph_inf) * s ** (self.kappa - 1) / self.T_d + 0.0 * self.aleph_inf


class PredefinedTimeTan(Transformation):
    """The paper's transformation ``z1 = tan(pi/(2 aleph) arctan e)`` with the angle of eq. 6.

    Args:
        n: number of joints.
        T_d: prescribed time [s].
        aleph_inf: steady angle [rad] (scalar or per joint).
        kappa: shape exponent (> 1).
        clamp_fraction: fraction of the envelope ``|e|`` is clamped to (spec: 0.9).

    Each joint's envelope runs from its own start time ``t0`` (0 unless
    :meth:`rearm` restarted it): ``aleph_i(t - t0_i)``. The envelope starts
    at ``aleph = pi/2`` (unbounded), so a restarted envelope is valid for any
    error (paper, section III: no restriction on the initial error) and
    reaches ``tan(aleph_inf)`` again ``T_d`` later.
    """

    def __init__(self, n: int, T_d: float, aleph_inf: float | np.ndarray = 0.78, kappa: float = 2.0, clamp_fraction: float = 0.9) -> None:
        self.n = n
        self.angle = PredefinedTimeAngle(T_d, np.broadcast_to(np.asarray(aleph_inf, float), (n,)).copy(), kappa)
        self.clamp_fraction = _check_fraction(clamp_fraction)
        self.t0 = np.zeros(n)

    def rearm(self, joints: np.ndarray, t: float) -> None:
        """Restart the envelope of ``joints`` (boolean mask or indices) at time ``t`` [s]."""
        self.t0[joints] = float(t)

    def reset(self) -> None:
        """Every envelope back to its start at t = 0."""
        self.t0[:] = 0.0

    def nominal_envelope(self, t: float) -> np.ndarray:
        """The envelope as prescribed from t = 0, ignoring restarts [rad or m]."""
        a = self.angle.value(np.full(self.n, float(t)))
        with np.errstate(over="ignore"):
            return np.where(a >= HALF_PI - 1e-15, np.inf, np.tan(a))

    def nominal_envelopes(self, ts: np.ndarray) -> np.ndarray:
        """:meth:`nominal_envelope` at each time of ``ts`` (m,), as rows (m, n): the same elementwise operations."""
        T = np.empty((len(ts), self.n))
        T[:] = np.asarray(ts, dtype=float)[:, None]
        a = self.angle.value(T)
        with np.errstate(over="ignore"):
            return np.where(a >= HALF_PI - 1e-15, np.inf, np.tan(a))

    @property
    def T_d(self) -> float:
        return self.angle.T_d

    def envelope(self, t: float) -> np.ndarray:
        a = self.angle.value(t - self.t0)
        with np.errstate(over="ignore"):
            return np.where(a >= HALF_PI - 1e-15, np.inf, np.tan(a))

    def __call__(self, t: float, e: np.ndarray) -> Transformed:
        al = self.angle.value(t - self.t0)
        dal = self.angle.derivative(t - self.t0)
        bound = self.envelope(t)
        ae = np.abs(e)
        violated = ae >= bound
        clamped = ae > self.clamp_fraction * bound
        if np.any(clamped):
            e = np.where(clamped, np.sign(e) * self.clamp_fraction * bound, e)
        at = np.arctan(e)
        theta = HALF_PI * at / al
        z1 = np.tan(theta)
        sec2 = 1.0 + z1 * z1
        varpi = HALF_PI / (al * (1.0 + e * e)) * sec2
        h = HALF_PI * dal * at / (al * al) * sec2
        return Transformed(z1, varpi, h, bound, al, clamped, violated)

    def inverse(self, t: float, z1: np.ndarray) -> np.ndarray:
        """``e`` from ``z1`` (for tests and plots)."""
        al = self.angle.value(t - self.t0)
        return np.tan(np.arctan(z1) * al / HALF_PI)


class ExponentialFunnel(Transformation):
    """Classic funnel ``rho(t) = (rho0 - rho_inf) exp(-l t) + rho_inf`` with ``eps = artanh(e / rho)``.

    Defined only while ``|e| < rho``: the initial error must satisfy
    ``|e(0)| < rho0`` (:meth:`check_initial` refuses otherwise) -- the
    restriction that the predefined-time design removes.
    """

    def __init__(self, n: int, rho0: float | np.ndarray = 2.1, rho_inf: float | np.ndarray = np.tan(0.78), rate: float = 3.9, clamp_fraction: float = 0.9) -> None:
        self.n = n
        self.rho0 = np.broadcast_to(np.asarray(rho0, float), (n,)).copy()
        self.rho_inf = np.broadcast_to(np.asarray(rho_inf, float), (n,)).copy()
        self.rate = float(rate)
        if np.any(self.rho_inf <= 0) or np.any(self.rho0 < self.rho_inf) or self.rate <= 0:
            raise ValueError("funnel needs rho0 >= rho_inf > 0 and rate > 0")
        self.clamp_fraction = _check_fraction(clamp_fraction)

    def rho(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        x = np.exp(-self.rate * t)
        return (self.rho0 - self.rho_inf) * x + self.rho_inf, -self.rate * (self.rho0 - self.rho_inf) * x

    def envelope(self, t: float) -> np.ndarray:
        return self.rho(t)[0]

    def check_initial(self, e0: np.ndarray) -> None:
        bad = np.flatnonzero(np.abs(e0) >= self.rho0)
        if bad.size:
            raise ScenarioError(  # a ValueError: bad input, reported in one line by the CLI
                f"initial error {np.abs(e0)[bad]} of joint(s) {bad.tolist()} is outside the funnel "
                f"rho0 = {self.rho0[bad]}: the classic funnel needs |e(0)| < rho0"
            )

    def __call__(self, t: float, e: np.ndarray) -> Transformed:
        rho, drho = self.rho(t)
        ae = np.abs(e)
        violated = ae >= rho
        clamped = ae > self.clamp_fraction * rho
        if np.any(clamped):
            e = np.where(clamped, np.sign(e) * self.clamp_fraction * rho, e)
        eh = e / rho
        z1 = np.arctanh(eh)
        g = 1.0 / (rho * (1.0 - eh * eh))
        # z1' = (e' - e rho'/rho) / (rho (1 - eh^2)) = varpi e' - h
        return Transformed(z1, g, g * e * drho / rho, rho, np.arctan(rho), clamped, violated)


class Identity(Transformation):
    """No envelope: ``z1 = e``, ``varpi = 1``, ``h = 0`` (the RL-NN baseline)."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._one = np.ones(n)
        self._zero = np.zeros(n)
        self._inf = np.full(n, np.inf)
        self._angle = np.full(n, HALF_PI)
        self._false = np.zeros(n, dtype=bool)

    def envelope(self, t: float) -> np.ndarray:
        return self._inf

    def __call__(self, t: float, e: np.ndarray) -> Transformed:
        return Transformed(np.array(e, dtype=float), self._one, self._zero, self._inf, self._angle, self._false, self._false)
