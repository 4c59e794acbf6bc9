"""Keeps the target apple's identity across frames among its neighbours.

The target is acquired once from a hint (the image point an operator or a planner picks); then each
frame takes the detection nearest to the constant-velocity prediction of its image centroid, within a
gate that grows while the target is unseen, up to 15 frames:
``gate = gate_px + 0.5 * size + gate_growth_px * min(n_missed, 15)``,
and with a depth within ``gate_depth_m`` of the last one. Nothing in the gate: the target is lost this
frame (None), never swapped for a neighbour far away.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from harvestvs.perception.detection import Detection

MAX_GROWTH_FRAMES = 15
"""The gate stops growing after this many frames without the target (it never spans the whole image)."""


class TargetTracker:
    """Nearest-neighbour tracker of one apple with an alpha-beta filter on its image centroid [px]."""

    def __init__(
        self, gate_px: float = 25.0, gate_growth_px: float = 10.0, gate_depth_m: float = 0.12, beta: float = 0.5
    ) -> None:
        self.gate_px, self.gate_growth_px, self.gate_depth_m, self.beta = gate_px, gate_growth_px, gate_depth_m, beta
        self.uv: np.ndarray | None = None
        self.vel = np.zeros(2)
        self.size = 0.0
        self.depth = float("nan")
        self.t = 0.0
        self.missed = 0

    @property
    def acquired(self) -> bool:
        return self.uv is not None

    def reset(self) -> None:
        self.uv = None
        self.vel = np.zeros(2)
        self.missed = 0

    def acquire(
        self,
        detections: list[Detection],
        hint_uv: tuple[float, float],
        t: float = 0.0,
        radius_px: float | None = None,
        neighbours: Sequence[tuple[float, float]] = (),
    ) -> Detection | None:
        """Take the detection nearest to ``hint_uv`` [px] whose box contains it or lies within ``gate_px``, or within
        ``radius_px`` [px] when given (a hint with a known uncertainty, e.g. a planner's prediction).

        ``neighbours``: where the same prediction puts the fruit around the target [px]. A prediction through an
        uncalibrated camera is off by about one shift for apples a few cm apart, so among the detections in reach
        the one whose shift from the hint puts the most neighbours on other detections is taken, then the nearest
        (:func:`constellation_support`): a neighbour nearer the hint than the target is not taken for it."""
        gate = self.gate_px if radius_px is None else radius_px
        hint = np.asarray(hint_uv, float)
        reach = [d for d in detections if _distance(d, hint) <= gate + 0.5 * d.size]
        if not reach:
            return None
        best = min(reach, key=lambda d: (-constellation_support(d, hint, neighbours, detections), _distance(d, hint)))
        self._accept(best, t, None)
        return best

    def update(self, detections: list[Detection], t: float) -> Detection | None:
        """The target among ``detections`` at capture time ``t`` [s], or None (lost in this frame)."""
        if self.uv is None:
            return None
        pred = self.uv + self.vel * (t - self.t)
        gate = self.gate_px + 0.5 * self.size + self.gate_growth_px * min(self.missed, MAX_GROWTH_FRAMES)

        def in_depth(d: Detection) -> bool:
            return (
                not (np.isfinite(d.depth) and np.isfinite(self.depth)) or abs(d.depth - self.depth) <= self.gate_depth_m
            )

        best = _nearest([d for d in detections if in_depth(d)], pred, lambda d: gate)
        if best is None:
            self.missed += 1
            return None
        self._accept(best, t, pred)
        return best

    def _accept(self, d: Detection, t: float, pred: np.ndarray | None) -> None:
        uv = np.asarray(d.centroid, float)
        if pred is not None and self.uv is not None and t > self.t:
            # alpha-beta: position taken as measured, velocity corrected by the prediction residual
            self.vel = self.vel + self.beta * (uv - pred) / (t - self.t)
        self.uv, self.size, self.t, self.missed = uv, d.size, t, 0
        if np.isfinite(d.depth):
            self.depth = d.depth


def constellation_support(
    candidate: Detection, hint: np.ndarray, neighbours: Sequence[tuple[float, float]], detections: list[Detection]
) -> int:
    """How many ``neighbours`` [px], shifted by the candidate's offset from ``hint``, land on another detection
    (within half its size)."""
    if not neighbours:
        return 0
    shift = np.asarray(candidate.centroid, float) - hint
    others = [d for d in detections if d is not candidate]
    n = 0
    for nb in neighbours:
        at = np.asarray(nb, float) + shift
        n += any(_distance(d, at) <= 0.5 * d.size for d in others)
    return n


def _distance(d: Detection, uv: np.ndarray) -> float:
    return float(np.hypot(d.centroid[0] - uv[0], d.centroid[1] - uv[1]))


def _nearest(detections: list[Detection], uv: np.ndarray, gate: object) -> Detection | None:
    best, best_dist = None, np.inf
    for d in detections:
        dist = float(np.hypot(d.centroid[0] - uv[0], d.centroid[1] - uv[1]))
        if dist <= gate(d) and dist < best_dist:  # type: ignore[operator]
            best, best_dist = d, dist
    return best
