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

    def _weld_rows(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray] | None:
        """(eq ids, translational forces (n, 3)) of the welds in the constraint rows (sleeping ones are absent).

        MuJoCo lays out each active weld as 6 consecutive equality rows, translational first.
        """
        rows = np.flatnonzero(data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        if rows.size == 0 or rows.size % 6:
            return None if rows.size else (np.zeros(0, int), np.zeros((0, 3)))
        ids = data.efc_id[rows].reshape(-1, 6)
        if not np.all(ids == ids[:, :1]):
            return None
        return ids[:, 0], data.efc_force[rows].reshape(-1, 6)[:, :3]

    def junction_forces(self, data: mujoco.MjData) -> np.ndarray:
        """Norm [N] of the translational weld force of each apple (0 once detached or while asleep)."""
        out = np.zeros(len(self.eq_ids))
        got = self._weld_rows(data) if self._welds_only else None
        if got is not None:
            ids, f = got
            slot = self._slot[ids]
            keep = slot >= 0
            out[slot[keep]] = np.sqrt(np.einsum("ij,ij->i", f[keep], f[keep]))
            return out
        rows = np.flatnonzero(data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        for k, eq in enumerate(self.eq_ids):
            r = rows[data.efc_id[rows] == eq]
            if r.size:
                out[k] = float(np.linalg.norm(data.efc_force[r[:3]]))
        return out

    def update(self, data: mujoco.MjData) -> list[int]:
        """Break welds loaded above the threshold; returns the indices of apples detached now."""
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
