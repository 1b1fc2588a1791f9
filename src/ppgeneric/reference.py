"""Reference trajectories ``q_d(t), v_d(t), a_d(t)``.

A reference is a tangent-space offset ``delta(t)`` about a home configuration:
``q_d = pin.integrate(home, delta)``, ``v_d = delta'``, ``a_d = delta''``. For
revolute, prismatic and continuous joints this is exact, so the same
reference works when ``nq != nv``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np
import pinocchio as pin


class RefSample(NamedTuple):
    """Reference at one instant: configuration ``q`` (nq), velocity ``v`` and acceleration ``a`` (nv)."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray


class Reference:
    """Base class: ``sample(t)`` returns a :class:`RefSample`."""

    model: pin.Model
    home: np.ndarray

    def offset(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    _flat: bool | None = None

    def sample(self, t: float) -> RefSample:
        d, dv, da = self.offset(t)
        if self._flat is None:
            from .dynamics import is_flat

            self._flat = is_flat(self.model)
        if self._flat:
            return RefSample(self.home + d, dv, da)
        return RefSample(pin.integrate(self.model, self.home, d), dv, da)

    __call__ = sample

    def offsets(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`offset` at every time of ``ts`` (B,): three (B, nv) arrays.

        Subclasses vectorise it; this default calls :meth:`offset` per sample.
        """
        rows = [self.offset(float(t)) for t in ts]
        nv = self.model.nv
        if not rows:
            return np.empty((0, nv)), np.empty((0, nv)), np.empty((0, nv))
        return tuple(np.array([r[i] for r in rows], dtype=float).reshape(len(rows), nv) for i in range(3))  # type: ignore[return-value]

    def sample_into(self, ts: np.ndarray, q_out: np.ndarray, v_out: np.ndarray, a_out: np.ndarray) -> None:
        """Write ``q_d, v_d, a_d`` at every time of ``ts`` (B,) into rows of (B, nq) and (B, nv) arrays.

        The same numbers as :meth:`sample` at each ``t`` (elementwise the same
        arithmetic), in one vectorised call per block.
        """
        d, dv, da = self.offsets(np.asarray(ts, dtype=float))
        if self._flat is None:
            from .dynamics import is_flat

            self._flat = is_flat(self.model)
        if self._flat:
            np.add(self.home, d, out=q_out)
        else:
            for i in range(len(ts)):
                q_out[i] = pin.integrate(self.model, self.home, d[i])
        v_out[...] = dv
        a_out[...] = da


@dataclass
class SinusoidReference(Reference):
    """Per joint ``delta_i(t) = offset_i + sum_k A_ik cos(omega_ik t + phi_ik)``.

    Args:
        model: Pinocchio model (for ``integrate``).
        home: home configuration (nq).
        offset: constant tangent offset per joint (nv) [rad or m].
        terms: per joint, a list of ``(amplitude, omega [rad/s], phase [rad])``.
    """

    model: pin.Model
    home: np.ndarray
    offset_: np.ndarray
    terms: list[list[tuple[float, float, float]]]

    def __post_init__(self) -> None:
        nv = self.model.nv
        self.home = np.asarray(self.home, dtype=float)
        self.offset_ = np.asarray(self.offset_, dtype=float)
        if self.home.shape != (self.model.nq,) or self.offset_.shape != (nv,) or len(self.terms) != nv:
            raise ValueError("reference: home needs nq entries, offset and terms nv entries")
        k = max((len(t) for t in self.terms), default=0)
        self._A = np.zeros((nv, k))
        self._w = np.zeros((nv, k))
        self._p = np.zeros((nv, k))
        for i, ts in enumerate(self.terms):
            for j, (a, w, p) in enumerate(ts):
                self._A[i, j], self._w[i, j], self._p[i, j] = a, w, p
        self._Aw = self._A * self._w
        self._Aw2 = self._Aw * self._w
        self._ones = np.ones(k)

    def offset(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ph = self._w * t + self._p
        c, s = np.cos(ph), np.sin(ph)
        one = self._ones  # a product with ones is cheaper than .sum(axis=1) on tiny arrays
        d = self.offset_ + (self._A * c) @ one
        dv = -((self._Aw * s) @ one)
        da = -((self._Aw2 * c) @ one)
        return d, dv, da

    def offsets(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ph = self._w[None] * ts[:, None, None] + self._p[None]
        c, s = np.cos(ph), np.sin(ph)
        k = self._A.shape[1]
        # the per-sample path sums the k terms with a product by ones: the same sum, term by term in order
        d, dv, da = self._A * c, self._Aw * s, self._Aw2 * c
        if k == 0:
            z = np.zeros(ts.shape + (self.model.nv,))
            return self.offset_ + z, -z, -z
        sd, sv, sa = d[..., 0].copy(), dv[..., 0].copy(), da[..., 0].copy()
        for j in range(1, k):
            sd += d[..., j]
            sv += dv[..., j]
            sa += da[..., j]
        return self.offset_ + sd, -sv, -sa

    def max_velocity(self) -> np.ndarray:
        return np.abs(self._A * self._w).sum(axis=1)


def paper_reference(model: pin.Model, offset: Sequence[float] = (0.0, 0.0)) -> SinusoidReference:
    """``q_d = [0.08 cos(0.2 t), 0.08 cos(0.28 t) - 0.1 sin(0.04 t)]`` [rad] (paper, Section IV-A)."""
    return SinusoidReference(
        model,
        pin.neutral(model),
        np.asarray(offset, dtype=float),
        [[(0.08, 0.2, 0.0)], [(0.08, 0.28, 0.0), (0.1, 0.04, np.pi / 2)]],
    )


@dataclass
class QuinticReference(Reference):
    """Rest-to-rest quintic moves through waypoints (tangent offsets about ``home``).

    Args:
        model: Pinocchio model.
        home: home configuration (nq).
        waypoints: (K, nv) tangent offsets; the reference starts at the first.
        durations: (K-1,) duration of each move [s] (> 0). After the last
            move the reference holds the last waypoint.
    """

    model: pin.Model
    home: np.ndarray
    waypoints: np.ndarray
    durations: np.ndarray

    def __post_init__(self) -> None:
        self.home = np.asarray(self.home, dtype=float)
        self.waypoints = np.atleast_2d(np.asarray(self.waypoints, dtype=float))
        self.durations = np.asarray(self.durations, dtype=float).ravel()
        if self.waypoints.shape[1] != self.model.nv or len(self.durations) != len(self.waypoints) - 1:
            raise ValueError("quintic reference: waypoints (K, nv) need K-1 durations")
        if np.any(self.durations <= 0):
            raise ValueError("quintic reference: every duration must be > 0 s")
        self._t = np.concatenate([[0.0], np.cumsum(self.durations)])

    def offset(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nv = self.model.nv
        if t >= self._t[-1] or len(self.durations) == 0:
            return self.waypoints[-1].copy(), np.zeros(nv), np.zeros(nv)
        k = int(np.searchsorted(self._t, t, side="right") - 1)
        k = max(k, 0)
        T = self.durations[k]
        s = (t - self._t[k]) / T
        p0, p1 = self.waypoints[k], self.waypoints[k + 1]
        # minimum-jerk blend: 10 s^3 - 15 s^4 + 6 s^5
        b = 10 * s**3 - 15 * s**4 + 6 * s**5
        db = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        ddb = (60 * s - 180 * s**2 + 120 * s**3) / T**2
        dp = p1 - p0
        return p0 + b * dp, db * dp, ddb * dp

    def offsets(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        B, nv = len(ts), self.model.nv
        d = np.empty((B, nv))
        dv = np.zeros((B, nv))
        da = np.zeros((B, nv))
        done = (ts >= self._t[-1]) if len(self.durations) else np.ones(B, dtype=bool)
        d[done] = self.waypoints[-1]
        live = np.flatnonzero(~done)
        if live.size:
            t = ts[live]
            k = np.maximum(np.searchsorted(self._t, t, side="right") - 1, 0)
            T = self.durations[k]
            s = (t - self._t[k]) / T
            # integer powers as the per-sample path takes them (libm pow on scalars; numpy's array power rounds differently)
            sl = s.tolist()
            s2, s3, s4, s5 = (np.array([x**p for x in sl]) for p in (2, 3, 4, 5))
            b = 10 * s3 - 15 * s4 + 6 * s5
            db = (30 * s2 - 60 * s3 + 30 * s4) / T
            ddb = (60 * s - 180 * s2 + 120 * s3) / T**2
            p0, p1 = self.waypoints[k], self.waypoints[k + 1]
            dp = p1 - p0
            d[live] = p0 + b[:, None] * dp
            dv[live] = db[:, None] * dp
            da[live] = ddb[:, None] * dp
        return d, dv, da


@dataclass
class CombinedReference(Reference):
    """Sum of the tangent offsets of several references about one home."""

    model: pin.Model
    home: np.ndarray
    parts: list[Reference]

    def offset(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        nv = self.model.nv
        d, dv, da = np.zeros(nv), np.zeros(nv), np.zeros(nv)
        for p in self.parts:
            a, b, c = p.offset(t)
            d += a
            dv += b
            da += c
        return d, dv, da

    def offsets(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        shape = (len(ts), self.model.nv)
        d, dv, da = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        for p in self.parts:
            a, b, c = p.offsets(ts)
            d += a
            dv += b
            da += c
        return d, dv, da
