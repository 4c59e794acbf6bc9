"""Desired image trajectories: exact derivatives, feasibility, tabulation."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.servo.trajectories import (
    BlendedStart,
    SpiralTrajectory,
    StaticSetpoint,
    TabulatedTrajectory,
    offset_vector,
    quintic,
    spiral_from_image,
)
from servo_fixtures import make_setup


@pytest.fixture
def spiral(rng):
    s = make_setup(rng)
    offs = s.offsets @ (np.linalg.inv(s.eih.T_parent_cam[:3, :3]).T)  # any rigid offsets will do
    return SpiralTrajectory(s.eih, offs)


def test_spiral_derivatives_match_finite_differences(spiral):
    h = 1e-5
    for t in (0.3, 2.0, 6.7, 11.9, 15.0):
        a, p, m = spiral(t), spiral(t + h), spiral(t - h)
        np.testing.assert_allclose(a.dy, (p.y - m.y) / (2 * h), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(a.ddy, (p.dy - m.dy) / (2 * h), rtol=1e-5, atol=1e-5)


def test_spiral_is_the_paper_cylinder_and_feasible(spiral):
    cam = spiral.camera
    # the fruit centre's image runs on a 30 px circle, depth 550 -> 300 mm over 12 s
    for t in np.linspace(0, 20, 41):
        p, _, _ = spiral.centre(float(t))
        y = cam.project(p)
        assert np.hypot(y[0] - (cam.intrinsics.u0 - 30.0), y[1] - cam.intrinsics.v0) == pytest.approx(30.0, abs=1e-9)
    assert cam.project(spiral.centre(0.0)[0])[2] == pytest.approx(550.0)
    assert cam.project(spiral.centre(12.0)[0])[2] == pytest.approx(300.0)
    # feasible: the three desired points back-project to a rigid triangle at every instant
    for t in (0.0, 5.0, 13.0):
        x = cam.back_project(spiral(t).y.reshape(3, 3))
        np.testing.assert_allclose(x - x.mean(0), spiral.offsets - spiral.offsets.mean(0), atol=1e-12)


def test_tabulated_equals_pointwise_and_static_has_no_motion(spiral):
    tab = TabulatedTrajectory.sample(spiral, 1e-3, 3.0)
    for t in (0.0, 1.234, 3.0):
        np.testing.assert_allclose(tab(t).y, spiral(round(t / 1e-3) * 1e-3).y, rtol=1e-12)
    st = StaticSetpoint(np.arange(9.0))
    assert np.all(st(4.0).dy == 0) and np.all(st(4.0).y == np.arange(9.0))
    assert quintic(-1)[0] == 0 and quintic(2)[0] == 1 and quintic(0.5)[0] == pytest.approx(0.5)


def _first_image(spiral):
    """A measured-looking first image: the spiral's own features 30 mm farther away."""
    cam = spiral.camera
    x = spiral.centre(0.0)[0] + np.asarray(spiral.offsets) + np.array([0.0, 0.0, 0.03])
    return cam.project(x).ravel()


def test_spiral_from_the_first_image_starts_there_blends_exactly_and_is_feasible_after(spiral):
    cam = spiral.camera
    y0 = _first_image(spiral)
    traj = spiral_from_image(cam, y0, 30.0, 4.0, 550.0, 300.0, 12.0, start_offset_px=40.0, blend_s=1.0)
    start = traj(0.0)
    np.testing.assert_allclose(start.y, y0 + offset_vector(40.0), atol=1e-9)  # the offset is the initial error
    h = 1e-5
    for t in (0.2, 0.5, 0.99, 3.0):  # derivatives exact through the blend
        a, p, m = traj(t), traj(t + h), traj(t - h)
        np.testing.assert_allclose(a.dy, (p.y - m.y) / (2 * h), rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(a.ddy, (p.dy - m.dy) / (2 * h), rtol=1e-5, atol=1e-4)
    late = traj(5.0)
    base = traj.base(5.0)
    np.testing.assert_allclose(late.y, base.y, atol=1e-12)  # after blend_s: the rigid (feasible) spiral
    # the spiral moves the features' centroid, which starts where it was seen
    x = cam.back_project(y0.reshape(3, 3))
    np.testing.assert_allclose(traj.base.centre(0.0)[0][:2] / traj.base.centre(0.0)[0][2],
                               x.mean(axis=0)[:2] / x.mean(axis=0)[2], atol=1e-9)  # fmt: skip


def test_blended_static_setpoint_and_no_blend():
    y0 = np.tile([320.0, 240.0, 500.0], 3)
    traj = BlendedStart(StaticSetpoint(y0), offset_vector(10.0), 0.0)
    np.testing.assert_allclose(traj(0.0).y, y0 + offset_vector(10.0))
    np.testing.assert_allclose(traj(0.001).y, y0)
