"""The base's odometry: exact at the start, drifting by its scale and heading errors with the distance driven."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.sim.odometry import Odometry, OdometryConfig
from harvestvs.transforms import make_T, rot_z
from harvestvs.validation import FieldError


def _along(T0, d):
    T = T0.copy()
    T[:3, 3] = T0[:3, 3] + d * T0[:3, 0]
    return T


def test_odometry_is_exact_without_drift_and_at_the_start():
    T0 = make_T(rot_z(0.3), np.array([-3.0, -1.0, 0.0]))
    exact = Odometry(OdometryConfig(scale_drift=0.0, yaw_drift_deg_per_m=0.0), T0, np.random.default_rng(0))
    drifting = Odometry(OdometryConfig(), T0, np.random.default_rng(0))
    np.testing.assert_allclose(drifting.believed(T0), T0, atol=1e-12)
    for d in (0.5, 3.0, 7.2):
        np.testing.assert_allclose(exact.believed(_along(T0, d)), _along(T0, d), atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_drift_grows_as_configured(seed):
    T0 = make_T(rot_z(0.0), np.array([-3.0, -1.0, 0.0]))
    odo = Odometry(OdometryConfig(scale_drift=0.01, yaw_drift_deg_per_m=0.5), T0, np.random.default_rng(seed))
    assert abs(odo.scale) == 0.01 and abs(odo.yaw_rate) == pytest.approx(np.deg2rad(0.5))
    d = 6.0
    B = odo.believed(_along(T0, d))
    assert B[0, 3] - T0[0, 3] == pytest.approx((1 + odo.scale) * d)  # the distance read with the scale error
    assert np.arctan2(B[1, 0], B[0, 0]) == pytest.approx(odo.yaw_rate * d)  # the heading drifted 3 deg
    assert B[1, 3] - T0[1, 3] == pytest.approx((1 + odo.scale) * 0.5 * odo.yaw_rate * d * d)  # and the path bent
    # the drift between two stops 1.2 m apart is what is left when a fruit is seen from one and picked from the next
    step = np.linalg.inv(odo.believed(_along(T0, 1.2))) @ odo.believed(_along(T0, 2.4))
    assert abs(step[0, 3] - 1.2) == pytest.approx(0.012, abs=1e-3)


def test_odometry_keys_are_checked():
    with pytest.raises(FieldError, match="scale_drift"):
        OdometryConfig(scale_drift=-0.1)
    with pytest.raises(FieldError, match="yaw_drift_deg_per_m"):
        OdometryConfig(yaw_drift_deg_per_m=45.0)
