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

:func:`update` is the xi_hat test alone (the paper presets). :func:`update_full` is the
recommended configuration (the sensitivity test with its ring buffers and noise estimate, the
lock test, the tracking gate) and is exact: it reproduces the numpy path to the bit (its matrix
products go through ``np.dot``, the same BLAS routine on the same layouts as numpy's ``@``, and
the ``tanh`` of the drive loss is numpy's, handed in), see ``tests/test_diagnosis_compiled_full.py``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

INF = np.inf

ROWS = ("residual", "u_filtered", "xi_hat", "offset", "below", "eps_lp", "p0", "integral", "beta_prev", "u", "lim",
        "damping", "friction", "loss_filtered", "loss_integral", "loss_prev",
        # the sensitivity and lock tests (:func:`update_full`)
        "sensitivity", "noise_dr2", "suspect_age", "u_last", "still_age", "should_age", "r_prev", "r_still0",
        "saved_xi", "saved_offset", "ref_e", "ref_v", "tanh",
        # the sensitivity test's command (sensitivity_command "demand"): the cancellation the command carried and
        # the effectiveness it was divided by; the demand divisor (u + cancel) through the low-pass of u_f
        "cancel", "demand_gain", "u_test_filtered",
        # the sensitivity and lock tests' excitation per joint (excitation, or test_excitation_fraction x the limit)
        "test_excitation",
        # since when the dead test has suspected the joint without a break (inf: not suspected; the arm gate)
        "suspect_since")
GAINS = ("dt", "observer_gain", "gamma_xi", "gamma_b", "calibration", "calibration_max", "gamma_calibration", "quiet_time",
         "quiet_band", "quiet_fraction", "excitation", "xi_leak", "dead_threshold", "dwell", "friction_velocity",
         "noise_time", "window", "significance", "dead_sensitivity", "still_speed", "move_speed", "lock_time",
         "stop_tolerance", "stop_margin", "arm_gate")
(RES, UF, XI, OFF, BELOW, EPSLP, P0, INTEG, BPREV, U, LIM, DAMP, FRIC, LOSSLP, LOSSINT, LOSSPREV,
 SENS, NOISE2, SAGE, ULAST, STILL, SHOULD, RPREV, RSTILL0, SAVXI, SAVOFF, REFE, REFV, TANH, CANC, DGAIN, UTF, TEXC,
 SUSP0) = range(len(ROWS))
#: flag rows: dead, excited, newly declared (the dead test), locked, declared by the lock test, off track (input),
#: newly declared by the lock test, a dead joint newly locked on its stop, released, released with the declaration
#: withdrawn, on a stop (this sample)
FLAGS = ("dead", "excited", "new", "locked", "lock_declared", "off_track", "new_lock", "lock_dead", "released", "withdrawn",
         "on_stop")
DEAD, EXC, NEW, LOCKED, LOCKDECL, OFFT, NEWLOCK, LOCKDEAD, RELEASED, WITHDRAWN, ONSTOP = range(len(FLAGS))
#: scalars: armed, quiet time, t0, armed_at, ring index, ring full, and the switches of :func:`update_full`
#: (and since when some joint has been off track without a break: inf while none is; the arm gate)
SCALARS = ("armed", "quiet", "t0", "armed_at", "hist_k", "hist_full", "has_ref", "has_off", "clip", "losses", "sensitivity",
           "lock", "demand", "arm_off_since")
(S_ARMED, S_QUIET, S_T0, S_ARMEDAT, S_HK, S_HFULL, S_HASREF, S_HASOFF, S_CLIP, S_LOSSES, S_SENS, S_LOCK,
 S_DEMAND, S_ARMOFF0) = range(len(SCALARS))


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
def fit_joint(X, F, G, i, armed):
    """Fit joint ``i`` (numpy: ``Diagnoser._fit``) from its residual and filtered command in ``X``.

    While calibrating, the offset follows the fit error and its 20 ms low-pass (returns whether the joint
    is quiet); once armed, the normalised-gradient step of ``xi_hat`` and ``b_hat`` (returns True).
    """
    dt = G[0]
    uf = X[UF, i]
    theta = X[XI, i] - 1.0
    eps = X[RES, i] - (theta * uf + X[OFF, i])
    if not armed:
        F[EXC, i] = False
        X[OFF, i] = X[OFF, i] + dt * G[6] * eps
        a = dt / (0.02 + dt)
        lp = X[EPSLP, i] + a * (eps - X[EPSLP, i])
        X[EPSLP, i] = lp
        return abs(lp) <= G[8] + G[9] * abs(uf)
    live = not F[DEAD, i]
    exc = (abs(uf) >= G[10]) and live
    F[EXC, i] = exc
    ue2 = G[10] * G[10]
    d_theta = dt * G[2] * uf * eps / (uf * uf + ue2) if exc else 0.0
    theta = theta + d_theta - dt * G[11] * theta if live else -1.0
    X[OFF, i] = X[OFF, i] + dt * (G[3] if live else G[6]) * eps
    xi = 1.0 + theta
    X[XI, i] = min(max(xi, 0.0), 1.0)
    return True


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
        if not fit_joint(X, F, G, i, armed):
            all_quiet = False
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


@njit(cache=True)
def update_full(X, F, S, G, H, W, M, C, g, q, v, t, STP, k, T, i0, A, L):
    """One update of the recommended configuration (numpy path: ``update``, ``_fit``, ``_declare`` with
    ``_lock_step`` and ``_sensitivity_step``); returns the number of events (declarations and releases,
    flagged in ``F``: rows ``NEW``, ``NEWLOCK``, ``LOCKDEAD``, ``RELEASED``) for Python to write down.

    Exact against numpy: ``M0 v`` and ``C0^T v`` by ``np.dot`` on arrays laid out as numpy's
    (``W[0]`` the symmetrised ``M0``, C order; ``W[1].T`` the copy of ``C0`` transposed, F order), which
    calls the same BLAS routine; ``tanh(v / v_c)`` is numpy's, handed in (row ``TANH``).
    ``H`` (3, m, n): the sensitivity test's ring buffers of its command (``u_f``, or with ``S_DEMAND`` the
    filtered demand, row ``UTF``), ``u_f + r`` and ``u_f``. ``STP`` (4, s): the
    hard stops (v index, q index, lower, upper). Switches in ``S`` (clip, losses, sensitivity test, lock
    test, has_ref, has_off). ``k >= 0``: then write sample ``k`` of the telemetry: ``T[i0 : i0 + 7, k]``
    residual, xi_hat, offset, dead, excited, sensitivity (capped at 1e3), noise; ``A[k]`` armed;
    ``L[k]`` locked (lock test).
    """
    n = v.shape[0]
    dt, K = G[0], G[1]
    KT = K * dt
    clip, losses = S[S_CLIP] != 0.0, S[S_LOSSES] != 0.0
    sens, lock = S[S_SENS] != 0.0, S[S_LOCK] != 0.0
    unc = S[S_DEMAND] != 0.0
    # ---- the residual (numpy: Diagnoser.update)
    Ms, Cc = W[0], W[1]
    for i in range(n):
        for j in range(n):
            Ms[i, j] = (M[i, j] if j >= i else M[j, i]) + 0.0
            Cc[i, j] = C[i, j]
    pv = np.dot(Ms, v)
    cv = np.dot(Cc.T, v)
    for i in range(n):
        u = X[U, i]
        if clip:
            lim = X[LIM, i]
            u = min(max(u, -lim), lim)
        X[ULAST, i] = u
        beta = cv[i] - g[i]
        if losses:
            loss = X[DAMP, i] * v[i] + X[FRIC, i] * X[TANH, i]
            beta = beta - loss
        else:
            loss = 0.0
        base = X[INTEG, i] + dt * (u + 0.5 * (beta + X[BPREV, i]))
        r = K * (pv[i] - X[P0, i] - base) / (1.0 + KT)
        X[RES, i] = r
        X[INTEG, i] = base + dt * r
        X[BPREV, i] = beta
        if losses:
            lbase = X[LOSSINT, i] + dt * 0.5 * (loss + X[LOSSPREV, i])
            lf = K * lbase / (1.0 + KT)
            X[LOSSLP, i] = lf
            X[LOSSINT, i] = lbase - dt * lf
            X[LOSSPREV, i] = loss
        X[UF, i] = (X[UF, i] + KT * u) / (1.0 + KT)
        if unc:
            ut = X[DGAIN, i] * (u + X[CANC, i])
            X[UTF, i] = (X[UTF, i] + KT * ut) / (1.0 + KT)
    # ---- the fit (numpy: _fit)
    armed = S[S_ARMED] != 0.0
    all_quiet = True
    for i in range(n):
        if not fit_joint(X, F, G, i, armed):
            all_quiet = False
    if not armed:
        S[S_QUIET] = S[S_QUIET] + dt if all_quiet else 0.0
        elapsed = t - S[S_T0]
        if (elapsed >= G[4] and S[S_QUIET] >= G[7] - 1e-12) or elapsed >= G[5]:
            S[S_ARMED] = 1.0
            S[S_ARMEDAT] = t
    armed = S[S_ARMED] != 0.0
    events = 0
    for i in range(n):
        F[NEW, i] = False
        F[NEWLOCK, i] = False
        F[LOCKDEAD, i] = False
        F[RELEASED, i] = False
        F[WITHDRAWN, i] = False
    sig = G[17]
    # ---- the lock test (numpy: _lock_step)
    if lock:
        has_ref = S[S_HASREF] != 0.0
        tol = G[22]
        for i in range(n):
            F[ONSTOP, i] = False
        ns = STP.shape[1]
        low = np.zeros(n, dtype=np.bool_)
        up = np.zeros(n, dtype=np.bool_)
        for s in range(ns):
            iv, iq = int(STP[0, s]), int(STP[1, s])
            low[iv] = q[iq] <= STP[2, s] + tol
            up[iv] = q[iq] >= STP[3, s] - tol
        for i in range(n):
            still = abs(v[i]) < G[19]
            if still and X[STILL, i] == 0.0:
                X[RSTILL0, i] = X[RPREV, i]
            X[RPREV, i] = X[RES, i]
            X[STILL, i] = X[STILL, i] + dt if still else 0.0
            on_stop = low[i] or up[i]
            F[ONSTOP, i] = on_stop
            should = False
            if has_ref:
                e, vr = X[REFE, i], X[REFV, i]
                should = (abs(vr) > G[20]) and (e * vr <= 0.0)
                should = should or ((low[i] and (e < -G[23])) or (up[i] and (e > G[23])))
            X[SHOULD, i] = X[SHOULD, i] + dt if should else 0.0
            if F[LOCKED, i] and (abs(v[i]) > G[20]):  # release: a locked joint that moves again
                F[LOCKED, i] = False
                F[RELEASED, i] = True
                events += 1
                if F[LOCKDECL, i]:
                    F[WITHDRAWN, i] = True
                    F[DEAD, i] = False
                    F[LOCKDECL, i] = False
                    X[XI, i], X[OFF, i] = X[SAVXI, i], X[SAVOFF, i]
                    X[BELOW, i] = 0.0
                    X[SAGE, i] = INF
        if armed:
            for i in range(n):
                long_still = X[STILL, i] >= G[21] - 1e-12
                if F[DEAD, i] and not F[LOCKED, i] and long_still and F[ONSTOP, i]:
                    F[LOCKED, i] = True
                    F[LOCKDEAD, i] = True
                    events += 1
            # the floor (numpy: Diagnoser._lock_floor): min(test_excitation, F0 + 2 K v_s M0_ii / (1 + K dt))
            cm = 2.0 * K * G[19] / (1.0 + K * dt)
            for i in range(n):
                long_still = X[STILL, i] >= G[21] - 1e-12
                floor = min(X[TEXC, i], X[FRIC, i] + cm * Ms[i, i])
                held = abs(X[RES, i] - X[RSTILL0, i]) > floor + sig * np.sqrt(X[NOISE2, i])
                if (not F[DEAD, i]) and long_still and (X[SHOULD, i] >= G[21] - 1e-12) and held:
                    X[SAVXI, i], X[SAVOFF, i] = X[XI, i], X[OFF, i]
                    X[OFF, i] = X[RES, i] + X[UF, i]
                    X[XI, i] = 0.0
                    F[DEAD, i] = True
                    F[LOCKED, i] = True
                    F[LOCKDECL, i] = True
                    F[NEWLOCK, i] = True
                    events += 1
    # ---- the dead test (numpy: _sensitivity_step or xi_hat, then _declare)
    has_off = S[S_HASOFF] != 0.0
    # gains arm_gate: while some joint is off track, the gate is open for a joint suspected since before then
    arm_off = False
    if has_off and G[24] != 0.0:
        for i in range(n):
            arm_off = arm_off or F[OFFT, i]
        S[S_ARMOFF0] = min(S[S_ARMOFF0], t) if arm_off else INF
    if sens:
        m = H.shape[1]
        hk = int(S[S_HK])
        a = dt / G[15]
        nxt = (hk + 1) % m
        S[S_HK] = nxt
        if nxt == 0:
            S[S_HFULL] = 1.0
        full = S[S_HFULL] != 0.0
        for i in range(n):
            uf = X[UF, i]
            tau = uf + X[RES, i]
            cmd = X[UTF, i] if unc else uf
            du = cmd - H[0, hk, i]
            dtau = tau - H[1, hk, i]
            duf = uf - H[2, hk, i]
            H[0, hk, i], H[1, hk, i], H[2, hk, i] = cmd, tau, uf
            dr = dtau - duf
            # the noise learns the move of r neither hypothesis explains (numpy: min(dr^2, dtau^2))
            d2 = min(dr * dr, dtau * dtau)
            if not (full and armed):
                if full:
                    X[NOISE2, i] = X[NOISE2, i] + a * (d2 - X[NOISE2, i])
                suspect = False
            else:
                noise = np.sqrt(X[NOISE2, i])
                thr = X[TEXC, i] + sig * noise
                moved = abs(du) > thr
                along = 1.0
                if moved:  # the implied torque's move along the command's (signed)
                    along = dtau / du
                    X[SENS, i] = along
                suspect = moved and (along < G[18])
                sa = X[SAGE, i]
                saturated = abs(X[ULAST, i]) >= X[LIM, i]
                age = sa if (saturated and (sa < G[16])) else sa + dt
                sa = 0.0 if suspect else (INF if moved else age)
                X[SAGE, i] = sa
                suspect = sa < G[16]
                calm = not suspect
                if has_off:
                    calm = calm and not F[OFFT, i]
                if calm:
                    cap = thr * thr
                    X[NOISE2, i] = X[NOISE2, i] + a * (min(d2, cap) - X[NOISE2, i])
            X[SUSP0, i] = min(X[SUSP0, i], t) if suspect else INF
            below = suspect and not F[DEAD, i]
            if has_off:
                below = below and (F[OFFT, i] or (arm_off and X[SUSP0, i] < S[S_ARMOFF0]))
            X[BELOW, i] = X[BELOW, i] + dt if below else 0.0
            if below and X[BELOW, i] >= G[13] - 1e-12:
                F[NEW, i] = True
                events += 1
    else:
        for i in range(n):
            suspect = X[XI, i] < G[12]
            X[SUSP0, i] = min(X[SUSP0, i], t) if suspect else INF
            below = suspect and not F[DEAD, i]
            if has_off:
                below = below and (F[OFFT, i] or (arm_off and X[SUSP0, i] < S[S_ARMOFF0]))
            X[BELOW, i] = X[BELOW, i] + dt if below else 0.0
            if below and X[BELOW, i] >= G[13] - 1e-12:
                F[NEW, i] = True
                events += 1
    for i in range(n):  # the new declarations (numpy: _record_declaration)
        if F[NEW, i]:
            X[OFF, i] = X[RES, i] + X[UF, i]
            X[XI, i] = 0.0
            F[DEAD, i] = True
    if k >= 0:
        record_full(k, X, F, S, T, i0, A, L)
    return events


@njit(cache=True)
def record_full(k, X, F, S, T, i0, A, L):
    """Sample ``k`` of the telemetry of :func:`update_full` (``Diagnoser.telemetry``)."""
    n = X.shape[1]
    for i in range(n):
        T[i0, k, i] = X[RES, i]
        T[i0 + 1, k, i] = X[XI, i]
        T[i0 + 2, k, i] = X[OFF, i]
        T[i0 + 3, k, i] = 1.0 if F[DEAD, i] else 0.0
        T[i0 + 4, k, i] = 1.0 if F[EXC, i] else 0.0
        s = X[SENS, i]
        T[i0 + 5, k, i] = 1e3 if s > 1e3 else (-1e3 if s < -1e3 else s)
        T[i0 + 6, k, i] = np.sqrt(X[NOISE2, i])
    A[k] = S[S_ARMED]
    if S[S_LOCK] != 0.0:
        for i in range(n):
            L[k, i] = 1.0 if F[LOCKED, i] else 0.0


# --------------------------------------------------------------------------- the wrapper's fast path around an update
# (Accommodated._compute_fast, issue 18): what it tells the diagnoser before the update and reads after it, in one
# call with the update. Here, beside update_full, because numba's cache does not follow a call into another file.

#: the wrapper's per-run switches and clips (``K``): the model is flat, the tracking gate, the lock test, the
#: effectiveness division, ``xi_min``, the inner controller's ``xi_min``, the command loaded here (no delay)
K_FLAT, K_GATED, K_LOCKS, K_EFFDIV, K_XIMIN, K_XIMIN_INNER, K_LOAD = range(7)


@njit(cache=True)
def _clip1(x, lo, hi):
    """``np.clip`` of one float (NaN stays NaN)."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@njit(cache=True)
def tell(X, F, S, K, work, q, qr, vr, gate, u_prev, run):
    """Tell the diagnoser, before its update, what the wrapper knows (``set_off_track``, ``set_reference``, the command).

    ``work[0]``: the tangent error ``e``, computed here as ``q - qr`` when flat (else given). The off-track
    flags ``|e| > gate`` and the lock test's reference ``e, v_ref`` go into the buffers; with ``run`` and
    :data:`K_LOAD` (no measurement delay), the command ``u_prev`` into the row ``U``
    (``Diagnoser._load_command``; with a delay Python loads it from its queue).
    """
    n = work.shape[1]
    flat, gated, locks = K[K_FLAT] != 0.0, K[K_GATED] != 0.0, K[K_LOCKS] != 0.0
    e = work[0]
    for i in range(n):
        if flat:
            e[i] = q[i] - qr[i]
        if gated:
            F[OFFT, i] = abs(e[i]) > gate[i]
        if locks:
            X[REFE, i] = e[i]
            X[REFV, i] = vr[i]
    if gated:
        S[S_HASOFF] = 1.0
    if locks:
        S[S_HASREF] = 1.0
    if run and K[K_LOAD] != 0.0:
        for i in range(n):
            X[U, i] = u_prev[i]


@njit(cache=True)
def effectiveness(X, F, K, was, work, xi_inner):
    """After the update: whether the dead or locked joints differ from the wrapper's partition ``was`` (1, else 0),
    and the divisors: ``work[1] = clip(xi_hat, xi_min, 1)`` (1 at a dead joint, and everywhere without the
    division), ``xi_inner = clip(work[1], xi_min_inner, 1)`` (``RLPPFTC.set_effectiveness``' second clip)
    where ``xi_inner`` has a row's length."""
    n = X.shape[1]
    changed = 0
    for i in range(n):
        if F[DEAD, i] != was[0, i] or F[LOCKED, i] != was[1, i]:
            changed = 1
    inner = xi_inner.shape[0] == n
    effdiv = K[K_EFFDIV] != 0.0
    xi_min, xi_min_inner = K[K_XIMIN], K[K_XIMIN_INNER]
    xi = work[1]
    for i in range(n):
        if effdiv:
            x = _clip1(X[XI, i], xi_min, 1.0)
            if F[DEAD, i]:
                x = 1.0
        else:
            x = 1.0
        xi[i] = x
        if inner:
            xi_inner[i] = _clip1(x, xi_min_inner, 1.0)
    return changed


@njit(cache=True)
def fast_step(X, F, S, G, H, W, M, C, g, q, v, t, STP, k, T, i0, A, L, K, work, qr, vr, gate, u_prev, run, was, xi_inner):
    """:func:`tell`, :func:`update_full` when ``run``, then :func:`effectiveness`: one call where the wrapper made three.

    Returns ``(events, changed)``: :func:`update_full`'s event count (0 without ``run``) and
    :func:`effectiveness`' flag.
    """
    tell(X, F, S, K, work, q, qr, vr, gate, u_prev, run)
    events = 0
    if run:
        events = update_full(X, F, S, G, H, W, M, C, g, q, v, t, STP, k, T, i0, A, L)
    return events, effectiveness(X, F, K, was, work, xi_inner)
