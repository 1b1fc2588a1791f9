"""Compiled desired acceleration of computed torque (revolute/prismatic arms).

``a* = a_d - Kd (v - v_d) - Kp (q - q_d)``, the same operations in the same
order as :meth:`ComputedTorque.compute`'s numpy expression.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def desired_acceleration(q, v, qd, vd, ad, kp, kd, out):
    for i in range(q.shape[0]):
        out[i] = ad[i] - kd[i] * (v[i] - vd[i]) - kp[i] * (q[i] - qd[i])
