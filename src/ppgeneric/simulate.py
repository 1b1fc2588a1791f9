"""The closed loop: plant + controller sampled at its own rate with zero-order hold.

At every control sample ``t_k = k dt`` the controller sees the measured state
and the reference and returns a command ``u_k``, held over ``[t_k, t_k + dt)``
(zero-order hold, like a real 1 kHz robot). The plant integrates the true
dynamics over the period in ``substeps`` fixed steps; the actuator model
(saturation, then faults) is evaluated at every plant step with the held
command. Every signal a report needs is recorded at the control samples, into
arrays allocated once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np
import pinocchio as pin

from .dynamics import State, is_flat
from .plant import INTEGRATORS, Plant
from .reference import Reference

if TYPE_CHECKING:  # the loop duck-types its controller; the type is for readers
    from .controllers.controller import Controller


#: causes of a divergence: the plant has hard stops and friction, so a finite
#: runaway of a joint is driven by the controller's torques ("controller"); a
#: NaN or inf in the command or the state is "non-finite"
DIVERGENCE_CAUSES = ("controller", "non-finite")


@dataclass
class Divergence:
    """Where and why a run stopped early.

    Attributes:
        t: time of the divergence [s].
        joint: the joint that diverged.
        reason: what was seen (runaway velocity, NaN or inf).
        cause: ``"controller"`` (a runaway: with hard stops and friction no dead
            joint runs away by itself, so the commanded torques drove it) or
            ``"non-finite"`` (NaN or inf in the command or the state).
    """

    t: float
    joint: str
    reason: str
    cause: str = "controller"

    def __str__(self) -> str:
        return f"simulation diverged at t = {self.t:.4f} s in joint {self.joint!r} (cause: {self.cause}): {self.reason}"


@dataclass
class SimulationResult:
    """Everything a run recorded, at the control samples.

    Shapes: ``K`` samples, ``nq`` configuration and ``nv`` tangent coordinates.

    Attributes:
        t: (K,) time [s].
        q, q_ref: (K, nq) measured-true and reference configurations [rad or m].
        v, v_ref, a_ref: (K, nv) velocities [rad/s], reference acceleration [rad/s^2].
        error: (K, nv) tracking error ``q - q_ref`` in the tangent space [rad or m].
        commanded_torque: (K, nv) controller output ``u`` [N m].
        applied_torque: (K, nv) actuator output ``tau`` after saturation and faults [N m].
        disturbance: (K, nv) ``d(t)`` [N m].
        fault_mode: (K, nv) index in :data:`ppgeneric.faults.MODES` of the active mode.
        signals: the controller's telemetry, each (K, ...).
        joint_names: (nv,) joint names.
        divergence: why the run stopped early, or ``None``.
        controller_report: the controller's own summary.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    q_ref: np.ndarray
    v_ref: np.ndarray
    a_ref: np.ndarray
    error: np.ndarray
    commanded_torque: np.ndarray
    applied_torque: np.ndarray
    disturbance: np.ndarray
    fault_mode: np.ndarray
    signals: dict[str, np.ndarray]
    joint_names: list[str]
    dt: float
    divergence: Divergence | None = None
    controller_report: dict = field(default_factory=dict)
    controller_name: str = ""

    @property
    def n(self) -> int:
        return self.error.shape[1]

    @property
    def completed(self) -> bool:
        return self.divergence is None

    def arrays(self) -> dict[str, np.ndarray]:
        """All time series as a flat dict of arrays (for saving)."""
        out = {
            "t": self.t,
            "q": self.q,
            "v": self.v,
            "q_ref": self.q_ref,
            "v_ref": self.v_ref,
            "a_ref": self.a_ref,
            "error": self.error,
            "commanded_torque": self.commanded_torque,
            "applied_torque": self.applied_torque,
            "disturbance": self.disturbance,
            "fault_mode": self.fault_mode,
        }
        out.update({f"signal.{k}": v for k, v in self.signals.items()})
        return out


Sensor = Callable[[float, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def simulate(
    plant: Plant,
    controller: Controller,
    reference: Reference,
    q0: np.ndarray,
    v0: np.ndarray,
    horizon: float,
    control_dt: float = 1e-3,
    substeps: int = 1,
    integrator: str = "rk4",
    sensor: Sensor | None = None,
    max_speed: float | np.ndarray | None = None,
    progress: bool | Callable[[int], None] = False,
) -> SimulationResult:
    """Run the closed loop from ``(q0, v0)`` for ``horizon`` seconds.

    Args:
        plant: the true plant.
        controller: sees only the measured state and the reference.
        reference: ``q_d(t), v_d(t), a_d(t)``.
        q0, v0: initial configuration (nq) and velocity (nv).
        horizon: simulated time [s] (> 0).
        control_dt: control period [s] (> 0).
        substeps: plant steps per control period (>= 1).
        integrator: ``"rk4"`` or ``"euler"`` (semi-implicit).
        sensor: measurement model ``(t, q, v) -> (q_meas, v_meas)``; default exact.
        max_speed: speed beyond which the run counts as diverged [rad/s]; default
            ``max(50, 20 x velocity limit)`` per joint.
        progress: ``True`` for a progress bar, or a callback taking the step count.

    A run that diverges (NaN, inf or runaway velocity) stops at once; the result
    keeps the samples recorded until then and says when and in which joint.
    """
    if not horizon > 0:
        raise ValueError(f"horizon must be > 0 s, got {horizon}")
    if not control_dt > 0:
        raise ValueError(f"control_dt must be > 0 s, got {control_dt}")
    if int(substeps) < 1:
        raise ValueError(f"substeps must be >= 1, got {substeps}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; valid: {', '.join(INTEGRATORS)}")
    model = plant.model
    nq, nv = model.nq, model.nv
    q = np.array(q0, dtype=float).reshape(nq)
    v = np.array(v0, dtype=float).reshape(nv)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
        raise ValueError("initial state contains NaN or inf")
    names = plant.robot.joint_names
    outside = plant.outside_stops(q)
    if outside:
        name, x, lo, hi = outside[0]
        raise ValueError(
            f"initial configuration: joint {name!r} at {x:.6g} is outside its stops [{lo:.6g}, {hi:.6g}] "
            "(the URDF limits); start inside them, or build the plant with hard_stops=False"
        )
    if max_speed is None:
        vl = plant.robot.velocity_limit
        max_speed = np.where(vl > 0, np.maximum(50.0, 20.0 * vl), 1e3)
    max_speed = np.broadcast_to(np.asarray(max_speed, dtype=float), (nv,))

    K = int(round(horizon / control_dt))
    n_sub = int(substeps)
    h = control_dt / n_sub
    rec = {
        "t": np.empty(K),
        "q": np.empty((K, nq)),
        "v": np.empty((K, nv)),
        "q_ref": np.empty((K, nq)),
        "v_ref": np.empty((K, nv)),
        "a_ref": np.empty((K, nv)),
        "error": np.empty((K, nv)),
        "commanded_torque": np.empty((K, nv)),
        "applied_torque": np.empty((K, nv)),
        "disturbance": np.empty((K, nv)),
        "fault_mode": np.zeros((K, nv), dtype=np.int8),
    }
    signals: dict[str, np.ndarray] = {}
    plant.reset()
    meas = sensor or (lambda t, q, v: (q, v))
    qm, vm = meas(0.0, q, v)
    controller.reset(0.0, State(qm, vm), control_dt)
    has_faults = bool(plant.faults)
    flat = is_flat(model)

    bar = None
    callback = progress if callable(progress) else None
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=K, unit="step", desc=f"{controller.name}", leave=False, mininterval=0.5)
    divergence: Divergence | None = None
    k_done = 0
    for k in range(K):
        t = k * control_dt
        ref = reference.sample(t)
        qm, vm = meas(t, q, v)
        try:
            u = controller.compute(t, State(qm, vm), ref)
        except ArithmeticError as exc:  # e.g. a compiled kernel dividing by an envelope gain that underflowed to 0
            err = np.abs(q - ref.q) if flat else np.abs(pin.difference(model, ref.q, q))
            j = int(np.argmax(np.where(np.isfinite(err), err, np.inf)))
            divergence = Divergence(t, names[j], f"the controller failed on this state ({type(exc).__name__}: {exc})")
            break
        tau = plant.actuate(t, u)
        d_now = plant.disturbance(t)
        rec["t"][k] = t
        rec["q"][k] = q
        rec["v"][k] = v
        rec["q_ref"][k] = ref.q
        rec["v_ref"][k] = ref.v
        rec["a_ref"][k] = ref.a
        rec["error"][k] = q - ref.q if flat else pin.difference(model, ref.q, q)
        rec["commanded_torque"][k] = u
        rec["applied_torque"][k] = tau
        rec["disturbance"][k] = d_now
        if has_faults:
            rec["fault_mode"][k] = plant.faults.mode_codes(t)
        tel = controller.telemetry()
        if tel:
            if not signals:
                signals = {key: np.full((K,) + np.shape(val), np.nan) for key, val in tel.items()}
            for key, val in tel.items():
                signals[key][k] = val
        k_done = k + 1
        if not math.isfinite(float(u.sum())):
            bad_u = np.flatnonzero(~np.isfinite(u))
            j = int(bad_u[0]) if bad_u.size else int(np.argmax(np.abs(u)))
            divergence = Divergence(t, names[j], "the controller's command is NaN or inf", "non-finite")
            break
        for s in range(n_sub):
            ts = t + s * h
            if s:
                tau = plant.actuate(ts, u)
            q, v = plant.step(ts, q, v, tau, h, integrator)
        if not (np.abs(v) <= max_speed).all() or not math.isfinite(float(q.sum())):
            bad = ~np.isfinite(v) | (np.abs(v) > max_speed)
            j = int(np.flatnonzero(bad)[0]) if np.any(bad) else 0
            finite = bool(np.isfinite(v[j]) and np.all(np.isfinite(q)))
            reason = f"runaway velocity {v[j]:.3g} rad/s (limit {max_speed[j]:.3g})" if finite else "state became NaN or inf"
            divergence = Divergence(t + control_dt, names[j], reason, "controller" if finite else "non-finite")
            break
        if bar is not None and k % 200 == 0:
            bar.update(200 if k else 1)
        if callback is not None and k % 1000 == 0:
            callback(k)
    if bar is not None:
        bar.close()

    rec = {key: val[:k_done] for key, val in rec.items()}
    signals = {key: val[:k_done] for key, val in signals.items()}
    return SimulationResult(
        signals=signals,
        joint_names=names,
        dt=control_dt,
        divergence=divergence,
        controller_report=controller.report(),
        controller_name=controller.name,
        **rec,
    )
