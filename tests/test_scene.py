"""The orchard digital twin: determinism, validation, hanging and detaching apples, rendered cameras."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from harvestvs.camera import Intrinsics
from harvestvs.sim.apples import StemBreaker
from harvestvs.sim.config import SceneConfig
from harvestvs.sim.holding import ArmHolder
from harvestvs.sim.render import Renderer
from harvestvs.sim.scene import MARKER_RADIUS, build_orchard, camera_pose_world
from harvestvs.transforms import inv_T


def test_same_seed_same_scene_different_seed_different():
    a, b = build_orchard(SceneConfig(seed=7, apples_per_tree=2)), build_orchard(SceneConfig(seed=7, apples_per_tree=2))
    c = build_orchard(SceneConfig(seed=8, apples_per_tree=2))
    assert a.spec.to_xml() == b.spec.to_xml()
    assert a.spec.to_xml() != c.spec.to_xml()
    np.testing.assert_array_equal(a.model.body_pos, b.model.body_pos)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("apples_per_tree", -1, "apples_per_tree"),
        ("seed", -1, "seed"),
        ("apple_radius", -0.01, "apple_radius"),
        ("detach_force", float("nan"), "detach_force"),
        ("timestep", 0.01, "timestep"),
        ("arm_q0", (0.0, 1.0), "arm_q0"),
    ],
)
def test_bad_scene_parameter_is_clear_error(field, value, match):
    with pytest.raises(ValueError, match=match):
        SceneConfig(**{field: value})


def test_skewed_rendered_camera_rejected():
    with pytest.raises(ValueError, match="skew"):
        SceneConfig(eih_intrinsics=Intrinsics(skew=1.4))


def test_unknown_camera_name_is_clear_error(orchard):
    with pytest.raises(KeyError, match="unknown camera"):
        orchard.camera("nope")
    with pytest.raises(KeyError, match="unknown camera"):
        Renderer(orchard.model).camera_size("nope")


def test_scene_has_what_the_paper_describes(orchard):
    m = orchard.model
    assert len(orchard.apples) == 3 * 3
    for name in ("fixed_cam", "left_eih_cam", "right_eih_cam", "overview"):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name) >= 0
    for arm in orchard.arms:
        assert all(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) >= 0 for j in arm.joints)
    for apple in orchard.apples:
        assert all(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) >= 0 for s in apple.features)


def _settle(orchard, data, seconds, holders, breaker=None, force=None):
    m = orchard.model
    body = m.body(orchard.apples[0].body).id
    for _ in range(int(seconds / m.opt.timestep)):
        for h in holders:
            h.apply(data)
        if force is not None:
            data.xfrc_applied[body, :3] = force
        mujoco.mj_step(m, data)
        if breaker is not None:
            breaker.update(data)
    data.xfrc_applied[body] = 0.0


def test_apple_hangs_swings_settles_and_detaches(orchard):
    m = orchard.model
    data = orchard.make_data()
    holders = [ArmHolder(orchard, k) for k in range(2)]
    breaker = StemBreaker(orchard)
    apple = orchard.apples[0]
    rest = np.array(apple.rest_pos)
    _settle(orchard, data, 1.0, holders, breaker)
    hang = data.body(apple.body).xpos.copy()
    assert np.linalg.norm(hang - rest) < 3e-3  # hangs where it was placed (small sag)
    assert breaker.attached(data).all()
    weight = m.body(apple.body).mass[0] * 9.81
    bid = m.body(apple.body).id
    if orchard.config.sleep:
        assert not data.body_awake[bid]  # at rest it sleeps, and a sleeping weld reports no load
        assert breaker.junction_forces(data)[0] == 0.0

    # a short sideways push wakes it and swings it on its stem, the junction carrying its weight ...
    _settle(orchard, data, 0.05, holders, breaker, force=np.array([1.0, 0.0, 0.0]))
    assert data.body_awake[bid]
    assert 0.5 * weight < breaker.junction_forces(data)[0] < 2.0 * weight
    swing = 0.0
    for _ in range(300):
        _settle(orchard, data, 0.002, holders, breaker)
        swing = max(swing, float(np.linalg.norm(data.body(apple.body).xpos - hang)))
        fast = breaker._fast_forces(data)  # the per-step path reads the equality rows only ...
        assert fast is not None
        np.testing.assert_allclose(fast, breaker._general_forces(data), rtol=1e-12, atol=1e-12)  # ... = full scan
    assert swing > 2e-3
    assert breaker.attached(data).all()
    # ... and it settles back
    _settle(orchard, data, 6.0, holders, breaker)
    assert np.linalg.norm(data.body(apple.body).xpos - hang) < 1.5e-3
    assert np.linalg.norm(data.body(apple.body).cvel) < 2e-2

    # a pull above the detach force breaks the junction and the apple falls
    pull = np.array([0.0, -0.3, -1.0])
    pull *= 1.5 * orchard.config.detach_force / np.linalg.norm(pull)
    _settle(orchard, data, 0.05, holders, breaker, force=pull)
    assert not breaker.attached(data)[0]
    assert breaker.attached(data)[1:].all()
    _settle(orchard, data, 0.4, holders, breaker)
    assert data.body(apple.body).xpos[2] < hang[2] - 0.3


def test_markers_render_where_the_camera_model_projects_them(orchard):
    data = orchard.make_data()
    m = orchard.model
    checked = 0
    with Renderer(m) as renderer:
        for cam in ("right_eih_cam", "fixed_cam"):
            info = orchard.camera(cam)
            T_cam_world = inv_T(camera_pose_world(orchard, data, cam))
            frame = renderer.render(data, cam, depth=True, segmentation=True)
            for apple in orchard.apples:
                for site in apple.features:
                    geom = m.geom(f"{site}_marker").id
                    mask = (frame.seg[..., 0] == geom) & (frame.seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
                    if mask.sum() < 12:
                        continue  # not in view or occluded
                    p = T_cam_world[:3, :3] @ data.site(site).xpos + T_cam_world[:3, 3]
                    y = info.model.project(p)
                    vs, us = np.nonzero(mask)
                    assert abs(us.mean() + 0.5 - y[0]) <= 1.0 and abs(vs.mean() + 0.5 - y[1]) <= 1.0
                    # rendered depth at the projected pixel is the marker's front surface: its centre's z minus
                    # its radius (the sphere's surface is within 0.1 mm of flat over one pixel at these distances)
                    d = frame.depth[int(y[1]), int(y[0])]
                    assert abs(d - (y[2] - MARKER_RADIUS)) <= 0.002
                    checked += 1
            # depth is z-depth, not ray length: the apple's centre pixel reads its centre z minus ~ its radius
            c = T_cam_world[:3, :3] @ data.body(orchard.apples[0].body).xpos + T_cam_world[:3, 3]
            yc = info.model.project(c)
            if info.model.in_image(yc, margin=5):
                r = orchard.apples[0].shape.radius
                assert abs(frame.depth[int(yc[1]), int(yc[0])] - (c[2] - r)) < 0.4 * r
    assert checked >= 6


def test_site_depth_equals_camera_z_on_a_flat_target():
    """A flat box face at known z: rendered depth equals its camera-frame z over the image (<= 2 mm)."""
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, -0.8], size=[2, 2, 0.01])
    from harvestvs.sim.scene import _add_camera

    intr = Intrinsics.d435i(424, 240)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical z down onto the box
    T[:3, 3] = [0, 0, 0]
    _add_camera(spec.worldbody, "c", T, dataclasses.replace(intr, u0=200.0, v0=130.0))
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    with Renderer(m) as r:
        frame = r.render(d, "c")
    assert frame.depth.shape == (240, 424)
    np.testing.assert_allclose(frame.depth, 0.79, atol=2e-3)  # top face at 0.79 m, at every pixel


@pytest.mark.parametrize(("u0", "v0", "fu", "fv"), [(320.0, 240.0, 615.0, 615.0), (300.0, 255.0, 600.0, 630.0)])
def test_offcentre_intrinsics_render_where_projected(u0, v0, fu, fv):
    from harvestvs.camera import RGBDCamera
    from harvestvs.sim.scene import _add_camera

    spec = mujoco.MjSpec()
    pts = np.array([[0.1, 0.05, 0.9], [-0.15, -0.08, 0.7], [0.0, 0.12, 1.1]])  # optical frame = world here
    for k, p in enumerate(pts):
        spec.worldbody.add_geom(name=f"s{k}", type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=p, size=[0.004, 0, 0])
    intr = Intrinsics(fu=fu, fv=fv, u0=u0, v0=v0)
    _add_camera(spec.worldbody, "c", np.eye(4), intr)
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    with Renderer(m) as r:
        frame = r.render(d, "c", segmentation=True)
    y = RGBDCamera(intr).project(pts)
    for k in range(len(pts)):
        vs, us = np.nonzero(frame.seg[..., 0] == m.geom(f"s{k}").id)
        assert abs(us.mean() + 0.5 - y[k, 0]) < 0.5 and abs(vs.mean() + 0.5 - y[k, 1]) < 0.5
        assert abs(frame.depth[int(y[k, 1]), int(y[k, 0])] - (pts[k, 2] - 0.004)) < 2e-3
