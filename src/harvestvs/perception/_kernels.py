"""numba kernels of the classical detector: colour masks and connected components in one pass each."""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray


@njit(cache=True)
def red_mask(rgb: NDArray[np.uint8], ratio: float, r_min: int) -> NDArray[np.uint8]:
    """1 where ``r >= r_min``, ``r >= ratio * g`` and ``r >= ratio * b`` (an apple's red), else 0."""
    h, w = rgb.shape[0], rgb.shape[1]
    out = np.zeros((h, w), np.uint8)
    for i in range(h):
        for j in range(w):
            r = float(rgb[i, j, 0])
            if r >= r_min and r >= ratio * rgb[i, j, 1] and r >= ratio * rgb[i, j, 2]:
                out[i, j] = 1
    return out


@njit(cache=True)
def _find(parent: NDArray[np.int32], a: int) -> int:
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def components(mask: NDArray[np.uint8]) -> tuple[NDArray[np.int32], NDArray[np.float64]]:
    """4-connected components of ``mask`` (two-pass union-find).

    Returns the label image (0 background, 1..n) and per label ``(area, x0, y0, x1, y1, sum_x, sum_y)``
    with the box in pixel-edge coordinates (x1, y1 exclusive) and sums of pixel-centre coordinates.
    """
    h, w = mask.shape
    labels = np.zeros((h, w), np.int32)
    parent = np.empty(h * w // 2 + 2, np.int32)
    n = 1
    for i in range(h):
        for j in range(w):
            if mask[i, j] == 0:
                continue
            up = labels[i - 1, j] if i > 0 else 0
            left = labels[i, j - 1] if j > 0 else 0
            if up == 0 and left == 0:
                parent[n] = n
                labels[i, j] = n
                n += 1
            elif up != 0 and left != 0:
                a = _find(parent, up)
                b = _find(parent, left)
                if a < b:
                    parent[b] = a
                    labels[i, j] = a
                else:
                    parent[a] = b
                    labels[i, j] = b
            else:
                labels[i, j] = up if up != 0 else left
    remap = np.zeros(n, np.int32)
    m = 0
    for k in range(1, n):
        r = _find(parent, k)
        if r == k:
            m += 1
            remap[k] = m
    for k in range(1, n):
        remap[k] = remap[_find(parent, k)]
    stats = np.zeros((m + 1, 7))
    for k in range(1, m + 1):
        stats[k, 1] = w
        stats[k, 2] = h
    for i in range(h):
        for j in range(w):
            lab = labels[i, j]
            if lab == 0:
                continue
            lab = remap[lab]
            labels[i, j] = lab
            s = stats[lab]
            s[0] += 1
            s[1] = min(s[1], j)
            s[2] = min(s[2], i)
            s[3] = max(s[3], j + 1)
            s[4] = max(s[4], i + 1)
            s[5] += j + 0.5
            s[6] += i + 0.5
    return labels, stats[1:]


@njit(cache=True)
def colour_mask(
    rgb: NDArray[np.uint8], high: NDArray[np.bool_], v_min: float, hi: float, lo: float
) -> NDArray[np.uint8]:
    """1 where the brightest channel is at least ``v_min``, every channel flagged in ``high`` is at least
    ``hi * v`` and every other channel below ``lo * v`` (``v`` the brightest channel), else 0."""
    h, w = rgb.shape[0], rgb.shape[1]
    out = np.zeros((h, w), np.uint8)
    for i in range(h):
        for j in range(w):
            v = float(max(rgb[i, j, 0], rgb[i, j, 1], rgb[i, j, 2]))
            if v < v_min:
                continue
            ok = True
            for c in range(3):
                x = float(rgb[i, j, c])
                if (high[c] and x < hi * v) or (not high[c] and x >= lo * v):
                    ok = False
                    break
            if ok:
                out[i, j] = 1
    return out
