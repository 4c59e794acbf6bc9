"""Collision bookkeeping of a harvest: arm vs wires, posts, trunks, branches (contacts), arm vs arm (distance).

Arm geoms touch the world and apples (their contact bits); the two arms never generate contacts with each
other, so arm-arm clearance is measured with ``mj_geomDistance`` over the pairs of colliding arm geoms whose
bounding spheres come within ``ARM_ARM_CHECK_M`` (any other pair is farther than that, which is all
``mj_geomDistance`` would say of it).
A collision is counted once per contact episode of a geom pair (a pair touching over many steps is one).
"""

from __future__ import annotations

from collections import Counter

import mujoco
import numpy as np

from harvestvs.sim.scene import Orchard

WORLD_KINDS = ("wire", "post", "trunk", "branch")
ARM_ARM_CHECK_M = 0.05
"""Arm-arm pairs are measured up to this distance [m] (beyond it they count as far)."""


def _kind(name: str) -> str | None:
    for k in WORLD_KINDS:
        if name.startswith(k):
            return k
    return None


class CollisionMonitor:
    """Counts arm contacts with the fruit wall's structure by kind, arm-arm contacts, and the closest approach."""

    def __init__(self, orchard: Orchard) -> None:
        m = orchard.model
        self.model = m
        self.arm_of_geom = np.full(m.ngeom, -1)
        for k, names in enumerate(orchard.arms):
            bodies = {m.body(names.body(i)).id for i in range(6)} | {m.body(names.base).id}
            for g in range(m.ngeom):
                if m.geom_bodyid[g] in bodies and m.geom_contype[g]:
                    self.arm_of_geom[g] = k
        self.kind_of_geom: dict[int, str] = {}
        for g in range(m.ngeom):
            kind = _kind(m.geom(g).name)
            if kind is not None:
                self.kind_of_geom[g] = kind
        self.arm_geoms = [np.flatnonzero(self.arm_of_geom == k) for k in range(2)]
        self._rsum = m.geom_rbound[self.arm_geoms[0]][:, None] + m.geom_rbound[self.arm_geoms[1]][None, :]
        self.counts: Counter[str] = Counter()
        self.log: list[tuple[float, int, str, str]] = []
        """``(t, arm, kind, geom name)`` of each new contact."""
        self.min_arm_arm = float("inf")
        self._touching: set[tuple[int, int]] = set()
        self._arm_arm_touching = False
        self._fromto = np.zeros(6)

    def update(self, data: mujoco.MjData, t: float, arm_arm: bool = True) -> None:
        """Scan the contacts (and, with ``arm_arm``, the arm-arm distances) at time ``t`` [s]."""
        now: set[tuple[int, int]] = set()
        n = data.ncon
        if n:
            g = data.contact.geom[:n]
            hit = data.contact.dist[:n] < 0
            for j in np.flatnonzero(hit):
                a, b = int(g[j, 0]), int(g[j, 1])
                for arm_g, other in ((a, b), (b, a)):
                    if self.arm_of_geom[arm_g] >= 0 and other in self.kind_of_geom:
                        now.add((arm_g, other))
        for pair in now - self._touching:
            arm_id, kind = int(self.arm_of_geom[pair[0]]), self.kind_of_geom[pair[1]]
            self.counts[f"arm_{kind}"] += 1
            self.log.append((t, arm_id, kind, self.model.geom(pair[1]).name))
        self._touching = now
        if arm_arm:
            closest = ARM_ARM_CHECK_M  # what mj_geomDistance returns for a pair farther apart than that
            a, b = data.geom_xpos[self.arm_geoms[0]], data.geom_xpos[self.arm_geoms[1]]
            gap = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2)) - self._rsum  # bounding spheres
            for i, j in zip(*np.nonzero(gap < ARM_ARM_CHECK_M), strict=True):
                ga, gb = int(self.arm_geoms[0][i]), int(self.arm_geoms[1][j])
                d = mujoco.mj_geomDistance(self.model, data, ga, gb, ARM_ARM_CHECK_M, self._fromto)
                closest = min(closest, d)
            self.min_arm_arm = min(self.min_arm_arm, closest)
            touching = closest <= 0.0
            if touching and not self._arm_arm_touching:
                self.counts["arm_arm"] += 1
                self.log.append((t, -1, "arm_arm", ""))
            self._arm_arm_touching = touching

    def summary(self) -> dict[str, float]:
        out: dict[str, float] = {f"arm_{k}": float(self.counts.get(f"arm_{k}", 0)) for k in WORLD_KINDS}
        out["arm_arm"] = float(self.counts.get("arm_arm", 0))
        out["min_arm_arm_distance_m"] = self.min_arm_arm if np.isfinite(self.min_arm_arm) else ARM_ARM_CHECK_M
        return out
