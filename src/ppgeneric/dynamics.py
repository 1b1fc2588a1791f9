"""Shared structure of the nominal dynamics: the measured state, flat-model detection and
``M0, C0, G0`` through Pinocchio with its data reused.

Every layer above uses these: the plant and sensors (``is_flat``), the reference, the
simulation loop, the controllers and the diagnoser (``NominalDynamics``). Nothing here
knows about a plant, a fault or a controller.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pinocchio as pin
from numpy.linalg import _umath_linalg  # the gufunc behind np.linalg.solve (LAPACK gesv)

from .model import Robot

_solve1 = _umath_linalg.solve1


def solve_small(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(A, b)`` for a float64 square ``A`` and a 1-D float64 ``b``, bit for bit, without its wrapper.

    The per-step partitioned solves (a principal block of a mass matrix, a few joints) spent most of
    their time in the wrapper's checks and ``errstate``; this calls the same LAPACK gufunc with the
    same signature, so the numbers are the same (``tests/test_accommodation.py`` checks it). A
    non-finite result (singular ``A``, or NaN in the inputs) is redone by ``np.linalg.solve``, which
    raises ``LinAlgError`` as before (the direct call may warn first).
    """
    x = _solve1(A, b, signature="dd->d")
    for xi in x.tolist():  # a few values: cheaper than a numpy reduction
        if not math.isfinite(xi):
            return np.linalg.solve(A, b)
    return x


def mirror_upper(A: np.ndarray, strictly_lower: np.ndarray) -> np.ndarray:
    """Symmetrise ``A``, a matrix Pinocchio filled in its upper triangle (``crba``, ``computeMinverse``), in place.

    ``strictly_lower``: the boolean mask ``np.tri(n, n, -1, dtype=bool)``, made once by the caller. ``A`` is
    used as it is when it is a fresh C array (Pinocchio 3 returns one), else copied first; the lower triangle
    is copied from the upper one (no arithmetic).
    """
    if not (A.flags.owndata and A.flags.c_contiguous):
        A = np.array(A)
    np.copyto(A, A.T, where=strictly_lower)
    return A


class State(NamedTuple):
    """Measured state: configuration ``q`` (nq) [rad or m] and velocity ``v`` (nv) [rad/s or m/s]."""

    q: np.ndarray
    v: np.ndarray


def is_flat(model: pin.Model) -> bool:
    """True when every joint is 1-dof revolute or prismatic (``nq == nv``, neutral 0).

    Then ``pin.difference(a, b) == b - a`` and ``pin.integrate(q, d) == q + d``
    exactly, so the hot paths can skip the calls (checked in the tests).
    """
    if model.nq != model.nv:
        return False
    for j in range(1, model.njoints):
        name = model.joints[j].shortname()
        if model.joints[j].nq != 1 or not any(k in name for k in ("RevoluteUnaligned", "RX", "RY", "RZ", "PX", "PY", "PZ", "PrismaticUnaligned")):
            return False
    return bool(np.all(pin.neutral(model) == 0.0))


def torque_limits(robot: Robot, torque_limit: np.ndarray | float | None = None) -> np.ndarray:
    """Actuator limits [N m] (nv,): ``torque_limit`` broadcast, or the URDF's efforts (missing ones infinite)."""
    if torque_limit is None:
        lim = robot.effort_limit.copy()
        lim[(lim <= 0) | ~np.isfinite(lim)] = np.inf
        return lim
    return np.broadcast_to(np.asarray(torque_limit, dtype=float), (robot.nv,)).copy()


def tangent_error(model: pin.Model, q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Position error ``q - q_ref`` in the tangent space (nv,) [rad or m], via ``pin.difference``.

    The one definition of the error everything reports and every controller
    tracks (:meth:`NominalDynamics.error` is its fast path for flat models).
    """
    return pin.difference(model, q_ref, q)


class NominalDynamics:
    """``M0, C0, G0`` of the nominal model through Pinocchio, with its data reused.

    Every method evaluates one Pinocchio algorithm on the nominal model; none
    allocates a new ``Data``.
    """

    def __init__(self, robot: Robot) -> None:
        self.model = robot.model
        self.data = self.model.createData()
        self.neutral = pin.neutral(self.model)
        #: every joint is a 1-dof revolute or prismatic joint with nq == nv and a zero
        #: neutral configuration: then difference(a, b) = b - a and integrate(q, d) = q + d
        self.flat = is_flat(self.model)
        #: the upper triangle with its diagonal, where ``crba`` writes ``M0``
        self._upper = np.triu(np.ones((self.model.nv, self.model.nv), dtype=bool))

    def mass(self, q: np.ndarray) -> np.ndarray:
        """``M0(q)`` (nv, nv), symmetrised (``crba`` fills the upper triangle).

        The upper triangle mirrored in one ``where`` with a cached mask; the ``+ 0.0``
        makes it bit-identical to ``triu(M) + triu(M, 1).T`` (which turns -0.0 into 0.0).
        """
        pin.crba(self.model, self.data, q)
        M = self.data.M
        out = np.where(self._upper, M, M.T)
        out += 0.0
        return out

    def mass_diagonal(self, q: np.ndarray) -> np.ndarray:
        """Diagonal of ``M0(q)`` (nv,) [kg m^2 or kg]."""
        pin.crba(self.model, self.data, q)
        return self.data.M.diagonal().copy()

    def coriolis(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``C0(q, v)`` (nv, nv) with ``M0' = C0 + C0^T``."""
        return pin.computeCoriolisMatrix(self.model, self.data, q, v).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """``G0(q)`` (nv,) [N m]."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def nonlinear(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``C0(q, v) v + G0(q)`` (nv,) [N m] by RNEA."""
        return pin.nonLinearEffects(self.model, self.data, q, v).copy()

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``M0 a + C0 v + G0`` (nv,) [N m] by RNEA."""
        return pin.rnea(self.model, self.data, q, v, a).copy()

    def error(self, q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        """Tangent position error ``q - q_ref`` (``pin.difference``)."""
        if self.flat:
            return q - q_ref
        return tangent_error(self.model, q, q_ref)

    def tangent(self, q: np.ndarray) -> np.ndarray:
        """Tangent coordinates of ``q`` about the neutral configuration (joint angles)."""
        if self.flat:
            return q
        return pin.difference(self.model, self.neutral, q)
