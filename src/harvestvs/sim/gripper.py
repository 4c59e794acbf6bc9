"""The suction cup: an apple is held only once the cup's lip actually touches it.

Each arm's cup (``SceneConfig.end_effector = "suction_cup"``) has one inactive weld per apple. While the
vacuum is on and nothing is held, :meth:`SuctionCup.update` looks for a contact between the cup geom and
an apple geom; on one it makes that apple's weld with the relative pose *of that moment* (no teleporting:
the constraint starts with zero violation). The seal lets go when the weld's translational force exceeds
``SceneConfig.suction_force`` [N] for ``SEAL_LEAK_S`` (a pull the stem resists harder than the cup) or when the vacuum is
switched off. What a real cup reports is :attr:`SuctionCup.holding` (its vacuum sensor) and, while it seeks,
:attr:`SuctionCup.touching` (a contact switch on the lip).
"""

from __future__ import annotations

import logging

import mujoco
import numpy as np
from numba import njit

from harvestvs.sim.scene import Orchard
from harvestvs.transforms import Array, quat_mul

log = logging.getLogger(__name__)

CONTACT_DIST = 1e-3
"""A contact closer than this [m] (penetration negative) counts as touching."""
SEAL_LEAK_S = 0.005
"""An overloaded seal lets go after this long [s] above the limit (a cup leaks, it does not snap: an impulse that
ends sooner, like a stem going taut and breaking, does not unseal it)."""
SEAL_TORQUE = 0.3
"""Weld torque scale of a sealed cup: the bellows lets the apple tilt (a rigid weld would be 1)."""


@njit(cache=True)
def _lip_contact(geom: Array, dist: Array, cup: int, apple_of_geom: Array) -> int:
    """Row of the first contact (in MuJoCo's order, the cup as either geom) of the cup geom ``cup`` with an apple
    geom closer than ``CONTACT_DIST``, or -1."""
    for col in range(2):
        for j in range(geom.shape[0]):
            if dist[j] <= CONTACT_DIST and geom[j, col] == cup and apple_of_geom[geom[j, 1 - col]] >= 0:
                return j
    return -1


@njit(cache=True)
def _weld_force(efc_id: Array, efc_force: Array, ne: int, eq: int) -> float:
    """Norm [N] of the translational rows of equality ``eq`` among the ``ne`` equality rows (MuJoCo puts them first);
    0 when it has none (asleep)."""
    total, seen = 0.0, 0
    for i in range(ne):
        if efc_id[i] == eq and seen < 3:
            total += efc_force[i] * efc_force[i]
            seen += 1
    return np.sqrt(total)


def _quat_conj(q: Array) -> Array:
    return np.array([q[0], -q[1], -q[2], -q[3]])


class SuctionCup:
    """Vacuum cup of one arm (module docstring)."""

    def __init__(self, orchard: Orchard, arm: int) -> None:
        if orchard.cups is None:
            raise ValueError('this scene has no suction cups (set scene.end_effector = "suction_cup")')
        m = orchard.model
        self.model = m
        self.arm = arm
        self.cup_geom = m.geom(orchard.cups[arm]).id
        self._bits = (int(m.geom_contype[self.cup_geom]), int(m.geom_conaffinity[self.cup_geom]))
        self.wrist = m.body(orchard.arms[arm].body(5)).id
        self.apple_bodies = np.array([m.body(a.body).id for a in orchard.apples])
        self.welds = np.array([m.equality(orchard.cup_weld(arm, i)).id for i in range(len(orchard.apples))])
        self._apple_of_geom = np.full(m.ngeom, -1)
        for i, b in enumerate(self.apple_bodies):
            self._apple_of_geom[m.geom_bodyid == b] = i
        self.threshold = orchard.config.suction_force
        self.vacuum = False
        self.holding: int | None = None
        """Index of the apple on the cup (the vacuum sensor), None when empty."""
        self.touching: int | None = None
        """Index of an apple the lip touches now, while the vacuum is on and the cup empty (updated by
        :meth:`update`; None otherwise: a sealed apple sits in the bellows, and nothing needs the switch then)."""
        self.seal_losses = 0
        self._over_since: float | None = None

    def set_vacuum(self, data: mujoco.MjData, on: bool) -> None:
        """Switch the vacuum; off releases a held apple."""
        self.vacuum = on
        if not on and self.holding is not None:
            self._let_go(data)

    def _touched_apple(self, data: mujoco.MjData) -> tuple[int, Array] | None:
        """The apple the lip touches and the contact point [m, world], if any."""
        if data.ncon == 0:
            return None
        c = data.contact
        g = c.geom
        j = _lip_contact(g, c.dist, self.cup_geom, self._apple_of_geom)
        if j < 0:
            return None
        other = g[j, 1] if g[j, 0] == self.cup_geom else g[j, 0]
        return int(self._apple_of_geom[other]), c.pos[j].copy()

    def _attach(self, data: mujoco.MjData, k: int, p_world: Array) -> None:
        """Make apple ``k``'s weld at the contact point ``p_world`` with the current relative pose (body2 = apple
        in body1 = wrist frame): a bellows cup, stiff along the pull and compliant in rotation (``SEAL_TORQUE``)."""
        b1, b2 = self.wrist, int(self.apple_bodies[k])
        R1, R2 = data.xmat[b1].reshape(3, 3), data.xmat[b2].reshape(3, 3)
        # MuJoCo's weld compares the anchor (body2 frame) with relpose's position (body1 frame): the same point
        anchor = R2.T @ (p_world - data.xpos[b2])
        rel_pos = R1.T @ (p_world - data.xpos[b1])
        rel_quat = quat_mul(_quat_conj(data.xquat[b1]), data.xquat[b2])
        eq = int(self.welds[k])
        self.model.eq_data[eq, 0:3] = anchor
        self.model.eq_data[eq, 3:6] = rel_pos
        self.model.eq_data[eq, 6:10] = rel_quat / np.linalg.norm(rel_quat)
        self.model.eq_data[eq, 10] = SEAL_TORQUE
        data.eq_active[eq] = 1
        self.holding = k
        # the sealed apple sits in the bellows: no more contact between the lip and it (a contact fighting the
        # weld would load the seal); the cup still touches the world (wires, branches)
        self.model.geom_contype[self.cup_geom], self.model.geom_conaffinity[self.cup_geom] = 0, 1

    def _let_go(self, data: mujoco.MjData) -> None:
        assert self.holding is not None
        data.eq_active[self.welds[self.holding]] = 0
        # MuJoCo lets a tree sleep once it has been still for mjMINAWAKE steps and nothing awake holds it: an apple
        # held still over the bin would sleep in the air the moment the weld goes. Restart its countdown, so it
        # must be still on its own (it falls) before it may sleep.
        tree = self.model.body_treeid[self.apple_bodies[self.holding]]
        if data.tree_asleep[tree] < 0:
            data.tree_asleep[tree] = -(1 + mujoco.mjMINAWAKE)
        self.holding = None
        self.model.geom_contype[self.cup_geom], self.model.geom_conaffinity[self.cup_geom] = self._bits

    def weld_force(self, data: mujoco.MjData) -> float:
        """Translational force [N] the seal carries now (0 when empty)."""
        if self.holding is None:
            return 0.0
        return float(_weld_force(data.efc_id, data.efc_force, int(data.ne), int(self.welds[self.holding])))

    def update(self, data: mujoco.MjData) -> str | None:
        """After a physics step: seal an apple the lip touches (vacuum on), break an overloaded seal.
        Returns ``"sealed"``, ``"seal_lost"`` or None."""
        if not self.vacuum:
            self.touching = None
            return None
        if self.holding is None:
            touch = self._touched_apple(data)
            self.touching = None if touch is None else touch[0]
            if touch is not None:
                self._attach(data, *touch)
                return "sealed"
            return None
        self.touching = None
        force = self.weld_force(data)
        if force <= self.threshold:
            self._over_since = None
            return None
        if self._over_since is None:
            self._over_since = float(data.time)
        if data.time - self._over_since >= SEAL_LEAK_S - 1e-9:
            log.info("arm %d: suction seal lost (%.1f N > %.1f N)", self.arm, force, self.threshold)
            self._let_go(data)
            self.seal_losses += 1
            return "seal_lost"
        return None
