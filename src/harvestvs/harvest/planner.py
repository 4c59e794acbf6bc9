"""Which arm picks which fruit: fixed-camera detections -> a fruit list along the row -> one queue per arm.

Detections are back-projected through each arm's *estimated* fixed camera (``T_b_f``, intrinsics and depth
scale of the calibration it believes in) and put into the row frame with the base odometry; a fruit seen
again at a later stop (within ``same_fruit_m``) is the same fruit, its position updated to the latest look.
The row in front of the base is split at the base centre: the left arm works ``x < 0``, the right ``x >= 0``
(base frame). Both arms sweep their half in the direction the base travels (+x): the left arm starts at its
outer end while the right starts at the centre, so the two work about half a window apart; and neither takes
a fruit nearer than ``min_separation`` [m] along the row to the other arm's current target (two forearms
reaching for the centre would cross). Each harvested fruit also says where it was: where the cup sealed on it
(the arm's kinematics, no camera); the pairs of estimate and seal teach an affine correction of the fixed camera
(:class:`~harvestvs.harvest.correction.FixedCameraCorrection`, in the base frame the camera is bolted to), which
moves every estimate, known and new (:attr:`Planner.correction`); a pending fruit the move puts on top of another is
that fruit seen twice, and is dropped (``duplicate``). No MuJoCo here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from harvestvs.harvest.correction import FixedCameraCorrection
from harvestvs.transforms import Array, inv_T

FruitStatus = Literal["pending", "active", "harvested", "skipped"]


@dataclass
class Fruit:
    """A fruit the planner knows: ``p_row`` [m] its estimated centre in the row (odometry) frame, the fixed camera's
    look ``p_look`` [m, the base frame of that look] corrected by what the planner has learnt, put in the row with
    ``T_look`` (row frame <- base at that look, odometry)."""

    id: int
    p_row: Array
    seen_at_stop: int
    p_look: Array = field(default_factory=lambda: np.full(3, np.nan))
    T_look: Array = field(default_factory=lambda: np.eye(4))
    found: bool = False
    """Its ``p_row`` is where an eye-in-hand search found it (handed over to the other arm): no look or correction
    moves it again."""
    status: FruitStatus = "pending"
    updated_at_stop: int = -1
    """The stop whose look ``p_row`` is from (the first look's stop until a later one moves it)."""
    arm: int | None = None
    attempts: int = 0
    reason: str = ""
    detail: dict[str, float] = field(default_factory=dict)


class Planner:
    """Fruit bookkeeping and assignment (module docstring)."""

    def __init__(self, min_separation: float, same_fruit_m: float = 0.08, learn: bool = True) -> None:
        self.fruits: list[Fruit] = []
        self.min_separation = min_separation
        self.same_fruit_m = same_fruit_m
        self.learns = learn
        """Whether harvested fruit correct the estimates (``HarvestConfig.learn_offsets``)."""
        self.correction = FixedCameraCorrection()
        """The fixed camera's correction learnt so far (identity before the first harvested fruit)."""

    def estimate(self, f: Fruit) -> Array:
        """The fruit's corrected centre [m, row frame] (``f.p_row``)."""
        return f.p_row

    def place(self, p_look: Array, T_look: Array) -> Array:
        """A look ``p_look`` [m, base frame] corrected and put in the row frame with ``T_look``."""
        p = self.correction(p_look)
        return np.asarray(T_look[:3, :3] @ p + T_look[:3, 3])

    def learn(self, f: Fruit, p_row_true: Array) -> bool:
        """Fruit ``f`` was harvested where the cup sealed, ``p_row_true`` [m, row frame]: teach the correction the pair
        (its look, the seal in that look's base frame) and move every estimate by the new correction; whether the pair
        was taken (:meth:`~harvestvs.harvest.correction.FixedCameraCorrection.learn`)."""
        if not self.learns or not np.all(np.isfinite(f.p_look)):
            return False
        T_inv = inv_T(f.T_look)
        p_true = T_inv[:3, :3] @ np.asarray(p_row_true, float) + T_inv[:3, 3]
        if not self.correction.learn(f.p_look, p_true):
            return False
        for g in self.fruits:
            if np.all(np.isfinite(g.p_look)) and not g.found:
                g.p_row = self.place(g.p_look, g.T_look)
        self._merge()
        return True

    def _merge(self) -> None:
        """The estimates moved: a pending fruit now within ``same_fruit_m`` of another one not skipped (active,
        harvested, or pending and registered before it) is that fruit, registered twice from two looks the correction
        of the time put further apart; it is skipped as a ``duplicate``, never attempted. (Two apples' centres are at
        least a diameter, ~8 cm, apart.)"""
        for g in self.fruits:
            if g.status != "pending" or g.found:
                continue
            for f in self.fruits:
                if f is g or f.status == "skipped" or (f.status == "pending" and f.id > g.id):
                    continue
                if float(np.linalg.norm(f.p_row - g.p_row)) < self.same_fruit_m:
                    g.status, g.reason = "skipped", "duplicate"
                    break

    def hand_over(self, f: Fruit, p_row_found: Array) -> None:
        """An arm's search found ``f`` at ``p_row_found`` [m, row frame], in the other arm's half: pending again there
        (once: a fruit handed over is not handed back)."""
        f.p_row, f.found, f.status, f.arm = np.asarray(p_row_found, float).copy(), True, "pending", None

    def add_detections(self, p_look: Array, T_look: Array, stop: int) -> list[Fruit | None]:
        """Register the fixed camera's detections (n, 3) [m, base frame of this look; ``T_look``: row <- that base];
        returns, per detection, the fruit it created (None when it is a fruit already known, or not finite). A fruit
        seen again (its corrected estimate within ``same_fruit_m``) takes the new look while it is pending."""
        out: list[Fruit | None] = []
        T_look = np.asarray(T_look, float)
        for q in np.asarray(p_look, float).reshape(-1, 3):
            if not np.all(np.isfinite(q)):
                out.append(None)
                continue
            p = self.place(q, T_look)
            near = [f for f in self.fruits if np.linalg.norm(f.p_row - p) < self.same_fruit_m]
            if near:
                f = min(near, key=lambda f: float(np.linalg.norm(f.p_row - p)))
                if f.status == "pending" and not f.found:
                    f.p_row, f.p_look, f.T_look = p, q.copy(), T_look.copy()  # the latest look is nearer the middle
                    f.updated_at_stop = stop
                out.append(None)
                continue
            f = Fruit(len(self.fruits), p, stop, q.copy(), T_look.copy(), updated_at_stop=stop)
            self.fruits.append(f)
            out.append(f)
        return out

    @staticmethod
    def side(x_base: float) -> int:
        """The arm (0 left, 1 right) whose half of the row a fruit at ``x_base`` [m, base frame] is in."""
        return 0 if x_base < 0 else 1

    def next_for(
        self, arm: int, row_to_base_x: float, other_target_x: float | None, in_reach: list[int]
    ) -> Fruit | None:
        """The next pending fruit for ``arm`` among ``in_reach`` (ids), lowest row x first, kept ``min_separation``
        [m] from the other arm's target (row x ``other_target_x``); None when there is nothing it may take now.
        ``row_to_base_x``: subtract from a row x to get the base-frame x."""
        cands = [
            f for f in self.fruits
            if f.status == "pending" and f.id in in_reach and self.side(f.p_row[0] - row_to_base_x) == arm
        ]  # fmt: skip
        cands.sort(key=lambda f: float(f.p_row[0]))  # both arms sweep the way the base travels (+x)
        for f in cands:
            if other_target_x is None or abs(f.p_row[0] - other_target_x) >= self.min_separation:
                return f
        return None

    def waiting_for(self, arm: int, row_to_base_x: float, in_reach: list[int]) -> bool:
        """Whether ``arm`` still has pending fruit in reach (it may be waiting for the other arm to move away)."""
        return any(
            f.status == "pending" and f.id in in_reach and self.side(f.p_row[0] - row_to_base_x) == arm
            for f in self.fruits
        )
