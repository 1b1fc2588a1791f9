"""A joint reference computed from a task-space path: the IK's knots as a C2 cubic spline.

:class:`TaskReference` is a :class:`~ppgeneric.reference.Reference` like the
joint-space ones: ``q_d(t) = integrate(home, delta(t))`` with ``delta`` the
not-a-knot cubic spline through the IK's tangent offsets, ``v_d = delta'``,
``a_d = delta''`` (analytic derivatives of the spline). The joint controllers
track it unchanged. After the last knot it holds the last configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..reference import Reference
from .ik import IKOptions, PathSolution, frame_id, joint_spline, solve_path
from .path import TaskPath


@dataclass
class TaskReference(Reference):
    """The joint reference of frame ``frame`` following ``path`` (knots in ``solution``)."""

    model: pin.Model
    home: np.ndarray
    path: TaskPath
    frame: str
    solution: PathSolution
    options: IKOptions

    def __post_init__(self) -> None:
        self.home = np.asarray(self.home, dtype=float)
        self.frame_id = self.model.getFrameId(self.frame)
        self._set(self.solution)

    def _set(self, solution: PathSolution) -> None:
        self.solution = solution
        self._t0, self._t1 = float(solution.t[0]), float(solution.t[-1])
        self._spline = joint_spline(solution.t, solution.delta) if len(solution.t) > 1 else None
        self._last = solution.delta[-1].copy()

    @classmethod
    def solve(cls, model: pin.Model, home: np.ndarray, path: TaskPath, frame: str | None, horizon: float,
              options: IKOptions | None = None) -> "TaskReference":
        """Solve the IK along ``path`` up to ``horizon`` [s] (a :class:`~ppgeneric.task.ik.TaskPathError` if it cannot be followed)."""
        options = options or IKOptions()
        _, name = frame_id(model, frame)
        sol = solve_path(model, name, path, home, horizon, options)
        return cls(model, home, path, name, sol, options)

    def offsets(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ts = np.asarray(ts, dtype=float)
        nv = self.model.nv
        if self._spline is None:
            z = np.zeros((len(ts), nv))
            return self._last + z, z.copy(), z.copy()
        tc = np.clip(ts, self._t0, self._t1)
        d, dv, da = self._spline(tc), self._spline(tc, 1), self._spline(tc, 2)
        outside = (ts < self._t0) | (ts > self._t1)
        if outside.any():  # hold the end configurations, at rest
            dv[outside] = 0.0
            da[outside] = 0.0
        return d, dv, da

    def offset(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d, dv, da = self.offsets(np.array([float(t)]))
        return d[0], dv[0], da[0]


__all__ = ["TaskReference"]
