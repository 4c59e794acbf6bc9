"""A marker one camera lost but the other saw, transferred through the *estimated* calibration.

A leaf may hide a marker from the eye-in-hand camera and not from the fixed one, or the fixed camera may
see a marker on the fruit's underside only at a grazing angle. Marker ``i`` measured by one camera is, through
the estimated cameras and the arm's kinematics at the frame's capture joints ``q``,

    x_b = T_b_e(q) T_e_c (mu_c K_c)^-1 ybar_i        (eye-in-hand -> arm base)  [m]
    x_b = T_b_f (mu_f K_f)^-1 ybar_f,i               (fixed -> arm base)        [m]

and projected into the other camera (``y^``). Calibration errors move every transferred marker nearly
alike (a rotation error of the fixed camera shifts the whole fruit by tens of pixels, its three markers
by the same amount to within a pixel), so the transfer is corrected by the mean offset over the markers
both cameras saw:

    y_i = y^_i + mean_{j seen by both} (y_j - y^_j)

A camera's frame is completed only when it saw at least ``min_own`` of the three markers itself and each
missing one was seen by the other camera (at least ``min_shared`` seen by both); otherwise it stays lost.
No ground truth and no MuJoCo here.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from harvestvs.camera import RGBDCamera
from harvestvs.estimation.frames import Frame
from harvestvs.robot.kinematics import flange_pose
from harvestvs.robot.params import UR5, UR5Params
from harvestvs.transforms import Array, inv_T

Mask = NDArray[np.bool_]


def _rows(y: Array | None) -> tuple[Array, Mask] | None:
    """``(rows (3, 3), seen (3,))`` of a feature vector with NaN rows for lost markers (None: nothing seen)."""
    if y is None:
        return None
    rows = np.asarray(y, float).reshape(3, 3)
    seen = np.all(np.isfinite(rows), axis=1) & (rows[:, 2] > 0)
    return (rows, seen) if np.any(seen) else None


class MarkerCompletion:
    """Fills markers lost by one camera from the other (module docstring).

    ``eih``: the estimated eye-in-hand camera (``T_parent_cam`` = flange to camera); ``fixed``: the estimated
    fixed camera (``T_parent_cam`` = arm base to camera); ``params``: the arm's kinematics.
    """

    def __init__(
        self, eih: RGBDCamera, fixed: RGBDCamera, params: UR5Params = UR5, min_own: int = 2, min_shared: int = 1
    ) -> None:
        if not 1 <= min_own <= 3 or not 1 <= min_shared <= 3:
            raise ValueError(f"min_own and min_shared must be 1..3, got {min_own}, {min_shared}")
        self.eih, self.fixed, self.params = eih, fixed, params
        self.min_own, self.min_shared = min_own, min_shared
        self.completed = [0, 0]
        """How many frames had a marker filled: ``[eye-in-hand, fixed]``."""

    def _to_base(self, rows: Array, eih: bool, T_b_e: Array) -> Array:
        if eih:
            T = T_b_e @ np.asarray(self.eih.T_parent_cam, float)
            return np.asarray(self.eih.back_project(rows) @ T[:3, :3].T + T[:3, 3])
        T = np.asarray(self.fixed.T_parent_cam, float)
        return np.asarray(self.fixed.back_project(rows) @ T[:3, :3].T + T[:3, 3])

    def _from_base(self, x_b: Array, eih: bool, T_b_e: Array) -> Array:
        if eih:
            T_e_b = inv_T(T_b_e)
            return np.asarray(self.eih.project_from_parent(x_b @ T_e_b[:3, :3].T + T_e_b[:3, 3]))
        return np.asarray(self.fixed.project_from_parent(x_b))

    def _fill(self, dst: tuple[Array, Mask], src: tuple[Array, Mask], to_eih: bool, T_b_e: Array) -> Array | None:
        """``dst``'s rows with its missing markers transferred from ``src``, or None where it cannot be done."""
        (rows_d, seen_d), (rows_s, seen_s) = dst, src
        shared = seen_d & seen_s
        if seen_d.sum() < self.min_own or shared.sum() < self.min_shared or not np.all(seen_d | seen_s):
            return None
        try:
            y_hat = self._from_base(self._to_base(rows_s[seen_s], not to_eih, T_b_e), to_eih, T_b_e)
        except ValueError:  # behind the other camera: the estimates disagree too much to transfer
            return None
        full = np.full((3, 3), np.nan)
        full[seen_s] = y_hat
        offset = np.mean(rows_d[shared] - full[shared], axis=0)
        out = rows_d.copy()
        out[~seen_d] = full[~seen_d] + offset
        return out.ravel() if np.all(out[:, 2] > 0) else None

    def complete(self, frame: Frame, q: Array) -> Frame:
        """``frame`` with each camera's lost markers filled where the other saw them; ``q`` (6,) [rad] the
        joints at the frame's capture time. Unchanged where nothing is missing or nothing can be filled."""
        e = _rows(frame.y if frame.y is not None else frame.y_partial)
        f = _rows(frame.y_f if frame.y_f is not None else frame.y_f_partial)
        if e is None or f is None or (frame.y_partial is None and frame.y_f_partial is None):
            return frame
        T_b_e = flange_pose(np.asarray(q, float), self.params)
        y, y_part, y_f, y_f_part = frame.y, frame.y_partial, frame.y_f, frame.y_f_partial
        if y is None:
            y = self._fill(e, f, True, T_b_e)
            if y is not None:
                y_part = None
                self.completed[0] += 1
        if y_f is None:
            y_f = self._fill(f, e, False, T_b_e)
            if y_f is not None:
                y_f_part = None
                self.completed[1] += 1
        return replace(frame, y=y, y_f=y_f, y_partial=y_part, y_f_partial=y_f_part)
