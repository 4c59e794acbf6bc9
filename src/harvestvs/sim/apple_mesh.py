"""Procedural apple meshes: a surface of revolution with stem and calyx dimples and lobes.

In the apple frame z points from the calyx to the stem cavity. A surface point at polar angle
``phi`` (0 at the stem) and azimuth ``a`` lies at radius

    r(phi, a) = R (1 - c_s exp(-(phi/w)^2) - c_c exp(-((pi - phi)/w)^2)) (1 + l cos(5 a) sin(phi)^2)

with the vertical axis squashed by ``h`` (apples are slightly wider than tall).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestvs.transforms import Array


@dataclass(frozen=True)
class AppleShape:
    """Shape parameters: radius [m], stem/calyx dimple depths, lobe amplitude, height ratio."""

    radius: float = 0.04
    stem_dimple: float = 0.25
    calyx_dimple: float = 0.12
    dimple_width: float = 0.45
    lobes: float = 0.02
    height_ratio: float = 0.9

    @classmethod
    def random(cls, rng: np.random.Generator, radius: float, radius_std: float) -> AppleShape:
        r = float(np.clip(rng.normal(radius, radius_std), 0.5 * radius, 1.5 * radius))
        return cls(
            radius=r,
            stem_dimple=float(rng.uniform(0.18, 0.3)),
            calyx_dimple=float(rng.uniform(0.08, 0.16)),
            lobes=float(rng.uniform(0.0, 0.035)),
            height_ratio=float(rng.uniform(0.85, 0.95)),
        )

    def surface_point(self, phi: float | Array, a: float | Array) -> Array:
        """Point(s) [m] on the surface at polar angle ``phi`` and azimuth ``a`` [rad]."""
        phi = np.asarray(phi, float)
        a = np.asarray(a, float)
        w = self.dimple_width
        r = self.radius * (
            1.0 - self.stem_dimple * np.exp(-((phi / w) ** 2)) - self.calyx_dimple * np.exp(-(((np.pi - phi) / w) ** 2))
        )
        r = r * (1.0 + self.lobes * np.cos(5.0 * a) * np.sin(phi) ** 2)
        return np.stack(
            [r * np.sin(phi) * np.cos(a), r * np.sin(phi) * np.sin(a), self.height_ratio * r * np.cos(phi)], axis=-1
        )

    def extent_centre(self) -> Array:
        """The middle of the mesh's extent along each apple-frame axis [m]: the centre of the sphere an outline
        fits. It is off the frame's origin by the lobes (``~ l R`` along x: five lobes are not point-symmetric) and
        the stem dimple being deeper than the calyx's (``~ -0.03 h R`` along z), about 1 mm each."""
        verts, _ = apple_mesh(self)
        return 0.5 * (verts.min(axis=0) + verts.max(axis=0))

    def radius_along(self, direction: Array) -> float:
        """Distance [m] from the centre to the surface along a unit ``direction`` (apple frame)."""
        dvec = np.asarray(direction, float) / np.linalg.norm(direction)
        # solve for the spherical angles of the ray on the squashed surface by fixed-point iteration
        a = float(np.arctan2(dvec[1], dvec[0]))
        phi = float(np.arccos(np.clip(dvec[2], -1.0, 1.0)))
        for _ in range(30):
            p = self.surface_point(phi, a)
            rho = np.hypot(p[0], p[1])
            cur = float(np.arctan2(rho, p[2]))
            target = float(np.arctan2(np.hypot(dvec[0], dvec[1]), dvec[2]))
            phi = float(np.clip(phi + (target - cur), 1e-6, np.pi - 1e-6))
        return float(np.linalg.norm(self.surface_point(phi, a)))


def apple_mesh(shape: AppleShape, n_phi: int = 16, n_a: int = 24) -> tuple[Array, Array]:
    """Vertices (V, 3) [m] and triangle faces (F, 3) of a closed apple surface."""
    phis = np.linspace(0.0, np.pi, n_phi + 1)[1:-1]
    az = np.linspace(0.0, 2 * np.pi, n_a, endpoint=False)
    P, A = np.meshgrid(phis, az, indexing="ij")
    ring = shape.surface_point(P, A).reshape(-1, 3)
    top = shape.surface_point(0.0, 0.0)[None]
    bottom = shape.surface_point(np.pi, 0.0)[None]
    verts = np.vstack([top, ring, bottom])
    faces: list[tuple[int, int, int]] = []
    nr = len(phis)

    def idx(i: int, j: int) -> int:
        return 1 + i * n_a + (j % n_a)

    for j in range(n_a):
        faces.append((0, idx(0, j), idx(0, j + 1)))
    for i in range(nr - 1):
        for j in range(n_a):
            faces.append((idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)))
            faces.append((idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)))
    last = len(verts) - 1
    for j in range(n_a):
        faces.append((last, idx(nr - 1, j + 1), idx(nr - 1, j)))
    return verts, np.asarray(faces, dtype=np.int32)
