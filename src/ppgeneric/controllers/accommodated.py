"""Fault accommodation: any controller, wrapped with a fault diagnoser (spec section 10).

:class:`Accommodated` runs a :class:`~ppgeneric.diagnosis.Diagnoser` on the
measured state and its own previous command, then

1. tells the inner controller the estimated effectiveness ``xi_hat``
   (:meth:`Controller.set_effectiveness`; RL-PPFTC divides its whole desired
   torque by it, spec section 7); a controller that ignores the belief (e.g.
   computed torque) has its torque divided by ``xi_hat`` here instead;
2. once a joint is declared dead, swaps the inner controller's nominal
   dynamics for :class:`PartitionedDynamics`: every model-based controller
   here computes its torque as ``self.dyn.inverse_dynamics(q, v, w)`` with
   ``w`` its desired acceleration, and the partitioned version returns the
   torques that give the *actuated* joints their desired accelerations with
   the dead joints passive (their torque is what the diagnoser says they still
   apply), instead of demanding torque from a dead joint and passing that
   demand on to the healthy ones through ``M0``;
3. sends 0 to a dead joint's drive (its command is not used).

With ``accommodate=False`` the wrapper only monitors: the diagnoser runs and
is recorded, the inner controller's command passes unchanged.

**Fast path (issue 18).** With a compiled diagnoser (no offset compensation, no demand-reading
sensitivity test) :meth:`Accommodated.compute` runs :meth:`Accommodated._compute_fast`: the same
operations in the same order, the wrapper's numpy arithmetic in small kernels of
:mod:`._accommodated_kernels` on the diagnoser's packed buffers (no ``Estimate`` per step, no setters),
RL-PPFTC's belief written into its packed row, and with RL-PPFTC's compiled step the diagnoser's
``crba`` and gravity of the measured ``q`` shared with it in one Pinocchio ``data`` (also the partitioned
dynamics' after a dead declaration). ``Accommodated(..., fast=False)`` (or ``.fast = False`` before a
run) keeps the general path, the reference: ``tests/test_accommodated_fast.py`` checks the two bit for bit.

Controllers never see the fault schedule; :data:`ORACLE_LABEL` marks the one
variant that is told it (through its scenario parameters, as plain data), as a
labelled upper bound for comparison.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import pinocchio as pin
from pydantic import BaseModel, ConfigDict, Field

from ..diagnosis.residual import Diagnoser, DiagnoserGains, OracleDiagnoser
from ..dynamics import solve_small
from ..fault_modes import FaultSpec
from ..model import Robot
from ..performance import PredefinedTimeTan
from ..reference import RefSample
from .computed_torque import ComputedTorque
from .controller import Controller, NominalDynamics, State

try:  # the fast path's kernels are optional: the general path below is the reference
    from ..diagnosis import _kernels as _DK
    from . import _accommodated_kernels as _AK
except ImportError:  # pragma: no cover - numba missing
    _DK = _AK = None

ORACLE_LABEL = "ORACLE (told the fault schedule; an upper bound for comparison, not a controller one could build)"


class PartitionedDynamics(NominalDynamics):
    """Nominal inverse dynamics with some joints passive (dead) and some locked, spec section 10 and issue 17.

    With actuated joints ``A``, passive joints ``P`` (dead and free to swing),
    locked joints ``L`` (jammed, or dead and resting on a hard stop: held at
    ``v_L = a_L = 0`` by a constraint whose torque is whatever it takes),
    ``h = C0 v + G0`` with ``v_L = 0`` and the passive joints' known torque
    ``tau_P``, for desired accelerations ``a_A*``::

        a_P = M_PP^-1 (tau_P - h_P - M_PA a_A*)
        tau_A = M_AA a_A* + M_AP a_P + h_A

    (``a_L = 0`` drops the ``L`` columns: with ``P`` empty this is the inverse
    dynamics of Pinocchio's ``buildReducedModel`` with ``L`` fixed at the measured
    position, ``tests/test_accommodation.py``). :meth:`inverse_dynamics` returns
    ``tau_A`` at the actuated joints and 0 at the others (their command is not used).
    On the nominal model, applying ``tau_A`` with ``tau_P`` at the passive joints
    and the locked joints held gives the actuated joints exactly ``a_A*``.

    Args:
        robot: the nominal robot.
        passive: boolean mask (nv,) of the dead joints (passive unless also in ``locked``).
        passive_torque: ``tau_P`` (one value per passive joint, or (nv,)) [N m].
        locked: boolean mask (nv,) of the locked joints (default none).

    """

    def __init__(self, robot: Robot, passive: np.ndarray, passive_torque: np.ndarray | float = 0.0,
                 locked: np.ndarray | None = None) -> None:
        super().__init__(robot)
        nv = self.model.nv
        self.locked = np.zeros(nv, dtype=bool) if locked is None else np.asarray(locked, dtype=bool).reshape(nv).copy()
        self.passive = np.asarray(passive, dtype=bool).reshape(nv).copy() & ~self.locked
        self.actuated = ~self.passive & ~self.locked
        self._P = np.flatnonzero(self.passive)
        self._A = np.flatnonzero(self.actuated)
        self._L = np.flatnonzero(self.locked)
        self._passive_index = self._P
        # the blocks' index tuples, made once (np.ix_ per call cost more than the solve); the same gathers
        P, A = self._P, self._A
        self._ix_PP, self._ix_PA, self._ix_AA, self._ix_AP = np.ix_(P, P), np.ix_(P, A), np.ix_(A, A), np.ix_(A, P)
        self.passive_torque = np.zeros(len(self._P))
        self.set_passive_torque(passive_torque)
        self.passive_acceleration = np.zeros(len(self._P))

    def set_passive_torque(self, tau: np.ndarray | float) -> None:
        """``tau_P`` [N m]: one value per passive joint, or a (nv,) vector to take them from."""
        nv, nP = self.model.nv, len(self._P)
        if tau.__class__ is np.ndarray and tau.dtype == np.float64 and tau.shape == (nv,) and nv != nP:
            self.passive_torque = tau[self._P]  # a fresh copy (the general path's values)
            return
        tau = np.asarray(tau, dtype=float)
        if tau.ndim == 1 and tau.size == nv and tau.size != nP:
            tau = tau[self._P]
        self.passive_torque = np.broadcast_to(tau, (nP,)).copy()

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        P, A, L = self._P, self._A, self._L
        if P.size == 0 and L.size == 0:
            return super().inverse_dynamics(q, v, a)
        if L.size:
            v = np.array(v, dtype=float)
            v[L] = 0.0
        M = self.mass(q)
        h = self.nonlinear(q, v)
        a_A = np.asarray(a, dtype=float)[A]
        tau = np.zeros(self.model.nv)
        if P.size:
            a_P = solve_small(M[self._ix_PP], self.passive_torque - h[P] - M[self._ix_PA] @ a_A)
            self.passive_acceleration = a_P
            tau[A] = M[self._ix_AA] @ a_A + M[self._ix_AP] @ a_P + h[A]
        else:
            tau[A] = M[self._ix_AA] @ a_A + h[A]
        return tau


class _FastPartitionedDynamics(PartitionedDynamics):
    """:class:`PartitionedDynamics` for the wrapper's fast path: the same operations, fewer of them in numpy.

    The blocks of ``M0`` and ``h`` are copied by one kernel (:func:`._accommodated_kernels.partition_blocks`)
    into arrays made once, the sums that assemble ``tau`` by another; the matrix products and the solve are
    numpy's, as in the general path (the same BLAS and LAPACK calls on the same shapes). ``mass_fresh``
    (set by the wrapper for one step): ``data.M`` already holds ``crba`` at this ``q``.
    """

    mass_fresh = False

    def __init__(self, robot: Robot, passive: np.ndarray, passive_torque: np.ndarray | float = 0.0,
                 locked: np.ndarray | None = None) -> None:
        super().__init__(robot, passive, passive_torque, locked)
        nP, nA = len(self._P), len(self._A)
        self._MPP, self._MPA, self._MAA, self._MAP = np.zeros((nP, nP)), np.zeros((nP, nA)), np.zeros((nA, nA)), np.zeros((nA, nP))
        self._hP, self._hA, self._aA = np.zeros(nP), np.zeros(nA), np.zeros(nA)
        self._y2 = np.zeros(nA)

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        P, A, L = self._P, self._A, self._L
        if P.size == 0 and L.size == 0:
            return NominalDynamics.inverse_dynamics(self, q, v, a)
        if L.size:
            v = np.array(v, dtype=float)
            v[L] = 0.0
        model, data = self.model, self.data
        if not self.mass_fresh:
            pin.crba(model, data, q)
        h = pin.nonLinearEffects(model, data, q, v)
        a = np.asarray(a, dtype=float)
        _AK.partition_blocks(data.M, h, a, P, A, self._MPP, self._MPA, self._MAA, self._MAP, self._hP, self._hA, self._aA)
        a_A = self._aA
        tau = np.empty(self.model.nv)
        if P.size:
            a_P = solve_small(self._MPP, self.passive_torque - self._hP - self._MPA @ a_A)
            self.passive_acceleration = a_P
            _AK.partition_torque(tau, A, self._MAA @ a_A, self._MAP @ a_P, self._hA, True)
        else:
            _AK.partition_torque(tau, A, self._MAA @ a_A, self._y2, self._hA, False)
        return tau


class _FastPlan:
    """The fast path's per-run constants and buffers (:meth:`Accommodated._fast_plan`)."""

    full = flat = gated = locks = rl = share = delay = resid = effdiv = inner_divides = False
    tr: Any = None
    dbufs: tuple = ()
    e = empty = xi = xi_inner = K = np.zeros(0)
    ix = np.zeros(0, dtype=np.int64)
    work = was = np.zeros((2, 0))
    xi_min_inner = 1.0
    gate_t = gates = np.zeros(0)
    gate_j = 0


def _handles_effectiveness(controller: Controller) -> bool:
    return type(controller).set_effectiveness is not Controller.set_effectiveness


class Accommodated(Controller):
    """A controller wrapped with a fault diagnoser and (optionally) accommodation.

    Args:
        inner: the controller to wrap (it keeps its own gains and state).
        diagnoser: a :class:`~ppgeneric.diagnosis.Diagnoser` (or the labelled oracle).
        accommodate: use the diagnosis (effectiveness, partitioned dynamics); ``False``: monitor only.
        xi_min: lower clip of the effectiveness the torque is divided by.
        offset_compensation: also subtract the estimated offset ``b_hat`` of the
            actuated joints from their command (a disturbance observer; off by default).
        name: the controller's name in reports (default ``inner.name + "_fdi"``).
        fast: run the compiled fast path where it applies (module docstring); False: the general path.
        gate_envelope: the envelope [rad] ``track_gate`` is a fraction of where the inner controller has no
            envelope of its own (computed torque; ``ctc_fdi``'s ``--robot`` defaults); ignored where it has one.
            With neither, there is no gate (``track_gate`` becomes None).

    """

    def __init__(
        self,
        inner: Controller,
        diagnoser: Diagnoser,
        accommodate: bool = True,
        xi_min: float = 0.05,
        offset_compensation: bool = False,
        name: str | None = None,
        residual_compensation: bool = False,
        effectiveness_division: bool = True,
        track_gate: float | None = None,
        fast: bool = True,
        gate_envelope: float | None = None,
    ) -> None:
        super().__init__(inner.robot, inner.torque_limit)
        if not 0 < xi_min <= 1:
            raise ValueError(f"xi_min must be in (0, 1], got {xi_min}")
        self.inner = inner
        self.diagnoser = diagnoser
        self.accommodate = bool(accommodate)
        self.xi_min = float(xi_min)
        self.offset_compensation = bool(offset_compensation)
        self.residual_compensation = bool(residual_compensation)
        self.effectiveness_division = bool(effectiveness_division)
        if track_gate is not None and not track_gate > 0:
            raise ValueError(f"track_gate must be > 0 (a fraction of the envelope), got {track_gate}")
        if gate_envelope is not None and not gate_envelope > 0:
            raise ValueError(f"gate_envelope must be > 0 rad, got {gate_envelope}")
        if getattr(inner, "transformation", None) is None and gate_envelope is None:
            track_gate = None  # a gate is a fraction of an envelope: the inner controller has none, and none was given
        self.track_gate = track_gate
        #: the envelope [rad] of the track gate where the inner controller has none of its own (e.g. computed torque)
        self.gate_envelope = None if gate_envelope is None else float(gate_envelope)
        if track_gate is not None and hasattr(diagnoser, "expect_off_track"):
            diagnoser.expect_off_track()  # the compiled observer then runs the kernel that knows the gate
        self.name = name or (f"{inner.name}_fdi" if accommodate else f"{inner.name}+diagnosis")
        self._inner_divides = _handles_effectiveness(inner)
        #: the diagnoser's sensitivity test reads the inner demand: only then is the cancellation tracked per step
        self._track_cancelled = bool(getattr(diagnoser, "reads_demand", False))
        self._nominal_dyn = inner.dyn
        self._u_prev = np.zeros(self.n)
        self._dead = np.zeros(self.n, dtype=bool)
        self._locked = np.zeros(self.n, dtype=bool)
        self._tel: dict[str, np.ndarray] = {}
        self._swaps: list[dict] = []
        #: run the compiled fast path where it applies (:meth:`_fast_plan`); False: always the general path (the reference)
        self.fast = bool(fast)

    @property
    def oracle(self) -> bool:
        return bool(getattr(self.diagnoser, "oracle", False))

    def reset(self, t0: float, state: State, dt: float) -> None:
        super().reset(t0, state, dt)
        self.inner.dyn = self._nominal_dyn
        self.inner.reset(t0, state, dt)
        self.diagnoser.reset(t0, state, dt)
        self._u_prev = np.zeros(self.n)
        self._dead = np.zeros(self.n, dtype=bool)
        self._locked = np.zeros(self.n, dtype=bool)
        self._swaps = []
        self._started = False
        self._share = False
        self._any_dead = False
        self._settled_gate = None
        self._plan = None
        self._shared_data = None

    _any_dead = False
    #: the fast path's plan for this run (:meth:`_fast_plan`; decided at the first sample), False: the general path
    _plan: Any = None
    #: the nominal ``data`` a fast run's partitioned dynamics share with the inner controller and the diagnoser
    _shared_data: Any = None

    def _repartition(self, t: float, dead: np.ndarray, locked: np.ndarray | None = None) -> None:
        locked = np.zeros(self.n, dtype=bool) if locked is None else locked & dead
        self._dead = dead.copy()
        self._locked = locked.copy()
        self._any_dead = bool(np.any(dead))
        if np.any(dead):
            if self._plan:  # the fast path's (the same numbers)
                self.inner.dyn = _FastPartitionedDynamics(self.robot, dead, locked=locked)
            else:
                self.inner.dyn = PartitionedDynamics(self.robot, dead, locked=locked)
            if self._shared_data is not None:  # the fast path: M0 and G0 evaluated once per sample, in one data
                self.inner.dyn.data = self._shared_data
        else:
            self.inner.dyn = self._nominal_dyn
        names = self.robot.joint_names
        self._swaps.append({"t": float(t), "dead": [names[i] for i in np.flatnonzero(dead)],
                            "locked": [names[i] for i in np.flatnonzero(locked)]})

    _settled_gate: np.ndarray | None = None

    def _off_track(self, t: float, state: State, ref: RefSample, e: np.ndarray | None = None) -> np.ndarray | None:
        """Joints whose error exceeds ``track_gate`` times the inner controller's envelope (None: no gate).

        ``e``: the tangent error ``q - q_ref`` if already computed. The predefined-time
        envelope is constant from ``T_d`` on (``aleph = aleph_inf``): its gate is computed
        once, at the first sample from ``T_d`` on, and reused (the same numbers).
        """
        tr = getattr(self.inner, "transformation", None)
        if self.track_gate is None:
            return None
        if e is None:
            e = self._nominal_dyn.error(state.q, ref.q)
        if tr is None:  # an inner controller without an envelope: the gate's own (gate_envelope)
            return np.abs(e) > self.track_gate * self.gate_envelope
        return np.abs(e) > self._gate(t, tr)

    def _gate(self, t: float, tr: Any) -> np.ndarray:
        """``track_gate`` times the inner controller's nominal envelope at ``t`` (settled: computed once)."""
        gate = self._settled_gate
        if gate is None:
            bound = tr.nominal_envelope(t) if hasattr(tr, "nominal_envelope") else tr.envelope(t)  # not a restarted one
            gate = self.track_gate * bound
            if isinstance(tr, PredefinedTimeTan) and t >= tr.T_d:
                self._settled_gate = gate
        return gate

    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        plan = self._plan
        if plan is None:
            plan = self._plan = self._fast_plan()
        if plan:
            return self._compute_fast(t, state, ref, plan)
        locks = getattr(self.diagnoser, "locks", False)
        e = self._nominal_dyn.error(state.q, ref.q) if (locks or self.track_gate is not None) else None
        if self.track_gate is not None:
            self.diagnoser.set_off_track(self._off_track(t, state, ref, e))
        if locks:  # the lock test needs to know whether a joint should move
            self.diagnoser.set_reference(e, ref.v)
        if not self.accommodate:  # a monitor: the diagnosis is recorded, not used
            return self._monitor(t, state, ref)
        if self._started:
            est = self.diagnoser.update(t, state, self._u_prev)
        else:  # the first sample: nothing applied yet
            est = self.diagnoser.estimate()
            self._started = True
        dead = est.dead
        locked = getattr(self.diagnoser, "locked", None)
        if dead.tobytes() != self._dead.tobytes() or (locked is not None and locked.tobytes() != self._locked.tobytes()):
            self._repartition(t, dead, locked)
        any_dead = self._any_dead  # == dead.any(): self._dead is dead now
        if self.effectiveness_division:
            xi = np.clip(est.xi_hat, self.xi_min, 1.0)
            if any_dead:
                xi[dead] = 1.0
        else:
            xi = np.ones(self.n)
        if any_dead:
            self.inner.dyn.set_passive_torque(self.diagnoser.passive_torque())
        self.inner.set_effectiveness(xi)
        self.inner.telemetry_row = self.telemetry_row
        u = np.array(self.inner.compute(t, state, ref), dtype=float)
        # what is subtracted from the inner controller's demand to cancel estimated disturbances: tracked
        # only for a diagnoser whose sensitivity test reads the demand (not in the per-step default path)
        cancelled = np.zeros(self.n) if self._track_cancelled else None
        if self.offset_compensation:
            ob = np.where(dead, 0.0, est.offset) / (1.0 if not self._inner_divides else xi)
            u = u - ob
            if cancelled is not None:
                cancelled += ob
        if self.residual_compensation:
            # disturbance observer: the momentum residual is the torque the nominal model cannot
            # explain, (xi - 1) u + gamma + d + model error, low-passed at K_O; cancel what the
            # effectiveness estimate does not already explain (all of it when xi_hat is not used)
            dist = est.residual - (xi - 1.0) * self.diagnoser.u_filtered if self.effectiveness_division else est.residual
            comp = dist - self.diagnoser.loss_filtered  # the residual models the nominal drive loss: cancel it too, as before
            if any_dead:
                comp = np.where(dead, 0.0, comp)
            u -= comp / xi if self.effectiveness_division else comp
            if cancelled is not None:  # the disturbance estimate is what is cancelled; the drive loss is the nominal model's
                dist = np.where(dead, 0.0, dist) if any_dead else dist
                cancelled += dist / xi if self.effectiveness_division else dist
        if not self._inner_divides:
            u /= xi
            if cancelled is not None:
                cancelled /= xi
        if any_dead:
            u[dead] = 0.0
            if cancelled is not None:
                cancelled[dead] = 0.0
        self.diagnoser.command_issued(t, u, cancelled, xi)
        self._u_prev = u
        if self._bound:
            self._record_diagnoser(self.telemetry_row)
        else:
            tel = dict(self.inner.telemetry())
            tel.update(self.diagnoser.telemetry())
            self._tel = tel
        return u

    # ------------------------------------------------------------------ the fast path (issue 18)
    def _fast_plan(self) -> "_FastPlan | bool":
        """Plan the compiled fast path for this run, or return False where only the general path applies.

        The fast path does the general path's operations in small kernels (:mod:`._accommodated_kernels`)
        on the diagnoser's packed buffers: a compiled diagnoser (``update_full``, or the xi_hat test's
        kernel), no offset compensation, no demand-reading sensitivity test; any residual compensation,
        effectiveness division and inner controller. With RL-PPFTC's compiled step (braking limit) on the
        same nominal model as the full-kernel diagnoser, the three share one Pinocchio ``data`` (also the
        partitioned dynamics after a dead declaration): the diagnoser's ``crba`` and gravity of the
        measured ``q`` are the inner controller's (the same ``q``: the same numbers), evaluated once.
        """
        D, inner = self.diagnoser, self.inner
        if not (self.fast and self.accommodate and _AK is not None and type(D) is Diagnoser and D._compiled):
            return False
        if self.offset_compensation or self._track_cancelled or D.reads_demand:
            return False
        tr = getattr(inner, "transformation", None)
        gated = self.track_gate is not None
        from .rl_ppftc import RLPPFTC

        cls = type(inner)
        rl = (isinstance(inner, RLPPFTC) and inner.backend == "numba" and cls.compute is RLPPFTC.compute
              and cls._compute_compiled is RLPPFTC._compute_compiled and cls.set_effectiveness is RLPPFTC.set_effectiveness)
        n = self.n
        plan = _FastPlan()
        plan.full = bool(D._full)
        plan.flat = bool(self._nominal_dyn.flat)
        plan.gated, plan.tr = gated, tr
        plan.locks = bool(D.locks)
        if (gated or plan.locks) and not plan.full:  # the xi_hat kernel knows neither (never the case: both select the full one)
            return False
        plan.rl = rl
        plan.share = (rl and plan.full and inner._brake and type(inner.dyn) is NominalDynamics and inner.dyn is self._nominal_dyn
                      and inner.dyn.model is D.dyn.model)
        if plan.share:
            D.dyn = inner.dyn
            self._shared_data = inner.dyn.data
        data = D.dyn.data
        plan.dbufs = (D._X, D._F, D._S, D._G, D._H, D._W, D._STP, data.M, data.C, data.g)  # live views of Pinocchio's outputs
        plan.resid, plan.effdiv, plan.inner_divides = self.residual_compensation, self.effectiveness_division, self._inner_divides
        plan.work = np.zeros((2, n))
        plan.e, plan.xi = plan.work
        plan.was = np.zeros((2, n), dtype=np.bool_)  # the partition's dead and locked joints, for the kernel
        plan.was[0], plan.was[1] = self._dead, self._locked
        plan.empty = np.zeros(0)
        if rl:  # the belief written straight into the inner controller's packed row (its set_effectiveness's clip)
            row = inner._rows["xi_hat"]
            inner.xi_hat = row
            inner._xi_changed = False
            if "xi_hat" in inner._tel:
                inner._tel["xi_hat"] = row
            plan.xi_inner, plan.xi_min_inner = row, float(inner.xi_min)
        else:
            plan.xi_inner, plan.xi_min_inner = plan.empty, 1.0
        K = np.zeros(7)
        K[_DK.K_FLAT], K[_DK.K_GATED], K[_DK.K_LOCKS] = plan.flat, plan.gated, plan.locks
        plan.delay = bool(D.gains.delay_steps)
        K[_DK.K_LOAD] = not plan.delay
        K[_DK.K_EFFDIV], K[_DK.K_XIMIN], K[_DK.K_XIMIN_INNER] = self.effectiveness_division, self.xi_min, plan.xi_min_inner
        plan.K = K
        plan.ix = _AK.indices()
        return plan

    #: samples of the tracking gate evaluated at once before ``T_d`` (:meth:`_gate_fast`)
    GATE_BLOCK = 512

    def _gate_fast(self, t: float, plan: "_FastPlan") -> np.ndarray:
        """:meth:`_gate` at ``t``, before ``T_d`` evaluated for a block of samples at once.

        A predefined-time envelope's gates for the next samples ``k dt`` (:meth:`PredefinedTimeTan.nominal_envelopes`:
        the same numbers), looked up while ``t`` is one of them.
        """
        tr = plan.tr
        if tr is None:  # an inner controller without an envelope: the gate's own, constant (set once, as _settled_gate)
            self._settled_gate = np.full(self.n, self.track_gate * self.gate_envelope)
            return self._settled_gate
        if not isinstance(tr, PredefinedTimeTan) or t >= tr.T_d:
            return self._gate(t, tr)
        ts, gates = plan.gate_t, plan.gates
        j = plan.gate_j
        if j < len(ts) and ts[j] == t:
            plan.gate_j = j + 1
            return gates[j]
        k = round(t / self.dt)
        if k * self.dt != t:  # not on the sample grid: the general path's evaluation
            return self._gate(t, tr)
        ts = np.arange(k, k + self.GATE_BLOCK) * self.dt
        ts = ts[ts < tr.T_d]
        plan.gate_t, plan.gates, plan.gate_j = ts, self.track_gate * tr.nominal_envelopes(ts), 1
        return plan.gates[0]

    def _compute_fast(self, t: float, state: State, ref: RefSample, plan: "_FastPlan") -> np.ndarray:
        """:meth:`compute`'s general path for the configurations of :meth:`_fast_plan`, the same numbers."""
        D = self.diagnoser
        q, v = state.q, state.v
        if not plan.flat:
            plan.e[:] = self._nominal_dyn.error(q, ref.q)
        gate = plan.empty
        if plan.gated:
            gate = self._settled_gate
            if gate is None:
                gate = self._gate_fast(t, plan)
        started = self._started
        bound = self._bound
        recorded = run = False
        k = -1
        X, F, S, G, H, W, STP, M, C, g = plan.dbufs
        if plan.full:
            if started and (not plan.delay or D._load_command(self._u_prev)):  # Diagnoser._update_full's Python part
                run = True
                q, v = D._full_inputs(state)
                if bound and D._tel_full is not D._tel_none:
                    k = self.telemetry_row
            # tell the diagnoser, its update (when run), the partition check and the divisors: one kernel
            T, i0, A, L = D._tel_full
            events, changed = _DK.fast_step(X, F, S, G, H, W, M, C, g, q, v, float(t), STP, k, T, i0, A, L, plan.K, plan.work,
                                            ref.q, ref.v, gate, self._u_prev, run, plan.was, plan.xi_inner)
            if run:
                D._full_done(t, events)
                recorded = k >= 0
        else:
            if started:  # the xi_hat test's kernel (nothing to tell it: no gate, no lock test)
                recorded = bool(D._update_compiled(t, state, self._u_prev, False, False, self.telemetry_row if bound else -1))
            changed = _DK.effectiveness(X, F, plan.K, plan.was, plan.work, plan.xi_inner)
        self._started = True
        inner = self.inner
        if changed:
            self._repartition(t, D.dead, D.locked)
            plan.was[0], plan.was[1] = self._dead, self._locked
        any_dead = self._any_dead
        if any_dead:
            inner.dyn.set_passive_torque(D.passive_torque())
        inner.telemetry_row = self.telemetry_row
        xi = plan.xi
        if plan.rl:
            fresh = plan.share and run
            if any_dead:  # the partitioned dynamics reuse this sample's M0 too
                inner.dyn.mass_fresh = fresh
            u_in = inner._compute_compiled(t, state, ref, fresh, False)
            if any_dead:
                inner.dyn.mass_fresh = False
        else:
            if plan.inner_divides:  # (else the base class's set_effectiveness: it ignores the belief)
                inner.set_effectiveness(xi.copy())
            u_in = inner.compute(t, state, ref)
            if not (u_in.__class__ is np.ndarray and u_in.dtype == np.float64 and u_in.ndim == 1 and u_in.flags.c_contiguous):
                u_in = np.array(u_in, dtype=float)
        u = np.empty(self.n)
        _AK.command(plan.ix, u_in, u, X, F, xi, plan.resid, plan.effdiv, plan.inner_divides)
        self._u_prev = u
        if bound:
            if not recorded:
                self._record_diagnoser(self.telemetry_row)
        else:
            tel = dict(inner.telemetry())
            tel.update(D.telemetry())
            self._tel = tel
        return u

    def _shares_mass_gravity(self) -> bool:
        """True when the inner controller's step leaves ``M0(q)`` and ``G0(q)`` of the measured ``q`` in its data.

        RL-PPFTC's compiled step with the braking limit evaluates both (``crba``,
        gravity) before its RNEA, which changes neither; the monitoring diagnoser
        then shares that nominal dynamics and evaluates only the Coriolis matrix.
        """
        from .controller import NominalDynamics
        from .rl_ppftc import RLPPFTC

        inner = self.inner
        return (isinstance(inner, RLPPFTC) and inner.backend == "numba" and inner._brake and type(inner.dyn) is NominalDynamics
                and inner.dyn.flat and getattr(self.diagnoser, "_compiled", False) and inner.dyn.model is self.diagnoser.dyn.model)

    def _monitor(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        """The inner controller's command unchanged, the diagnosis recorded beside it.

        The diagnoser's update at ``t`` uses the state at ``t`` and the previous
        command only, so it may run after the inner step (and then reuse its ``M0``, ``G0``).
        """
        row = self.telemetry_row if self._bound else -1
        recorded = False
        if not self._started:
            self._share = self._shares_mass_gravity()
            if self._share:
                self.diagnoser.dyn = self.inner.dyn
        elif not self._share:
            recorded = self.diagnoser.advance(t, state, self._u_prev, record_row=row)
        self.inner.telemetry_row = self.telemetry_row
        u = np.array(self.inner.compute(t, state, ref), dtype=float)
        if self._started and self._share:
            recorded = self.diagnoser.advance(t, state, self._u_prev, mass_gravity_fresh=True, record_row=row)
        self._started = True
        self.diagnoser.command_issued(t, u)
        self._u_prev = u
        if self._bound:
            if not recorded:
                self._record_diagnoser(self.telemetry_row)
        else:
            tel = dict(self.inner.telemetry())
            tel.update(self.diagnoser.telemetry())
            self._tel = tel
        return u

    def telemetry(self) -> dict[str, np.ndarray]:
        return self._tel

    _bound = False

    #: the diagnoser's telemetry buffers when the wrapper copies its dict into them (a diagnoser without a layout)
    _diag_bufs: tuple | None = None

    def telemetry_layout(self) -> dict[str, tuple[int, ...]] | None:
        inner, diag = self.inner.telemetry_layout(), getattr(self.diagnoser, "telemetry_layout", lambda: None)()
        if inner is None:
            return None
        if diag is None:  # the numpy diagnoser: the wrapper copies its dict into handed buffers (call after reset)
            diag = {k: np.shape(v) for k, v in self.diagnoser.telemetry().items()}
            if set(diag) & set(inner):
                return None
        return {**inner, **diag}

    def bind_telemetry(self, buffers: dict[str, np.ndarray] | None) -> None:
        self._bound = buffers is not None
        self._diag_bufs = None
        if buffers is None:
            self.inner.bind_telemetry(None)
            self.diagnoser.bind_telemetry(None)
            return
        layout = getattr(self.diagnoser, "telemetry_layout", lambda: None)()
        keys = set(layout) if layout is not None else set(self.diagnoser.telemetry())
        self.inner.bind_telemetry({k: v for k, v in buffers.items() if k not in keys})
        if layout is not None:
            self.diagnoser.bind_telemetry({k: v for k, v in buffers.items() if k in keys})
        else:
            self._diag_bufs = tuple(buffers[k] for k in self.diagnoser.telemetry())

    def _record_diagnoser(self, row: int) -> None:
        """This sample's diagnoser telemetry into the bound buffers (its own, or copied from its dict)."""
        if self._diag_bufs is None:
            self.diagnoser.record_telemetry(row)
        else:
            for buf, val in zip(self._diag_bufs, self.diagnoser.telemetry().values(), strict=True):
                buf[row] = val

    def report(self) -> dict:
        out = dict(self.inner.report())
        out["diagnosis"] = self.diagnoser.report()
        out["accommodation"] = {
            "accommodate": self.accommodate,
            "inner": self.inner.name,
            "effectiveness_division": "inner controller" if self._inner_divides else "wrapper",
            "offset_compensation": self.offset_compensation,
            "residual_compensation": self.residual_compensation,
            "repartitions": self._swaps,
        }
        if self.oracle:
            out["oracle"] = ORACLE_LABEL
        return out


# ---------------------------------------------------------------------------
# Scenario parameters and registration
# ---------------------------------------------------------------------------


class DiagnosisParams(BaseModel):
    """The diagnoser's parameters in a scenario (``[diagnosis]`` or ``[controller.diagnosis]``).

    Every field of :class:`~ppgeneric.diagnosis.DiagnoserGains`; ``delay_steps``
    defaults to the scenario's sensor delay (the latency of one's own sensing
    chain is something a real controller knows).
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    observer_gain: float = DiagnoserGains.observer_gain
    gamma_xi: float = DiagnoserGains.gamma_xi
    gamma_b: float = DiagnoserGains.gamma_b
    calibration: float = DiagnoserGains.calibration
    gamma_calibration: float = DiagnoserGains.gamma_calibration
    excitation: float = DiagnoserGains.excitation
    xi_leak: float = DiagnoserGains.xi_leak
    dead_threshold: float = DiagnoserGains.dead_threshold
    dwell: float = DiagnoserGains.dwell
    dead_test: str | None = Field(default=None, description="'sensitivity' or 'xi'; default: set by the controller's preset")
    window: float = DiagnoserGains.window
    significance: float = DiagnoserGains.significance
    dead_sensitivity: float = DiagnoserGains.dead_sensitivity
    sensitivity_command: Literal["applied", "demand"] | None = Field(
        default=None, description="the sensitivity test's command: 'applied' or 'demand' (issue 17); default: set by the controller's preset")
    test_excitation_fraction: float = DiagnoserGains.test_excitation_fraction
    delay_steps: int | Literal["sensor"] = "sensor"
    lock_test: bool | None = Field(default=None, description="locked-joint test (issue 17); default: set by the controller's preset")
    still_speed: float = DiagnoserGains.still_speed
    move_speed: float = DiagnoserGains.move_speed
    lock_time: float = DiagnoserGains.lock_time
    stop_tolerance: float = DiagnoserGains.stop_tolerance
    stop_margin: float = DiagnoserGains.stop_margin
    arm_gate: bool = DiagnoserGains.arm_gate

    def gains(self, ctx: dict, preset: str | None = None) -> DiagnoserGains:
        d = self.model_dump()
        if d["dead_test"] is None:
            d["dead_test"] = FDI_PRESETS.get(preset, FDI_PRESETS["spec"])["dead_test"]
        if d["lock_test"] is None:
            d["lock_test"] = FDI_PRESETS.get(preset, FDI_PRESETS["spec"])["lock_test"]
        if d["sensitivity_command"] is None:
            d["sensitivity_command"] = FDI_PRESETS.get(preset, FDI_PRESETS["spec"])["sensitivity_command"]
        if d["delay_steps"] == "sensor":
            d["delay_steps"] = int(ctx.get("measurement_delay_steps", 0))
        return DiagnoserGains(**d)


#: How RL-PPFTC + diagnosis + accommodation uses the diagnosis, per RL-PPFTC preset (issue 11,
#: docs/controller.md). ``"default"``, the design that holds on every arm: the torque is divided by
#: xi_hat and the part of the momentum residual that xi_hat does not explain is cancelled as a
#: disturbance estimate (in torque, so the same on a 0.001 and a 2 kg m^2 joint); a joint is declared
#: dead only by the sensitivity test and only while it is off track (|e| > track_gate x envelope), or another
#: joint is and the test suspected this one since before (the diagnoser's ``arm_gate``, issue 17).
#: ``"spec"`` / ``"paper"`` (the paper's two-link scenarios, spec section 10): xi_hat divides the
#: torque, dead when xi_hat < dead_threshold. ``lock_test`` (issue 17): the diagnoser tells a locked
#: joint (jammed, or dead on its hard stop) from a free dead one and the accommodation holds it
#: (``a = 0``); on in ``"default"``, off in the paper presets (their scenarios stay as the paper's).
#: ``sensitivity_command`` (issue 17): ``"applied"`` in every preset; ``"demand"`` (the inner controller's
#: demand) was measured and is not better; nor is ``test_excitation_fraction`` 0.01 (a scale-free significance) over
#: the absolute 1 N m (docs/campaigns/arms/controllers.md, last two sections).
FDI_PRESETS: dict[str, dict] = {
    "default": dict(residual_compensation=True, effectiveness_division=True, track_gate=0.5, dead_test="sensitivity", lock_test=True,
                    sensitivity_command="applied"),
    "spec": dict(residual_compensation=False, effectiveness_division=True, track_gate=None, dead_test="xi", lock_test=False,
                 sensitivity_command="applied"),
    "paper": dict(residual_compensation=False, effectiveness_division=True, track_gate=None, dead_test="xi", lock_test=False,
                  sensitivity_command="applied"),
}


class AccommodationParams(BaseModel):
    """How the diagnosis is used; unset fields come from :data:`FDI_PRESETS` for the controller's preset.

    ``residual_compensation``: subtract the momentum residual (a disturbance observer);
    ``effectiveness_division``: divide the torque by ``xi_hat``; ``track_gate``: a joint
    may be declared dead only while ``|e| > track_gate x`` its envelope, or while another joint's is and the
    joint was suspected since before (the diagnoser's ``arm_gate``; ``"off"``: no gate).
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    xi_min: float = 0.05
    offset_compensation: bool = False
    residual_compensation: bool | None = None
    effectiveness_division: bool | None = None
    track_gate: float | Literal["off"] | None = None
    envelope: float | None = Field(default=None, gt=0, description=(
        "the envelope [rad] track_gate is a fraction of, for an inner controller without one (ctc_fdi); "
        "default: none (no gate for such a controller)"))

    def resolved(self, preset: str | None) -> dict:
        """The fields with the preset's defaults filled in (``track_gate`` None = no gate)."""
        base = FDI_PRESETS.get(preset, FDI_PRESETS["spec"])
        d = self.model_dump()
        for k in ("residual_compensation", "effectiveness_division", "track_gate"):
            if d[k] is None:
                d[k] = base[k]
        if d["track_gate"] == "off":
            d["track_gate"] = None
        return d


#: One fault the ORACLE is told: the fields of a scenario's ``[[faults]]`` entry.
OracleFault = FaultSpec


def _diagnosis_params(p: Any, ctx: dict) -> DiagnosisParams:
    """The controller's own ``diagnosis`` table, else the scenario's ``[diagnosis]``, else defaults."""
    if p.diagnosis is not None:
        return p.diagnosis
    return ctx.get("diagnosis") or DiagnosisParams()


def _make_diagnoser(robot: Robot, p: Any, ctx: dict, inner: Controller) -> Diagnoser:
    return Diagnoser(robot, _diagnosis_params(p, ctx).gains(ctx, getattr(p, "preset", None)), torque_limit=inner.torque_limit)


def attach_diagnosis(controller: Controller, robot: Robot, params: DiagnosisParams | None, ctx: dict) -> Controller:
    """Wrap ``controller`` with a monitoring-only diagnoser if the scenario asks for one.

    An already accommodated controller is returned unchanged (it runs its own diagnoser).
    """
    if params is None or isinstance(controller, Accommodated):
        return controller
    diag = Diagnoser(robot, params.gains(ctx), torque_limit=controller.torque_limit)
    return Accommodated(controller, diag, accommodate=False)


#: The dead-joint declaration of the ``ctc_fdi`` comparison's ``run --robot`` defaults (issue 17, item 5;
#: docs/arms.md "Comparison controllers on any arm"): the recommended controller's (:data:`FDI_PRESETS`
#: ``"default"``), a joint is declared dead when it does not respond to its torque (the sensitivity test) and
#: only while it is off track, ``|e| > track_gate x`` the ``--robot`` envelope (``tan 0.2`` rad, the RL-PPFTC
#: preset ``"default"``'s; computed torque has no envelope of its own). The ``"spec"`` preset's ``xi_hat <
#: dead_threshold``, ungated, reads a model error as a dead joint where the joint's torque passes through zero
#: (the full arms campaign: fault-free, the 10-link chain's j6 and j5 declared dead at 4.56 s, excursion 11.7),
#: and a bias as a dead joint; the sensitivity test ungated declares a joint at 20 % effectiveness dead.
CTC_FDI_DECLARATION: dict = {"dead_test": FDI_PRESETS["default"]["dead_test"], "track_gate": FDI_PRESETS["default"]["track_gate"]}


def ctc_fdi_robot_defaults(robot: Robot, home: np.ndarray) -> dict:
    """``ctc_fdi``'s ``run --robot`` table: CTC's bandwidth rule and the recommended declaration (:data:`CTC_FDI_DECLARATION`)."""
    from .registry import comparison_bandwidth
    from .rl_ppftc import PRESET_ENVELOPE

    envelope = float(np.tan(PRESET_ENVELOPE["default"][0]))  # the --robot envelope, tan(0.2) = 0.2027 rad
    return {"omega": comparison_bandwidth(), "diagnosis": {"dead_test": CTC_FDI_DECLARATION["dead_test"]},
            "accommodation": {"track_gate": CTC_FDI_DECLARATION["track_gate"], "envelope": envelope}}


def _register() -> None:
    from . import registry as reg
    from .computed_torque import CTCParams
    from .rl_ppftc import RLPPFTCParams, _rl_ppftc

    class RLPPFTCFDIParams(RLPPFTCParams):
        """RL-PPFTC parameters plus ``diagnosis`` and ``accommodation`` tables."""

        diagnosis: DiagnosisParams | None = None
        accommodation: AccommodationParams = Field(default_factory=AccommodationParams)

    class RLPPFTCOracleParams(RLPPFTCFDIParams):
        """RL-PPFTC + accommodation, told the faults (``"scenario"``: copied from the scenario's ``[[faults]]``)."""

        faults: list[OracleFault] | Literal["scenario"] = "scenario"

    class CTCFDIParams(CTCParams):
        """Computed-torque parameters plus ``diagnosis`` and ``accommodation`` tables."""

        diagnosis: DiagnosisParams | None = None
        accommodation: AccommodationParams = Field(default_factory=AccommodationParams)

    def rl_ppftc_inner(robot: Robot, p: Any, ctx: dict) -> Controller:
        return _rl_ppftc(robot, RLPPFTCParams(**p.model_dump(include=set(RLPPFTCParams.model_fields))), ctx)

    def rl_ppftc_fdi(robot: Robot, p: RLPPFTCFDIParams, ctx: dict) -> Controller:
        inner = rl_ppftc_inner(robot, p, ctx)
        a = p.accommodation.resolved(p.preset)
        return Accommodated(inner, _make_diagnoser(robot, p, ctx, inner), xi_min=a["xi_min"],
                            offset_compensation=a["offset_compensation"], name="rl_ppftc_fdi",
                            residual_compensation=a["residual_compensation"],
                            effectiveness_division=a["effectiveness_division"], track_gate=a["track_gate"])

    def rl_ppftc_oracle(robot: Robot, p: RLPPFTCOracleParams, ctx: dict) -> Controller:
        if p.faults == "scenario":
            raise ValueError("rl_ppftc_oracle: faults = 'scenario' but the scenario builder did not copy the scenario's faults")
        inner = rl_ppftc_inner(robot, p, ctx)
        diag = OracleDiagnoser(robot, [f.model_dump() for f in p.faults], _diagnosis_params(p, ctx).gains(ctx),
                               torque_limit=inner.torque_limit)
        return Accommodated(inner, diag, xi_min=p.accommodation.xi_min,
                            offset_compensation=p.accommodation.offset_compensation, name="rl_ppftc_oracle")

    def ctc_fdi(robot: Robot, p: CTCFDIParams, ctx: dict) -> Controller:
        inner = ComputedTorque(robot, reg._arr(p.omega), torque_limit=ctx.get("torque_limit"))
        a = p.accommodation
        gate = None if a.track_gate in (None, "off") else a.track_gate
        return Accommodated(inner, _make_diagnoser(robot, p, ctx, inner), xi_min=a.xi_min,
                            offset_compensation=a.offset_compensation, name="ctc_fdi",
                            track_gate=gate, gate_envelope=a.envelope)

    reg.register("rl_ppftc_fdi", RLPPFTCFDIParams, rl_ppftc_fdi,
                 "RL-PPFTC + fault diagnosis (momentum residual, effectiveness, dead joints) + accommodation (spec section 10)",
                 display="RL-PPFTC+FDI")
    reg.register("rl_ppftc_oracle", RLPPFTCOracleParams, rl_ppftc_oracle,
                 f"RL-PPFTC + accommodation, {ORACLE_LABEL}", display="RL-PPFTC+oracle")
    reg.register("ctc_fdi", CTCFDIParams, ctc_fdi,
                 "computed torque + fault diagnosis + accommodation (torque divided by xi_hat, partitioned dynamics)",
                 display="CTC+FDI", robot_defaults=ctc_fdi_robot_defaults)


_register()

__all__ = ["ORACLE_LABEL", "Accommodated", "AccommodationParams", "DiagnosisParams", "PartitionedDynamics", "attach_diagnosis"]
