"""RGB-D camera model: projection identities, skew, lifted coordinates and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.camera import D_matrix, Intrinsics, RGBDCamera, lift


@pytest.mark.parametrize("skew", [np.pi / 2, 1.45, 1.75])
def test_project_back_project_roundtrip(rng, skew):
    cam = RGBDCamera(Intrinsics(fu=600, fv=620, u0=310, v0=250, skew=skew), depth_scale=1000.0)
    x = np.column_stack([rng.uniform(-0.3, 0.3, (50, 2)), rng.uniform(0.2, 2.0, 50)])
    y = cam.project(x)
    np.testing.assert_allclose(cam.back_project(y), x, atol=1e-12)
    np.testing.assert_allclose(y[:, 2], 1000.0 * x[:, 2])
    # lifted coordinates are linear in x: y_bar = mu K x
    np.testing.assert_allclose(lift(y), x @ (1000.0 * cam.K).T, rtol=1e-12)


def test_skew_matrix_matches_paper():
    th = 1.4
    K = Intrinsics(fu=600, fv=610, u0=300, v0=200, skew=th).K
    np.testing.assert_allclose(K, [[600, 600 / np.tan(th), 300], [0, 610 / np.sin(th), 200], [0, 0, 1]])
    assert Intrinsics(skew=np.pi / 2).K[0, 1] == pytest.approx(0.0, abs=1e-12)


def test_D_is_the_derivative_of_the_lift(rng):
    cam = RGBDCamera(Intrinsics(skew=1.5), depth_scale=1000.0)
    x, xd = np.array([0.05, -0.02, 0.6]), rng.normal(size=3)
    h = 1e-7
    y0 = cam.project(x)
    ydot = (cam.project(x + h * xd) - cam.project(x - h * xd)) / (2 * h)
    ybar_dot = (lift(cam.project(x + h * xd)) - lift(cam.project(x - h * xd))) / (2 * h)
    np.testing.assert_allclose(D_matrix(y0) @ ydot, ybar_dot, rtol=1e-6)


def test_bad_input_is_clear_error():
    cam = RGBDCamera()
    with pytest.raises(ValueError, match="behind"):
        cam.project(np.array([0.0, 0.0, -0.5]))
    with pytest.raises(ValueError, match="behind"):
        cam.project(np.array([0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="non-finite"):
        cam.project(np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match="depth must be positive"):
        cam.back_project(np.array([320.0, 240.0, 0.0]))
    with pytest.raises(ValueError, match="last dimension"):
        cam.project(np.zeros(2))
    with pytest.raises(ValueError, match=r"Intrinsics\.fu must be in \(0, "):
        Intrinsics(fu=-1.0)
    with pytest.raises(ValueError, match="skew"):
        Intrinsics(skew=0.0)
    with pytest.raises(ValueError, match="depth_scale"):
        RGBDCamera(depth_scale=0.0)


def test_features_valid_is_the_one_validity_check():
    from harvestvs.camera import features_valid

    good = np.array([300.0, 240.0, 500.0] * 3)
    assert features_valid(good) and features_valid(list(good))
    for bad in (None, good[:6], np.r_[good, 1.0]):
        assert not features_valid(bad)
    for i, v in ((0, np.nan), (4, np.inf), (2, 0.0), (8, -1.0)):
        y = good.copy()
        y[i] = v
        assert not features_valid(y), (i, v)
    assert features_valid(good[:6], n=6)
