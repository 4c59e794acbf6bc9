"""Apple detachment: release an apple's stem weld when the junction is pulled too hard.

MuJoCo has no breakable joints. Each apple is a free body held to its stem tip by a weld
equality; after every physics step :meth:`StemBreaker.update` reads the weld's constraint
force (the three translational rows of ``efc_force``) and deactivates the weld when its norm
exceeds ``SceneConfig.detach_force`` [N]. Detachment is one-way.
"""

from __future__ import annotations

import logging

import mujoco
import numpy as np

from harvestvs.sim.scene import Orchard

log = logging.getLogger(__name__)


class StemBreaker:
    """Watches every apple's weld and breaks it above the detach force."""

    def __init__(self, orchard: Orchard) -> None:
        self.model = orchard.model
        self.threshold = orchard.config.detach_force
        self.eq_ids = np.array([self.model.equality(a.weld).id for a in orchard.apples], dtype=int)
        self.names = [a.body for a in orchard.apples]
        self._slot = np.full(self.model.neq, -1, dtype=int)
        self._slot[self.eq_ids] = np.arange(len(self.eq_ids))
        self._welds_only = self.model.neq == len(self.eq_ids) and bool(
            np.all(self.model.eq_type == mujoco.mjtEq.mjEQ_WELD)
        )

    def junction_forces(self, data: mujoco.MjData) -> np.ndarray:
        """Norm [N] of the translational weld force of each apple (0 once detached)."""
        out = np.zeros(len(self.eq_ids))
        if self._welds_only:
            # MuJoCo lays out equality rows first, in id order, 6 per active weld
            active = np.flatnonzero(data.eq_active)
            na = len(active)
            if na and data.nefc >= 6 * na and data.efc_type[6 * na - 1] == mujoco.mjtConstraint.mjCNSTR_EQUALITY:
                f = data.efc_force[: 6 * na].reshape(na, 6)[:, :3]
                out[self._slot[active]] = np.sqrt(np.einsum("ij,ij->i", f, f))
                return out
        rows = np.flatnonzero(data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        if rows.size == 0:
            return out
        # each active weld owns 6 consecutive rows (3 translational first); take its first row
        ids, first = np.unique(data.efc_id[rows], return_index=True)
        start = rows[first]
        f = data.efc_force[start[:, None] + np.arange(3)]
        slot = self._slot[ids]
        keep = slot >= 0
        out[slot[keep]] = np.sqrt(np.sum(f[keep] ** 2, axis=1))
        return out

    def update(self, data: mujoco.MjData) -> list[int]:
        """Break welds loaded above the threshold; returns the indices of apples detached now."""
        if self._welds_only:  # fast path: any weld row at all above the threshold?
            na = int(np.count_nonzero(data.eq_active))
            if na == 0:
                return []
            if data.nefc >= 6 * na:
                f = data.efc_force[: 6 * na].reshape(na, 6)[:, :3]
                if float(np.max(np.einsum("ij,ij->i", f, f))) <= self.threshold**2:
                    return []
        forces = self.junction_forces(data)
        if not np.any(forces > self.threshold):
            return []
        broken = [k for k in np.nonzero(forces > self.threshold)[0] if data.eq_active[self.eq_ids[k]]]
        for k in broken:
            data.eq_active[self.eq_ids[k]] = 0
            log.info("apple %s detached (junction force %.1f N > %.1f N)", self.names[k], forces[k], self.threshold)
        return [int(k) for k in broken]

    def attached(self, data: mujoco.MjData) -> np.ndarray:
        """Boolean per apple: still on its stem."""
        return np.asarray(data.eq_active[self.eq_ids], dtype=bool)
