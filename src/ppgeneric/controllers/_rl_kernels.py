"""Compiled (numba) arithmetic of one RL-PPFTC step.

These kernels do exactly what the pure-numpy reference path of
:class:`~ppgeneric.controllers.rl_ppftc.RLPPFTC` does (``backend="numpy"``),
joint by joint in loops, with no allocation: every output is written into
arrays the controller allocated once. The Pinocchio calls (errors, RNEA,
``M0`` and ``G0`` for the braking limit) stay in Python between the two
kernels. ``tests/test_rl_ppftc_backends.py`` checks that both paths agree.

The predefined-time ``tan`` transformation is compiled here; the funnel and
identity transformations (PPFTC, RL-NN baselines) in :mod:`._rl_io_kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

HALF_PI = 0.5 * math.pi


@njit(cache=True, fastmath=False)
def _features(X, C, inv_b2, out):
    """``out[k, i] = exp(-||X[i] - C[k]||^2 / b^2)``."""
    r, d = C.shape
    n = X.shape[0]
    for i in range(n):
        for k in range(r):
            acc = 0.0
            for j in range(d):
                diff = X[i, j] - C[k, j]
                acc += diff * diff
            out[k, i] = math.exp(-acc * inv_b2)


@njit(cache=True)
def _sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@njit(cache=True)
def _decay(W_C, W_A, Om, dt, g_a, g_c, mu):
    """Critic and actor laws for one step (old ``W_C`` in the actor law)."""
    r, n = W_C.shape
    for i in range(n):
        pc = 0.0
        px = 0.0
        for k in range(r):
            pc += Om[k, i] * W_C[k, i]
            px += Om[k, i] * (g_a * (W_A[k, i] - W_C[k, i]) + g_c * W_C[k, i])
        for k in range(r):
            x = g_a * (W_A[k, i] - W_C[k, i]) + g_c * W_C[k, i]
            dA = -dt * (Om[k, i] * px + mu * x)
            dC = -dt * g_c * (Om[k, i] * pc + mu * W_C[k, i])
            W_C[k, i] += dC
            W_A[k, i] += dA


# ---------------------------------------------------------------------------
# Packed entry points: few arguments, because numba's dispatcher costs about a
# microsecond per argument. Row indices of the packed buffers:
# V (float, rows x n): see ROWS; B (bool, 4 x n): clamped, violated, alpha_sat, u_sat;
# I (int, 3 x n): clamped, alpha-saturated and torque-saturated step counts;
# P (float): k1, k2, eps, clamp, tau_f, dt, g_u1, g_u2, lam_u, g_a, g_c, mu, g_phi, lam_phi, ib1, ib2,
#   t, T_d, kappa, braking_margin;
# F (int): exact_ff, actor_critic, robust, sign_fn, use_vsat, use_brake, filter_now, scalar_phi, anti_windup, use_filter,
#   pre_transformed (optional 11th: the transformation's rows were written by another kernel).
# W1, W2 (3 x r x n): identifier, critic, actor weights of step 1 and step 2.
# ---------------------------------------------------------------------------

ROWS = ("e", "v", "vd", "qd_t", "q_t", "al", "dal", "vlim", "a_brake", "alpha_f", "z1", "varpi", "h", "bound",
        "alpha_raw", "alpha", "z2", "s", "w", "u", "phi", "index1", "index2", "dphi",
        "aleph_inf", "gravity", "m_diag", "u_lim", "xi_hat", "t0")
R = {name: k for k, name in enumerate(ROWS)}


@njit(cache=True)
def packed_pre(V, B, P, F, W1, W2, C1, C2, X1, X2, Om1, Om2):
    """Envelope angle, braking limit, transformation, step-1 virtual velocity and step-2 desired acceleration; returns the number of joints at their envelope."""
    n = V.shape[1]
    t, T_d, kappa = P[16], P[17], P[18]
    pre_transformed = F.shape[0] > 10 and F[10] != 0
    for i in range(0 if pre_transformed else n):  # aleph(t - t0_i), aleph'(t - t0_i) (paper eq. 6; t0_i: the joint's envelope start)
        ainf = V[24, i]
        ti = t - V[29, i]
        if ti >= T_d:
            V[5, i] = ainf
            V[6, i] = 0.0
        else:
            sg = (T_d - max(ti, 0.0)) / T_d
            sk1 = sg ** (kappa - 1.0)
            V[5, i] = (HALF_PI - ainf) * sk1 * sg + ainf
            V[6, i] = -kappa * (HALF_PI - ainf) * sk1 / T_d
    if F[5] != 0:  # available deceleration from the nominal M0 diagonal and G0
        for i in range(n):
            V[8, i] = P[19] * max(V[27, i] - abs(V[25, i]), 0.0) / V[26, i] if math.isfinite(V[27, i]) else math.inf
    # --- transformation, step-1 virtual velocity, step-2 desired acceleration ``w``; with ``pre_transformed``,
    # ``z1, varpi, h, bound, clamped, violated`` and the angle ``al`` were written by another transformation's
    # kernel (PPFTC's funnel, RL-NN's identity). Named views of the packed rows (one kernel, not a call with
    # 48 arguments: that call compiled the callee and then again the caller around it)
    e = V[0]
    v = V[1]
    vd = V[2]
    qd_t = V[3]
    q_t = V[4]
    al = V[5]
    dal = V[6]
    clamp = P[3]
    ib1 = P[14]
    ib2 = P[15]
    WU1 = W1[0]
    WA1 = W1[2]
    WU2 = W2[0]
    WA2 = W2[2]
    phi = V[20]
    k1 = P[0]
    k2 = P[1]
    exact_ff = F[0] != 0
    actor_critic = F[1] != 0
    robust = F[2] != 0
    sign_fn = F[3] != 0
    eps = P[2]
    vlim = V[7]
    use_vsat = F[4] != 0
    a_brake = V[8]
    use_brake = F[5] != 0
    alpha_f = V[9]
    use_filter = F[6] != 0
    tau_f = P[4]
    z1 = V[10]
    varpi = V[11]
    h = V[12]
    bound = V[13]
    clamped = B[0]
    violated = B[1]
    alpha_raw = V[14]
    alpha = V[15]
    alpha_sat = B[2]
    z2 = V[16]
    s = V[17]
    w = V[18]
    n = e.shape[0]
    r1 = C1.shape[0]
    r2 = C2.shape[0]
    # --- transformation (paper eqs. 7-10) with clamping
    for i in range(n):
        if pre_transformed:
            X1[i, 0] = z1[i]
            X1[i, 1] = al[i]
            X1[i, 2] = qd_t[i]
            X1[i, 3] = vd[i]
            continue
        a = al[i]
        if a >= HALF_PI - 1e-15:
            b = np.inf
        else:
            b = math.tan(a)
        bound[i] = b
        ei = e[i]
        ae = abs(ei)
        violated[i] = ae >= b
        lim = clamp * b
        if ae > lim:
            clamped[i] = True
            ei = lim if ei > 0 else (-lim if ei < 0 else 0.0)
        else:
            clamped[i] = False
        at = math.atan(ei)
        zz = math.tan(HALF_PI * at / a)
        sec2 = 1.0 + zz * zz
        z1[i] = zz
        varpi[i] = HALF_PI / (a * (1.0 + ei * ei)) * sec2
        h[i] = HALF_PI * dal[i] * at / (a * a) * sec2
        X1[i, 0] = zz
        X1[i, 1] = a
        X1[i, 2] = qd_t[i]
        X1[i, 3] = vd[i]
    _features(X1, C1, ib1, Om1)
    # --- step 1
    for i in range(n):
        if exact_ff:
            U1 = -(varpi[i] * vd[i] + h[i])
        else:
            U1 = 0.0
            for k in range(r1):
                U1 += WU1[k, i] * Om1[k, i]
        A1 = 0.0
        if actor_critic:
            for k in range(r1):
                A1 += WA1[k, i] * Om1[k, i]
        ar = -(k1 * z1[i] + 0.5 * A1 + U1) / varpi[i]
        alpha_raw[i] = ar
        al_i = ar
        if use_brake and math.isfinite(a_brake[i]):  # per joint: an unlimited joint has a_brake = inf
            vb = math.sqrt(2.0 * a_brake[i] * abs(e[i]))
            lo = vd[i] - vb
            hi = vd[i] + vb
            al_i = min(max(al_i, lo), hi)
        if use_vsat:
            al_i = min(max(al_i, -vlim[i]), vlim[i])
        alpha[i] = al_i
        alpha_sat[i] = al_i != ar
    # --- step 2
    for i in range(n):
        if use_filter:
            a_dot = (alpha[i] - alpha_f[i]) / tau_f
            used = alpha_f[i]
        else:
            a_dot = 0.0
            used = alpha[i]
        zz = v[i] - used
        z2[i] = zz
        w[i] = a_dot  # completed below
        X2[i, 0] = zz
        X2[i, 1] = al[i]
        X2[i, 2] = q_t[i]
        X2[i, 3] = v[i]
        X2[i, 4] = vd[i]
    _features(X2, C2, ib2, Om2)
    for i in range(n):
        U2 = 0.0
        for k in range(r2):
            U2 += WU2[k, i] * Om2[k, i]
        A2 = 0.0
        if actor_critic:
            for k in range(r2):
                A2 += WA2[k, i] * Om2[k, i]
        if robust:
            if sign_fn:
                si = _sign(z2[i])
            else:
                si = math.tanh(z2[i] / eps)
            rob = phi[i] * si
        else:
            si = 0.0
            rob = 0.0
        s[i] = si
        w[i] = w[i] - k2 * z2[i] - varpi[i] * z1[i] - 0.5 * A2 - U2 - rob
    nv = 0
    for i in range(n):
        if B[1, i]:
            nv += 1
    return nv


@njit(cache=True)
def finish_torque(V, B):
    """``u /= xi_hat`` and the torque-saturation flags; returns True if any joint saturates."""
    n = V.shape[1]
    anys = False
    for i in range(n):
        V[19, i] = V[19, i] / V[28, i]
        B[3, i] = abs(V[19, i]) > V[27, i]
        anys = anys or B[3, i]
    return anys


@njit(cache=True)
def packed_adapt(V, B, I, P, F, W1, W2, Om1, Om2, norms):  # noqa: E741  (I: the integer counters)
    """All weight laws of one step (explicit Euler), anti-windup, indices and weight norms, on the packed buffers."""
    # named views of the packed rows (one kernel, not a call with 43 arguments)
    dt = P[5]
    z1 = V[10]
    z2 = V[16]
    s = V[17]
    alpha_raw = V[14]
    alpha = V[15]
    alpha_sat = B[2]
    u = V[19]
    u_sat = B[3]
    WU1 = W1[0]
    WC1 = W1[1]
    WA1 = W1[2]
    WU2 = W2[0]
    WC2 = W2[1]
    WA2 = W2[2]
    phi = V[20]
    g_u1 = P[6]
    g_u2 = P[7]
    lam_u = P[8]
    g_a = P[9]
    g_c = P[10]
    mu = P[11]
    g_phi = P[12]
    lam_phi = P[13]
    exact_ff = F[0] != 0
    actor_critic = F[1] != 0
    robust = F[2] != 0
    scalar_phi = F[7] != 0
    anti_windup = F[8] != 0
    alpha_f = V[9]
    use_filter = F[9] != 0
    tau_f = P[4]
    index1 = V[21]
    index2 = V[22]
    clamped = B[0]
    clamped_count = I[0]
    alpha_sat_count = I[1]
    torque_sat_count = I[2]
    dphi = V[23]
    r1, n = WU1.shape
    r2 = WU2.shape[0]
    any_usat = False
    for i in range(n):
        if u_sat[i]:
            any_usat = True
    # identifier of step 1
    if not exact_ff:
        for i in range(n):
            block = False
            if anti_windup and alpha_sat[i]:
                dU = 0.0
                for k in range(r1):
                    dU += dt * g_u1 * (Om1[k, i] * z1[i] - lam_u * WU1[k, i]) * Om1[k, i]
                block = _sign(-dU) == _sign(alpha_raw[i] - alpha[i])  # the saturated side
            if not block:
                for k in range(r1):
                    WU1[k, i] += dt * g_u1 * (Om1[k, i] * z1[i] - lam_u * WU1[k, i])
    # robust gain increments
    if robust:
        if scalar_phi:
            tot = 0.0
            for i in range(n):
                tot += abs(z2[i])
            d = dt * g_phi * (tot - lam_phi * phi[0])
            for i in range(n):
                dphi[i] = d
        else:
            for i in range(n):
                dphi[i] = dt * g_phi * (abs(z2[i]) - lam_phi * phi[i])
    # identifier of step 2 and robust gain, with anti-windup on torque saturation
    block_all_phi = False
    for i in range(n):
        usat = u_sat[i]
        sg = _sign(u[i])
        block = False
        if anti_windup and any_usat and usat:
            dU = 0.0
            for k in range(r2):
                dU += dt * g_u2 * (Om2[k, i] * z2[i] - lam_u * WU2[k, i]) * Om2[k, i]
            block = _sign(-dU) == sg
            if robust and dphi[i] != 0.0 and _sign(-dphi[i] * s[i]) == sg:
                if scalar_phi:
                    block_all_phi = True
                else:
                    dphi[i] = 0.0
        if not block:
            for k in range(r2):
                WU2[k, i] += dt * g_u2 * (Om2[k, i] * z2[i] - lam_u * WU2[k, i])
        if usat:
            torque_sat_count[i] += 1
        if alpha_sat[i]:
            alpha_sat_count[i] += 1
        if clamped[i]:
            clamped_count[i] += 1
    if robust:
        for i in range(n):
            d = 0.0 if block_all_phi else dphi[i]
            phi[i] = max(phi[i] + d, 0.0)
    if actor_critic:
        _decay(WC1, WA1, Om1, dt, g_a, g_c, mu)
        _decay(WC2, WA2, Om2, dt, g_a, g_c, mu)
    for i in range(n):
        if use_filter:
            alpha_f[i] += dt * (alpha[i] - alpha_f[i]) / tau_f
        index1[i] += dt * (z1[i] * z1[i] + alpha[i] * alpha[i])
        index2[i] += dt * (z2[i] * z2[i] + u[i] * u[i])
    # weight norms (paper Fig. 9)
    for i in range(n):
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for k in range(r1):
            a0 += WU1[k, i] * WU1[k, i]
            a1 += WC1[k, i] * WC1[k, i]
            a2 += WA1[k, i] * WA1[k, i]
        b0 = 0.0
        b1 = 0.0
        b2 = 0.0
        for k in range(r2):
            b0 += WU2[k, i] * WU2[k, i]
            b1 += WC2[k, i] * WC2[k, i]
            b2 += WA2[k, i] * WA2[k, i]
        norms[0, i] = math.sqrt(a0)
        norms[1, i] = math.sqrt(a1)
        norms[2, i] = math.sqrt(a2)
        norms[3, i] = math.sqrt(b0)
        norms[4, i] = math.sqrt(b1)
        norms[5, i] = math.sqrt(b2)
