"""Scene parameters: one frozen dataclass, validated on construction (SI units, radians)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Literal

import numpy as np

from harvestvs.camera import Intrinsics
from harvestvs.validation import FieldError, bounded, check_fields

ARM_PREFIXES = ("left_", "right_")
"""Name prefixes of the two arms' bodies, joints and cameras: arm 0 is the left one, arm 1 the right one."""


def eih_cam(arm: int) -> str:
    """The MuJoCo name of arm ``arm``'s eye-in-hand camera."""
    return f"{ARM_PREFIXES[arm]}eih_cam"


@dataclass(frozen=True)
class SceneConfig:
    """The orchard digital twin (paper section IV). Every field has a sensible default.

    The tree row runs along world x at ``y = 0``; the mobile base stands in the aisle at
    ``base_xy`` facing the fruit wall (+y). Arm ``right_`` (index 1) is the harvesting arm.
    """

    seed: int | None = bounded(None, ge=0, le=2**31 - 1, integer=True)
    """Layout seed (trees, branches, apples). None: 0 for a scene alone; in a run, the run's ``seed``."""
    # fruit wall
    n_trees: int = bounded(3, ge=1, le=30)
    """Trees in the row."""
    tree_spacing: float = bounded(0.9, gt=0, le=10)
    """Distance between trees along the row [m]."""
    tree_height: float = bounded(2.4, gt=0.5, le=10)
    """Height of each trunk [m]."""
    wire_heights: tuple[float, ...] = bounded((0.6, 1.0, 1.4, 1.8), gt=0, le=10, integer=False)
    """Trellis wire heights [m]."""
    branches_per_tree: int = bounded(6, ge=0, le=50)
    """Fruiting branches on each trunk."""
    branch_heights: tuple[float, float] | None = bounded(None, ge=0, le=10, integer=False)
    """Range [m] of the heights branches leave the trunk at (the fruiting zone); None: 0.7 m to
    ``tree_height - 0.3``."""
    apples_per_tree: int = bounded(5, ge=0, le=50)
    """Apples hanging on each tree's branches."""
    apple_radius: float = bounded(0.04, ge=0.01, le=0.2)
    """Mean apple radius [m]."""
    apple_radius_std: float = bounded(0.004, ge=0, le=0.05)
    """Standard deviation of the apple radius [m]."""
    apple_mass_per_volume: float = bounded(800.0, gt=0, le=5000)
    """Apple density [kg/m^3] (fresh apple flesh ~ 800)."""
    target_apple_pos: tuple[float, float, float] = bounded((0.35, -0.06, 1.25), ge=-10, le=10)
    """Rest position [m, world] of the target apple's centre (apple 0, ``TARGET_APPLE``), in front of
    ``target_arm`` (the default is in front of the right arm; the left one's is ``(-0.35, -0.06, 1.25)``)."""
    target_arm: int = bounded(1, ge=0, le=1)
    """The arm aimed at the target apple and servoing in a tracking run: 0 left, 1 right (the other is held).
    A left-arm run mirrors the scene too: ``target_apple_pos = (-0.35, -0.06, 1.25)``,
    ``fixed_cam_target = (-0.2, 0.0, 1.1)``."""
    target_clearance: float = bounded(0.16, gt=0, le=1)
    """No branch or other apple comes closer than this to the target apple's centre [m]: room for
    its motion and for the approaching camera."""
    stem_length: float = bounded(0.035, gt=0, le=0.5)
    """Length of an apple's stem [m] (two spring-damped hinges)."""
    stem_stiffness: float = bounded(0.02, gt=0, le=100)
    """Bending stiffness of each stem hinge [N m/rad]."""
    stem_damping: float = bounded(0.002, ge=0, le=100)
    """Damping of each stem hinge [N m s/rad]."""
    detach_force: float = bounded(20.0, gt=0, le=1e4)
    """Pull on the stem-apple junction [N] above which the apple comes off."""
    # mobile base
    base_xy: tuple[float, float] = bounded((0.0, -1.0), ge=-100, le=100)
    """Position of the mobile base [m, world]."""
    base_yaw: float = bounded(0.0, ge=-7, le=7)
    """Heading of the mobile base [rad] (0: facing the fruit wall)."""
    arm_mount_height: float = bounded(0.7, gt=0, le=3)
    """Height of the arms' bases above the ground [m]."""
    arm_spacing: float = bounded(0.7, gt=0, le=3)
    """Distance between the two arm bases [m]."""
    arm_q0: tuple[float, ...] | None = bounded(None, ge=-7, le=7, integer=False)
    """Initial joint angles [rad] of both arms; None aims each eye-in-hand camera at the wall by IK
    (``target_arm`` at the target apple from ``approach_distance``)."""
    approach_distance: float = bounded(0.55, ge=0.1, le=3)
    """Initial distance [m] of the target arm's eye-in-hand camera from the target apple."""
    # harvesting gear
    end_effector: Literal["none", "suction_cup"] = "none"
    """Tool on each flange: ``none`` (the paper's tracking experiments) or ``suction_cup`` (a cup along the flange z
    that holds an apple only once it touches it: :mod:`harvestvs.sim.gripper`)."""
    suction_force: float = bounded(45.0, gt=0, le=1e4)
    """Pull [N] the cup's seal holds before it lets go (a 40 mm bellows cup at -60 kPa holds ~ 50 N)."""
    bin: bool = False
    """A fruit bin on the back of the mobile base."""
    # cameras
    eih_intrinsics: Intrinsics = field(default_factory=Intrinsics.d435i)
    """The true eye-in-hand camera (the controller never sees it; it starts from a perturbed one)."""
    fixed_intrinsics: Intrinsics = field(default_factory=Intrinsics.d435i)
    """The true fixed camera."""
    eih_offset: tuple[float, float, float] = bounded((0.0, -0.065, 0.025), ge=-1, le=1)
    """Eye-in-hand optical centre in the flange frame [m]; optical axis along the flange z (see ``eih_pitch_deg``)."""
    eih_pitch_deg: float = bounded(0.0, ge=-45, le=45)
    """Eye-in-hand camera pitched toward the tool axis [deg] (about its x axis; positive turns the optical axis
    toward the flange's +y, where the tool axis is for the default ``eih_offset``). 0: parallel to the tool."""
    fixed_cam_height: float = bounded(1.7, gt=0, le=10)
    """Height of the fixed camera on its stand [m]."""
    fixed_cam_offset_y: float = bounded(0.3, ge=-10, le=10)
    """Stand position along +y from the base centre [m]."""
    fixed_cam_target: tuple[float, float, float] = bounded((0.2, 0.0, 1.1), ge=-10, le=10)
    """World point the fixed camera looks at [m] (given for the base at its nominal pose)."""
    overview_resolution: tuple[int, int] = bounded((960, 720), ge=16, le=4096)
    """Width and height of the overview camera (videos) [px]."""
    # physics
    timestep: float = bounded(1e-3, gt=0, le=2e-3)
    """Physics step [s] (<= 2 ms for the 1 kHz torque loop)."""
    sleep: bool = True
    """Let bodies at rest sleep (MuJoCo islands): apples nobody touches cost nothing; contact, a moving
    twig or a push wakes them."""

    def __post_init__(self) -> None:
        check_fields(self)
        if self.end_effector not in ("none", "suction_cup"):
            raise FieldError("SceneConfig", "end_effector", f"must be none or suction_cup, got {self.end_effector!r}")
        if self.branch_heights is not None and not (
            self.branch_heights[0] < self.branch_heights[1] <= self.tree_height
        ):
            raise FieldError(
                "SceneConfig",
                "branch_heights",
                f"must be (low, high) with low < high <= tree_height, got {self.branch_heights!r}",
            )
        if self.arm_q0 is not None and len(self.arm_q0) != 6:
            raise FieldError("SceneConfig", "arm_q0", f"needs 6 joint angles, got {self.arm_q0!r}")
        for name in ("eih_intrinsics", "fixed_intrinsics"):
            if abs(getattr(self, name).skew - np.pi / 2) > 1e-12:
                raise FieldError("SceneConfig", f"{name}.skew", "must be pi/2: rendered cameras cannot have skew")

    @property
    def layout_seed(self) -> int:
        """The seed the layout is drawn from (``seed``, or 0 when unset)."""
        return 0 if self.seed is None else self.seed

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]
