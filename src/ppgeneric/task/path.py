"""Paths of a robot frame in task space: where the frame should be at time ``t``.

A :class:`TaskPath` gives the target position ``p(t)`` [m] (world frame),
its velocity ``p'(t)`` [m/s] and, for a pose path, a constant target
orientation ``R`` (3 x 3 rotation matrix, world frame). Three shapes:

- :class:`WaypointPath`: straight segments through waypoints, each travelled
  in its duration with a time law (``"quintic"``: rest to rest, minimum
  jerk; ``"linear"``: constant speed along each segment);
- :class:`CirclePath`: centre, radius, plane (its normal) and period;
- :class:`FigureEightPath`: a lemniscate of Gerono in a plane, one figure per period.

Circle and figure-eight may start at rest: their phase speed rises smoothly
(C2) to its nominal value over ``ramp`` seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: A plane named by two world axes, and its unit normal.
PLANES = {"xy": (0.0, 0.0, 1.0), "yz": (1.0, 0.0, 0.0), "xz": (0.0, 1.0, 0.0)}


def plane_axes(normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal ``(u, w, n)`` with ``n`` the unit normal and ``u x w = n`` (``u`` as close to world x, y or z as it can)."""
    n = np.asarray(normal, dtype=float).reshape(3)
    norm = np.linalg.norm(n)
    if not norm > 1e-12:
        raise ValueError(f"a plane's normal must be a non-zero vector, got {n.tolist()}")
    n = n / norm
    # a world axis not along n, made orthogonal to it: a plane facing x starts along +y, one facing z along +x
    axis = np.array([0.0, 1.0, 0.0]) if abs(n[0]) > 0.9 else np.array([1.0, 0.0, 0.0]) if abs(n[2]) > 0.9 else np.array([0.0, 0.0, 1.0])
    u = axis - (axis @ n) * n
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    return u, w, n


def _ramp_phase(t: np.ndarray, ramp: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``s(t), s'(t), s''(t)``: time warped to start at rest (``s' = smoothstep(t/ramp)``), ``s = t - ramp/2`` after it."""
    t = np.asarray(t, dtype=float)
    if ramp <= 0:
        return t.copy(), np.ones_like(t), np.zeros_like(t)
    tc = np.clip(t, 0.0, ramp)
    x = tc / ramp
    s_in = tc**3 / ramp**2 - tc**4 / (2 * ramp**3)
    ds_in = 3 * x**2 - 2 * x**3
    dds_in = (6 * x - 6 * x**2) / ramp
    after = t > ramp
    s = np.where(after, t - ramp / 2, s_in)
    ds = np.where(after, 1.0, ds_in)
    dds = np.where(after, 0.0, dds_in)
    before = t < 0
    return np.where(before, 0.0, s), np.where(before, 0.0, ds), np.where(before, 0.0, dds)


@dataclass
class TaskPath:
    """Base class: target positions and velocities at times ``ts`` and an optional fixed orientation.

    Attributes:
        rotation: target orientation (3, 3) in the world frame, or ``None``
            (position only; the IK leaves the orientation free).
    """

    rotation: np.ndarray | None = field(default=None, kw_only=True)

    def positions(self, ts) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        """Target positions (B, 3) [m] and velocities (B, 3) [m/s] at ``ts`` (B,) [s]."""
        raise NotImplementedError

    def position(self, t: float) -> np.ndarray:
        return self.positions(np.array([float(t)]))[0][0]

    @property
    def has_orientation(self) -> bool:
        return self.rotation is not None

    def describe(self) -> str:  # pragma: no cover
        raise NotImplementedError


@dataclass
class WaypointPath(TaskPath):
    """Straight segments through ``points`` (K, 3) [m], segment k travelled in ``durations[k]`` [s]; then hold.

    ``law``: ``"quintic"`` (each segment rest to rest, minimum jerk) or
    ``"linear"`` (constant speed on each segment; the speed jumps at a waypoint).
    """

    points: np.ndarray = None  # type: ignore[assignment]
    durations: np.ndarray = None  # type: ignore[assignment]
    law: str = "quintic"

    def __post_init__(self) -> None:
        self.points = np.atleast_2d(np.asarray(self.points, dtype=float))
        self.durations = np.asarray(self.durations, dtype=float).ravel()
        if self.points.ndim != 2 or self.points.shape[1] != 3 or len(self.points) < 2:
            raise ValueError(f"a waypoint path needs at least 2 points of 3 coordinates [m], got shape {self.points.shape}")
        if len(self.durations) != len(self.points) - 1 or np.any(~(self.durations > 0)):
            raise ValueError(f"{len(self.points)} waypoints need {len(self.points) - 1} durations > 0 s, got {self.durations.tolist()}")
        if self.law not in ("quintic", "linear"):
            raise ValueError(f"unknown time law {self.law!r}; valid: quintic, linear")
        self._t = np.concatenate([[0.0], np.cumsum(self.durations)])

    def positions(self, ts) -> tuple[np.ndarray, np.ndarray]:
        ts = np.asarray(ts, dtype=float)
        k = np.clip(np.searchsorted(self._t, ts, side="right") - 1, 0, len(self.durations) - 1)
        T = self.durations[k]
        s = np.clip((ts - self._t[k]) / T, 0.0, 1.0)
        if self.law == "quintic":
            b = 10 * s**3 - 15 * s**4 + 6 * s**5
            db = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        else:
            b, db = s, 1.0 / T
        db = np.where((ts < 0) | (ts >= self._t[-1]), 0.0, db)
        dp = self.points[k + 1] - self.points[k]
        return self.points[k] + b[:, None] * dp, db[:, None] * dp

    def describe(self) -> str:
        return f"{len(self.points) - 1} straight segments ({self.law}) over {self._t[-1]:g} s"


@dataclass
class CirclePath(TaskPath):
    """A circle of ``radius`` [m] about ``centre`` [m] in the plane with unit ``normal``, once per ``period`` [s].

    Starts at ``centre + radius (cos(phase) u + sin(phase) w)`` (``u, w`` from
    :func:`plane_axes`) and turns counter-clockwise about the normal.
    """

    centre: np.ndarray = None  # type: ignore[assignment]
    radius: float = 0.05
    normal: np.ndarray = field(default_factory=lambda: np.array(PLANES["yz"]))
    period: float = 5.0
    phase: float = 0.0
    ramp: float = 0.0

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, dtype=float).reshape(3)
        if not self.radius > 0 or not self.period > 0 or self.ramp < 0:
            raise ValueError(f"a circle needs radius > 0 m, period > 0 s, ramp >= 0 s; got {self.radius}, {self.period}, {self.ramp}")
        self._u, self._w, self._n = plane_axes(self.normal)

    def _angle(self, ts):
        s, ds, _ = _ramp_phase(ts, self.ramp)
        om = 2 * np.pi / self.period
        return self.phase + om * s, om * ds

    def positions(self, ts) -> tuple[np.ndarray, np.ndarray]:
        th, dth = self._angle(np.asarray(ts, dtype=float))
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        p = self.centre + self.radius * (c * self._u + s * self._w)
        v = self.radius * dth[:, None] * (-s * self._u + c * self._w)
        return p, v

    def describe(self) -> str:
        return f"circle of radius {self.radius:g} m about {np.round(self.centre, 4).tolist()} m, normal {np.round(self._n, 3).tolist()}, period {self.period:g} s"


@dataclass
class FigureEightPath(CirclePath):
    """A figure-eight (lemniscate of Gerono) of half-width ``radius`` [m] about ``centre``, once per ``period`` [s].

    ``p = centre + radius (sin(th) u + sin(th) cos(th) w)``: it starts at the centre, where its two loops cross.
    """

    def positions(self, ts) -> tuple[np.ndarray, np.ndarray]:
        th, dth = self._angle(np.asarray(ts, dtype=float))
        s, c = np.sin(th)[:, None], np.cos(th)[:, None]
        p = self.centre + self.radius * (s * self._u + s * c * self._w)
        v = self.radius * dth[:, None] * (c * self._u + (c * c - s * s) * self._w)
        return p, v

    def describe(self) -> str:
        return f"figure-eight of half-width {self.radius:g} m about {np.round(self.centre, 4).tolist()} m, period {self.period:g} s"


__all__ = ["PLANES", "CirclePath", "FigureEightPath", "TaskPath", "WaypointPath", "plane_axes"]
