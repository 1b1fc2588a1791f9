"""Measurement model of the plant: encoder quantisation, velocity noise, delay.

What a controller (and a fault diagnoser) sees of the true state ``(q, v)``
at every control sample, in this order:

1. positions quantised to whole encoder counts, ``2 pi / counts_per_rev`` [rad]
   per count, in tangent coordinates about the neutral configuration (so a
   continuous joint is quantised in its angle, not in its cos/sin pair);
   prismatic joints are not quantised;
2. white Gaussian noise of standard deviation ``velocity_noise`` [rad/s] added
   to the measured velocity (a velocity estimate from a filtered encoder
   difference is not exact either);
3. a delay of a whole number of control periods: the sample taken at
   ``t_k`` is delivered at ``t_{k+delay}`` (a ring buffer; before the first
   ``delay`` samples exist, the first one is repeated).

Everything is seeded: the same seed gives the same noise in every run, and
:meth:`Sensor.reset` restarts the noise and empties the delay line.
:func:`~ppgeneric.sim.loop.simulate` calls the sensor once per control sample
(and once more at ``t = 0`` before the controller's reset); a call at the same
time as the previous one returns the same measurement, and a call at an
earlier time than the previous one starts a new run.

This module is plant-side: it sees the true state. Controllers never import it.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..dynamics import is_flat
from ..model import Robot


class Sensor:
    """Seeded joint encoders and velocity estimates, callable as ``(t, q, v) -> (q_meas, v_meas)``.

    Args:
        robot: the robot (its model gives the configuration space and joint types).
        counts_per_rev: encoder resolution [counts per revolution] (> 0), or
            ``None`` for exact positions.
        velocity_noise: standard deviation of white noise on each measured
            velocity [rad/s or m/s] (>= 0), scalar or per joint.
        delay_steps: measurement delay [control periods] (>= 0).
        seed: seed of the noise.

    """

    def __init__(
        self,
        robot: Robot,
        counts_per_rev: int | None = None,
        velocity_noise: float | np.ndarray = 0.0,
        delay_steps: int = 0,
        seed: int = 0,
    ) -> None:
        self.model = robot.model
        self.nq, self.nv = robot.nq, robot.nv
        if counts_per_rev is not None and not int(counts_per_rev) > 0:
            raise ValueError(f"encoder counts per revolution must be > 0, got {counts_per_rev}")
        self.counts_per_rev = None if counts_per_rev is None else int(counts_per_rev)
        noise = np.broadcast_to(np.asarray(velocity_noise, dtype=float), (self.nv,)).copy()
        if np.any(~np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(f"velocity noise must be a standard deviation >= 0, got {velocity_noise}")
        self.velocity_noise = noise
        if int(delay_steps) != delay_steps or delay_steps < 0:
            raise ValueError(f"measurement delay must be a whole number of control periods >= 0, got {delay_steps}")
        self.delay_steps = int(delay_steps)
        self.seed = int(seed)
        self.neutral = pin.neutral(self.model)
        self._flat = is_flat(self.model)  # then the tangent coordinates are q itself
        self._quantised = robot.is_revolute() if self.counts_per_rev else np.zeros(self.nv, dtype=bool)
        self.resolution = 2.0 * np.pi / self.counts_per_rev if self.counts_per_rev else 0.0
        self.reset()

    @property
    def exact(self) -> bool:
        """True if the sensor returns the true state unchanged."""
        return self.counts_per_rev is None and not np.any(self.velocity_noise) and self.delay_steps == 0

    def reset(self) -> None:
        """Restart the noise from its seed and empty the delay line."""
        self._rng = np.random.default_rng(self.seed)
        self._buffer: list[tuple[np.ndarray, np.ndarray]] = []
        self._t_last: float | None = None
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def sample(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One undelayed measurement of ``(q, v)``: quantised positions, noisy velocities."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        if np.any(self._quantised):
            delta = q if self._flat else pin.difference(self.model, self.neutral, q)
            dq = self.resolution * np.round(delta / self.resolution)
            delta = np.where(self._quantised, dq, delta)
            q_meas = delta if self._flat else pin.integrate(self.model, self.neutral, delta)
        else:
            q_meas = q.copy()
        v_meas = v.copy()
        if np.any(self.velocity_noise):
            v_meas = v_meas + self.velocity_noise * self._rng.standard_normal(self.nv)
        return q_meas, v_meas

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._t_last is not None:
            if t == self._t_last and self._last is not None:
                return self._last[0].copy(), self._last[1].copy()
            if t < self._t_last:
                self.reset()
        meas = self.sample(q, v)
        self._buffer.append(meas)
        if len(self._buffer) > self.delay_steps + 1:
            self._buffer.pop(0)
        out = self._buffer[0]  # the oldest kept sample: delay_steps periods ago (or the first one)
        self._t_last = float(t)
        self._last = out
        return out[0].copy(), out[1].copy()

    def describe(self) -> dict:
        """The sensor's parameters, for reports."""
        return {
            "counts_per_rev": self.counts_per_rev,
            "position_resolution_rad": self.resolution or None,
            "velocity_noise": self.velocity_noise.tolist(),
            "delay_steps": self.delay_steps,
            "seed": self.seed,
        }
