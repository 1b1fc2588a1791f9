"""Compiled (numba) arithmetic of one :class:`~ppgeneric.diagnosis.Diagnoser` update.

The same operations, in the same order, as ``Diagnoser.update``, ``_fit`` and
``_declare`` (numpy), joint by joint: the Pinocchio calls (``crba``,
``computeCoriolisMatrix``, ``computeGeneralizedGravity``) stay in Python and
the kernel reads their live outputs ``data.M`` (upper triangle), ``data.C``
and ``data.g``. The only reassociation is in the two matrix-vector products
``M0 v`` and ``C0^T v`` (summed in index order here, by BLAS in numpy).

Packed state ``X`` (rows, n): see :data:`ROWS`; flags ``F`` (bool, 3 x n):
dead, excited, newly declared; scalars ``S``: armed (0/1), quiet time [s],
t0 [s], armed_at [s]; gains ``G``: see :data:`GAINS`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

ROWS = ("residual", "u_filtered", "xi_hat", "offset", "below", "eps_lp", "p0", "integral", "beta_prev", "u", "lim",
        "damping", "friction", "loss_filtered", "loss_integral", "loss_prev")
GAINS = ("dt", "observer_gain", "gamma_xi", "gamma_b", "calibration", "calibration_max", "gamma_calibration", "quiet_time",
         "quiet_band", "quiet_fraction", "excitation", "xi_leak", "dead_threshold", "dwell", "friction_velocity")
RES, UF, XI, OFF, BELOW, EPSLP, P0, INTEG, BPREV, U, LIM, DAMP, FRIC, LOSSLP, LOSSINT, LOSSPREV = range(len(ROWS))
DEAD, EXC, NEW = 0, 1, 2


@njit(cache=True)
def momentum(M, v, out):
    """``out = M v`` with ``M`` read from its upper triangle (``crba`` fills it), like ``NominalDynamics.mass``."""
    n = v.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += (M[i, j] if j >= i else M[j, i]) * v[j]
        out[i] = acc


@njit(cache=True)
def update(X, F, S, G, M, C, g, v, t, clip, losses):
    """One update from the live ``M, C, g`` at the measured state; returns the number of new declarations.

    ``losses``: the nominal model carries drive losses (rows ``damping``, ``friction``).
    """
    n = v.shape[0]
    dt, K = G[0], G[1]
    KT = K * dt
    armed = S[0] != 0.0
    nnew = 0
    all_quiet = True
    for i in range(n):
        u = X[U, i]
        if clip:
            lim = X[LIM, i]
            u = min(max(u, -lim), lim)
        # beta = C0^T v - G0 and p = M0 v
        cv = 0.0
        p = 0.0
        for j in range(n):
            cv += C[j, i] * v[j]
            p += (M[i, j] if j >= i else M[j, i]) * v[j]
        beta = cv - g[i]
        if losses:  # the nominal drive loss f0(v) = D0 v + F0 tanh(v / v_c), and f0 through the same filter
            loss = X[DAMP, i] * v[i] + X[FRIC, i] * np.tanh(v[i] / G[14])
            beta = beta - loss
            lbase = X[LOSSINT, i] + dt * 0.5 * (loss + X[LOSSPREV, i])
            lf = K * lbase / (1.0 + KT)
            X[LOSSLP, i] = lf
            X[LOSSINT, i] = lbase - dt * lf
            X[LOSSPREV, i] = loss
        base = X[INTEG, i] + dt * (u + 0.5 * (beta + X[BPREV, i]))
        r = K * (p - X[P0, i] - base) / (1.0 + KT)
        X[RES, i] = r
        X[INTEG, i] = base + dt * r
        X[BPREV, i] = beta
        uf = (X[UF, i] + KT * u) / (1.0 + KT)
        X[UF, i] = uf
        theta = X[XI, i] - 1.0
        eps = r - (theta * uf + X[OFF, i])
        if not armed:
            F[EXC, i] = False
            X[OFF, i] = X[OFF, i] + dt * G[6] * eps
            a = dt / (0.02 + dt)
            lp = X[EPSLP, i] + a * (eps - X[EPSLP, i])
            X[EPSLP, i] = lp
            if not (abs(lp) <= G[8] + G[9] * abs(uf)):
                all_quiet = False
        else:
            live = not F[DEAD, i]
            exc = (abs(uf) >= G[10]) and live
            F[EXC, i] = exc
            ue2 = G[10] * G[10]
            d_theta = dt * G[2] * uf * eps / (uf * uf + ue2) if exc else 0.0
            theta = theta + d_theta - dt * G[11] * theta if live else -1.0
            X[OFF, i] = X[OFF, i] + dt * (G[3] if live else G[6]) * eps
            xi = 1.0 + theta
            X[XI, i] = min(max(xi, 0.0), 1.0)
    if not armed:
        S[1] = S[1] + dt if all_quiet else 0.0
        elapsed = t - S[2]
        if (elapsed >= G[4] and S[1] >= G[7] - 1e-12) or elapsed >= G[5]:
            S[0] = 1.0
            S[3] = t
    for i in range(n):  # dead-joint declaration (the numpy path's _declare)
        below = X[XI, i] < G[12] and not F[DEAD, i]
        X[BELOW, i] = X[BELOW, i] + dt if below else 0.0
        new = below and X[BELOW, i] >= G[13] - 1e-12
        F[NEW, i] = new
        if new:
            nnew += 1
    return nnew


@njit(cache=True)
def record(k, X, F, S, res, xi, off, dead, exc, armed):
    """Row ``k`` of the diagnoser's telemetry (``Diagnoser.telemetry``)."""
    for i in range(X.shape[1]):
        res[k, i] = X[RES, i]
        xi[k, i] = X[XI, i]
        off[k, i] = X[OFF, i]
        dead[k, i] = 1.0 if F[DEAD, i] else 0.0
        exc[k, i] = 1.0 if F[EXC, i] else 0.0
    armed[k] = S[0]


@njit(cache=True)
def update_record(X, F, S, G, M, C, g, v, t, clip, losses, k, T, armed):
    """:func:`update`, then sample ``k`` of the telemetry: ``T`` (5, K, n) rows residual, xi_hat, offset, dead,
    excited, and ``armed`` (K,)."""
    nnew = update(X, F, S, G, M, C, g, v, t, clip, losses)
    if k >= 0:
        for i in range(X.shape[1]):
            T[0, k, i] = X[RES, i]
            T[1, k, i] = X[XI, i]
            T[2, k, i] = X[OFF, i]
            T[3, k, i] = 1.0 if F[DEAD, i] else 0.0
            T[4, k, i] = 1.0 if F[EXC, i] else 0.0
        armed[k] = S[0]
    return nnew
