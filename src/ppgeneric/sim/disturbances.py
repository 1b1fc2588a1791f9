"""External torque disturbances ``d(t)`` added to the applied torque [N m].

Every disturbance is a callable ``d(t) -> ndarray (nv,)`` that is smooth in
time (so that RK4 sees a continuous right-hand side); sums of them are
disturbances too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np


class Disturbance:
    """Base: ``d(t)`` for ``n`` joints. Subclasses implement :meth:`__call__`."""

    n: int

    def __call__(self, t: float) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def many(self, ts: np.ndarray) -> np.ndarray:
        """``d`` at every time of ``ts`` (B,): a (B, n) array, the same numbers as calling it per time."""
        out = np.empty((len(ts), self.n))
        for i, t in enumerate(ts):
            out[i] = self(float(t))
        return out

    def __add__(self, other: "Disturbance") -> "Disturbance":
        return SumDisturbance(self.n, [self, other])


@dataclass
class ZeroDisturbance(Disturbance):
    n: int

    def __post_init__(self) -> None:
        self._zero = np.zeros(self.n)

    def __call__(self, t: float) -> np.ndarray:
        return self._zero

    def many(self, ts: np.ndarray) -> np.ndarray:
        return np.zeros((len(ts), self.n))


@dataclass
class PaperDisturbance(Disturbance):
    """The paper's ``d(t) = [0.7 (sin(0.1 t) + 1), 0.7 (cos(0.1 t) + 1)]`` [N m].

    For ``n != 2`` joints the pattern alternates sin/cos along the chain.
    """

    n: int = 2
    scale: float = 0.7
    omega: float = 0.1

    def __call__(self, t: float) -> np.ndarray:
        s = self.scale * (np.sin(self.omega * t) + 1.0)
        c = self.scale * (np.cos(self.omega * t) + 1.0)
        out = np.empty(self.n)
        out[0::2] = s
        out[1::2] = c
        return out

    def many(self, ts: np.ndarray) -> np.ndarray:
        s = self.scale * (np.sin(self.omega * ts) + 1.0)
        c = self.scale * (np.cos(self.omega * ts) + 1.0)
        out = np.empty((len(ts), self.n))
        out[:, 0::2] = s[:, None]
        out[:, 1::2] = c[:, None]
        return out


@dataclass
class ConstantDisturbance(Disturbance):
    value: np.ndarray

    def __post_init__(self) -> None:
        self.value = np.asarray(self.value, dtype=float)
        self.n = self.value.size

    def __call__(self, t: float) -> np.ndarray:
        return self.value

    def many(self, ts: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.value, (len(ts), self.n)).copy()


@dataclass
class SinusoidDisturbance(Disturbance):
    """``amplitude sin(omega t + phase) + offset`` per joint."""

    amplitude: np.ndarray
    omega: np.ndarray
    phase: np.ndarray | None = None
    offset: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.amplitude = np.asarray(self.amplitude, dtype=float)
        self.n = self.amplitude.size
        self.omega = np.broadcast_to(np.asarray(self.omega, dtype=float), (self.n,)).copy()
        self.phase = np.zeros(self.n) if self.phase is None else np.broadcast_to(np.asarray(self.phase, float), (self.n,)).copy()
        self.offset = np.zeros(self.n) if self.offset is None else np.broadcast_to(np.asarray(self.offset, float), (self.n,)).copy()

    def __call__(self, t: float) -> np.ndarray:
        return self.amplitude * np.sin(self.omega * t + self.phase) + self.offset

    def many(self, ts: np.ndarray) -> np.ndarray:
        return self.amplitude * np.sin(self.omega * ts[:, None] + self.phase) + self.offset


@dataclass
class BandLimitedNoise(Disturbance):
    """Seeded band-limited noise: a sum of sinusoids with random phases.

    ``components`` frequencies are spread uniformly (at random) over
    ``[f_low, f_high]`` [Hz]; each joint's signal has RMS ``rms`` [N m]. Smooth,
    deterministic for a given seed, and band-limited by construction.
    """

    n: int
    rms: float | Sequence[float]
    f_low: float = 0.1
    f_high: float = 5.0
    seed: int = 0
    components: int = 32
    _w: np.ndarray = field(init=False, repr=False)
    _phi: np.ndarray = field(init=False, repr=False)
    _a: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0 <= self.f_low < self.f_high:
            raise ValueError(f"band-limited noise needs 0 <= f_low < f_high, got [{self.f_low}, {self.f_high}] Hz")
        rng = np.random.default_rng(self.seed)
        k = self.components
        self._w = 2 * np.pi * rng.uniform(self.f_low, self.f_high, size=(self.n, k))
        self._phi = rng.uniform(0, 2 * np.pi, size=(self.n, k))
        rms = np.broadcast_to(np.asarray(self.rms, dtype=float), (self.n,))
        # each unit sinusoid has RMS 1/sqrt(2); k of them with random phases: sqrt(k/2)
        self._a = (rms * np.sqrt(2.0 / k))[:, None] * np.ones((1, k))

    def __call__(self, t: float) -> np.ndarray:
        return np.einsum("ik,ik->i", self._a, np.sin(self._w * t + self._phi))


@dataclass
class SumDisturbance(Disturbance):
    n: int
    parts: list[Disturbance]

    def __call__(self, t: float) -> np.ndarray:
        out = np.zeros(self.n)
        for p in self.parts:
            out += p(t)
        return out

    def many(self, ts: np.ndarray) -> np.ndarray:
        out = np.zeros((len(ts), self.n))
        for p in self.parts:
            out += p.many(ts)
        return out
