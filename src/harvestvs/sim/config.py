"""Scene parameters: one frozen dataclass, validated on construction (SI units, radians)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from harvestvs.camera import Intrinsics

ARM_PREFIXES = ("left_", "right_")


@dataclass(frozen=True)
class SceneConfig:
    """The orchard digital twin (paper section IV). Every field has a sensible default.

    The tree row runs along world x at ``y = 0``; the mobile base stands in the aisle at
    ``base_xy`` facing the fruit wall (+y). Arm ``right_`` (index 1) is the harvesting arm.
    """

    seed: int = 0
    # fruit wall
    n_trees: int = 3
    tree_spacing: float = 0.9
    tree_height: float = 2.4
    wire_heights: tuple[float, ...] = (0.6, 1.0, 1.4, 1.8)
    branches_per_tree: int = 6
    apples_per_tree: int = 5
    apple_radius: float = 0.04
    apple_radius_std: float = 0.004
    apple_mass_per_volume: float = 800.0
    """Apple density [kg/m^3] (fresh apple flesh ~ 800)."""
    target_apple_pos: tuple[float, float, float] = (0.35, -0.06, 1.25)
    """Rest position [m, world] of the target apple's centre (apple 0), in front of the right arm."""
    target_clearance: float = 0.16
    """No branch or other apple comes closer than this to the target apple's centre [m]: room for
    its motion and for the approaching camera."""
    stem_length: float = 0.035
    stem_stiffness: float = 0.02
    """Bending stiffness of each stem hinge [N m/rad]."""
    stem_damping: float = 0.002
    """Damping of each stem hinge [N m s/rad]."""
    detach_force: float = 20.0
    """Pull on the stem-apple junction [N] above which the apple comes off."""
    # mobile base
    base_xy: tuple[float, float] = (0.0, -1.0)
    base_yaw: float = 0.0
    arm_mount_height: float = 0.7
    arm_spacing: float = 0.7
    arm_q0: tuple[float, ...] | None = None
    """Initial joint angles [rad] of both arms; None aims each eye-in-hand camera at the wall by IK
    (the right arm at the target apple from ``approach_distance``)."""
    approach_distance: float = 0.55
    """Initial distance [m] of the right eye-in-hand camera from the target apple."""
    # cameras
    eih_intrinsics: Intrinsics = field(default_factory=Intrinsics.d435i)
    fixed_intrinsics: Intrinsics = field(default_factory=Intrinsics.d435i)
    eih_offset: tuple[float, float, float] = (0.0, -0.065, 0.025)
    """Eye-in-hand optical centre in the flange frame [m]; optical axis along the flange z."""
    fixed_cam_height: float = 1.7
    fixed_cam_offset_y: float = 0.3
    """Stand position along +y from the base centre [m]."""
    fixed_cam_target: tuple[float, float, float] = (0.2, 0.0, 1.1)
    """World point the fixed camera looks at [m] (given for the base at its nominal pose)."""
    overview_resolution: tuple[int, int] = (960, 720)
    # physics
    timestep: float = 1e-3
    sleep: bool = True
    """Let bodies at rest sleep (MuJoCo islands): apples nobody touches cost nothing; contact, a moving
    twig or a push wakes them."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"SceneConfig.{name}: {why}, got {getattr(self, name)!r}")

        for name in ("seed", "n_trees", "branches_per_tree", "apples_per_tree"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 0:
                raise bad(name, "must be a non-negative integer")
        if self.n_trees < 1:
            raise bad("n_trees", "needs at least one tree")
        positive = (
            "tree_spacing", "tree_height", "apple_radius", "apple_mass_per_volume", "stem_length",
            "stem_stiffness", "detach_force", "timestep", "arm_mount_height", "target_clearance",
        )  # fmt: skip
        for name in positive:
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise bad(name, "must be positive and finite")
        for name in ("apple_radius_std", "stem_damping"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0:
                raise bad(name, "must be non-negative")
        if self.arm_q0 is not None and len(self.arm_q0) != 6:
            raise bad("arm_q0", "needs 6 joint angles")
        if self.timestep > 2e-3:
            raise bad("timestep", "must be <= 2 ms for the 1 kHz torque loop")
        for name in ("eih_intrinsics", "fixed_intrinsics"):
            if abs(getattr(self, name).skew - np.pi / 2) > 1e-12:
                raise bad(name, "rendered cameras cannot have skew (skew must be pi/2)")

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]
