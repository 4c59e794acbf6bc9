"""Which arm picks which fruit: fixed-camera detections -> a fruit list along the row -> one queue per arm.

Detections are back-projected through each arm's *estimated* fixed camera (``T_b_f``, intrinsics and depth
scale of the calibration it believes in) and put into the row frame with the base odometry; a fruit seen
again at a later stop (within ``same_fruit_m``) is the same fruit, its position updated to the latest look.
The row in front of the base is split at the base centre: the left arm works ``x < 0``, the right ``x >= 0``
(base frame). Both arms sweep their half in the direction the base travels (+x): the left arm starts at its
outer end while the right starts at the centre, so the two work about half a window apart; and neither takes
a fruit nearer than ``min_separation`` [m] along the row to the other arm's current target (two forearms
reaching for the centre would cross). Each harvested fruit also says where the eye-in-hand camera saw it: the
median of the recent ``seen - estimated`` offsets corrects the next targets (:attr:`Planner.correction`).
No MuJoCo here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from harvestvs.transforms import Array

FruitStatus = Literal["pending", "active", "harvested", "skipped"]


@dataclass
class Fruit:
    """A fruit the planner knows: ``p_row`` [m] its estimated centre in the row (odometry) frame."""

    id: int
    p_row: Array
    seen_at_stop: int
    status: FruitStatus = "pending"
    updated_at_stop: int = -1
    """The stop whose look ``p_row`` is from (the first look's stop until a later one moves it)."""
    arm: int | None = None
    attempts: int = 0
    reason: str = ""
    detail: dict[str, float] = field(default_factory=dict)


class Planner:
    """Fruit bookkeeping and assignment (module docstring)."""

    def __init__(
        self, min_separation: float, same_fruit_m: float = 0.08, learn_window: int = 5, learn_max_m: float = 0.25
    ) -> None:
        self.fruits: list[Fruit] = []
        self.min_separation = min_separation
        self.same_fruit_m = same_fruit_m
        self.learn_window, self.learn_max_m = learn_window, learn_max_m
        self.offsets: list[Array] = []
        """``seen - estimated`` [m, row frame] of each harvested fruit (newest last)."""

    @property
    def correction(self) -> Array:
        """What to add to a fixed-camera estimate [m, row frame]: the per-axis median of the last ``learn_window``
        offsets (zero before the first). The fixed camera's calibration error moves neighbouring fruit alike
        (rendered seed 1, stop 0: two apples 12 cm apart were both off by (-0.10, 0.07, -0.03) m), so what the
        eye-in-hand camera saw of one fruit corrects the next; the median ignores a pick of the wrong apple."""
        if not self.offsets:
            return np.zeros(3)
        return np.asarray(np.median(np.array(self.offsets[-self.learn_window :]), axis=0))

    def estimate(self, f: Fruit) -> Array:
        """The fruit's corrected centre [m, row frame]: its fixed-camera estimate plus :attr:`correction`."""
        return f.p_row + self.correction

    def learn(self, f: Fruit, p_row_seen: Array) -> None:
        """The eye-in-hand camera saw fruit ``f`` (harvested) at ``p_row_seen`` [m, row frame]: remember the fixed
        camera's error there (offsets over ``learn_max_m``, or not finite, are ignored)."""
        offset = np.asarray(p_row_seen, float) - f.p_row
        if np.all(np.isfinite(offset)) and float(np.linalg.norm(offset)) <= self.learn_max_m:
            self.offsets.append(offset)

    def add_detections(self, p_row: Array, stop: int) -> list[Fruit | None]:
        """Register detections (n, 3) [m, row frame]; returns, per detection, the fruit it created (None when it
        is a fruit already known, or not finite)."""
        out: list[Fruit | None] = []
        for p in np.asarray(p_row, float).reshape(-1, 3):
            if not np.all(np.isfinite(p)):
                out.append(None)
                continue
            near = [f for f in self.fruits if np.linalg.norm(f.p_row - p) < self.same_fruit_m]
            if near:
                f = min(near, key=lambda f: float(np.linalg.norm(f.p_row - p)))
                if f.status == "pending":
                    f.p_row = p.copy()  # the latest look is from nearer the middle of the image
                    f.updated_at_stop = stop
                out.append(None)
                continue
            f = Fruit(len(self.fruits), p.copy(), stop, updated_at_stop=stop)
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
