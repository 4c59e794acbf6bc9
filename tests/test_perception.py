"""Perception on synthetic images with known answers: components, colour masks, the classical detector,
marker extraction, target tracking, and the stereo corruption of rendered frames."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.camera import Intrinsics
from harvestvs.perception import (
    MARKERS,
    ClassicalDetector,
    Detection,
    FeaturePipeline,
    MarkerExtractor,
    RGBDFrame,
    TargetTracker,
)
from harvestvs.perception._kernels import colour_mask, components, red_mask
from harvestvs.perception.detection import box_iou, centre_from_surface
from harvestvs.perception.evaluate import ImageResult, Truth, average_precision, by_band, evaluate
from harvestvs.perception.tracking import constellation_support
from harvestvs.sim.stereo import stereo_frame

W, H = 320, 240
GREEN = (60, 110, 40)
RED = (200, 30, 20)
K = Intrinsics(fu=300.0, fv=300.0, u0=W / 2, v0=H / 2, width=W, height=H)


def _scene(apples, markers=(), background_depth=3.0):
    """A frame with sphere apples ``(u, v, z_centre [m], r [m])`` and disk markers ``(k, u, v, r_px, z)``."""
    rgb = np.empty((H, W, 3), np.uint8)
    rgb[:] = GREEN
    depth = np.full((H, W), background_depth, np.float32)
    vv, uu = np.mgrid[0:H, 0:W] + 0.5
    for u, v, z, r in apples:
        r_px = K.fu * r / z
        rho2 = ((uu - u) ** 2 + (vv - v) ** 2) * (z / K.fu) ** 2
        inside = rho2 < r**2
        surf = z - np.sqrt(np.clip(r**2 - rho2, 0, None))
        closer = inside & (surf < depth)
        rgb[closer] = RED
        depth[closer] = surf[closer]
        assert r_px > 3
    for k, u, v, r_px, z in markers:
        disk = (uu - u) ** 2 + (vv - v) ** 2 < r_px**2
        rgb[disk] = (255 * np.array(MARKERS[k].rgb)).astype(np.uint8)
        depth[disk] = z
    return RGBDFrame(rgb, depth, t=0.0, camera="synthetic")


def test_components_match_a_flood_fill_reference():
    rng = np.random.default_rng(1)
    mask = (rng.random((60, 80)) < 0.45).astype(np.uint8)
    labels, stats = components(mask)
    # reference: breadth-first flood fill
    seen = np.zeros(mask.shape, bool)
    areas = []
    for i, j in zip(*np.nonzero(mask), strict=True):
        if seen[i, j]:
            continue
        stack, n = [(i, j)], 0
        seen[i, j] = True
        while stack:
            a, b = stack.pop()
            n += 1
            for c, d in ((a + 1, b), (a - 1, b), (a, b + 1), (a, b - 1)):
                if 0 <= c < 60 and 0 <= d < 80 and mask[c, d] and not seen[c, d]:
                    seen[c, d] = True
                    stack.append((c, d))
        areas.append(n)
    assert sorted(stats[:, 0].astype(int)) == sorted(areas)
    assert labels.max() == len(areas)
    for k in range(len(stats)):
        ys, xs = np.nonzero(labels == k + 1)
        assert stats[k, 0] == len(xs)
        assert (stats[k, 1], stats[k, 2], stats[k, 3], stats[k, 4]) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        assert stats[k, 5] == pytest.approx(np.sum(xs + 0.5))


def test_colour_masks_separate_apple_markers_grass_and_sky():
    px = np.array(
        [[RED, GREEN, (255, 219, 0), (0, 217, 255), (230, 0, 230), (180, 200, 240), (70, 100, 40), (250, 150, 110)]],
        np.uint8,
    )
    assert red_mask(px, 1.8, 40)[0].tolist() == [1, 0, 0, 0, 0, 0, 0, 0]
    ex = MarkerExtractor()
    got = [colour_mask(px, ex._high[k], ex.v_min, ex.hi, ex.lo)[0].tolist() for k in range(3)]
    assert got == [[0, 0, 1, 0, 0, 0, 0, 0], [0, 0, 0, 1, 0, 0, 0, 0], [0, 0, 0, 0, 1, 0, 0, 0]]


def test_detector_finds_each_apple_with_its_centre():
    apples = [(100.0, 120.0, 0.6, 0.04), (230.0, 90.0, 0.9, 0.035)]
    dets = ClassicalDetector(K).detect(_scene(apples))
    assert len(dets) == 2
    for u, v, z, r in apples:
        d = min(dets, key=lambda d: np.hypot(d.centroid[0] - u, d.centroid[1] - v))
        assert np.hypot(d.centroid[0] - u, d.centroid[1] - v) < 0.05
        r_px = K.fu * r / z
        assert d.box[0] == pytest.approx(u - r_px, abs=1.0) and d.box[3] == pytest.approx(v + r_px, abs=1.0)
        assert d.radius_px == pytest.approx(r_px, abs=1.0)
        assert d.depth == pytest.approx(z, abs=2e-3)  # median surface + r / sqrt(2)
        assert d.centre is not None
        assert np.allclose(d.centre, [(u - K.u0) * z / K.fu, (v - K.v0) * z / K.fv, z], atol=3e-3)
        assert d.score > 0.9


def test_centre_from_surface_is_exact_for_a_sphere():
    r, z = 0.04, 0.7
    rho2 = np.random.default_rng(0).uniform(0, r**2, 200_001)  # uniform over the projected disk
    assert centre_from_surface(float(np.median(z - np.sqrt(r**2 - rho2))), r) == pytest.approx(z, abs=1e-4)


def test_a_leaf_across_an_apple_does_not_split_it():
    frame = _scene([(160.0, 120.0, 0.5, 0.04)])
    frame.rgb[:, 157:161] = GREEN  # a thin stem-coloured band at the apple's depth
    dets = ClassicalDetector().detect(frame)
    assert len(dets) == 1
    assert dets[0].centroid[0] == pytest.approx(160.0, abs=0.5)


def test_detector_without_depth_reports_nan_depth_not_a_guess():
    frame = _scene([(160.0, 120.0, 0.5, 0.04)])
    frame.depth[:] = 0.0
    (d,) = ClassicalDetector(K).detect(frame)
    assert np.isnan(d.depth) and d.centre is None


def test_markers_are_found_at_their_centroids_and_depths():
    z = 0.5
    pts = [(0, 150.3, 112.7), (1, 168.6, 130.2), (2, 171.1, 108.9)]
    frame = _scene([(160.0, 120.0, z, 0.04)], [(k, u, v, 3.0, z - 0.03) for k, u, v in pts])
    (det,) = ClassicalDetector().detect(frame)
    m = MarkerExtractor().extract(frame, det)
    for k, u, v in pts:
        # an aliased 3 px disk: its pixel centroid is within a quarter pixel of the true centre
        assert m[k, 0] == pytest.approx(u, abs=0.25) and m[k, 1] == pytest.approx(v, abs=0.25)
        assert m[k, 2] == pytest.approx(z - 0.03 + MARKERS[k].radius_m / np.sqrt(2), abs=1e-6)


def test_a_hidden_marker_is_reported_lost_and_no_features_are_given():
    z = 0.5
    frame = _scene([(160.0, 120.0, z, 0.04)], [(0, 150.0, 112.0, 3.0, z - 0.03), (2, 171.0, 109.0, 3.0, z - 0.03)])
    res = FeaturePipeline(ClassicalDetector()).process(frame, hint_uv=(160.0, 120.0))
    assert res.target is not None
    assert res.lost == (False, True, False)
    assert res.features is None


def test_a_marker_coloured_blob_behind_the_apple_is_not_taken():
    z = 0.5
    frame = _scene([(160.0, 120.0, z, 0.04)], [(0, 135.0, 120.0, 5.0, 2.5)])  # big yellow far behind, in the box margin
    (det,) = ClassicalDetector().detect(frame)
    assert np.isnan(MarkerExtractor().extract(frame, det)[0]).all()


def _det(u, v, depth=0.6, size=30.0):
    return Detection((u - size / 2, v - size / 2, u + size / 2, v + size / 2), 1.0, (u, v), depth, size / 2)


def test_tracker_keeps_the_target_among_neighbours_and_reports_it_lost():
    tr = TargetTracker()
    assert tr.acquire([_det(100, 100), _det(150, 100)], (104, 98)).centroid == (100, 100)
    for k in range(1, 10):  # target moves +8 px/frame toward the neighbour's old place; neighbour static
        t = k / 30
        got = tr.update([_det(150, 100), _det(100 + 8 * k, 100)], t)
        assert got is not None and got.centroid == (100 + 8 * k, 100)
    assert tr.vel[0] == pytest.approx(240, rel=0.1)  # px/s
    # the target vanishes: the neighbour 50 px from the prediction is not taken
    assert tr.update([_det(230, 100)], 10 / 30) is None
    assert tr.missed == 1
    # it reappears where the velocity says
    assert tr.update([_det(230, 100), _det(188, 101)], 11 / 30).centroid == (188, 101)


def test_the_constellation_picks_the_target_over_a_neighbour_nearer_the_hint():
    """Harvest seed 0, fruit 10: a hint 157 px off (the fixed camera's calibration) with a neighbour 100 px from
    it. The planner's prediction of the neighbour, shifted like the target's, lands on the neighbour only when
    the target is taken."""
    target, neighbour = _det(428, 72, size=140), _det(263, 310, size=100)
    hint, around = (309.0, 216.0), [(309.0 - 165.0, 216.0 + 238.0)]  # the neighbour predicted with the same error
    assert TargetTracker().acquire([target, neighbour], hint, radius_px=150.0).centroid == (263, 310)  # nearest
    got = TargetTracker().acquire([target, neighbour], hint, radius_px=150.0, neighbours=around)
    assert got is not None and got.centroid == (428, 72)
    assert constellation_support(target, np.array(hint), around, [target, neighbour]) == 1
    assert constellation_support(neighbour, np.array(hint), around, [target, neighbour]) == 0
    # nothing to tell them apart (the neighbour's prediction lands on nothing): the nearest, as before
    lone = TargetTracker().acquire([target, neighbour], hint, radius_px=150.0, neighbours=[(900.0, 900.0)])
    assert lone is not None and lone.centroid == (263, 310)
    # the constellation never reaches past the hint's radius
    assert TargetTracker().acquire([_det(600, 400)], hint, radius_px=150.0, neighbours=around) is None


def test_tracker_rejects_a_detection_at_another_depth():
    tr = TargetTracker()
    tr.acquire([_det(100, 100, depth=0.6)], (100, 100))
    assert tr.update([_det(102, 100, depth=1.2)], 1 / 30) is None


def test_stereo_noise_follows_the_depth_formula_and_blocks():
    z = 0.8
    frame = RGBDFrame(np.full((240, 320, 3), 100, np.uint8), np.full((240, 320), z, np.float32))
    out = stereo_frame(frame, depth_coeff_mm=4.0, holes=0.0, image_noise=3.0, rng=np.random.default_rng(0), block=4)
    err = (out.depth - z) * 1000
    assert np.std(err) == pytest.approx(4.0 * z**2, rel=0.05)
    assert np.array_equal(err[0:4, 0:4], np.full((4, 4), err[0, 0]))  # one draw per block
    assert np.std(out.rgb.astype(float) - 100) == pytest.approx(3.0, rel=0.05)
    holes = stereo_frame(frame, 0.0, 0.2, 0.0, np.random.default_rng(1))
    assert np.mean(holes.depth == 0) == pytest.approx(0.2, abs=0.02)


def test_depth_edges_are_holes():
    depth = np.full((20, 20), 2.0, np.float32)
    depth[5:15, 5:15] = 0.5
    out = stereo_frame(RGBDFrame(np.zeros((20, 20, 3), np.uint8), depth), 0.0, 0.0, 0.0, np.random.default_rng(0))
    edge = np.zeros((20, 20), bool)
    edge[4:16, 4:16] = True
    edge[6:14, 6:14] = False  # the one-pixel bands on both sides of the jump
    for c in ((4, 4), (15, 15), (4, 15), (15, 4)):
        edge[c] = False  # corners touch the square only diagonally
    assert np.array_equal(out.depth == 0, edge)
    assert np.all(out.depth[~edge] == depth[~edge])


def test_box_iou():
    assert box_iou([[0, 0, 2, 2]], [[1, 1, 3, 3], [0, 0, 2, 2], [5, 5, 6, 6]]).tolist() == [[1 / 7, 1.0, 0.0]]


def test_frame_rejects_mismatched_buffers():
    with pytest.raises(ValueError, match="depth"):
        RGBDFrame(np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5), np.float32))
    with pytest.raises(ValueError, match="uint8"):
        RGBDFrame(np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.float32))  # type: ignore[arg-type]


def _truth(box, z=0.8, occ=0.0, ignore=False):
    return Truth(box, np.array([0.0, 0.0, z]), occ, ignore)


def _d(box, score, depth=0.8):
    return Detection(box, score, ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2), depth, 10.0)


def test_average_precision_of_known_rankings():
    assert average_precision([(0.9, True), (0.8, True)], 2)[0] == pytest.approx(1.0)
    assert average_precision([(0.9, True)], 2)[0] == pytest.approx(51 / 101)  # recall 0.5 at precision 1
    # a false positive ranked first halves the precision at every recall
    assert average_precision([(0.9, False), (0.8, True), (0.7, True)], 2)[0] == pytest.approx(2 / 3)
    assert np.isnan(average_precision([], 0)[0])


def test_evaluate_counts_hits_misses_false_positives_and_ignores():
    a, b, c = (0, 0, 10, 10), (20, 20, 30, 30), (50, 50, 60, 60)
    img = ImageResult(
        [_d(a, 0.9), _d((1, 0, 11, 10), 0.8), _d(c, 0.7)],  # a hit, a duplicate (FP), a hit on an ignored truth
        [_truth(a), _truth(b), _truth(c, ignore=True)],
    )
    m = evaluate([img])
    assert m.n_truths == 2
    assert m.recall == pytest.approx(0.5) and m.precision == pytest.approx(0.5)
    assert m.iou_mean == pytest.approx(1.0)
    assert m.map50 == pytest.approx(51 / 101 * 1.0)


def test_evaluate_per_distance_band_keeps_each_truth_in_its_band():
    near, far = (0, 0, 10, 10), (20, 20, 30, 30)
    img = ImageResult([_d(near, 0.9, 0.4)], [_truth(near, z=0.4), _truth(far, z=0.9)])
    bands = by_band([img])
    assert bands["eye_in_hand_0.3-0.6m"].recall == 1.0
    assert bands["fixed_0.6-1.2m"].recall == 0.0


def test_tracker_gate_stops_growing():
    tr = TargetTracker(gate_px=20.0, gate_growth_px=10.0)
    tr.acquire([_det(100, 100, size=20.0)], (100, 100))
    for k in range(1, 40):
        assert tr.update([], k / 30) is None
    # 20 + 10 + 10 * 15 = 180 px at most: a detection 300 px away is never taken
    assert tr.update([_det(400, 100, size=20.0)], 41 / 30) is None
    assert tr.update([_det(270, 100, size=20.0)], 42 / 30) is not None
