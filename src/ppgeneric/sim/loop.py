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

from ..dynamics import State, is_flat
from ..reference import Reference, RefSample
from .plant import INTEGRATORS, Plant

if TYPE_CHECKING:  # the loop duck-types its controller; the type is for readers
    from ..controllers.controller import Controller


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
        fault_mode: (K, nv) index in :data:`ppgeneric.sim.faults.MODES` of the active mode.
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
    start_step: int = 0,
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
        start_step: begin at sample ``start_step`` (time ``start_step * control_dt``) with ``(q0, v0)``
            the state there, the samples before it left NaN (the caller has them: a run that is known
            to agree with another one up to there continues it; see :func:`ppgeneric.feasibility.assess`).
            The plant is reset as for any run, so nothing of it may have happened before (a fault's latch).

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
    max_speed = np.ascontiguousarray(np.broadcast_to(np.asarray(max_speed, dtype=float), (nv,)))

    K = int(round(horizon / control_dt))
    k0 = int(start_step)
    if not 0 <= k0 < max(K, 1):
        raise ValueError(f"start_step must be in [0, {K}) (the samples of the horizon), got {start_step}")
    n_sub = int(substeps)
    h = control_dt / n_sub
    # the float recordings of (K, nv) share one block (rows of it are contiguous (K, nv) arrays), so that
    # the compiled loop records a sample with one kernel argument; q and q_ref have nq columns
    packed = REC_KEYS if nq == nv else tuple(k for k in REC_KEYS if k not in ("q", "q_ref"))
    block = np.empty((len(packed), K, nv))
    rec = {"t": np.arange(K) * control_dt}  # the same t = k dt as the loop's
    rec.update({key: block[i] for i, key in enumerate(packed)})
    for key in REC_KEYS:
        if key not in rec:
            rec[key] = np.empty((K, nq))
    rec["fault_mode"] = np.zeros((K, nv), dtype=np.int8)
    rec = {key: rec[key] for key in ("t",) + REC_KEYS + ("fault_mode",)}
    plant.reset()
    meas = sensor or (lambda t, q, v: (q, v))
    t0 = k0 * control_dt
    qm, vm = meas(t0, q, v)
    controller.reset(t0, State(qm, vm), control_dt)
    # telemetry: written by the controller into buffers it is handed, or copied from its dict
    layout = controller.telemetry_layout() if hasattr(controller, "telemetry_layout") else None  # duck-typed controllers copy
    signals: dict[str, np.ndarray] = {}
    if layout is not None:
        signals = _telemetry_buffers(layout, K)
        controller.bind_telemetry(signals)

    bar = None
    callback = progress if callable(progress) else None
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=K, unit="step", desc=f"{controller.name} (first step: loading compiled kernels)", leave=False, mininterval=0.5)
        bar.desc_after_first = controller.name
    loop = _loop_compiled if plant.compiled_step_supported() and _kernels() is not None else _loop_generic
    try:
        k_done, divergence, signals = loop(plant, controller, reference, sensor, meas, q, v, K, control_dt, n_sub, h,
                                           integrator, max_speed, rec, signals, layout is not None, bar, callback, k0)
    finally:
        if layout is not None:
            controller.bind_telemetry(None)
    if bar is not None:
        bar.close()

    rec = {key: val[:k_done] for key, val in rec.items()}
    signals = {key: val[:k_done] for key, val in signals.items()}
    if k0:  # the samples before the start are not this run's
        for key, val in list(rec.items()) + list(signals.items()):
            if key != "t":
                val[:k0] = 0 if val.dtype.kind in "iub" else np.nan
    return SimulationResult(
        signals=signals,
        joint_names=names,
        dt=control_dt,
        divergence=divergence,
        controller_report=controller.report(),
        controller_name=controller.name,
        **rec,
    )


#: float recordings of the loop, in the order of the rows of the compiled loop's record block
REC_KEYS = ("q", "v", "q_ref", "v_ref", "a_ref", "error", "commanded_torque", "applied_torque", "disturbance")


def _telemetry_buffers(layout: dict[str, tuple[int, ...]], K: int) -> dict[str, np.ndarray]:
    """NaN-filled ``(K, *shape)`` buffers per layout entry.

    Each run of consecutive entries of the same shape are the rows of one
    ``(m, K, *shape)`` block, in layout order (each row a contiguous array), so
    that a compiled controller can write a sample of all of them through one argument.
    """
    out: dict[str, np.ndarray] = {}
    runs: list[tuple[tuple[int, ...], list[str]]] = []
    for key, shape in layout.items():
        shape = tuple(shape)
        if runs and runs[-1][0] == shape:
            runs[-1][1].append(key)
        else:
            runs.append((shape, [key]))
    for shape, keys in runs:
        block = np.full((len(keys), K) + shape, np.nan)
        out.update({key: block[i] for i, key in enumerate(keys)})
    return out


_LK = None


def _kernels():
    """The compiled loop kernels, or ``None`` if numba is unavailable (then the numpy loop runs)."""
    global _LK
    if _LK is None:
        try:
            from . import _loop_kernels

            _LK = _loop_kernels
        except ImportError:  # pragma: no cover - numba missing
            _LK = False
    return _LK or None


def _divergence_of(t: float, q: np.ndarray, v: np.ndarray, max_speed: np.ndarray, names: list[str]) -> Divergence:
    bad = ~np.isfinite(v) | (np.abs(v) > max_speed)
    j = int(np.flatnonzero(bad)[0]) if np.any(bad) else (int(np.flatnonzero(~np.isfinite(q))[0]) if not np.all(np.isfinite(q)) else 0)
    finite = bool(np.isfinite(v[j]) and np.all(np.isfinite(q)))
    reason = f"runaway velocity {v[j]:.3g} rad/s (limit {max_speed[j]:.3g})" if finite else "state became NaN or inf"
    return Divergence(t, names[j], reason, "controller" if finite else "non-finite")


def _within(q: np.ndarray, v: np.ndarray, max_speed: np.ndarray) -> bool:
    """No runaway velocity and a finite state (the divergence test of a step)."""
    return bool((np.abs(v) <= max_speed).all() and np.isfinite(q).all())


def _command_divergence(t: float, u: np.ndarray, names: list[str]) -> Divergence:
    bad_u = np.flatnonzero(~np.isfinite(u))
    j = int(bad_u[0]) if bad_u.size else int(np.argmax(np.abs(u)))
    return Divergence(t, names[j], "the controller's command is NaN or inf", "non-finite")


def _compute_divergence(t: float, q: np.ndarray, q_ref: np.ndarray, exc: ArithmeticError, names: list[str], model, flat: bool) -> Divergence:
    """The controller raised on this state (e.g. a compiled kernel dividing by an envelope gain that underflowed to 0)."""
    err = np.abs(q - q_ref) if flat else np.abs(pin.difference(model, q_ref, q))
    j = int(np.argmax(np.where(np.isfinite(err), err, np.inf)))
    return Divergence(t, names[j], f"the controller failed on this state ({type(exc).__name__}: {exc})")


def _advance(bar, k: int) -> None:
    """Advance the progress bar at step ``k``: at the first step, restart its clock, so that its rate and ETA leave
    out the one-off loading (or compiling, on a fresh clone) of the numba kernels."""
    if k == 0:
        bar.reset()
        bar.set_description_str(getattr(bar, "desc_after_first", ""), refresh=False)
        bar.update(1)
    else:
        bar.update(200)


#: control samples per block of reference and disturbance evaluated at once
BLOCK = 256


def _loop_compiled(plant, controller, reference, sensor, meas, q, v, K, control_dt, n_sub, h, integrator, max_speed, rec, signals,
                   handed, bar, callback, k0=0):
    """The closed loop with the plant's vector arithmetic in compiled kernels (revolute/prismatic arms).

    The same operations as :func:`_loop_generic` and :meth:`Plant.step`, in the same order: the
    reference and the disturbance are evaluated per block of samples in one vectorised call each,
    the RK4 combinations between the four ABA calls and the recording run in numba.
    """
    LK = _kernels()
    model, data = plant.model, plant.data
    n = model.nv
    names = plant.robot.joint_names
    S = np.zeros((LK.ROWS, n))
    S[LK.Q], S[LK.V] = q, v
    S[LK.VISC], S[LK.COUL] = plant.viscous, plant.coulomb
    friction, cv = plant._has_friction, plant.coulomb_velocity
    Sq, Sv, Stau, Sqs, Sv2, Sv3, Sv4, Stot = (S[i] for i in (LK.Q, LK.V, LK.TAU, LK.QS, LK.V2, LK.V3, LK.V4, LK.TOT))
    ddq = data.ddq  # ABA's output, a live view into the plant's data
    aba = pin.aba
    stage, saturate, record, sat_record = LK.stage_p, LK.saturate, LK.record, LK.saturate_record
    finish = LK.rk4_finish if integrator == "rk4" else LK.euler_finish
    rk4 = integrator == "rk4"
    hh = 0.5 * h
    P = np.array([hh, h, float(friction), cv])
    lim, unlimited = plant.torque_limit, plant._unlimited
    faults = plant.faults
    has_faults = bool(faults)
    rqr, rvr, rar, rfm = rec["q_ref"], rec["v_ref"], rec["a_ref"], rec["fault_mode"]
    R = rec["q"].base  # the (9, K, n) record block, rows in the order of REC_KEYS
    assert R is not None and R.shape[0] == len(REC_KEYS) and all(rec[k].base is R for k in REC_KEYS)
    D = np.empty((3 * BLOCK * n_sub, n))
    sub = np.arange(n_sub) * h
    plain = getattr(type(controller).telemetry, "records_nothing", False) and "telemetry" not in vars(controller)
    tel_fn = None if (handed or plain) else controller.telemetry  # the base class records nothing
    divergence = None
    stops = plant.has_stops  # the free step is kept unless it ends beyond a stop (exactly as Plant.step decides)
    # the plant's own test compiled (the same comparisons), unless a subclass or the instance replaces it
    own_beyond = (type(plant).beyond_stops is Plant.beyond_stops and type(plant)._beyond is Plant._beyond
                  and not {"beyond_stops", "_beyond"} & set(vars(plant)))
    beyond, q_lo, q_hi = LK.beyond, plant._q_lower, plant._q_upper
    within = LK.within  # _within compiled: the divergence test after a step the plant redid
    locking = has_faults and faults.has_locking
    k_done = k0
    for k in range(k0, K):
        kb = k % BLOCK
        if kb == 0 or k == k0:  # a block of samples (a run started inside one evaluates it whole, as a full run does)
            kbs = k - kb
            k1 = min(kbs + BLOCK, K)
            ts = rec["t"][kbs:k1]
            reference.sample_into(ts, rqr[kbs:k1], rvr[kbs:k1], rar[kbs:k1])
            tp = (ts[:, None] + sub[None, :]).ravel()  # t + s h, as in the per-step loop
            grid = np.stack([tp, tp + hh, tp + h], axis=1).ravel()
            D[: len(grid)] = plant.disturbance.many(grid)
        t = k * control_dt
        qd = rqr[k]
        if sensor is not None:
            qm, vm = meas(t, Sq.copy(), Sv.copy())
        else:
            qm, vm = Sq.copy(), Sv.copy()
        controller.telemetry_row = k
        try:
            u = controller.compute(t, State(qm, vm), RefSample(qd, rvr[k], rar[k]))
        except ArithmeticError as exc:
            divergence = _compute_divergence(t, Sq, qd, exc, names, model, True)
            break
        if u.__class__ is not np.ndarray or u.dtype != np.float64:
            u = np.asarray(u, dtype=float)
        j0 = kb * n_sub
        if has_faults:
            finite_u = saturate(u, lim, unlimited, Stau)
            faults.apply(t, Stau, out=Stau)
            rfm[k] = faults.mode_codes(t)
            record(k, S, u, R, D, j0)
        else:  # also prepares the first ABA call of the step
            finite_u = sat_record(k, S, u, lim, unlimited, R, D, j0, P)
        if tel_fn is not None:
            tel = tel_fn()
            if tel:
                if not signals:
                    signals = {key: np.full((K,) + np.shape(val), np.nan) for key, val in tel.items()}
                for key, val in tel.items():
                    signals[key][k] = val
        k_done = k + 1
        if not finite_u:
            divergence = _command_divergence(t, u, names)
            break
        for s in range(n_sub):
            ts = t + s * h
            if s:
                Stau[:] = plant.actuate(ts, u)
            if locking and faults.locked_joints(ts).size:  # a jammed joint: the plant's constrained step
                Sq[:], Sv[:] = plant.step(ts, Sq.copy(), Sv.copy(), Stau.copy(), h, integrator)
                ok = within(Sq, Sv, max_speed)
                continue
            if stops:
                q0, v0 = Sq.copy(), Sv.copy()
            j = j0 + s
            if s or has_faults:
                stage(S, ddq, D, j, 0, P)
            aba(model, data, Sq, Sv, Stot)
            if rk4:
                stage(S, ddq, D, j, 1, P)
                aba(model, data, Sqs, Sv2, Stot)
                stage(S, ddq, D, j, 2, P)
                aba(model, data, Sqs, Sv3, Stot)
                stage(S, ddq, D, j, 3, P)
                aba(model, data, Sqs, Sv4, Stot)
            ok = finish(S, ddq, h, max_speed)
            if stops and (beyond(Sq, q_lo, q_hi) if own_beyond else plant.beyond_stops(Sq)):  # a stop reached (or rested on): redo, as Plant.step
                Sq[:], Sv[:] = plant.step(ts, q0, v0, Stau.copy(), h, integrator)
                ok = within(Sq, Sv, max_speed)
        if not ok:
            divergence = _divergence_of(t + control_dt, Sq, Sv, max_speed, names)
            break
        if bar is not None and k % 200 == 0:
            _advance(bar, k)
        if callback is not None and k % 1000 == 0:
            callback(k)
    return k_done, divergence, signals


def _loop_generic(plant, controller, reference, sensor, meas, q, v, K, control_dt, n_sub, h, integrator, max_speed, rec, signals,
                  handed, bar, callback, k0=0):
    """The closed loop in numpy, for any plant (``pin.integrate`` / ``pin.difference`` where ``nq != nv``)."""
    model = plant.model
    names = plant.robot.joint_names
    flat = is_flat(model)
    has_faults = bool(plant.faults)
    divergence: Divergence | None = None
    k_done = k0
    for k in range(k0, K):
        t = k * control_dt
        ref = reference.sample(t)
        qm, vm = meas(t, q, v)
        controller.telemetry_row = k
        try:
            u = controller.compute(t, State(qm, vm), ref)
        except ArithmeticError as exc:
            divergence = _compute_divergence(t, q, ref.q, exc, names, model, flat)
            break
        tau = plant.actuate(t, u)
        d_now = plant.disturbance(t)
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
        if not handed:
            tel = controller.telemetry()
            if tel:
                if not signals:
                    signals = {key: np.full((K,) + np.shape(val), np.nan) for key, val in tel.items()}
                for key, val in tel.items():
                    signals[key][k] = val
        k_done = k + 1
        if not math.isfinite(float(u.sum())):
            divergence = _command_divergence(t, u, names)
            break
        for s in range(n_sub):
            ts = t + s * h
            if s:
                tau = plant.actuate(ts, u)
            q, v = plant.step(ts, q, v, tau, h, integrator)
        if not (np.abs(v) <= max_speed).all() or not math.isfinite(float(q.sum())):
            divergence = _divergence_of(t + control_dt, q, v, max_speed, names)
            break
        if bar is not None and k % 200 == 0:
            _advance(bar, k)
        if callback is not None and k % 1000 == 0:
            callback(k)
    return k_done, divergence, signals
