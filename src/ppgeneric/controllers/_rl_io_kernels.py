"""Compiled input and output of one RL-PPFTC step (the family's fast path on revolute/prismatic arms).

:func:`load` fills the packed buffer ``V`` of :mod:`._rl_kernels` from the measured
state, the reference and Pinocchio's live ``data.g`` / ``data.M`` (no copies);
:func:`finish` takes the RNEA torque from ``data.tau``; :func:`record` writes
the step's telemetry into the buffers the loop handed over. Pure copies and
the one division ``u = tau / xi_hat``: the numbers are those of the numpy code
they replace. The transformation kernels of the PPFTC funnel and the RL-NN
identity write ``z1, varpi, h, bound`` and the network's angle input for
:func:`._rl_kernels.packed_pre` with ``pre_transformed``.

``I`` holds the row indices of ``V`` (see :data:`IO_ROWS`).
"""

from __future__ import annotations

import math

from numba import njit

#: rows of V used here, in the order of the index array handed to the kernels
IO_ROWS = ("e", "v", "vd", "qd_t", "q_t", "gravity", "m_diag", "u", "xi_hat", "u_lim",
           "z1", "z2", "alpha", "bound", "phi", "index1", "index2", "al", "dal", "varpi", "h")


@njit(cache=True)
def load(V, I, q, v, qd, vd, g, M, brake):
    n = q.shape[0]
    for i in range(n):
        V[I[0], i] = q[i] - qd[i]
        V[I[1], i] = v[i]
        V[I[2], i] = vd[i]
        V[I[3], i] = qd[i]
        V[I[4], i] = q[i]
        if brake:
            V[I[5], i] = g[i]
            V[I[6], i] = M[i, i]


@njit(cache=True)
def finish(V, B, I, tau):
    """``u = tau / xi_hat`` and the torque-saturation flags; True if any joint saturates."""
    anys = False
    for i in range(tau.shape[0]):
        u = tau[i] / V[I[8], i]
        V[I[7], i] = u
        s = abs(u) > V[I[9], i]
        B[3, i] = s
        anys = anys or s
    return anys


@njit(cache=True)
def record(k, V, I, B, norms, z1, z2, alpha, env, phi, i1, i2, xi, clamped, wn):
    n = V.shape[1]
    for i in range(n):
        z1[k, i] = V[I[10], i]
        z2[k, i] = V[I[11], i]
        alpha[k, i] = V[I[12], i]
        env[k, i] = V[I[13], i]
        phi[k, i] = V[I[14], i]
        i1[k, i] = V[I[15], i]
        i2[k, i] = V[I[16], i]
        xi[k, i] = V[I[8], i]
        clamped[k, i] = 1.0 if B[0, i] else 0.0
        for r in range(norms.shape[0]):
            wn[k, r, i] = norms[r, i]


@njit(cache=True)
def funnel(V, I, B, t, rho0, rho_inf, rate, clamp, exp_x):
    """PPFTC's exponential funnel and ``artanh`` transformation (``ExponentialFunnel.__call__``)."""
    n = V.shape[1]
    for i in range(n):
        x = exp_x
        rho = (rho0[i] - rho_inf[i]) * x + rho_inf[i]
        drho = -rate * (rho0[i] - rho_inf[i]) * x
        e = V[I[0], i]
        ae = abs(e)
        B[1, i] = ae >= rho
        cl = ae > clamp * rho
        B[0, i] = cl
        if cl:
            sg = 1.0 if e > 0 else (-1.0 if e < 0 else 0.0)
            e = sg * clamp * rho
        eh = e / rho
        gg = 1.0 / (rho * (1.0 - eh * eh))
        V[I[10], i] = math.atanh(eh)
        V[I[19], i] = gg
        V[I[20], i] = gg * e * drho / rho
        V[I[13], i] = rho
        V[I[17], i] = math.atan(rho)
        V[I[18], i] = 0.0


@njit(cache=True)
def identity(V, I, B):
    """RL-NN: ``z1 = e``, ``varpi = 1``, ``h = 0``, no envelope (angle input pi/2)."""
    n = V.shape[1]
    for i in range(n):
        V[I[10], i] = V[I[0], i]
        V[I[19], i] = 1.0
        V[I[20], i] = 0.0
        V[I[13], i] = math.inf
        V[I[17], i] = 0.5 * math.pi
        V[I[18], i] = 0.0
        B[0, i] = False
        B[1, i] = False


@njit(cache=True)
def record_packed(k, V, I, B, norms, T, wn):
    """:func:`record` with the nine (K, n) signals as rows of one block ``T`` (z1, z2, alpha, envelope,
    robust gain, index1, index2, xi_hat, clamped) and the weight norms ``wn`` (K, 6, n)."""
    n = V.shape[1]
    for i in range(n):
        T[0, k, i] = V[I[10], i]
        T[1, k, i] = V[I[11], i]
        T[2, k, i] = V[I[12], i]
        T[3, k, i] = V[I[13], i]
        T[4, k, i] = V[I[14], i]
        T[5, k, i] = V[I[15], i]
        T[6, k, i] = V[I[16], i]
        T[7, k, i] = V[I[8], i]
        T[8, k, i] = 1.0 if B[0, i] else 0.0
        for r in range(norms.shape[0]):
            wn[k, r, i] = norms[r, i]
