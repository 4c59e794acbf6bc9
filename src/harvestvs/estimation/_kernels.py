"""Compiled (numba) per-step bookkeeping of the estimators: the history rings and the prediction's integral.

At 1 kHz a dozen numpy calls on 9-vectors cost more than the arithmetic; one call does them all.
"""

from __future__ import annotations

from numba import njit

from harvestvs.servo._kernels import nearest

__all__ = ["advance", "nearest"]


@njit(cache=True)
def advance(t, q, dq, rate, dt, integral, y_hat, ring_t, ring_i, ring_q, ring_dq, slot):
    """One control step of the history: ``integral += dt rate`` (in place, skipped if ``rate`` is empty), the ring
    rows at ``slot`` set to ``(t, integral, q, dq)``; returns ``y_hat + dt rate`` as a new array (9,)."""
    y_new = y_hat.copy()
    if rate.shape[0] == integral.shape[0]:
        for i in range(integral.shape[0]):
            step = rate[i] * dt
            integral[i] += step
            y_new[i] += step
    ring_t[slot] = t
    ring_i[slot, :] = integral
    ring_q[slot, :] = q
    ring_dq[slot, :] = dq
    return y_new
