"""What a camera pipeline delivers: time-stamped frames of the target's three features."""

from __future__ import annotations

from dataclasses import dataclass

from harvestvs.transforms import Array


@dataclass(frozen=True)
class Frame:
    """One delivered frame of both cameras.

    ``t_capture`` [s]: when the images were taken (the camera's timestamp); ``t_arrival`` [s]: when the
    frame became available (``t_capture`` + latency). ``y`` eye-in-hand and ``y_f`` fixed-camera features
    (9,) [px, px, mm], or None where that camera lost a feature in this frame. ``y_partial`` / ``y_f_partial``:
    where that camera still saw the target but lost some of its markers, what it saw (9,), NaN rows for the
    lost markers (None otherwise, and whenever ``y`` / ``y_f`` is given); see
    :mod:`~harvestvs.estimation.completion`.
    """

    t_capture: float
    t_arrival: float
    y: Array | None
    y_f: Array | None
    y_partial: Array | None = None
    y_f_partial: Array | None = None

    @property
    def latency(self) -> float:
        """``t_arrival - t_capture`` [s]."""
        return self.t_arrival - self.t_capture
