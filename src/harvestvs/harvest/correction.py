"""What the harvested fruit teach about the fixed camera: an affine correction of its 3-D estimates.

A camera with wrong intrinsics ``(f_u, f_v, u_0, v_0)``, depth scale ``mu`` and mounting ``T_b_f`` back-projects a
point exactly through an affine map of the truth: ``x_hat = (f s mu_hat / (f_hat mu)) x + (u_0 - u_0_hat) s mu z /
f_hat`` per axis (``s`` the depth scale's ratio), then the wrong rigid mount; so over the reach of an arm

    p_true = p_hat + b + A (p_hat - c)      [m, base frame]   (c: the mean of the taught p_hat)

holds for every fruit the camera sees from the base it is bolted to. Each harvested fruit is a pair: where the fixed
camera put it (``p_hat``) and where the cup sealed on it (``p_true``: the lip's position from the arm's kinematics
plus the fruit's radius along the tool axis, no camera involved). With fewer than :data:`AFFINE_FROM` pairs the
correction is the median offset ``b`` (``A = 0``); from then on ``A`` and ``b`` by least squares, ``A`` pulled toward
zero by :data:`RIDGE`, and a pair the others' fit misses by more than :data:`OUTLIER_M` left out (a neighbour
sealed on instead of the target). No MuJoCo here.
"""

from __future__ import annotations

import numpy as np

from harvestvs.transforms import Array

AFFINE_FROM = 5
"""Pairs before the linear part ``A`` is fitted (the 12 unknowns need spread: fewer give the offset alone)."""
RIDGE = 0.001
"""Pull of ``A`` toward zero [m^2 per pair, about a 3 cm spread]: a fit from fruit close together does not tilt the
whole window."""
OUTLIER_M = 0.08
"""A pair farther than this [m] from the others' fit is left out of it."""
MAX_PAIRS = 40
"""The newest pairs kept (the map is constant; old pairs only cost time)."""


class FixedCameraCorrection:
    """``p_true = p_hat + b + A (p_hat - c)`` learnt from (estimate, seal) pairs (module docstring)."""

    def __init__(self, max_offset_m: float = 0.6) -> None:
        self.max_offset_m = max_offset_m
        """A pair whose offset is larger than this [m] is refused (not finite or a wrong fruit)."""
        self.pairs: list[tuple[Array, Array]] = []
        self.b = np.zeros(3)
        self.A = np.zeros((3, 3))
        self.c = np.zeros(3)
        self.used = 0
        """Pairs the current fit is made of."""

    def __call__(self, p_hat: Array) -> Array:
        """The corrected estimate(s) [m] of ``p_hat`` (3,) or (n, 3)."""
        p = np.asarray(p_hat, float)
        return p + self.b + (p - self.c) @ self.A.T

    def learn(self, p_hat: Array, p_true: Array) -> bool:
        """Add the pair ``(p_hat, p_true)`` [m, base frame] and refit; False (nothing learnt) when it is not finite,
        its offset is over ``max_offset_m``, or, once ``A`` is fitted, the current fit misses it by over ``2 x``
        :data:`OUTLIER_M` (the cup sealed on another fruit)."""
        p_hat, p_true = np.asarray(p_hat, float), np.asarray(p_true, float)
        if not (np.all(np.isfinite(p_hat)) and np.all(np.isfinite(p_true))):
            return False
        if float(np.linalg.norm(p_true - p_hat)) > self.max_offset_m:
            return False
        if self.used >= AFFINE_FROM and float(np.linalg.norm(self(p_hat) - p_true)) > 2 * OUTLIER_M:
            return False
        self.pairs = [*self.pairs, (p_hat, p_true)][-MAX_PAIRS:]
        self._fit()
        return True

    def _fit(self) -> None:
        P = np.array([p for p, _ in self.pairs])
        D = np.array([t - p for p, t in self.pairs])  # the offsets
        keep = np.ones(len(P), bool)
        # below AFFINE_FROM the offsets differ by the linear part the fit does not have yet: nothing is left out
        for _ in range(2 if len(P) > AFFINE_FROM else 0):  # fit, leave out what the fit misses, fit again
            b, A, c = _solve(P[keep], D[keep])
            miss = np.linalg.norm(P + b + (P - c) @ A.T - (P + D), axis=1)
            new = miss <= OUTLIER_M
            if new.sum() < 1 or np.array_equal(new, keep):
                break
            keep = new
        self.b, self.A, self.c = _solve(P[keep], D[keep])
        self.used = int(keep.sum())


def _solve(P: Array, D: Array) -> tuple[Array, Array, Array]:
    """``b, A, c`` for offsets ``D`` (n, 3) at estimates ``P`` (n, 3): the median offset below :data:`AFFINE_FROM`
    pairs, else ridge least squares ``min sum |D_i - b - A (P_i - c)|^2 + RIDGE n |A|^2``."""
    c = P.mean(axis=0)
    if len(P) < AFFINE_FROM:
        return np.median(D, axis=0), np.zeros((3, 3)), c
    X = P - c
    A = np.linalg.solve(X.T @ X + RIDGE * len(P) * np.eye(3), X.T @ (D - D.mean(axis=0))).T
    return D.mean(axis=0), A, c
