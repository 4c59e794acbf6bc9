"""What an active-stereo RGB-D camera does to a perfect rendered frame: depth noise, depth holes, colour noise.

Depth noise follows Intel's RMS formula ``sigma_z = z^2 * subpixel / (f * B)``, i.e. ``sigma_z [mm] =
coeff * z[m]^2`` (:data:`harvestvs.sim.sensors.PRESETS`), and is spatially correlated: stereo matching
over a window gives neighbouring pixels the same error, modelled as one Gaussian draw per
``block_px`` x ``block_px`` block. Holes: pixels at a depth edge (a jump of more than ``edge_jump``
relative to a neighbour: the occlusion band a stereo pair cannot match) and whole blocks with
probability ``holes`` get depth 0, as the camera reports them. Colour noise: Gaussian read noise
``image_noise`` [8-bit levels], drawn from a fixed table of standard normals read at a random offset
per frame (independent enough between frames, 20x cheaper than fresh draws for 0.9 M values).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from harvestvs.perception.frames import RGBDFrame

BLOCK_PX = 4
"""Correlation length of the depth noise [px] (a D435's stereo matching window is of this order)."""
EDGE_JUMP = 0.05
"""A neighbour more than this fraction nearer or farther makes a pixel an occlusion-edge hole."""


@njit(cache=True)
def _corrupt_depth(
    depth: np.ndarray, noise: np.ndarray, holes: np.ndarray, coeff_m: float, block: int, jump: float
) -> np.ndarray:
    """``z + noise[block] * coeff_m * z^2``, 0 at depth edges (of the clean ``depth``) and in hole blocks."""
    h, w = depth.shape
    out = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            z = depth[i, j]
            bi, bj = i // block, j // block
            bad = holes[bi, bj]
            if not bad:
                for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    a, b = i + di, j + dj
                    if 0 <= a < h and 0 <= b < w:
                        zn = depth[a, b]
                        if abs(zn - z) > jump * min(zn, z):
                            bad = True
                            break
            out[i, j] = 0.0 if bad else z + noise[bi, bj] * coeff_m * z * z
    return out


@njit(cache=True)
def _add_noise(rgb: np.ndarray, table: np.ndarray, offset: int, sigma: float) -> np.ndarray:
    flat = rgb.ravel()
    out = np.empty(flat.size, np.uint8)
    n = table.size
    for k in range(flat.size):
        x = flat[k] + sigma * table[(offset + k) % n]
        out[k] = 0 if x < 0.0 else (255 if x > 255.0 else np.uint8(x + 0.5))
    return out.reshape(rgb.shape)


_TABLE = np.random.default_rng(20261215).standard_normal(1_000_003).astype(np.float32)


def stereo_frame(
    frame: RGBDFrame,
    depth_coeff_mm: float,
    holes: float,
    image_noise: float,
    rng: np.random.Generator,
    block: int = BLOCK_PX,
) -> RGBDFrame:
    """``frame`` as the stereo camera delivers it (see the module docstring); depth in metres, 0 = no depth."""
    h, w = frame.depth.shape
    grid = (-(-h // block), -(-w // block))
    noise = rng.standard_normal(grid, dtype=np.float32) if depth_coeff_mm > 0 else np.zeros(grid, np.float32)
    hole = rng.random(grid) < holes if holes > 0 else np.zeros(grid, np.bool_)
    depth = _corrupt_depth(frame.depth.astype(np.float32), noise, hole, depth_coeff_mm * 1e-3, block, EDGE_JUMP)
    rgb = frame.rgb
    if image_noise > 0:
        rgb = _add_noise(rgb, _TABLE, int(rng.integers(_TABLE.size)), float(image_noise))
    return RGBDFrame(rgb, depth, frame.seg, frame.t, frame.camera)
