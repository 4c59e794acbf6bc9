"""The bin's store: an apple that has come to rest in the bin leaves the dynamics, and a static stand-in lies there.

The bin rides on the mobile base, in one island with the arms, so a pile in it can never sleep: each apple
in it costs its six dofs and its contacts at every step (a 6-stop episode's full bin made the physics
0.8 ms a step of its 1 ms). Once an apple lies still in the bin (speed under ``REST_SPEED``, spin under
``REST_SPIN``, for ``REST_S``, the base standing), :class:`BinStore` moves its stand-in (a mocap body with
the same mesh, markers and bulk ellipsoid, built by the scene when it has a bin) to its pose and parks the
apple itself below the ground (collisions off, welded to the world, asleep). The stand-ins follow the base
along the row. What a later apple falls on is the stand-in's ellipsoid, fixed like the apple resting there
(it no longer rolls or slides when hit: a resting apple in a bin rarely does). Before the base drives off,
:meth:`BinStore.secure` stores what still lies loose in the bin, at rest or not: an apple rolling on the pile would
slide out over the rear wall (the stand-in is then frozen where the apple was at that instant).

Truth only (the robot knows nothing of it): the inventory counts the stored apples as in the bin.
"""

from __future__ import annotations

import mujoco
import numpy as np

from harvestvs.sim.scene import BULK_GROUP, HIDDEN_GROUP, PARK_Z, Orchard
from harvestvs.transforms import Array, inv_T, make_T, quat_from_R, quat_mul

REST_SPEED = 0.02
"""An apple moving slower than this [m/s] ..."""
REST_SPIN = 0.5
"""... and turning slower than this [rad/s] ..."""
REST_S = 0.2
"""... for this long [s] lies at rest."""


class BinStore:
    """Takes apples at rest in the bin out of the dynamics (module docstring)."""

    def __init__(self, orchard: Orchard) -> None:
        if orchard.bin is None:
            raise ValueError("this scene has no bin (set scene.bin = true)")
        m = orchard.model
        self.model = m
        self.bin = orchard.bin
        self.base_body = m.body(orchard.base_body).id
        self.bodies = np.array([m.body(a.body).id for a in orchard.apples], dtype=int)
        self.mocap = np.array([m.body_mocapid[m.body(f"{a.body}_binned").id] for a in orchard.apples], dtype=int)
        self.park = np.array([m.equality(f"{a.body}_park").id for a in orchard.apples], dtype=int)
        self.qadr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self.bodies], dtype=int)
        self.vadr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self.bodies], dtype=int)
        self.geoms = [np.flatnonzero(m.geom_bodyid == b) for b in self.bodies]
        self.twin_looks = [
            np.flatnonzero((m.geom_bodyid == m.body(f"{a.body}_binned").id) & (m.geom_group != BULK_GROUP))
            for a in orchard.apples
        ]
        """Each stand-in's drawn geoms (mesh, markers): hidden while it is parked."""
        self.stored: dict[int, Array] = {}
        """Apple index -> its pose in the bin [4x4, mobile-base frame] when it was stored."""
        self._still_since: dict[int, float] = {}
        self._ids = np.zeros(0, dtype=int)
        self._p_rel = np.zeros((0, 3))
        self._q_rel = np.zeros((0, 4))
        """The stored apples, their positions and orientations (w, x, y, z) in the base frame, as arrays."""

    def _T_world_mobile(self, data: mujoco.MjData) -> Array:
        return make_T(data.xmat[self.base_body].reshape(3, 3), data.xpos[self.base_body])

    def update(self, data: mujoco.MjData, t: float, loose: Array) -> list[int]:
        """Store the apples of the boolean mask ``loose`` (off their stems, on no cup) that lie still in the bin at
        time ``t`` [s]; returns the indices stored now. Call it while the base stands."""
        cand = [int(i) for i in np.flatnonzero(loose) if int(i) not in self.stored]
        if not cand:
            return []
        T_mb_w = inv_T(self._T_world_mobile(data))
        now: list[int] = []
        for i in cand:
            v = data.qvel[self.vadr[i] : self.vadr[i] + 6]
            p = T_mb_w[:3, :3] @ data.xpos[self.bodies[i]] + T_mb_w[:3, 3]
            if v[:3] @ v[:3] > REST_SPEED**2 or v[3:] @ v[3:] > REST_SPIN**2 or not self.bin.contains(p):
                self._still_since.pop(i, None)
                continue
            since = self._still_since.setdefault(i, t)
            if t - since >= REST_S - 1e-9:
                self._store(data, i, T_mb_w)
                now.append(i)
        return now

    def secure(self, data: mujoco.MjData, loose: Array) -> list[int]:
        """Store every apple of ``loose`` that lies in the bin now, at rest or not (call it before the base drives
        off): an apple still rolling on the pile would otherwise slide out over the rear wall as the base
        accelerates (harvest seed 37: it rolled at 3-10 cm/s on the stand-ins for 7 s, then fell out at the move).
        Returns the indices stored now."""
        T_mb_w = inv_T(self._T_world_mobile(data))
        now: list[int] = []
        for i in (int(k) for k in np.flatnonzero(loose)):
            p = T_mb_w[:3, :3] @ data.xpos[self.bodies[i]] + T_mb_w[:3, 3]
            if i not in self.stored and self.bin.contains(p):
                self._store(data, i, T_mb_w)
                now.append(i)
        return now

    def _store(self, data: mujoco.MjData, i: int, T_mb_w: Array) -> None:
        m, b = self.model, int(self.bodies[i])
        T_w_a = make_T(data.xmat[b].reshape(3, 3), data.xpos[b])
        self.stored[i] = T_mb_w @ T_w_a
        self._ids = np.array(list(self.stored), dtype=int)
        self._p_rel = np.array([T[:3, 3] for T in self.stored.values()])
        self._q_rel = np.array([quat_from_R(T[:3, :3]) for T in self.stored.values()])
        data.mocap_pos[self.mocap[i]] = data.xpos[b]
        data.mocap_quat[self.mocap[i]] = data.xquat[b]
        # the apple itself: no contacts, parked below the ground, welded there (so its tree falls asleep)
        m.geom_contype[self.geoms[i]] = 0
        m.geom_conaffinity[self.geoms[i]] = 0
        looks = self.geoms[i][m.geom_group[self.geoms[i]] != BULK_GROUP]
        m.geom_group[looks] = HIDDEN_GROUP
        m.geom_group[self.twin_looks[i]] = 0
        park = np.array([0.2 * i, 1.0, PARK_Z])
        qa = self.qadr[i]
        data.qpos[qa : qa + 3] = park
        data.qpos[qa + 3 : qa + 7] = (1.0, 0.0, 0.0, 0.0)
        data.qvel[self.vadr[i] : self.vadr[i] + 6] = 0.0
        eq = int(self.park[i])
        m.eq_data[eq, :] = 0.0
        m.eq_data[eq, 3:6] = park  # body2 (the apple) origin at ``park`` in body1 (the world), unrotated
        m.eq_data[eq, 6] = 1.0
        m.eq_data[eq, 10] = 1.0
        data.eq_active[eq] = 1

    def follow(self, data: mujoco.MjData) -> None:
        """Move the stand-ins with the base (call while the base moves): ``T_world = T_world_base T_stored``."""
        if not self.stored:
            return
        ids = self._ids
        R, p = data.xmat[self.base_body].reshape(3, 3), data.xpos[self.base_body]
        data.mocap_pos[self.mocap[ids]] = self._p_rel @ R.T + p
        data.mocap_quat[self.mocap[ids]] = quat_mul(data.xquat[self.base_body], self._q_rel)

    def position(self, i: int, data: mujoco.MjData) -> Array:
        """Where stored apple ``i`` lies now [m, world] (its stand-in)."""
        return np.array(data.mocap_pos[self.mocap[i]])


__all__ = ["REST_S", "REST_SPEED", "REST_SPIN", "BinStore"]
