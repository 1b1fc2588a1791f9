"""Compiled steps of :class:`~ppgeneric.controllers.accommodated.Accommodated`'s fast path (issue 18).

The wrapper's per-sample numpy arithmetic in small kernels, the same operations in the same order
(elementwise: no reassociation, no fastmath), on the diagnoser's packed buffers of
:mod:`ppgeneric.diagnosis._kernels`:

* (what the wrapper tells the diagnoser before its update, and reads after it, is in the diagnoser's
  kernel file: :func:`ppgeneric.diagnosis._kernels.fast_step`, one call with the update);
* :func:`command`: the command from the inner controller's: the residual compensation
  ``u - (r - (xi - 1) u_f - loss_f) / xi`` (0 at a dead joint), the division by ``xi`` for an inner
  controller that does not divide itself, 0 at a dead joint;
* :func:`partition_blocks`, :func:`partition_torque`: the partitioned dynamics' copies and sums.

The diagnoser's update (:func:`~ppgeneric.diagnosis._kernels.update_full`) is not called from a kernel
here: numba's cache does not follow a call into another file (a cached caller would keep an edited
callee's old code).

``tests/test_accommodated_fast.py`` checks the fast path against the general one, bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..diagnosis import _kernels as _DK

#: the rows and flags of the diagnoser's buffers the kernels use, handed in as the index array ``ix``
#: (:func:`indices`): a cached kernel keeps the values of another file's globals it was compiled with
INDEX = ("RES", "UF", "LOSSLP", "DEAD")
RES, UF, LOSSLP, DEAD = range(len(INDEX))


def indices() -> np.ndarray:
    """Return the kernels' index array ``ix``: :data:`INDEX` as :mod:`ppgeneric.diagnosis._kernels` defines them now."""
    return np.array([getattr(_DK, k) for k in INDEX], dtype=np.int64)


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
