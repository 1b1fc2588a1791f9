"""Compiled steps of :class:`~ppgeneric.controllers.accommodated.Accommodated`'s fast path (issue 18).

The wrapper's per-sample numpy arithmetic in small kernels, the same operations in the same order
(elementwise: no reassociation, no fastmath), on the diagnoser's packed buffers of
:mod:`ppgeneric.diagnosis._kernels`:

* :func:`tell`, before the diagnoser's update: what the wrapper tells it (the tangent error
  ``e = q - q_ref`` of a flat model, the tracking gate's off-track flags ``|e| > gate``, the lock test's
  reference ``e, v_ref``, the command);
* :func:`effectiveness`, after it: whether the dead or locked joints changed since the wrapper's last
  partition, and the effectiveness the torque is divided by: ``xi = clip(xi_hat, xi_min, 1)`` with the
  dead joints 1, and the inner controller's belief ``clip(xi, xi_min_inner, 1)``
  (``RLPPFTC.set_effectiveness``' second clip);
* :func:`command`: the command from the inner controller's: the residual compensation
  ``u - (r - (xi - 1) u_f - loss_f) / xi`` (0 at a dead joint), the division by ``xi`` for an inner
  controller that does not divide itself, 0 at a dead joint;
* :func:`partition_blocks`, :func:`partition_torque`: the partitioned dynamics' copies and sums.

The diagnoser's update itself (:func:`~ppgeneric.diagnosis._kernels.update_full`) is called from Python,
not from a kernel here: numba's cache does not follow a call into another file (a cached caller would
keep an edited callee's old code).

``np.clip(x, lo, hi)`` is ``min(max(x, lo), hi)`` with NaN kept: written as the two comparisons below.
``tests/test_accommodated_fast.py`` checks the fast path against the general one, bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..diagnosis import _kernels as _DK

#: the rows and flags of the diagnoser's buffers the kernels use, handed in as the index array ``ix``
#: (:func:`indices`): a cached kernel keeps the values of another file's globals it was compiled with
INDEX = ("RES", "UF", "XI", "LOSSLP", "REFE", "REFV", "U", "DEAD", "LOCKED", "OFFT", "S_HASOFF", "S_HASREF")
RES, UF, XI, LOSSLP, REFE, REFV, U, DEAD, LOCKED, OFFT, S_HASOFF, S_HASREF = range(len(INDEX))


def indices() -> np.ndarray:
    """Return the kernels' index array ``ix``: :data:`INDEX` as :mod:`ppgeneric.diagnosis._kernels` defines them now."""
    return np.array([getattr(_DK, k) for k in INDEX], dtype=np.int64)


@njit(cache=True)
def _clip(x, lo, hi):
    """``np.clip`` of one float (NaN stays NaN)."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


#: the per-run switches and clips of :func:`diagnose` (``K``)
K_FLAT, K_GATED, K_LOCKS, K_EFFDIV, K_XIMIN, K_XIMIN_INNER, K_LOAD = range(7)


@njit(cache=True)
def tell(ix, X, F, S, K, work, q, qr, vr, gate, u_prev, run):
    """Tell the diagnoser, before its update, what the wrapper knows (``set_off_track``, ``set_reference``, the command).

    ``K``: the switches (:data:`K_FLAT` ...: the model is flat, the tracking gate, the lock test, the
    effectiveness division, the command loaded here) and the clips ``xi_min``, ``xi_min_inner``.
    ``work[0]``: the tangent error ``e``, computed here as ``q - qr`` when flat (else given). The off-track
    flags ``|e| > gate`` and the lock test's reference ``e, v_ref`` go into the diagnoser's buffers; with
    ``run`` and :data:`K_LOAD` (no measurement delay), the command ``u_prev`` into the row ``U``
    (``Diagnoser._load_command``; with a delay Python loads it from its queue).
    """
    n = work.shape[1]
    flat, gated, locks = K[K_FLAT] != 0.0, K[K_GATED] != 0.0, K[K_LOCKS] != 0.0
    e = work[0]
    for i in range(n):
        if flat:
            e[i] = q[i] - qr[i]
        if gated:
            F[ix[OFFT], i] = abs(e[i]) > gate[i]
        if locks:
            X[ix[REFE], i] = e[i]
            X[ix[REFV], i] = vr[i]
    if gated:
        S[ix[S_HASOFF]] = 1.0
    if locks:
        S[ix[S_HASREF]] = 1.0
    if run and K[K_LOAD] != 0.0:
        for i in range(n):
            X[ix[U], i] = u_prev[i]


@njit(cache=True)
def effectiveness(ix, X, F, K, was, work, xi_inner):
    """Compare the partition and write the divisors (after the diagnoser's update).

    The divisors go into ``work[1]`` and ``xi_inner``; returns 1 if the diagnoser's dead or locked joints
    differ from ``was``, else 0.
    """
    n = X.shape[1]
    changed = 0
    for i in range(n):
        if F[ix[DEAD], i] != was[0, i] or F[ix[LOCKED], i] != was[1, i]:
            changed = 1
    inner = xi_inner.shape[0] == n
    effdiv = K[K_EFFDIV] != 0.0
    xi_min, xi_min_inner = K[K_XIMIN], K[K_XIMIN_INNER]
    xi = work[1]
    for i in range(n):
        if effdiv:
            x = _clip(X[ix[XI], i], xi_min, 1.0)
            if F[ix[DEAD], i]:
                x = 1.0
        else:
            x = 1.0
        xi[i] = x
        if inner:
            xi_inner[i] = _clip(x, xi_min_inner, 1.0)
    return changed


@njit(cache=True)
def command(ix, u_in, out, X, F, xi, resid, effdiv, inner_divides):
    """``out`` from the inner controller's ``u_in`` (``Accommodated.compute`` after the inner step)."""
    n = u_in.shape[0]
    for i in range(n):
        u = u_in[i]
        dead = F[ix[DEAD], i]
        if resid:
            if effdiv:
                dist = X[ix[RES], i] - (xi[i] - 1.0) * X[ix[UF], i]
            else:
                dist = X[ix[RES], i]
            comp = dist - X[ix[LOSSLP], i]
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


@njit(cache=True, inline="always")
def _sym(M, i, j):
    """``M0[i, j]`` from ``crba``'s upper triangle, as ``NominalDynamics.mass`` mirrors it (``+ 0.0``)."""
    return (M[i, j] if j >= i else M[j, i]) + 0.0


@njit(cache=True, inline="always")
def _block(M, R, C, out):
    """``out = M0[R][:, C]`` through :func:`_sym`."""
    for r in range(R.shape[0]):
        for c in range(C.shape[0]):
            out[r, c] = _sym(M, R[r], C[c])


@njit(cache=True)
def partition_blocks(M, h, a, P, A, MPP, MPA, MAA, MAP, hP, hA, aA):
    """Copy the blocks ``PartitionedDynamics.inverse_dynamics`` takes of ``M0``, ``h`` and ``a``.

    ``M0`` symmetrised as ``NominalDynamics.mass`` does it (``crba``'s upper triangle mirrored, ``+ 0.0``):
    the same values.
    """
    _block(M, P, P, MPP)
    _block(M, P, A, MPA)
    _block(M, A, A, MAA)
    _block(M, A, P, MAP)
    for r in range(P.shape[0]):
        hP[r] = h[P[r]]
    for r in range(A.shape[0]):
        hA[r] = h[A[r]]
        aA[r] = a[A[r]]


@njit(cache=True)
def partition_torque(tau, A, y1, y2, hA, passive):
    """``tau[A] = y1 + y2 + h_A`` (``passive``) or ``y1 + h_A``, 0 elsewhere."""
    for i in range(tau.shape[0]):
        tau[i] = 0.0
    for r in range(A.shape[0]):
        tau[A[r]] = (y1[r] + y2[r]) + hA[r] if passive else y1[r] + hA[r]
