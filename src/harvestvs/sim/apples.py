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
from numba import njit

from harvestvs.sim.scene import Orchard

log = logging.getLogger(__name__)


@njit(cache=True)
def _max_weld_force_sq(efc_force: np.ndarray, ne: int) -> float:
    """Largest squared translational force over the welds in the first ``ne`` (equality) rows, 6 rows each."""
    top = 0.0
    for i in range(0, ne, 6):
        v = efc_force[i] * efc_force[i] + efc_force[i + 1] * efc_force[i + 1] + efc_force[i + 2] * efc_force[i + 2]
        if v > top:
            top = v
    return top


class StemBreaker:
    """Watches every apple's weld and breaks it above the detach force."""

    def __init__(self, orchard: Orchard) -> None:
        self.model = orchard.model
        self.threshold = orchard.config.detach_force
        self.eq_ids = np.array([self.model.equality(a.weld).id for a in orchard.apples], dtype=int)
        self.names = [a.body for a in orchard.apples]
        self._slot = np.full(self.model.neq, -1, dtype=int)
        self._slot[self.eq_ids] = np.arange(len(self.eq_ids))
        self._welds_only = bool(np.all(self.model.eq_type == mujoco.mjtEq.mjEQ_WELD))
        """Every equality is a weld (apples' stems, suction cups), so the equality rows come 6 per active weld."""

    def _fast_forces(self, data: mujoco.MjData) -> np.ndarray | None:
        """Translational weld force norms from the equality rows, or None when the layout is not the plain one.

        MuJoCo puts the equality rows first in the constraint arrays (``data.ne`` of them; sleeping islands
        are absent) and lays out each active weld as 6 consecutive rows, translational first.
        """
        out = np.zeros(len(self.eq_ids))
        ne = int(data.ne)
        if ne == 0:
            return out
        if not self._welds_only or ne % 6:
            return None
        ids = data.efc_id[:ne:6]
        f = data.efc_force[:ne].reshape(-1, 6)[:, :3]
        slot = self._slot[ids]
        mine = slot >= 0  # other welds (suction cups) are not stems
        out[slot[mine]] = np.sqrt(np.einsum("ij,ij->i", f[mine], f[mine]))
        return out

    def _general_forces(self, data: mujoco.MjData) -> np.ndarray:
        """The same from a scan of every constraint row (any equality layout)."""
        out = np.zeros(len(self.eq_ids))
        rows = np.flatnonzero(data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        for k, eq in enumerate(self.eq_ids):
            r = rows[data.efc_id[rows] == eq]
            if r.size:
                out[k] = float(np.linalg.norm(data.efc_force[r[:3]]))
        return out

    def junction_forces(self, data: mujoco.MjData) -> np.ndarray:
        """Norm [N] of the translational weld force of each apple (0 once detached or while asleep)."""
        fast = self._fast_forces(data)
        return fast if fast is not None else self._general_forces(data)

    def update(self, data: mujoco.MjData) -> list[int]:
        """Break welds loaded above the threshold; returns the indices of apples detached now.

        Called after every physics step, so the common case (nothing near the threshold) is a few array
        operations on the equality rows only."""
        ne = int(data.ne)
        if ne == 0:
            return []
        if self._welds_only and ne % 6 == 0 and _max_weld_force_sq(data.efc_force, ne) <= self.threshold**2:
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
