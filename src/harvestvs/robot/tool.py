"""Tools on the UR5 flange: geometry a controller may know (the tool is bolted on, not calibrated)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestvs.transforms import Array, make_T


@dataclass(frozen=True)
class SuctionCupTool:
    """A suction cup along the flange z: lip at ``length`` [m] from the flange, radius ``radius`` [m]."""

    length: float = 0.06
    radius: float = 0.018

    @property
    def T_flange_lip(self) -> Array:
        """Pose of the lip centre in the flange frame (4x4), the tool frame of grasping IK."""
        return make_T(np.eye(3), np.array([0.0, 0.0, self.length]))


SUCTION_CUP = SuctionCupTool()
