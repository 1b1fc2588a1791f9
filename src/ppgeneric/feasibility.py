"""Feasibility oracle: is a scenario's task physically possible on the TRUE plant with its faults?

This module knows the true plant and the fault schedule, so it is not a
controller module (``controllers/`` must not see either). It provides

- :class:`OracleComputedTorque`, a labelled ORACLE controller: exact
  partitioned computed torque on the true model (perturbed inertials,
  friction, disturbance, faults), torque limits respected;
- :func:`torque_requirement`, the static check along the reference: the
  actuator command the healthy joints need to follow the reference exactly,
  with the dead joints passive (stuck, outage) or locked (jammed), against
  what their actuators can still give;
- :func:`assess`, which combines both into a :class:`Feasibility` verdict,
  and :func:`assess_setup` for a built scenario.

Causal feasibility (issue 17). An ORACLE that knows each fault at its first
sample calls "feasible" faults no controller could answer: a controller must see
a fault before it can react. So the verdict ``feasible`` runs the ORACLE told each
fault only :data:`DETECTION_DELAY` (20 ms) after its start (and each end as late):
until then it controls the joint as it was. The informed ORACLE (told at once)
stays as ``feasible_informed``. Why 20 ms: docs/physics.md, "Causal feasibility".

Partitioned dynamics (docs/physics.md). At time ``t`` the joints split into
healthy ``H`` (actuated, maybe with a loss of effectiveness or a bias), passive
``P`` (a ``stuck`` actuator holding its torque, or an ``outage``: zero torque),
and held ``S`` (``jammed`` joints, and passive joints resting on a stop that
pushes): ``a_S = 0``. With ``M`` from ``crba`` and the generalised force
``f = d(t) - friction(v) - nle(q, v)`` of the true plant, and the healthy
accelerations ``a_H`` prescribed,

    M_PP a_P = tau_P + f_P - M_PH a_H            (passive joints follow)
    tau_H    = M_HH a_H + M_HP a_P - f_H          (torque the healthy joints must apply)

and the healthy actuator ``tau = xi u + b`` needs the command
``u_H = (tau_H - b_H) / xi_H`` inside ``|u| <= L`` (the plant's torque
limits). Per joint and time the *margin* is ``1 - |tau_H - b_H| / (xi_H L_H)``
= (available - needed) / available with available ``xi L`` and needed
``|tau - b|``: the exact condition for an actuator that applies
``[-xi L + b, xi L + b]``; the symmetric ``xi L - |b|`` of the issue is its
sign-independent lower bound. Joints without a limit have margin 1.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import pinocchio as pin

from .controllers.controller import Controller, State
from .dynamics import mirror_upper, solve_small
from .fault_modes import LOCKING, PASSIVE
from .reference import Reference, RefSample
from .sim.faults import MODES, Fault, FaultSchedule
from .sim.plant import Plant

#: detection delay of the causal ORACLE [s]: it is told of each fault (start or end) this long after it happens
#: (docs/physics.md, "Causal feasibility": a residual needs a few control periods to rise above its noise
#: threshold; 20 ms = 20 periods at 1 kHz, the order of a jammed joint's declaration by the diagnoser)
DETECTION_DELAY = 0.02

#: fault modes after which a joint is dead (no usable actuation)
PASSIVE_MODES = PASSIVE  # dead joints the dynamics still move (stuck, outage)
LOCKED_MODES = LOCKING  # dead joints held where they are (jammed)


# ---------------------------------------------------------------------------
# Fault state at a time
# ---------------------------------------------------------------------------


@dataclass
class FaultState:
    """What the faults do at one time, per joint (tangent indices).

    Attributes:
        xi: effectiveness of the healthy actuators (1, or a ``loe``'s value) [-].
        bias: additive torque of a ``bias`` [N m].
        passive: stuck or out joints (actuator gives ``passive_torque``).
        locked: jammed joints (``v = a = 0``).
        passive_torque: torque a passive joint's actuator applies [N m] (``nan``:
            a stuck torque not latched yet).
        active: the fault acting on each joint, or ``None``.
    """

    xi: np.ndarray
    bias: np.ndarray
    passive: np.ndarray
    locked: np.ndarray
    passive_torque: np.ndarray
    active: list[Fault | None]

    @property
    def dead(self) -> np.ndarray:
        return self.passive | self.locked


def known_fault(faults: FaultSchedule, joint: int, t: float, delay: float) -> Fault | None:
    """The fault an observer told ``delay`` late believes acts on ``joint`` at ``t``.

    A fault is known from ``start + delay`` until ``end + delay`` (the latest-starting
    one wins, as in :meth:`FaultSchedule.active_fault`); ``delay = 0`` is the truth.
    """
    if delay <= 0.0:
        return faults.active_fault(joint, t)
    current = None
    for f in faults.faults:  # sorted by start
        if f.joint == joint and f.start + delay <= t and (f.end is None or t < f.end + delay):
            current = f
    return current


def fault_state(faults: FaultSchedule, t: float, delay: float = 0.0, joints: Sequence[int] | None = None) -> FaultState:
    """The faults of ``faults`` at ``t`` (the latched torque of a stuck fault where it has latched).

    ``delay`` > 0: the faults as an observer told each start and end ``delay`` late
    knows them (:func:`known_fault`), with their values at ``t``. ``joints``: the
    joints that have faults at all (a speed-up; the others are healthy), default all.
    """
    n = faults.n
    xi, bias = np.ones(n), np.zeros(n)
    passive, locked = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    ptau = np.zeros(n)
    active: list[Fault | None] = [None] * n
    for i in range(n) if joints is None else joints:
        f = known_fault(faults, i, t, delay)
        active[i] = f
        if f is None:
            continue
        if f.mode == "loe":
            xi[i] = f.effectiveness
        elif f.mode == "bias":
            bias[i] = (f.value or 0.0) + f.amplitude * math.sin(f.omega * t)
        elif f.mode in PASSIVE_MODES:
            passive[i] = True
            if f.mode == "stuck":
                held = faults.stuck_torque(f)
                ptau[i] = np.nan if held is None else held
        elif f.mode in LOCKED_MODES:
            locked[i] = True
    return FaultState(xi, bias, passive, locked, ptau, active)


# ---------------------------------------------------------------------------
# Partitioned inverse dynamics
# ---------------------------------------------------------------------------


class _Partitioned:
    """``M``, ``nle`` of the true plant and the partitioned solve, with its own Pinocchio data.

    Per step it makes the numpy calls of the plain formulas and no others: the index arrays of a
    passive/held split are made once per split (:meth:`_partition`), the small solve calls LAPACK
    without ``np.linalg.solve``'s wrapper (:func:`~ppgeneric.dynamics.solve_small`, the same numbers).
    """

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.model = plant.model
        self.data = self.model.createData()
        self.n = self.model.nv
        self._lower = np.tri(self.n, self.n, -1, dtype=bool)  # strictly below the diagonal
        self._parts: dict = {}  # (passive, held) bytes -> _partition's tuple
        self._none = np.zeros(self.n, dtype=bool).tobytes()

    def solve(
        self,
        t: float,
        q: np.ndarray,
        v: np.ndarray,
        a_H: np.ndarray,
        passive: np.ndarray,
        held: np.ndarray,
        tau_P: np.ndarray,
        d: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(tau, a, held)``: joint torques the healthy joints must apply and all accelerations.

        ``a_H`` (nv,) is read on the healthy joints (neither passive nor held);
        ``tau_P`` (nv,) on the passive ones. A passive joint resting on a stop
        whose free acceleration points into it is added to ``held``.
        """
        plant = self.plant
        M = mirror_upper(pin.crba(self.model, self.data, q), self._lower)  # crba fills the upper triangle
        h = pin.nonLinearEffects(self.model, self.data, q, v)
        f = (plant.disturbance(t) if d is None else d) - h
        if plant._has_friction:
            f = f - plant.friction(v)
        pb, hb = passive.tobytes(), held.tobytes()
        if pb == self._none and hb == self._none:  # every joint healthy: a = a_H (the loop below, without its bookkeeping)
            return M @ a_H - f, a_H.copy(), held.copy()
        held = held.copy()
        for _ in range(self.n + 1):
            P, H, ix_PH, ix_PP, stops = self._partition(passive, held, pb, hb)
            a = np.zeros(self.n)
            aHH = a_H[H]
            a[H] = aHH
            if P.size:
                rhs = tau_P[P] + f[P] - M[ix_PH] @ aHH
                a[P] = solve_small(M[ix_PP], rhs)
                if stops:
                    pushed = self._pushed_into_stop(q, v, a, stops)
                    if pushed:
                        held[pushed] = True
                        hb = held.tobytes()
                        continue
            tau = M @ a - f
            return tau, a, held
        raise RuntimeError("partitioned solve did not settle")  # pragma: no cover

    def _partition(self, passive: np.ndarray, held: np.ndarray, pb: bytes | None = None, hb: bytes | None = None) -> tuple:
        """``(P, H, ix_PH, ix_PP, stops)`` of a passive/held split, cached (it changes only with the fault state or a hold).

        ``stops``: ``(v index, q index, lower, upper)`` of the stops of the passive joints ``P``.
        ``pb``, ``hb``: ``passive.tobytes()``, ``held.tobytes()`` if the caller has them.
        """
        key = (passive.tobytes() if pb is None else pb, held.tobytes() if hb is None else hb)
        part = self._parts.get(key)
        if part is None:
            P = np.flatnonzero(passive & ~held)
            H = np.flatnonzero(~passive & ~held)
            plant = self.plant
            stops = []
            if plant._has_stops:
                inP = set(P.tolist())
                for k, i in enumerate(plant.stop_v):
                    if int(i) in inP:
                        stops.append((int(i), int(plant._stop_q[k]), float(plant.stop_lower[k]), float(plant.stop_upper[k])))
            part = (P, H, np.ix_(P, H), np.ix_(P, P), tuple(stops))
            self._parts[key] = part
        return part

    @staticmethod
    def _pushed_into_stop(q: np.ndarray, v: np.ndarray, a: np.ndarray, stops: tuple) -> list[int]:
        """The passive joints (of ``stops``, see :meth:`_partition`) resting on a stop whose acceleration ``a`` points into it."""
        out = []
        for i, iq, lo, hi in stops:
            qi, vi, ai = q[iq], v[i], a[i]
            if (qi >= hi and vi >= 0 and ai > 0) or (qi <= lo and vi <= 0 and ai < 0):
                out.append(i)
        return out


# ---------------------------------------------------------------------------
# The ORACLE controller
# ---------------------------------------------------------------------------


class OracleComputedTorque(Controller):
    """ORACLE partitioned CTC (knows true plant and faults): an upper bound, for comparison only.

    Exact computed torque on the TRUE plant: its perturbed model, friction,
    disturbance and fault schedule (it reads ``plant.faults``). Healthy
    joints get ``a_H = a_d - Kd e' - Kp e`` (``Kp = omega^2``, ``Kd = 2 omega``)
    through the partitioned dynamics of the module docstring, with a loss of
    effectiveness divided out and a bias subtracted; dead joints are passive
    (stuck, outage) or locked (jammed), and their reference is ignored. The
    command is clipped to the plant's torque limits. A stuck actuator latches
    the command of the step its fault starts in: the oracle sends it the
    previous command (continuity) and knows the latched value afterwards.

    With ``detection_delay`` > 0 it is the *causal* ORACLE: told each fault's
    start (and end) only that long after it happens (:func:`known_fault`); until
    then it controls the joint as it was, still on the exact true model.

    Args:
        plant: the true plant (model, friction, disturbance, faults, limits).
        omega: error-dynamics natural frequency [rad/s].
        detection_delay: how late it is told of each fault [s] (0: informed).
    """

    name = "oracle_ctc"
    label = "ORACLE partitioned CTC (knows true plant and faults)"
    oracle = True

    def __init__(self, plant: Plant, omega: float = 20.0, detection_delay: float = 0.0) -> None:
        super().__init__(plant.robot, torque_limit=plant.torque_limit)
        if not omega > 0:
            raise ValueError(f"oracle: omega must be > 0 rad/s, got {omega}")
        if not (detection_delay >= 0 and math.isfinite(detection_delay)):
            raise ValueError(f"oracle: detection_delay must be a finite time >= 0 s, got {detection_delay}")
        self.delay = float(detection_delay)
        self.plant = plant
        self.kp, self.kd = omega**2, 2.0 * omega
        self._pd = _Partitioned(plant)
        self._u = np.zeros(self.n)
        self._model = plant.model
        from .dynamics import is_flat

        self._flat = is_flat(plant.model)
        faults = plant.faults
        #: the joints with a fault, and the first time any fault is known: before it the faults
        #: change nothing (xi = 1, no bias, nothing dead), so the fault-free branch gives the same command
        self._fault_joints = sorted({f.joint for f in faults.faults}) if faults else []
        self._first_known = min(f.start for f in faults.faults) + max(self.delay, 0.0) if faults else math.inf
        #: the fault state is constant between the times a fault start or end becomes known (unless a bias is
        #: sinusoidal, or a stuck torque has not latched yet): :meth:`compute` keeps it per such interval
        fl = faults.faults if faults else []
        self._edges = np.array(sorted({f.start + self.delay for f in fl} | {f.end + self.delay for f in fl if f.end is not None}))
        self._edge_list = [float(x) for x in self._edges]
        self._sinusoidal = any(f.mode == "bias" and f.amplitude != 0.0 for f in fl)
        self._fs_key, self._fs = -1, None
        self._no_joint = np.zeros(self.n, dtype=bool)
        self._zero = np.zeros(self.n)
        self._mask_cache: dict = {}

    def reset(self, t0: float, state: State, dt: float) -> None:
        super().reset(t0, state, dt)
        self._u = np.zeros(self.n)
        self._fs_key, self._fs = -1, None

    def compute(self, t: float, state: State, ref: RefSample) -> np.ndarray:
        faults = self.plant.faults
        q, v = state.q, state.v
        e = q - ref.q if self._flat else pin.difference(self._model, ref.q, q)
        a_star = ref.a - self.kd * (v - ref.v) - self.kp * e
        if not faults or t < self._first_known:
            fs = None
            passive = held = self._no_joint  # read only (the solve copies ``held`` before it adds to it)
            tau_P = self._zero
        else:
            fs, latched = self._fault_state(t)
            passive, held = fs.passive, fs.locked
            if latched:  # no stuck torque left to latch: read only
                tau_P = fs.passive_torque
            else:
                tau_P = fs.passive_torque.copy()
                unlatched = np.isnan(tau_P)
                tau_P[unlatched] = self._u[unlatched]  # latches this step's command: keep the previous one
        tau, _, held = self._pd.solve(t, q, v, a_star, passive, held, tau_P)
        u = tau  # a fresh array of the solve's, not kept by it
        if fs is not None:
            healthy, dead, held_only = self._masks(passive, held)
            u[healthy] = (tau[healthy] - fs.bias[healthy]) / fs.xi[healthy]
            u[dead] = tau_P[dead]
            u[held_only] = 0.0
        np.maximum(u, -self.torque_limit, out=u)
        np.minimum(u, self.torque_limit, out=u)
        self._u = u
        return u

    def _masks(self, passive: np.ndarray, held: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices of the healthy (``~passive & ~held``), the passive, and the held-not-passive joints, per split."""
        key = (passive.tobytes(), held.tobytes())
        m = self._mask_cache.get(key)
        if m is None:
            m = (np.flatnonzero(~passive & ~held), np.flatnonzero(passive), np.flatnonzero(held & ~passive))
            self._mask_cache[key] = m
        return m

    def _fault_state(self, t: float) -> tuple[FaultState, bool]:
        """``fault_state(faults, t, delay, fault joints)``, reused while no fault start or end becomes known.

        And whether it is reused (no sinusoidal bias, every stuck torque latched).
        """
        key = bisect.bisect_right(self._edge_list, t)  # == np.searchsorted(edges, t, side="right")
        if key == self._fs_key and self._fs is not None:
            return self._fs, True
        fs = fault_state(self.plant.faults, t, self.delay, self._fault_joints)
        if self._sinusoidal or np.isnan(fs.passive_torque).any():  # depends on t, or may latch: not reused
            self._fs_key, self._fs = -1, None
            return fs, not np.isnan(fs.passive_torque).any()
        self._fs_key, self._fs = key, fs
        return fs, True


# ---------------------------------------------------------------------------
# Static check along the reference
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class TorqueRequirement:
    """The healthy joints' needs along the reference (see the module docstring).

    Shapes: ``K`` samples, ``nv`` joints.

    Attributes:
        t: (K,) sample times [s].
        needed: (K, nv) ``|tau - b|`` the healthy joints need [N m] (``nan`` on dead joints).
        available: (K, nv) ``xi L`` [N m] (``inf`` without a limit, ``nan`` on dead joints).
        margin: (K, nv) ``1 - needed / available`` (``nan`` on dead joints).
        out_of_range: (K, nv) the reference is outside the joint's stops (healthy joints).
        dead: (K, nv) the joint is stuck, out or jammed.
    """

    t: np.ndarray
    needed: np.ndarray
    available: np.ndarray
    margin: np.ndarray
    out_of_range: np.ndarray
    dead: np.ndarray


def torque_requirement(
    plant: Plant,
    reference: Reference,
    horizon: float,
    dt: float = 1e-3,
    faults: FaultSchedule | None = None,
) -> TorqueRequirement:
    """Torque the healthy joints need to follow ``reference`` exactly on the true plant.

    The healthy joints move on the reference; a joint that dies (stuck,
    outage) starts its passive motion from the reference at its fault's
    start and is integrated (semi-implicit Euler at ``dt``, with the plant's
    stops: inelastic, held while pushed); a jammed joint is held where the
    reference was at its start. A stuck actuator without a given value holds
    the torque the joint needed at the previous sample.

    Args:
        plant: the true plant (model, friction, disturbance, torque limits).
        reference: the task ``q_d, v_d, a_d``.
        horizon: time span [s].
        dt: sample period [s].
        faults: schedule to assess (default ``plant.faults``); not modified.
    """
    faults = plant.faults if faults is None else faults
    schedule = FaultSchedule(faults.n, faults.faults)  # own latch state
    model = plant.model
    data = model.createData()
    n = model.nv
    pd = _Partitioned(plant)
    K = int(round(horizon / dt))
    lim = plant.torque_limit
    times = np.arange(K) * dt
    TAU = np.zeros((K, n))
    XI = np.ones((K, n))
    BIAS = np.zeros((K, n))
    dead_rec = np.zeros((K, n), dtype=bool)
    out_rng = np.zeros((K, n), dtype=bool)
    q_dead = None  # configuration carrying the dead joints' own state
    v_dead = np.zeros(n)
    was_dead = np.zeros(n, dtype=bool)
    last_tau = np.zeros(n)
    stuck_latch: dict[int, float] = {}
    idx_q = {model.joints[j].idx_v: (model.joints[j].idx_q, model.joints[j].nq) for j in range(1, model.njoints)}
    edges = np.array(sorted({f.start for f in schedule.faults} | {f.end for f in schedule.faults if f.end is not None}))
    sinusoidal = any(f.mode == "bias" and f.amplitude != 0.0 for f in schedule.faults)
    interval, fs = -1, None
    # the reference at every sample in one call (the same numbers as reference.sample(t), as the simulation loop uses)
    QR, VR, AR = np.empty((K, model.nq)), np.empty((K, n)), np.empty((K, n))
    if K:
        reference.sample_into(times, QR, VR, AR)
    # the friction of the reference velocity at every sample in one call: the healthy samples' (numpy's
    # elementwise tanh gives each row the numbers of a per-sample call, scripts/feasibility_exactness.py)
    FR = plant.friction(VR) if (plant._has_friction and K) else None
    edge_list = [float(x) for x in edges]
    stops_of: dict[bytes, list] = {}  # passive set -> (stop index, v index, q index, lower, upper) of its joints' stops
    for k in range(K):
        t = float(times[k])
        ref = RefSample(QR[k], VR[k], AR[k])
        key = bisect.bisect_right(edge_list, t)  # == np.searchsorted(edges, t, side="right")
        if key != interval or sinusoidal:
            fs, interval = fault_state(schedule, t), key
            dead = fs.dead
            any_passive = bool(fs.passive.any())
            for i in np.flatnonzero(dead & ~was_dead):  # starts dying now: from the reference, at rest if jammed
                if q_dead is None:
                    q_dead = ref.q.copy()
                iq, nq = idx_q[i]
                q_dead[iq : iq + nq] = ref.q[iq : iq + nq]
                v_dead[i] = 0.0 if fs.locked[i] else ref.v[i]
                f = fs.active[i]
                if f is not None and f.mode == "stuck":
                    stuck_latch[i] = f.value if f.value is not None else float(last_tau[i])
            was_dead = dead.copy()
            dead_idx = np.flatnonzero(dead)
            tau_P = np.zeros(n)
            for i, val in stuck_latch.items():
                if fs.passive[i]:
                    tau_P[i] = val
        XI[k], BIAS[k], dead_rec[k] = fs.xi, fs.bias, dead
        if not dead_idx.size:  # all healthy: plain inverse dynamics of the true plant
            d = plant.disturbance(t)
            tau = pin.rnea(model, data, ref.q, ref.v, ref.a) - d
            if FR is not None:
                tau += FR[k]
            last_tau = tau  # == np.where(dead, last_tau, tau) with nothing dead (tau is not changed after)
        elif not any_passive:  # jammed joints only: held, the others on the reference
            q, v, a = ref.q.copy(), ref.v.copy(), ref.a.copy()
            for i in dead_idx:
                iq, nq = idx_q[i]
                q[iq : iq + nq] = q_dead[iq : iq + nq]
            v[dead_idx] = 0.0
            a[dead_idx] = 0.0
            tau = pin.rnea(model, data, q, v, a) - plant.disturbance(t)
            if plant._has_friction:
                tau += plant.friction(v)
        else:
            q, v = ref.q.copy(), ref.v.copy()
            for i in dead_idx:
                iq, nq = idx_q[i]
                q[iq : iq + nq] = q_dead[iq : iq + nq]
                v[i] = v_dead[i]
            tau, a, held = pd.solve(t, q, v, ref.a, fs.passive, fs.locked, tau_P)
            # passive joints move on (semi-implicit Euler); held ones stay
            P = np.flatnonzero(fs.passive & ~held)
            if P.size:
                v_dead[P] += dt * a[P]
                dq = np.zeros(n)
                dq[P] = dt * v_dead[P]
                q_new = pin.integrate(model, q, dq)
                for i in P:
                    iq, nq = idx_q[i]
                    q_dead[iq : iq + nq] = q_new[iq : iq + nq]
                if plant._has_stops:  # inelastic stop (the passive joint alone: healthy joints are prescribed)
                    pk = P.tobytes()
                    pstops = stops_of.get(pk)
                    if pstops is None:  # the stops of the joints in P, in the order of plant.stop_v
                        inP = set(P.tolist())
                        pstops = stops_of[pk] = [(int(i), int(plant._stop_q[j]), plant.stop_lower[j], plant.stop_upper[j])
                                                 for j, i in enumerate(plant.stop_v) if int(i) in inP]
                    for i, iq, lo, hi in pstops:
                        if q_dead[iq] >= hi or q_dead[iq] <= lo:
                            q_dead[iq] = min(max(q_dead[iq], lo), hi)
                            v_dead[i] = 0.0
            v_dead[held] = 0.0
            last_tau = np.where(dead, last_tau, tau)
        TAU[k] = tau
    if plant._has_stops and K:  # the reference outside a joint's stops (all samples at once)
        qs = QR[:, plant._stop_q]
        out_rng[:, plant.stop_v] = (qs > plant.stop_upper + 1e-9) | (qs < plant.stop_lower - 1e-9)
    healthy = ~dead_rec
    out_rng &= healthy
    needed = np.where(healthy, np.abs(TAU - BIAS), np.nan)
    available = np.where(healthy, XI * lim, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        margin = np.where(np.isfinite(available), 1.0 - needed / available, 1.0)
    margin = np.where(healthy, margin, np.nan)
    out = {"needed": needed, "available": available, "margin": margin}
    return TorqueRequirement(times, out["needed"], out["available"], out["margin"], out_rng, dead_rec)


# ---------------------------------------------------------------------------
# The verdict
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Feasibility:
    """Is the task physically possible on the true plant with its faults?

    Attributes:
        feasible: the static check holds (margin >= 0, reference inside the
            stops) and, if run, the *causal* ORACLE (told each fault
            ``detection_delay`` late) tracked the healthy joints inside the
            envelope.
        margin: min over time and healthy joints of (available - needed) /
            available from the static check [-]; negative: infeasible; 1 if no
            joint has a torque limit. A reference outside a joint's stops
            caps it at ``-(overshoot / range)``.
        reason: one sentence saying why (or ``"feasible"``).
        dead_joints: joints stuck, out or jammed at some time.
        limiting_joint: joint of the smallest margin (or of the failure).
        limiting_time: time of it [s].
        oracle_tracked: the ORACLE's healthy joints stayed inside the envelope
            (``None``: closed loop not run).
        oracle_ratio: largest ``|e| / envelope`` of the ORACLE on the counted
            samples (``nan`` if none or not run).
        wall_time: seconds the assessment took (static, closed loops).
        feasible_informed: the same verdict with the informed ORACLE (told each
            fault at its first sample): ``feasible`` implies it in practice, not by
            construction (both are simulations).
        oracle_ratio_informed: the informed ORACLE's ``oracle_ratio``.
        detection_delay: the causal ORACLE's delay [s].
    """

    feasible: bool
    margin: float
    reason: str
    dead_joints: tuple[str, ...] = ()
    limiting_joint: str | None = None
    limiting_time: float | None = None
    oracle_tracked: bool | None = None
    oracle_ratio: float = float("nan")
    wall_time: tuple[float, float] = (0.0, 0.0)
    details: dict = field(default_factory=dict, compare=False)
    feasible_informed: bool | None = None
    oracle_ratio_informed: float = float("nan")
    detection_delay: float = DETECTION_DELAY

    def as_record(self) -> dict:
        """Flat fields for a results row (``feasible``, ``feasibility_margin``, ...)."""
        return {
            "feasible": self.feasible,
            "feasible_informed": self.feasible_informed,
            "feasibility_margin": self.margin,
            "feasibility_reason": self.reason,
            "dead_joints": ";".join(self.dead_joints),
            "limiting_joint": self.limiting_joint,
            "limiting_time": self.limiting_time,
            "oracle_tracked": self.oracle_tracked,
            "oracle_ratio": self.oracle_ratio,
            "oracle_ratio_informed": self.oracle_ratio_informed,
            "detection_delay": self.detection_delay,
        }


def counted_samples(t: np.ndarray, faults: FaultSchedule, T_d: float, dead: np.ndarray) -> np.ndarray:
    """(K, nv) mask: healthy joint, ``t >= T_d``, and outside ``[t_e, t_e + T_d)`` of every fault start or end ``t_e``."""
    ok = np.broadcast_to((t >= T_d)[:, None], dead.shape) & ~dead
    for f in faults.faults:
        for edge in (f.start, f.end):
            if edge is not None:
                ok = ok & ~((t >= edge) & (t < edge + T_d))[:, None]
    return ok


def shared_samples(prefix, faults: FaultSchedule) -> int:
    """How many samples of ``prefix`` (an ORACLE run on the plant with ``faults``) any ORACLE run shares with it.

    Until the first fault starts, an ORACLE, however late it is told, controls the fault-free plant
    with the fault-free branch, and the plant has nothing to latch: two ORACLE runs from the same state
    agree bit for bit up to the last sample ``k`` at or before the first start (every plant step before
    it ends before the start), and the state there. 0: nothing to share (no fault, a fault from the
    first sample, or ``prefix`` ended before ``k``).
    """
    if not faults or prefix is None:
        return 0
    first = min(f.start for f in faults.faults)
    k = int(np.searchsorted(prefix.t, first, side="right")) - 1
    return k if 1 <= k < len(prefix.t) else 0


def oracle_simulation(plant: Plant, reference: Reference, q0: np.ndarray, v0: np.ndarray, horizon: float, control_dt: float,
                      substeps: int, integrator: str, omega: float, delay: float, prefix=None):
    """The ORACLE's closed loop (:class:`OracleComputedTorque` told the faults ``delay`` late) from ``(q0, v0)``.

    With ``prefix``, another ORACLE's run of the same plant, task and initial state, the samples they share
    (:func:`shared_samples`) are copied from it and the loop starts after them: the same result as the
    whole run, bit for bit (``tests/test_feasibility.py``), without simulating the fault-free part twice.
    """
    from .sim.loop import simulate

    controller = OracleComputedTorque(plant, omega, delay)
    k = shared_samples(prefix, plant.faults)
    if k:
        try:
            res = simulate(plant, controller, reference, prefix.q[k], prefix.v[k], horizon, control_dt, substeps, integrator,
                           start_step=k)
        except ValueError:  # e.g. a state the initial-state check refuses: run it whole
            k = 0
    if not k:
        return simulate(plant, controller, reference, q0, v0, horizon, control_dt, substeps, integrator)
    for key in ("q", "v", "q_ref", "v_ref", "a_ref", "error", "commanded_torque", "applied_torque", "disturbance", "fault_mode"):
        getattr(res, key)[:k] = getattr(prefix, key)[:k]
    for key, val in res.signals.items():
        val[:k] = prefix.signals[key][:k]
    return res


def assess(
    plant: Plant,
    reference: Reference,
    horizon: float,
    envelope: float | Sequence[float],
    T_d: float,
    q0: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    control_dt: float = 1e-3,
    substeps: int = 1,
    integrator: str = "rk4",
    closed_loop: bool = True,
    static_dt: float | None = None,
    omega: float = 20.0,
    detection_delay: float = DETECTION_DELAY,
) -> Feasibility:
    """Feasibility of tracking ``reference`` on ``plant`` (with ``plant.faults``).

    Args:
        plant: the true plant, with its fault schedule and torque limits.
        reference: the task.
        horizon: duration [s].
        envelope: error bound per joint (or one for all) [rad or m] that the
            healthy joints must stay inside on the counted samples: ``t >= T_d``,
            outside ``[t_e, t_e + T_d)`` after each fault start or end ``t_e``.
        T_d: settling time [s].
        q0, v0: initial state of the closed loop (default: on the reference).
        control_dt, substeps, integrator: the closed loop's (as the scenario's).
        closed_loop: also run the ORACLE (else the static check alone); it is
            skipped when the static check already says infeasible.
        static_dt: sample period of the static check [s] (default ``control_dt``).
        omega: the ORACLE's error-dynamics frequency [rad/s].
        detection_delay: how late the causal ORACLE is told of each fault [s]
            (``feasible``); the informed one (``feasible_informed``) is told at once.
            Without faults both are the same run, made once.

    The plant's fault latch is reset by the closed loop (as by any run).
    """
    import time

    names = plant.robot.joint_names
    n = plant.n
    env = np.broadcast_to(np.asarray(envelope, dtype=float), (n,))
    t0 = time.perf_counter()
    req = torque_requirement(plant, reference, horizon, static_dt or control_dt)
    t_static = time.perf_counter() - t0
    dead_any = req.dead.any(axis=0)
    dead_names = tuple(names[i] for i in np.flatnonzero(dead_any))
    m = np.where(np.isnan(req.margin), np.inf, req.margin)
    k, i = np.unravel_index(int(np.argmin(m)), m.shape)
    margin = float(m[k, i]) if np.isfinite(m[k, i]) else 1.0
    lim_joint, lim_time = names[i], float(req.t[k])
    reason = "feasible"
    feasible = margin >= 0.0
    if not feasible:
        reason = (f"joint {names[i]!r} needs {req.needed[k, i]:.4g} N m at t = {req.t[k]:.3f} s "
                  f"but its actuator can give {req.available[k, i]:.4g} N m")
    if req.out_of_range.any():
        kk, ii = np.argwhere(req.out_of_range)[0]
        lo, hi = plant.stop_lower, plant.stop_upper
        j = int(np.flatnonzero(plant.stop_v == ii)[0])
        qref = reference.sample(float(req.t[kk])).q[plant._stop_q[j]]
        over = max(qref - hi[j], lo[j] - qref) / (hi[j] - lo[j])
        margin = min(margin, -float(over))
        feasible = False
        lim_joint, lim_time = names[ii], float(req.t[kk])
        reason = f"the reference leaves joint {names[ii]!r}'s range [{lo[j]:.4g}, {hi[j]:.4g}] at t = {req.t[kk]:.3f} s"
    tracked, ratio, t_loop = None, float("nan"), 0.0
    details: dict = {"static_margin_per_joint": np.nanmin(np.where(np.isnan(req.margin), np.inf, req.margin), axis=0).tolist()}
    feasible_informed, ratio_informed = feasible, float("nan")
    if closed_loop and feasible:
        t1 = time.perf_counter()
        s0 = reference.sample(0.0)
        q_init = s0.q.copy() if q0 is None else np.asarray(q0, dtype=float)
        v_init = s0.v.copy() if v0 is None else np.asarray(v0, dtype=float)

        def oracle_run(delay: float, prefix=None):
            res = oracle_simulation(plant, reference, q_init, v_init, horizon, control_dt, substeps, integrator, omega, delay,
                                    prefix)
            dead = np.isin(res.fault_mode, [MODES.index(m) for m in PASSIVE_MODES + LOCKED_MODES])
            counted = counted_samples(res.t, plant.faults, T_d, dead)
            ratios = np.abs(res.error) / env
            r = float(ratios[counted].max()) if counted.any() else float("nan")
            return res, counted, ratios, r, bool(res.completed and not (r >= 1.0))

        informed = oracle_run(0.0)
        ratio_informed, feasible_informed = informed[3], informed[4]
        delay = float(detection_delay)
        # the causal ORACLE continues the informed one's run from the last sample before any fault (they agree until then)
        causal = oracle_run(delay, informed[0]) if (plant.faults and delay > 0.0) else informed
        res, counted, ratios, ratio, tracked = causal
        t_loop = time.perf_counter() - t1
        details["oracle_completed"] = res.completed
        details["oracle_informed_completed"] = informed[0].completed
        if not tracked:
            feasible = False
            who = "the ORACLE" if causal is informed else f"the ORACLE told the faults {1e3 * delay:g} ms late"
            if not res.completed:
                reason = f"{who} diverged: {res.divergence}"
                lim_joint, lim_time = res.divergence.joint, res.divergence.t
            else:
                kk, ii = np.unravel_index(int(np.argmax(np.where(counted, ratios, -np.inf))), ratios.shape)
                reason = (f"{who} leaves the envelope on joint {names[ii]!r} at t = {res.t[kk]:.3f} s "
                          f"(|e| = {ratios[kk, ii]:.3g} x envelope)")
                lim_joint, lim_time = names[ii], float(res.t[kk])
    return Feasibility(feasible, margin, reason, dead_names, lim_joint, lim_time, tracked, ratio, (t_static, t_loop), details,
                       feasible_informed=feasible_informed, oracle_ratio_informed=ratio_informed,
                       detection_delay=float(detection_delay))


def assess_setup(setup, envelope: float | Sequence[float] | None = None, closed_loop: bool = True, **kw) -> Feasibility:
    """:func:`assess` on a built scenario (:class:`ppgeneric.scenario.Setup`).

    ``envelope`` defaults to ``tan(aleph_inf)`` of the scenario's controller
    table (0.78, the registry default, if it has none); ``T_d`` is the
    scenario's; the closed loop starts from the scenario's initial state.
    """
    sc = setup.scenario
    if envelope is None:
        envelope = np.tan(np.asarray(sc.controller.params().get("aleph_inf", 0.78), dtype=float))
    return assess(setup.plant, setup.reference, setup.horizon, envelope, sc.simulation.T_d, setup.q0, setup.v0,
                  setup.control_dt, setup.substeps, setup.integrator, closed_loop=closed_loop, **kw)
