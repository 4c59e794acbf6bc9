"""Normalized, projected parameter adaptation (spec section 5, safeguards).

One :class:`AdaptiveParameter` per estimate vector. The adaptation gain is diagonal and
normalized per parameter group:

    Psi^-1 = gamma diag(s)^2,   s_j = max(|theta_j(0)|, SCALE_FLOOR * max_{i in group(j)} |theta_i(0)|)

and the normalized estimate ``z = (theta - theta(0)) / s`` is kept in the box ``|z_j| <= beta``,
which for a diagonal ``Psi`` is exactly the Psi-metric projection (so ``V_dot <= 0`` is kept).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestvs.servo import _kernels as _k
from harvestvs.transforms import Array
from harvestvs.validation import bounded, check_fields

SCALE_FLOOR = 0.1
"""Relative scale floor within a parameter group: an entry whose initial estimate is near zero still adapts at a tenth
of its group's largest scale."""


@dataclass(frozen=True)
class AdaptationConfig:
    """One adaptive law's gain and projection box."""

    gamma: float = bounded(1.0, ge=0, le=1e6)
    """Adaptation gain (``Psi^-1 = gamma diag(s)^2``); 0 freezes the estimate."""
    box: float = bounded(1.5, ge=0, allow_inf=True)
    """Half-width of the projection box as a multiple of the declared uncertainty's spread of each entry
    (see :class:`AdaptiveParameter`); 0 freezes the estimate, ``inf`` disables the projection."""

    def __post_init__(self) -> None:
        check_fields(self)


class AdaptiveParameter:
    """An estimate ``theta_hat`` with its normalized gain and box projection.

    ``groups``: integer label per entry (entries of one physical kind share a scale floor).
    ``spread``: per entry, how far the truth may lie from ``theta0`` under the declared uncertainty
    (absolute); the box is ``|theta_j - theta0_j| <= box * spread_j``. Without it the box is
    ``box * s_j`` (normalized units).
    """

    def __init__(self, theta0: Array, groups: Array, cfg: AdaptationConfig, spread: Array | None = None) -> None:
        theta0 = np.asarray(theta0, dtype=float)
        if not np.all(np.isfinite(theta0)):
            raise ValueError("initial estimate has non-finite entries")
        groups = np.asarray(groups)
        if groups.shape != theta0.shape:
            raise ValueError(f"groups {groups.shape} must match theta {theta0.shape}")
        self.packed = np.empty((6, theta0.size))
        """Rows ``theta, gain, lo, hi, theta0, scale`` (the compiled control step updates ``theta`` in place); the
        attributes below are views of them."""
        self.theta0 = self.packed[4]
        self.theta = self.packed[0]
        self.theta0[:] = self.theta[:] = theta0
        self.cfg = cfg
        scale = np.abs(theta0)
        for g in np.unique(groups):
            m = groups == g
            top = float(np.max(np.abs(theta0[m]))) if m.any() else 0.0
            scale[m] = np.maximum(scale[m], SCALE_FLOOR * top)
        scale[scale == 0] = 1.0
        self.scale = self.packed[5]
        self.scale[:] = scale
        self.gain = self.packed[1]
        self.gain[:] = cfg.gamma * scale**2
        if spread is None:
            half = scale
        else:
            half = np.asarray(spread, dtype=float)
            if half.shape != theta0.shape or not np.all(np.isfinite(half)) or np.any(half < 0):
                raise ValueError(f"spread must be finite, non-negative and shaped {theta0.shape}")
        with np.errstate(invalid="ignore"):  # inf * 0 (no projection, entry without spread) stays frozen
            width = np.where(half > 0, cfg.box * half, 0.0)
        self.lo, self.hi = self.packed[2], self.packed[3]
        self.lo[:] = theta0 - width
        self.hi[:] = theta0 + width

    def step(self, direction: Array, dt: float) -> None:
        """``theta += dt * Psi^-1 direction``, then project onto the box. ``direction`` = e.g. ``Y^T K1 dy``."""
        _k.adapt_packed(self.packed, np.ascontiguousarray(direction, dtype=float), dt)

    @property
    def at_bound(self) -> int:
        """How many entries sit on the box."""
        return int(np.count_nonzero((self.theta <= self.lo) | (self.theta >= self.hi)))

    @property
    def normalized(self) -> Array:
        """``(theta - theta(0)) / s``."""
        return (self.theta - self.theta0) / self.scale


def hybrid_k_groups() -> Array:
    """Groups of theta_k (117), one per image row k and kind of entry: ``B_k.`` (3 entries), and
    ``B_ka N_bc`` for each fixed-camera lifted coordinate c (9 entries over a, b).

    Within a group the entries differ by rotations mixing a, b, so they share an uncertainty scale;
    across groups they differ by the units of ``h_c`` (px mm, mm, 1) and of image row k (px vs mm).
    """
    labels = np.empty((3, 39), dtype=int)
    for k in range(3):
        labels[k, :3] = 5 * k
        prod = np.empty((3, 3, 4), dtype=int)
        for c in range(4):
            prod[:, :, c] = 5 * k + 1 + c
        labels[k, 3:] = prod.ravel()
    return labels.ravel()


def hybrid_m_groups() -> Array:
    """Groups of theta_m (81): ``B_ka G_bc`` per image row k and fixed-camera coordinate c (9 entries)."""
    labels = np.empty((3, 3, 3, 3), dtype=int)
    for k in range(3):
        for c in range(3):
            labels[k, :, :, c] = 3 * k + c
    return labels.ravel()


def eih_groups() -> Array:
    """Groups of theta_e (45) per image row k: ``B_k.`` (3), ``tau2[k, :, c]`` per c (3 each), ``tau3[k]`` (3)."""
    labels = np.empty((3, 15), dtype=int)
    for k in range(3):
        labels[k, :3] = 5 * k
        labels[k, 3:12] = (5 * k + 1 + np.arange(3)[None, :].repeat(3, 0)).ravel()  # (l, c) -> group by c
        labels[k, 12:] = 5 * k + 4
    return labels.ravel()


def dynamics_groups(n: int = 6) -> Array:
    """theta_d (72): mass 0, first moments 1, inertias 2 (per link), armature 3, damping 4."""
    link = np.r_[0, 1, 1, 1, 2, 2, 2, 2, 2, 2]
    return np.r_[np.tile(link, n), 3 * np.ones(n, int), 4 * np.ones(n, int)]
