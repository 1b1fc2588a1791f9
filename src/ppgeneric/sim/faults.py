"""Actuator faults of the paper's Table I, per joint, with schedules.

The actuator of joint ``i`` applies ``tau_i = xi_i(t) zeta_i(t) u_i + gamma_i(t)``
to the commanded (already saturated) torque ``u_i``:

========  ==================  ==========  ==========================================
mode      xi (effectiveness)  zeta        gamma (additive)
========  ==================  ==========  ==========================================
normal    1                   1           0
bias      1                   1           ``value + amplitude sin(omega t)``
stuck     --                  0           ``value``, or ``u_i`` at the fault's start
outage    --                  0           0
loe       ``effectiveness``   1           0
jammed    --                  --          -- (the joint is locked, see below)
========  ==================  ==========  ==========================================

``jammed`` is not in the paper's Table I, which covers torques only: the joint
itself locks at the position it has when the fault starts (a seized gearbox,
an engaged brake) and is released at the fault's end. It is a constraint, not
a torque: the plant (:class:`ppgeneric.sim.plant.Plant`) stops the joint with an
inelastic, coupled velocity jump and then integrates the partitioned dynamics
of the free joints with the jammed joint's ``v = a = 0``; the actuator's
torque goes into the brake. See docs/physics.md.

PLOE (partial loss) = ``loe`` or ``bias``; TLOE (total loss) = ``stuck``,
``outage`` or ``jammed``. A fault holds on ``start <= t < end`` (``end=None``: forever);
several faults may act on one joint at different times. Where two overlap,
the later-starting one wins.

This module belongs to the plant side: controllers never import it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from ..fault_modes import LOCKING, MODE_CODE, MODES, TOTAL_LOSS  # noqa: E402,F401  (the catalogue of modes; re-exported)


@dataclass(frozen=True)
class Fault:
    """One fault occurrence on one joint.

    Attributes:
        joint: tangent index of the joint.
        mode: one of :data:`MODES`.
        start: start time [s].
        end: end time [s] (exclusive), ``None`` for a permanent fault.
        effectiveness: ``xi`` for ``loe``, in (0, 1).
        value: torque [N m] for ``bias`` (constant part) and ``stuck``
            (``None`` for ``stuck``: hold the command at the fault's start).
        amplitude: sinusoidal part of a ``bias`` [N m].
        omega: angular frequency of the sinusoidal bias [rad/s].
    """

    joint: int
    mode: str
    start: float
    end: float | None = None
    effectiveness: float = 1.0
    value: float | None = None
    amplitude: float = 0.0
    omega: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown fault mode {self.mode!r}; valid modes: {', '.join(MODES)}")
        if self.start < 0 or not np.isfinite(self.start):
            raise ValueError(f"fault start must be a finite time >= 0 s, got {self.start}")
        if self.end is not None and not self.end > self.start:
            raise ValueError(f"fault end ({self.end} s) must be after its start ({self.start} s)")
        if self.mode == "loe" and not 0.0 < self.effectiveness < 1.0:
            raise ValueError(f"loe effectiveness must be in (0, 1), got {self.effectiveness}")
        if self.mode == "bias" and self.value is None and self.amplitude == 0.0:
            raise ValueError("a bias fault needs a non-zero value or amplitude")

    def active(self, t: float) -> bool:
        return self.start <= t and (self.end is None or t < self.end)

    @property
    def total_loss(self) -> bool:
        return self.mode in TOTAL_LOSS


class FaultSchedule:
    """All faults of a run; maps commanded to applied torque at any time.

    The schedule keeps the one piece of state a fault needs: the command held
    by a ``stuck`` fault with no given value, latched at its first active step.
    """

    def __init__(self, n: int, faults: Iterable[Fault] = ()) -> None:
        self.n = int(n)
        self.faults: list[Fault] = sorted(faults, key=lambda f: f.start)
        for f in self.faults:
            if not 0 <= f.joint < self.n:
                raise ValueError(f"fault on joint index {f.joint}, but the robot has {self.n} joints")
        self._latched: dict[int, float] = {}
        self._by_joint = [[f for f in self.faults if f.joint == i] for i in range(self.n)]
        # the active set only changes at a start or an end: cache it per interval
        edges = {f.start for f in self.faults} | {f.end for f in self.faults if f.end is not None}
        self._edges = np.array(sorted(edges))
        self._cache_key = -1
        self._cache: list[tuple[int, Fault]] = []
        self._codes = np.zeros(self.n, dtype=np.int8)
        self._locked = np.zeros(0, dtype=int)
        #: any fault that locks a joint (the plant checks this before asking :meth:`locked_joints`)
        self.has_locking = any(f.mode in LOCKING for f in self.faults)
        self._lo, self._hi = 1.0, 0.0  # the cached interval [lo, hi) between two edges (empty: none yet)

    def _active(self, t: float) -> list[tuple[int, "Fault"]]:
        """(joint, fault) pairs active at ``t``, cached between fault edges."""
        if self._lo <= t < self._hi:  # still between the same two edges: two float comparisons
            return self._cache
        key = int(np.searchsorted(self._edges, t, side="right"))
        e = self._edges
        self._lo = float(e[key - 1]) if key > 0 else -np.inf
        self._hi = float(e[key]) if key < len(e) else np.inf
        if key != self._cache_key:
            self._cache = [(i, f) for i in range(self.n) if (f := self.active_fault(i, t)) is not None]
            self._codes = np.zeros(self.n, dtype=np.int8)
            for i, f in self._cache:
                self._codes[i] = MODE_CODE[f.mode]
            self._locked = np.array([i for i, f in self._cache if f.mode in LOCKING], dtype=int)
            self._cache_key = key
        return self._cache

    def reset(self) -> None:
        self._latched.clear()

    def __bool__(self) -> bool:
        return bool(self.faults)

    def active_fault(self, joint: int, t: float) -> Fault | None:
        """The fault acting on ``joint`` at ``t`` (the latest-starting one), or ``None``."""
        current = None
        for f in self._by_joint[joint]:
            if f.active(t):
                current = f
        return current

    def apply(self, t: float, u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Applied torque ``tau = xi zeta u + gamma`` for command ``u`` at time ``t`` [N m]."""
        tau = np.array(u, dtype=float, copy=True) if out is None else out
        if out is not None:
            tau[:] = u
        if not self.faults:
            return tau
        for i, f in self._active(t):
            key = id(f)
            if f.mode == "loe":
                tau[i] = f.effectiveness * u[i]
            elif f.mode == "bias":
                tau[i] = u[i] + (f.value or 0.0) + f.amplitude * np.sin(f.omega * t)
            elif f.mode == "outage":
                tau[i] = 0.0
            # "jammed": the command still reaches the motor; the plant's lock absorbs it
            elif f.mode == "stuck":
                if f.value is not None:
                    tau[i] = f.value
                else:
                    if key not in self._latched:
                        self._latched[key] = float(u[i])
                    tau[i] = self._latched[key]
        return tau

    def locked_joints(self, t: float) -> np.ndarray:
        """Tangent indices of the joints locked (``jammed``) at ``t``, ascending (cached between edges)."""
        if not self.has_locking:
            return self._locked
        self._active(t)
        return self._locked

    def stuck_torque(self, f: Fault) -> float | None:
        """The torque a ``stuck`` fault holds [N m]: its value, or the latched command (``None`` before it latched)."""
        if f.value is not None:
            return float(f.value)
        return self._latched.get(id(f))

    def mode_codes(self, t: float) -> np.ndarray:
        """Per joint, the index in :data:`MODES` of the active mode at ``t``."""
        if not self.faults:
            return np.zeros(self.n, dtype=np.int8)
        self._active(t)
        return self._codes.copy()

    def true_effectiveness(self, t: float) -> np.ndarray:
        """``xi zeta`` per joint at ``t`` (0 under TLOE): the truth a diagnoser estimates."""
        out = np.ones(self.n)
        for i in range(self.n):
            f = self.active_fault(i, t)
            if f is None:
                continue
            if f.mode == "loe":
                out[i] = f.effectiveness
            elif f.total_loss:
                out[i] = 0.0
        return out

    def actuation_losses(self) -> list[dict]:
        """Each total loss of actuation: joint, mode, start and end [s]."""
        return [
            {"joint": f.joint, "mode": f.mode, "start": f.start, "end": f.end, "value": f.value}
            for f in self.faults
            if f.total_loss
        ]


def intermittent_faults(
    joint: int,
    mode: str,
    horizon: float,
    seed: int,
    rate: float = 0.5,
    mean_duration: float = 0.5,
    start_after: float = 0.0,
    **params: float,
) -> list[Fault]:
    """Seeded intermittent faults: Poisson onsets, exponential durations.

    Args:
        joint: tangent index of the joint.
        mode: fault mode (any of :data:`MODES` but ``normal``).
        horizon: last time at which a fault may start [s].
        seed: random seed (same seed, same faults).
        rate: mean onsets per second [1/s].
        mean_duration: mean duration of one occurrence [s].
        start_after: no fault before this time [s].
        params: ``effectiveness``, ``value``, ``amplitude``, ``omega`` as in :class:`Fault`.
    """
    if rate <= 0 or mean_duration <= 0:
        raise ValueError("intermittent faults need rate > 0 and mean_duration > 0")
    rng = np.random.default_rng(seed)
    t = start_after
    out: list[Fault] = []
    while True:
        t += rng.exponential(1.0 / rate)
        if t >= horizon:
            break
        d = max(rng.exponential(mean_duration), 1e-3)
        out.append(Fault(joint=joint, mode=mode, start=float(t), end=float(t + d), **params))
        t += d
    return out


def faults_for_joints(faults: Sequence[Fault]) -> set[int]:
    return {f.joint for f in faults}
