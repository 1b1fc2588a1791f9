"""Compiled (numba) arithmetic of the closed loop between Pinocchio calls.

The plant's RK4 and semi-implicit Euler steps for revolute/prismatic arms
(``q + h v`` is ``pin.integrate`` there), and the per-sample recording of
:func:`ppgeneric.sim.loop.simulate`. Pinocchio's ABA stays a Pinocchio call
between the kernels; the kernels only combine vectors, element by element, in
the same order of operations as the numpy expressions of
:meth:`ppgeneric.sim.plant.Plant.step` they replace (no fastmath), so the
trajectories are the numpy path's (``tests/test_reference_runs.py``).

Packed plant buffer ``S`` (rows, n), rows:
0 q, 1 v, 2 tau (applied torque), 3 q of the stage, 4 v2, 5 v3, 6 v4,
7 a1, 8 a2, 9 a3, 10 total generalised force of the stage, 11 viscous,
12 coulomb.
``D`` (3 m, n): the disturbance at ``t, t + h/2, t + h`` of each plant step.
"""

from __future__ import annotations

import math

from numba import njit

Q, V, TAU, QS, V2, V3, V4, A1, A2, A3, TOT, VISC, COUL = range(13)
ROWS = 13


@njit(cache=True)
def _total(S, D, j, vel, friction, cv):
    # the stage's generalised force into row 10: applied torque + disturbance row j - friction at vel;
    # vel is the velocity row itself, not its index (a module constant passed as an index is a numba
    # literal, and each literal value compiled a specialisation of its own)
    n = S.shape[1]
    for i in range(n):
        x = S[TAU, i] + D[j, i]
        if friction:
            vi = vel[i]
            x -= S[VISC, i] * vi + S[COUL, i] * math.tanh(vi / cv)
        S[TOT, i] = x


@njit(cache=True)
def stage_p(S, ddq, D, j, k, P):
    """Prepare ABA call ``k`` (0-3) of an RK4 step from the previous one's result ``ddq``.

    ``P = [h, dt, friction (0/1), coulomb velocity]``: ``h`` is half the step ``dt``; the
    stage's configuration goes to row 3 (stage 0: row 0), its velocity to ``v``/``v2``/``v3``/``v4``
    and its force to row 10. Stage ``k`` > 0 first stores ``ddq`` as ``a_k``. (One kernel, its
    scalars packed: a wrapper around a kernel with them unpacked compiled both.)
    """
    h, dt, friction, cv = P[0], P[1], P[2] != 0.0, P[3]
    n = S.shape[1]
    if k == 0:  # ABA at (q, v) itself
        _total(S, D, 3 * j, S[V], friction, cv)
    elif k == 1:
        for i in range(n):
            S[A1, i] = ddq[i]
            S[QS, i] = S[Q, i] + h * S[V, i]
            S[V2, i] = S[V, i] + h * ddq[i]
        _total(S, D, 3 * j + 1, S[V2], friction, cv)
    elif k == 2:
        for i in range(n):
            S[A2, i] = ddq[i]
            S[QS, i] = S[Q, i] + h * S[V2, i]
            S[V3, i] = S[V, i] + h * ddq[i]
        _total(S, D, 3 * j + 1, S[V3], friction, cv)
    else:
        for i in range(n):
            S[A3, i] = ddq[i]
            S[QS, i] = S[Q, i] + dt * S[V3, i]
            S[V4, i] = S[V, i] + dt * ddq[i]
        _total(S, D, 3 * j + 2, S[V4], friction, cv)


@njit(cache=True)
def rk4_finish(S, ddq, dt, max_speed):
    """``q, v`` of the next step from ``a1..a3`` and ``ddq = a4``; True if the state stays finite and below ``max_speed``."""
    n = S.shape[1]
    c = dt / 6.0
    ok = True
    for i in range(n):
        v = S[V, i]
        qn = S[Q, i] + c * (v + 2.0 * (S[V2, i] + S[V3, i]) + S[V4, i])
        vn = v + c * (S[A1, i] + 2.0 * (S[A2, i] + S[A3, i]) + ddq[i])
        S[Q, i] = qn
        S[V, i] = vn
        if not (abs(vn) <= max_speed[i]) or not math.isfinite(qn):
            ok = False
    return ok


@njit(cache=True)
def euler_finish(S, ddq, dt, max_speed):
    """Semi-implicit Euler: ``v += dt a``, then ``q += dt v``; True if finite and below ``max_speed``."""
    n = S.shape[1]
    ok = True
    for i in range(n):
        vn = S[V, i] + dt * ddq[i]
        qn = S[Q, i] + dt * vn
        S[Q, i] = qn
        S[V, i] = vn
        if not (abs(vn) <= max_speed[i]) or not math.isfinite(qn):
            ok = False
    return ok


@njit(cache=True)
def saturate(u, lim, unlimited, tau):
    """``tau = clip(u, -lim, lim)`` (a copy of ``u`` without limits); True if ``u`` is finite."""
    ok = True
    for i in range(u.shape[0]):
        x = u[i]
        if not math.isfinite(x):
            ok = False
        if unlimited or x != x:
            tau[i] = x
        else:
            tau[i] = min(max(x, -lim[i]), lim[i])
    return ok


@njit(cache=True)
def record(k, S, u, R, D, j):
    """Sample ``k`` of the record block ``R`` (rows: q, v, q_ref, v_ref, a_ref, error, command, applied torque,
    disturbance; q_ref, v_ref, a_ref are filled per block beforehand): the state, ``q - q_d``, ``u``, ``tau``, ``d``."""
    n = S.shape[1]
    for i in range(n):
        q = S[Q, i]
        R[0, k, i] = q
        R[1, k, i] = S[V, i]
        R[5, k, i] = q - R[2, k, i]
        R[6, k, i] = u[i]
        R[7, k, i] = S[TAU, i]
        R[8, k, i] = D[3 * j, i]


@njit(cache=True)
def saturate_record(k, S, u, lim, unlimited, R, D, j, P):
    """:func:`saturate` into the plant's torque row, :func:`record` (no faults to apply in between), then
    stage 0 of the first plant step (``P`` as in :func:`stage_p`)."""
    ok = saturate(u, lim, unlimited, S[TAU])
    record(k, S, u, R, D, j)
    _total(S, D, 3 * j, S[V], P[2] != 0.0, P[3])  # stage 0 (one specialisation of each kernel: no literal arguments)
    return ok


@njit(cache=True)
def beyond(q, lower, upper):
    """Some ``q[i]`` outside ``[lower[i], upper[i]]`` (or NaN): :meth:`~ppgeneric.sim.plant.Plant.beyond_stops` compiled.

    The same comparisons as its ``not ((lower <= q).all() and (q <= upper).all())``, without two reductions.
    """
    for i in range(q.shape[0]):
        if not (lower[i] <= q[i] and q[i] <= upper[i]):
            return True
    return False


@njit(cache=True)
def within(q, v, max_speed):
    """No runaway velocity and a finite ``q``: ``ppgeneric.sim.loop._within`` compiled (the same comparisons)."""
    for i in range(v.shape[0]):
        if not (abs(v[i]) <= max_speed[i]):
            return False
    for i in range(q.shape[0]):
        if not math.isfinite(q[i]):
            return False
    return True
