"""A marker one camera lost, filled from the other through the estimated calibration."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.estimation.completion import MarkerCompletion
from harvestvs.estimation.estimator import EstimatorConfig, PredictingEstimator
from harvestvs.estimation.frames import Frame
from harvestvs.estimation.fruit_filter import FruitFilter
from harvestvs.robot.kinematics import flange_pose
from harvestvs.servo.estimates import Uncertainty, perturb_camera
from servo_fixtures import make_setup


def _lose(y: np.ndarray, *rows: int) -> np.ndarray:
    out = y.copy().reshape(3, 3)
    out[list(rows)] = np.nan
    return out.ravel()


def _setup():
    s = make_setup(np.random.default_rng(3))
    y, y_f = s.measure(s.q0, s.points(0.0, np.zeros(3)))
    return s, y, y_f


@pytest.mark.parametrize("lost", [0, 1, 2])
def test_with_the_true_calibration_a_lost_marker_is_filled_exactly(lost):
    s, y, y_f = _setup()
    comp = MarkerCompletion(s.eih, s.fixed)
    out = comp.complete(Frame(0.0, 0.0, None, y_f, _lose(y, lost), None), s.q0)
    np.testing.assert_allclose(out.y, y, atol=1e-9)
    assert out.y_partial is None and out.y_f is y_f
    out = comp.complete(Frame(0.0, 0.0, y, None, None, _lose(y_f, lost)), s.q0)
    np.testing.assert_allclose(out.y_f, y_f, atol=1e-9)
    assert comp.completed == [1, 1]


def test_with_a_nominal_calibration_the_shared_offset_removes_most_of_the_transfer_error():
    s, y, y_f = _setup()
    rng = np.random.default_rng(0)
    unc = Uncertainty(intrinsics=0.05, rotation_deg=3.0, translation_m=0.02)
    errs, raw = [], []
    for _ in range(20):
        eih, fixed = perturb_camera(s.eih, rng, unc), perturb_camera(s.fixed, rng, unc)
        comp = MarkerCompletion(eih, fixed, min_shared=1)
        out = comp.complete(Frame(0.0, 0.0, y, None, None, _lose(y_f, 2)), s.q0)
        assert out.y_f is not None
        errs.append(np.abs(out.y_f[6:8] - y_f[6:8]).max())
        # without the offset: the raw transfer through the same estimates
        x_b = comp._to_base(y.reshape(3, 3)[2:], True, flange_pose(s.q0))
        raw.append(np.abs(comp._from_base(x_b, False, np.eye(4))[0, :2] - y_f[6:8]).max())
    assert np.median(raw) > 5.0  # a 3 deg / 2 cm calibration moves the transferred marker by many pixels
    assert np.median(errs) < 0.1 * np.median(raw)
    assert max(errs) < 4.0


def test_nothing_is_made_up_when_the_other_camera_did_not_see_the_marker_or_too_few_were_seen():
    s, y, y_f = _setup()
    comp = MarkerCompletion(s.eih, s.fixed)
    # the same marker lost in both cameras
    out = comp.complete(Frame(0.0, 0.0, None, None, _lose(y, 1), _lose(y_f, 1)), s.q0)
    assert out.y is None and out.y_f is None
    np.testing.assert_array_equal(out.y_partial, _lose(y, 1))
    # only one marker of its own (min_own = 2)
    out = comp.complete(Frame(0.0, 0.0, None, y_f, _lose(y, 0, 1), None), s.q0)
    assert out.y is None
    # a whole frame passes unchanged, and so does one without the other camera
    f = Frame(0.0, 0.0, y, y_f)
    assert comp.complete(f, s.q0) is f
    f = Frame(0.0, 0.0, None, None, _lose(y, 1), None)
    assert comp.complete(f, s.q0) is f
    assert comp.completed == [0, 0]
    with pytest.raises(ValueError, match="min_own"):
        MarkerCompletion(s.eih, s.fixed, min_own=0)


def test_the_estimator_uses_a_completed_frame_and_without_completion_the_camera_counts_as_lost():
    s, y, y_f = _setup()
    cfg = EstimatorConfig(settle_s=0.0, complete_markers=True)

    def est(completion):
        fruit = FruitFilter(600.0, 1000.0, 0.1, 1 / 30, 0.1, 1.0)
        return PredictingEstimator(cfg, fruit, 1e-3, completion=completion)

    frame = Frame(0.0, 0.0, y, None, None, _lose(y_f, 0))
    with_c = est(MarkerCompletion(s.eih, s.fixed)).update(0.0, s.q0, np.zeros(6), frame, None)
    without = est(None).update(0.0, s.q0, np.zeros(6), frame, None)
    assert with_c.valid and not without.valid
    np.testing.assert_allclose(with_c.y_f, y_f, atol=1e-6)
