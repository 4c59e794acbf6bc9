"""The apple's markerless features (perception/apple.py, docs/features.md): what the three points are, the hybrid
model against finite differences with the arm and a swinging apple moving, and the extractor on synthetic frames
(a leaf across the apple, half of it hidden, the image border, too little of it seen)."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.perception.apple import APPLE_AXES, AppleExtractor, apple_points, belief_distortion, denoted_points
from harvestvs.perception.detection import Detection
from harvestvs.perception.frames import RGBDFrame
from harvestvs.robot.kinematics import flange_pose
from harvestvs.servo.geometry import hybrid_jacobians
from harvestvs.transforms import inv_T, rot_x, rot_y, rot_z
from servo_fixtures import joint_path, make_setup, motion_at

RADIUS = 0.04
MOTION = np.array([0.05, 0.04, 0.03])  # the apple's swing [m]
ROT_ERR = rot_x(np.deg2rad(6.0)) @ rot_y(np.deg2rad(-5.0)) @ rot_z(np.deg2rad(4.0))  # ~8 deg believed off


@pytest.fixture
def setup(rng):
    return make_setup(rng)


def _rotations(setup, q, err=np.eye(3)):
    """The base axes in the eye-in-hand and fixed cameras, believed with a rotation error ``err``."""
    R_ec = np.asarray(setup.eih.T_parent_cam)[:3, :3] @ err
    R_bf = np.asarray(setup.fixed.T_parent_cam)[:3, :3] @ err.T
    return R_ec.T @ flange_pose(q)[:3, :3].T, R_bf.T


def _centre_views(setup, q, c):
    """Per camera: the apple centre's camera-frame point [m], its true (u, v, d [mm]) and rho = f r / Z [px]."""
    T_cb = inv_T(flange_pose(q) @ setup.eih.T_parent_cam)
    T_fb = inv_T(setup.fixed.T_parent_cam)
    out = []
    for cam, T in ((setup.eih, T_cb), (setup.fixed, T_fb)):
        x = T[:3, :3] @ c + T[:3, 3]
        out.append((x, cam.project(x), 0.5 * (cam.K[0, 0] + cam.K[1, 1]) * RADIUS / x[2]))
    return out


def _features(setup, q, c, err=np.eye(3), K_hat=(None, None)):
    rots = _rotations(setup, q, err)
    out = []
    for k, ((_, y, rho), cam) in enumerate(zip(_centre_views(setup, q, c), (setup.eih, setup.fixed), strict=True)):
        out.append(apple_points(y, rho, rots[k], cam.K if K_hat[k] is None else K_hat[k]).ravel())
    return out[0], out[1]


def test_a_correctly_believed_camera_sees_the_centre_and_two_surface_points_along_the_base_axes(setup):
    q = setup.q0
    c = setup.centre
    rots = _rotations(setup, q)
    y, y_f = _features(setup, q, c)
    T_cb = inv_T(flange_pose(q) @ setup.eih.T_parent_cam)
    for got, cam, T in ((y, setup.eih, T_cb), (y_f, setup.fixed, inv_T(setup.fixed.T_parent_cam))):
        pts = np.vstack([c, c + RADIUS * APPLE_AXES[0], c + RADIUS * APPLE_AXES[1]])  # base frame
        np.testing.assert_allclose(got.reshape(3, 3), cam.project(pts @ T[:3, :3].T + T[:3, 3]), rtol=1e-11)
    assert rots[0].shape == (3, 3)


def test_the_denoted_points_project_to_the_features_under_any_belief(setup):
    """What a wrongly believed camera's features mean physically: ``denoted_points``, exactly."""
    q = setup.q0 + 0.1
    rots = _rotations(setup, q, ROT_ERR)
    K_hat = setup.eih.K.copy()
    K_hat[0, 0] *= 1.25
    K_hat[1, 1] *= 0.8
    K_hat[:2, 2] += (30.0, -20.0)
    for k, (x, y, rho) in enumerate(_centre_views(setup, q, setup.centre)):
        cam = (setup.eih, setup.fixed)[k]
        pts = denoted_points(x, RADIUS, rots[k], belief_distortion(cam.K, K_hat))
        np.testing.assert_allclose(cam.project(pts), apple_points(y, rho, rots[k], K_hat), rtol=1e-11)
        # the focal lengths and the depth scale cancel: only the rotation and, off the image plane, K's shape move
        # the points, here by at most a few mm on a 40 mm offset
        assert np.max(np.linalg.norm(pts[1:] - x - RADIUS * (rots[k] @ APPLE_AXES.T).T, axis=1)) < 0.012


def _fd_mismatch(setup, err=np.eye(3)):
    """Max over t of |Q q_dot + J y_f_dot - dy/dt| / |dy/dt| for the apple's features (true Q, J; FD of y)."""
    h, worst = 1e-6, 0.0
    for t in (0.0, 0.7, 1.9, 3.1):
        q, qp, qm = (joint_path(s, setup.q0) for s in (t, t + h, t - h))
        c, cp, cm = (setup.centre + motion_at(s, MOTION) for s in (t, t + h, t - h))
        y, y_f = _features(setup, q, c, err)
        yp, yfp = _features(setup, qp, cp, err)
        ym, yfm = _features(setup, qm, cm, err)
        ydot, yfdot = (yp - ym) / (2 * h), (yfp - yfm) / (2 * h)
        Q, J = hybrid_jacobians(setup.geom, q, y, y_f)
        pred = Q @ ((qp - qm) / (2 * h)) + J @ yfdot
        worst = max(worst, float(np.linalg.norm(pred - ydot) / np.linalg.norm(ydot)))
        assert np.linalg.matrix_rank(Q, tol=1e-6 * np.linalg.norm(Q, 2)) == 6  # the three points are not collinear
    return worst


def test_the_hybrid_model_holds_for_the_apples_features_with_the_arm_and_the_apple_moving(setup):
    """``y_dot = Q q_dot + J y_f_dot`` (spec section 2) for a swinging apple: exact when the rotations are believed
    right (the features depend on the centre only, so the apple turning on its stem changes nothing)."""
    assert _fd_mismatch(setup) < 1e-6


def test_a_wrong_belief_bends_the_model_by_a_bounded_fraction(setup):
    """With the rotations believed ~8 deg off, the eye-in-hand points turn with ``R(q) E R(q)^T`` and the two
    cameras mean points up to ~1 cm apart: the model is then approximate (measured 1.1 %, docs/features.md)."""
    m = _fd_mismatch(setup, ROT_ERR)
    assert 1e-4 < m < 0.05


# -- the extractor on synthetic frames ------------------------------------------------------------------
F = 615.0
K = np.array([[F, 0.0, 320.0], [0.0, F, 240.0], [0.0, 0.0, 1.0]])


def _apple_frame(uc: float, vc: float, z: float, r: float = RADIUS, height: float = 0.87) -> tuple[RGBDFrame, float]:
    """A shaded, squashed red apple (silhouette ``height`` as tall as wide) at centre depth ``z`` [m] on a far blue
    background; returns the frame and the true rho = f r / z."""
    h, w = 480, 640
    vv, uu = np.mgrid[0:h, 0:w] + 0.5
    rho_sil = F * r / np.sqrt(z**2 - r**2)
    s2 = ((uu - uc) / rho_sil) ** 2 + ((vv - vc) / (height * rho_sil)) ** 2
    inside = s2 <= 1.0
    rgb = np.empty((h, w, 3), np.uint8)
    rgb[:] = (140, 180, 230)
    shade = np.clip(1.0 - 0.5 * (vv - vc) / rho_sil, 0.4, 1.0)
    rgb[inside] = np.stack([200 * shade, 40 * shade, 30 * shade], -1)[inside].astype(np.uint8)
    depth = np.full((h, w), 4.0, np.float32)
    depth[inside] = (z - r * np.sqrt(np.clip(1.0 - s2, 0.0, 1.0)))[inside]
    return RGBDFrame(rgb, depth, 0.0), F * r / z


def _target(frame: RGBDFrame) -> Detection:
    red = (frame.rgb[..., 0] > 1.8 * frame.rgb[..., 1]) & (frame.rgb[..., 0] > 40)
    rows, cols = np.nonzero(red)
    box = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
    return Detection(box, 1.0, (float(cols.mean()), float(rows.mean())), float(np.median(frame.depth[red])), 0.0)


def _leaf(frame: RGBDFrame, x0: int, x1: int, y0: int, y1: int, z: float) -> RGBDFrame:
    rgb, depth = frame.rgb.copy(), frame.depth.copy()
    rgb[y0:y1, x0:x1] = (50, 120, 40)
    depth[y0:y1, x0:x1] = z
    return RGBDFrame(rgb, depth, 0.0)


def _measure(frame: RGBDFrame):
    return AppleExtractor(K).measure(frame, _target(frame))


@pytest.mark.parametrize("uc, vc, z", [(320.0, 240.0, 0.35), (400.3, 180.7, 0.55), (250.0, 300.0, 0.9)])
def test_a_whole_apple_gives_its_centre_radius_and_depth(uc, vc, z):
    frame, rho = _apple_frame(uc, vc, z)
    m = _measure(frame)
    assert m is not None
    assert abs(m.u - uc) < 0.8 and abs(m.v - vc) < 0.8  # px
    assert abs(m.rho / rho - 1.0) < 0.03
    assert abs(m.d - z) < 0.004  # m: the surface's median plus r sqrt(7/8)


def test_a_leaf_across_one_side_moves_the_centre_little():
    frame, rho = _apple_frame(320.0, 240.0, 0.4)
    x_cut = int(320 + 0.45 * rho)
    m = _measure(_leaf(frame, x_cut, 640, 0, 480, 0.3))  # the right ~30 % hidden by a nearer leaf
    assert m is not None and abs(m.u - 320.0) < 1.5 and abs(m.v - 240.0) < 1.0
    assert abs(m.rho / rho - 1.0) < 0.04  # the height still spans the apple


def test_half_hidden_from_below_the_centre_comes_from_the_top_edge():
    frame, rho = _apple_frame(300.0, 250.0, 0.45)
    m = _measure(_leaf(frame, 0, 640, 250, 480, 0.35))
    assert m is not None and abs(m.u - 300.0) < 1.0
    assert abs(m.v - 250.0) < 0.15 * rho  # the squashed apple's top edge is 0.87 rho above its centre, not rho


def test_the_image_border_cuts_the_apple_and_the_centre_stays():
    frame, _ = _apple_frame(20.0, 240.0, 0.4)  # a third of it outside the image
    m = _measure(frame)
    assert m is not None and abs(m.u - 20.0) < 2.0 and abs(m.v - 240.0) < 1.0


def test_too_little_of_the_apple_is_lost_not_guessed():
    frame, rho = _apple_frame(320.0, 240.0, 0.4)
    hidden = _leaf(frame, 0, 640, int(240 - 0.5 * rho), 480, 0.3)  # only a thin cap above
    assert _measure(hidden) is None
    ex = AppleExtractor(K)
    rows = ex.extract(hidden, _target(hidden), np.eye(3))
    assert rows.shape == (3, 3) and np.isnan(rows).all()
    whole = ex.extract(frame, _target(frame), None)  # no rotation: no features, never a guess
    assert np.isnan(whole).all()


def test_the_stereo_band_without_depth_along_the_outline_is_the_apples():
    """A stereo camera reports no depth along a depth edge (sim/stereo.py): the outline's pixels there are red and
    without depth, and the radius still spans them."""
    from harvestvs.sim.stereo import stereo_frame

    frame, rho = _apple_frame(310.0, 250.0, 0.4)
    banded = stereo_frame(frame, 0.0, 0.0, 0.0, np.random.default_rng(0))  # no noise: only the edge band
    assert (banded.depth == 0).sum() > 100
    clean, cut = _measure(frame), _measure(banded)
    assert clean is not None and cut is not None
    assert abs(cut.rho - clean.rho) < 0.3 and abs(cut.u - clean.u) < 0.3 and abs(cut.v - clean.v) < 0.3
    assert abs(cut.rho / rho - 1.0) < 0.01


def test_a_pixel_the_outline_crosses_counts_when_it_is_mostly_apple():
    """Rim pixels that mix 70 % of a shaded rim's colour with the sky's (anti-aliasing, a lens): still the apple's;
    the radius does not shrink by the ring."""
    frame, rho = _apple_frame(320.0, 240.0, 0.4)
    inside = frame.depth < 4.0
    ring = inside & ~(np.roll(inside, 1, 0) & np.roll(inside, -1, 0) & np.roll(inside, 1, 1) & np.roll(inside, -1, 1))
    rgb = frame.rgb.astype(float)
    rgb[ring] = 0.7 * np.array([90.0, 18.0, 13.0]) + 0.3 * np.array([140.0, 180.0, 230.0])
    mixed = RGBDFrame(rgb.astype(np.uint8), frame.depth, 0.0)
    a, b = _measure(frame), _measure(mixed)
    assert a is not None and b is not None and abs(b.rho - a.rho) < 0.3 and abs(b.rho / rho - 1.0) < 0.01


def test_the_apples_centre_is_the_middle_of_its_extent():
    """The truth's centre (sim/apple_mesh.py): a sphere's outline fits the middle of the mesh's extent, which five
    lobes move along x (by ~ l R) and a stem cavity deeper than the calyx's moves down."""
    from harvestvs.sim.apple_mesh import AppleShape

    plain = AppleShape(stem_dimple=0.1, calyx_dimple=0.1, lobes=0.0)
    np.testing.assert_allclose(plain.extent_centre(), 0.0, atol=2e-5)
    lobed = AppleShape(stem_dimple=0.1, calyx_dimple=0.1, lobes=0.03)
    assert lobed.extent_centre()[0] == pytest.approx(0.03 * lobed.radius, rel=0.05)
    assert abs(lobed.extent_centre()[1]) < 1e-4
    assert AppleShape(stem_dimple=0.3, calyx_dimple=0.1, lobes=0.0).extent_centre()[2] < -3e-4


# -- on rendered frames of plain apples -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def plain_scene():
    from harvestvs.sim.config import SceneConfig
    from harvestvs.sim.holding import hold_arms
    from harvestvs.sim.scene import build_orchard

    orchard = build_orchard(SceneConfig(apples_per_tree=2, seed=7), markers=False)
    data = orchard.make_data()
    hold_arms(orchard, data, duration=0.2)
    return orchard, data


def _rendered_sensor(orchard, data, believed_err=np.eye(3), detector="classical"):
    from harvestvs.camera import RGBDCamera
    from harvestvs.sim.rendered_sensor import RenderedFeatureSensor
    from harvestvs.sim.sensors import SensorConfig
    from harvestvs.trials.closed_loop import true_cameras

    eih, fixed = true_cameras(orchard, data, 1)
    T = np.asarray(eih.T_parent_cam).copy()
    T[:3, :3] = T[:3, :3] @ believed_err
    believed = (RGBDCamera(eih.intrinsics, eih.depth_scale, T), fixed)
    cfg = SensorConfig(source="rendered", detector=detector)
    assert cfg.feature_kind == "apple"  # the rendered default
    return RenderedFeatureSensor(orchard, 1, 0, cfg, np.random.default_rng(0), believed=believed)


def test_no_markers_are_drawn_unless_asked(plain_scene):
    import mujoco

    from harvestvs.sim.config import SceneConfig
    from harvestvs.sim.scene import build_orchard

    orchard, _ = plain_scene
    names = [orchard.model.geom(i).name for i in range(orchard.model.ngeom)]
    assert not any(n.endswith("_marker") for n in names)
    painted = build_orchard(SceneConfig(apples_per_tree=2, seed=7), markers=True).model
    assert sum(painted.geom(i).name.endswith("_marker") for i in range(painted.ngeom)) >= 3 * len(orchard.apples)
    assert orchard.model.nsite == painted.nsite  # the marker sites are there either way
    assert isinstance(painted, mujoco.MjModel)


def test_rendered_apple_features_match_the_true_geometry_as_it_swings_and_turns(plain_scene):
    """A plain apple's features on rendered frames against the projected source's (its true centre and radius),
    while its twig sweeps 4 cm: the apple swings on its stem and turns."""
    orchard, data = plain_scene
    sensor = _rendered_sensor(orchard, data, ROT_ERR)  # whatever the belief: both sides use the same one
    mocap = orchard.model.body(orchard.apples[0].anchor).mocapid[0]
    p0 = data.mocap_pos[mocap].copy()
    from harvestvs.sim.holding import hold_arms

    errs: list[list[float]] = [[], []]
    try:
        for k in range(10):
            data.mocap_pos[mocap] = p0 + 0.04 * np.sin(np.pi * k / 9) * np.array([1.0, 0.0, 0.5])
            hold_arms(orchard, data, duration=1 / 30)
            got = sensor.capture(data)
            true = sensor.true_projection(data)[:2]
            for c in range(2):
                assert got[c] is not None, f"camera {c} lost the apple"
                d = (got[c] - true[c]).reshape(3, 3)
                errs[c] += list(np.hypot(d[:, 0], d[:, 1]))
    finally:
        data.mocap_pos[mocap] = p0
        sensor.close()
    for c in range(2):
        e = np.asarray(errs[c])
        assert np.median(e) < 1.5 and np.percentile(e, 95) < 3.0, (c, np.median(e), np.percentile(e, 95))


def _two_apples(gap_px: float, z2: float = 0.4):
    """The target at (300, 240) and a neighbour to its right, ``gap_px`` between their silhouettes."""
    a, rho = _apple_frame(300.0, 240.0, 0.4)
    rho_sil = F * RADIUS / np.sqrt(0.4**2 - RADIUS**2)
    b, _ = _apple_frame(300.0 + 2 * rho_sil + gap_px, 240.0, z2)
    red_b = b.rgb[..., 0] > 1.8 * b.rgb[..., 1]
    rgb, depth = a.rgb.copy(), a.depth.copy()
    take = red_b & ((depth >= 3.9) | (b.depth < depth))
    rgb[take], depth[take] = b.rgb[take], b.depth[take]
    frame = RGBDFrame(rgb, depth, 0.0)
    box = lambda uc: (uc - rho_sil, 240.0 - 0.87 * rho_sil, uc + rho_sil, 240.0 + 0.87 * rho_sil)  # noqa: E731
    target = Detection(box(300.0), 1.0, (300.0, 240.0), 0.39, rho_sil)
    other = Detection(box(300.0 + 2 * rho_sil + gap_px), 1.0, (0.0, 0.0), z2 - 0.01, rho_sil)
    return frame, target, other, rho


@pytest.mark.parametrize("gap_px", [0.0, -6.0])  # touching, and overlapping by 6 px (the neighbour behind)
def test_two_apples_touching_in_the_image_are_told_apart_by_their_boxes(gap_px):
    frame, target, other, rho = _two_apples(gap_px, z2=0.41)
    m = AppleExtractor(K).measure(frame, target, [target, other])
    assert m is not None and abs(m.u - 300.0) < 2.0 and abs(m.v - 240.0) < 1.0
    assert abs(m.rho / rho - 1.0) < 0.05
    merged = Detection((target.box[0], target.box[1], other.box[2], other.box[3]), 1.0, (0.0, 0.0), 0.39, 0.0)
    assert AppleExtractor(K).measure(frame, merged, [merged]) is None  # one box over two apples: lost, not averaged


def _eih_error(orchard, data, detector="classical"):
    """The eye-in-hand features' worst point error [px] on a rendered frame (None: lost), and the apple's rho."""
    sensor = _rendered_sensor(orchard, data, detector=detector)
    try:
        y, _ = sensor.measure(data)
        true, _, _ = sensor.true_projection(data)
        rho = sensor.apple_truth.centre_views(data)[0][1]
    finally:
        sensor.close()
    if y is None or not np.all(np.isfinite(y)):
        return None, rho
    d = (y - true).reshape(3, 3)
    return float(np.max(np.hypot(d[:, 0], d[:, 1]))), rho


def _in_front(orchard, data, lateral: float, up: float, ahead: float = 0.08):
    """A world point ``ahead`` [m] in front of the target apple toward the eye-in-hand camera, shifted ``lateral`` and
    ``up`` [m] in the camera's image plane."""
    import mujoco

    from harvestvs.sim.scene import camera_pose_world

    mujoco.mj_forward(orchard.model, data)
    T = camera_pose_world(orchard, data, "right_eih_cam")
    c = data.xpos[orchard.model.body(orchard.apples[0].body).id].copy()
    toward = T[:3, 3] - c
    toward /= np.linalg.norm(toward)
    return c + ahead * toward + lateral * T[:3, 0] - up * T[:3, 1], T


@pytest.mark.parametrize("cover, tol_rho", [(0.5, 0.12), (0.0, 0.2)], ids=["a third hidden", "half hidden"])
def test_a_leaf_across_the_target_in_a_rendered_frame_moves_the_features_little_or_loses_them(
    plain_scene, cover, tol_rho
):
    """A leaf of the twin moved in front of the target (toward the eye-in-hand camera): the features stay within
    ``tol_rho`` of the apple's radius, or the apple is lost; never a large error."""
    import mujoco

    orchard, data = plain_scene
    m = orchard.model
    leaf = next(g for g in range(m.ngeom) if m.geom_matid[g] == m.material("leaf").id and m.geom_bodyid[g] == 0)
    saved = m.geom_pos[leaf].copy(), m.geom_quat[leaf].copy(), m.geom_size[leaf].copy()
    try:
        r = orchard.apples[0].shape.radius
        p, T = _in_front(orchard, data, lateral=(cover + 0.6) * r, up=0.0)
        m.geom_pos[leaf] = p
        m.geom_size[leaf] = (0.6 * r, 0.004, 1.6 * r)  # a leaf standing across the apple's side
        R = T[:3, :3] @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, R.ravel())
        m.geom_quat[leaf] = q
        mujoco.mj_forward(m, data)
        err, rho = _eih_error(orchard, data)
        assert err is None or err < tol_rho * rho + 1.5, (err, rho)
        assert err is not None or cover < 0.3  # a third hidden is still measured
    finally:
        m.geom_pos[leaf], m.geom_quat[leaf], m.geom_size[leaf] = saved
        mujoco.mj_forward(m, data)


@pytest.mark.parametrize("detector", ["classical", "yolo"])
def test_a_neighbour_touching_the_target_in_a_rendered_frame_is_told_apart_or_lost(plain_scene, detector):
    """Another apple swung in beside the target, touching it in the eye-in-hand image and partly in front: the
    features stay within a fifth of the apple's radius, or the apple is lost (the classical detector merges the two
    into one box; the apple's size jumps, so the frame is rejected), never averaged."""

    from harvestvs.sim.holding import hold_arms

    orchard, data = plain_scene
    m = orchard.model
    other = orchard.apples[1]
    mocap = m.body(other.anchor).mocapid[0]
    saved = data.mocap_pos[mocap].copy()
    try:
        sensor = _rendered_sensor(orchard, data, detector=detector)
        true = sensor.true_projection(data)[0]
        y, _ = sensor.measure(data)  # the target alone: measured
        assert y is not None and np.max(np.abs(y - true)[[0, 1, 3, 4, 6, 7]]) < 3.0
        r0, r1 = orchard.apples[0].shape.radius, other.shape.radius
        p, _ = _in_front(orchard, data, lateral=r0 + r1 + 0.002, up=0.0, ahead=0.0)
        anchor_off = data.xpos[m.body(other.anchor).id] - data.xpos[m.body(other.body).id]
        data.mocap_pos[mocap] = p + anchor_off  # the neighbour swings in: beside the target and partly before it
        hold_arms(orchard, data, duration=0.3)
        y, _ = sensor.measure(data)
        true = sensor.true_projection(data)[0]
        sensor.close()
        rho = sensor.apple_truth.centre_views(data)[0][1]
        err = None if y is None else float(np.max(np.hypot(*(y - true).reshape(3, 3)[:, :2].T)))
        assert err is None or err < 0.2 * rho, (err, rho)  # partly hidden by it: a fifth of its radius at most
    finally:
        data.mocap_pos[mocap] = saved
        hold_arms(orchard, data, duration=0.3)
