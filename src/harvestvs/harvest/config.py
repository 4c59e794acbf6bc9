"""What a pick cycle does and how long it may take: one frozen dataclass (SI units, seconds, pixels)."""

from __future__ import annotations

from dataclasses import dataclass

from harvestvs.validation import FieldError, bounded, check_fields


@dataclass(frozen=True)
class PickConfig:
    """One arm's phase machine (:mod:`harvestvs.harvest.agent`): search -> view -> approach -> grasp -> detach ->
    place -> release, with its limits and retries."""

    view_distance: float = bounded(0.42, ge=0.15, le=1.5)
    """Eye-in-hand camera to the fruit at the start of the approach [m]."""
    search_distance: float = bounded(0.85, ge=0, le=2.0)
    """When the eye-in-hand camera does not see the fruit from the view pose, look for it from this far [m] along the
    same direction (a wider field: ~0.9 x 0.7 m at 0.85 m); seen there, the view is aimed again at where that image
    puts it (through the believed camera) and the approach starts from ``view_distance``. 0: no search."""
    joint_speed: float = bounded(3.0, gt=0, le=3.0)
    """Peak joint speed of point-to-point moves [rad/s] (the UR5 allows pi; 2.2 until record 33: breeze seeds 0-4, 7.94 s
    a fruit against 7.12 s at 3)."""
    approach_s: float = bounded(2.5, gt=0, le=60)
    """Duration of the visual approach [s] (the desired image converges to the grasp image; 3 s until record 33: breeze
    seeds 0-4 put 146 of 150 in the bin at 7.12 s a fruit with 3 s, 148 of 151 at 6.67 s with 2.5 s)."""
    spiral_radius_px: float = bounded(12.0, ge=0, le=200)
    """Radius of the approach spiral at its start [px] (shrinks to 0)."""
    spiral_period_s: float = bounded(1.5, gt=0, le=60)
    """Time per turn of the approach spiral [s]."""
    approach_depth_mm: float = bounded(320.0, ge=100, le=1000)
    """Depth of the markers' centroid in the eye-in-hand camera at the end of the approach [mm]."""
    approach_tol_px: float = bounded(8.0, gt=0, le=200)
    """RMS image error [px] below which the approach has converged."""
    approach_settle_s: float = bounded(1.5, ge=0, le=60)
    """Extra time after ``approach_s`` for the error to fall below ``approach_tol_px`` [s]."""
    lost_s: float = bounded(0.5, gt=0, le=10)
    """A target out of view for this long [s] during the approach is lost."""
    grasp_speed: float = bounded(0.28, gt=0, le=1.0)
    """Mean speed of the blind final move along the tool axis [m/s]."""
    grasp_overshoot: float = bounded(0.07, ge=0, le=0.2)
    """How far past the expected fruit surface [m] the final move may go before the grasp counts as missed."""
    pull_distance: float = bounded(0.12, gt=0, le=0.5)
    """Pull-back along the tool axis after the seal [m]."""
    pull_s: float = bounded(0.7, gt=0, le=10)
    """Duration of the pull [s]."""
    pull_tol: float = bounded(0.02, gt=0, le=0.2)
    """At the end of the pull, the flange within this of its target [m] means the stem let go."""
    retreat_distance: float = bounded(0.15, ge=0, le=0.5)
    """After the stem lets go, the arm backs off this much further along the tool axis [m] before it turns to
    the bin (clear of the branches)."""
    release_s: float = bounded(0.25, gt=0, le=5)
    """Time with the vacuum off over the bin before the next move [s]."""
    retries: int = bounded(2, ge=0, le=5)
    """Attempts per fruit after the first (a missed grasp, a lost seal, a lost target); a retry looks from
    another side (from above, then from the side)."""
    apple_budget_s: float = bounded(25.0, gt=0, le=600)
    """Time limit per fruit [s] from the start of its view move; past it the fruit is skipped."""
    min_separation: float = bounded(0.45, ge=0, le=2)
    """Targets of the two arms at the same time stay this far apart along the row [m] (no arm-arm collisions)."""
    fruit_radius: float = bounded(0.04, gt=0, le=0.2)
    """Expected fruit radius [m]: where the fruit's front is relative to its markers (the grasp's expected contact)
    and to its centre (the reach check)."""
    place_height: float = bounded(0.33, gt=0, le=1.0)
    """Flange height above the bin floor when releasing [m] (the cup points down)."""
    drop_spots: int = bounded(8, ge=1, le=8)
    """Drop points per arm, spread over its half of the bin in two rows and used in turn, so the fruit do not
    pile up at one point and roll over the rim (8: one layer of the default bin, a fruit apart); 1: the middle of
    the half, where the arm waits between fruit."""

    def __post_init__(self) -> None:
        check_fields(self)
        if 0 < self.search_distance <= self.view_distance:
            raise FieldError(
                "PickConfig", "search_distance", f"must be 0 (off) or beyond view_distance ({self.view_distance} m)"
            )
        if self.approach_depth_mm / 1000.0 >= self.view_distance:
            raise FieldError(
                "PickConfig", "approach_depth_mm", f"must end nearer than view_distance ({self.view_distance} m)"
            )
