"""Compiled steps of :class:`~ppgeneric.controllers.accommodated.Accommodated`'s fast path (issue 18).

The wrapper's per-sample numpy arithmetic in two kernels, the same operations in the same order
(elementwise: no reassociation, no fastmath), on the diagnoser's packed buffers of
:mod:`ppgeneric.diagnosis._kernels`:

* :func:`diagnose`: what the wrapper tells the diagnoser (the tangent error ``e = q - q_ref`` of a flat
  model, the tracking gate's off-track flags ``|e| > gate``, the lock test's reference ``e, v_ref``), the
  diagnoser's update (:func:`~ppgeneric.diagnosis._kernels.update_full` itself, when ``run``), whether the
  dead or locked joints changed since the wrapper's last partition, and the effectiveness the torque is
  divided by: ``xi = clip(xi_hat, xi_min, 1)`` with the dead joints 1, and the inner controller's belief
  ``clip(xi, xi_min_inner, 1)`` (``RLPPFTC.set_effectiveness``' second clip);
* :func:`command`: the command from the inner controller's: the residual compensation
  ``u - (r - (xi - 1) u_f - loss_f) / xi`` (0 at a dead joint), the division by ``xi`` for an inner
  controller that does not divide itself, 0 at a dead joint.

``np.clip(x, lo, hi)`` is ``min(max(x, lo), hi)`` with NaN kept: written as the two comparisons below.
``tests/test_accommodated_fast.py`` checks the fast path against the general one, bit for bit.
"""

from __future__ import annotations

from numba import njit

from ..diagnosis import _kernels as _DK

RES, UF, XI, LOSSLP, REFE, REFV = _DK.RES, _DK.UF, _DK.XI, _DK.LOSSLP, _DK.REFE, _DK.REFV
DEAD, LOCKED, OFFT = _DK.DEAD, _DK.LOCKED, _DK.OFFT
S_HASOFF, S_HASREF = _DK.S_HASOFF, _DK.S_HASREF


@njit(cache=True)
def _clip(x, lo, hi):
    """``np.clip`` of one float (NaN stays NaN)."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@njit(cache=True)
def diagnose(X, F, S, G, H, W, M, C, g, q, v, t, STP, k, T, i0, A, L,
             e, qr, vr, gate, flat, gated, locks, run, dead_was, locked_was, effdiv, xi_min, xi_min_inner, xi, xi_inner):
    """Tell, update (``run``), compare the partition, the effectiveness; returns ``2 * events + changed``.

    The first 18 arguments are :func:`~ppgeneric.diagnosis._kernels.update_full`'s. ``e`` (n,): the
    tangent error, computed here as ``q - qr`` when ``flat`` (else given). ``gated``: write the off-track
    flags ``|e| > gate``; ``locks``: write the lock test's reference. ``dead_was``, ``locked_was``: the
    wrapper's partition (``changed``: the diagnoser's dead or locked joints differ from it). ``xi`` (n,):
    the wrapper's divisor (ones without ``effdiv``); ``xi_inner`` (n,) or (0,): the inner controller's belief.
    """
    n = v.shape[0]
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
    events = 0
    if run:
        events = _DK.update_full(X, F, S, G, H, W, M, C, g, q, v, t, STP, k, T, i0, A, L)
    changed = 0
    for i in range(n):
        if F[DEAD, i] != dead_was[i] or F[LOCKED, i] != locked_was[i]:
            changed = 1
    inner = xi_inner.shape[0] == n
    for i in range(n):
        if effdiv:
            x = _clip(X[XI, i], xi_min, 1.0)
            if F[DEAD, i]:
                x = 1.0
        else:
            x = 1.0
        xi[i] = x
        if inner:
            xi_inner[i] = _clip(x, xi_min_inner, 1.0)
    return 2 * events + changed


@njit(cache=True)
def command(u_in, out, X, F, xi, resid, effdiv, inner_divides):
    """``out`` from the inner controller's ``u_in`` (``Accommodated.compute`` after the inner step)."""
    n = u_in.shape[0]
    for i in range(n):
        u = u_in[i]
        dead = F[DEAD, i]
        if resid:
            if effdiv:
                dist = X[RES, i] - (xi[i] - 1.0) * X[UF, i]
            else:
                dist = X[RES, i]
            comp = dist - X[LOSSLP, i]
            if dead:
                comp = 0.0
            if effdiv:
                u = u - comp / xi[i]
            else:
                u = u - comp
        if not inner_divides:
            u = u / xi[i]
        if dead:
            u = 0.0
        out[i] = u
