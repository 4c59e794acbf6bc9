"""Labelled RGB-D images of the orchard for training and evaluating apple detectors (domain-randomized).

Each scene draws a layout seed, apple size, leaf and branch density, the right arm's approach distance
(0.3-0.6 m: the eye-in-hand band), light intensity, exposure and colour noise; it gives three views:
the right and left eye-in-hand cameras and the fixed camera (0.6-1.2 m). Labels come from the
segmentation: an apple's box is that of its visible pixels (markers included); its occlusion is the
hidden fraction of the silhouette a sphere of its radius would have at its depth; an apple with fewer
than ``MIN_VISIBLE_PX`` visible pixels, or cut by the image border, is *ignored* (neither a miss nor a
false positive).

Held out by construction: ``split="test"`` scenes use seeds from ``TEST_SEED_BASE`` on (training uses
seeds below it), light and exposure from bands training never draws, and denser branches.

``split="orchard"``: the same held-out scenes made to look more like a real row (:func:`orchard_look`, on the
image with the segmentation): bicolour and partly green skins, specular highlights of wet fruit, a blurred
background (depth of field), backlight and shade. The twin's apples are otherwise all one red.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Literal

import mujoco
import numpy as np

from harvestvs.camera import Intrinsics
from harvestvs.perception.evaluate import Truth
from harvestvs.perception.frames import RGBDFrame
from harvestvs.sim.config import SceneConfig, eih_cam
from harvestvs.sim.render import Renderer
from harvestvs.sim.scene import FIXED_CAM, Orchard, build_orchard, camera_pose_world
from harvestvs.sim.stereo import stereo_frame
from harvestvs.transforms import inv_T

Split = Literal["train", "test", "orchard"]
TEST_SEED_BASE = 1_000_000
MIN_VISIBLE_PX = 30
VIEWS = (eih_cam(1), eih_cam(0), FIXED_CAM)
"""The cameras each dataset scene is rendered from."""
_LIGHT = {"train": ((0.55, 0.8), (1.0, 1.25)), "test": ((0.8, 1.0), (1.25, 1.45))}
_EXPOSURE = {"train": ((0.8, 0.95), (1.05, 1.2)), "test": ((0.95, 1.05), (1.2, 1.3))}
_BRANCHES = {"train": (3, 7), "test": (7, 10)}


@dataclass(frozen=True)
class Sample:
    """One labelled view: the frame (as the stereo camera delivers it), its truths and the camera's intrinsics."""

    frame: RGBDFrame
    truths: list[Truth]
    intrinsics: Intrinsics
    scene_seed: int


def _two_band(rng: np.random.Generator, bands: tuple[tuple[float, float], ...]) -> float:
    lo, hi = bands[int(rng.integers(len(bands)))]
    return float(rng.uniform(lo, hi))


def samples(
    split: Split,
    n_scenes: int,
    seed: int = 0,
    depth_noise: float = 4.18,
    markers: bool = True,
    orchard_look_train: bool = False,
) -> Iterator[Sample]:
    """``3 * n_scenes`` labelled views of ``split`` (see the module docstring); deterministic in ``seed``.
    ``markers``: paint the feature markers on the apples (False: plain apples). ``orchard_look_train``: training
    views get :func:`orchard_look` too (a detector for a real row; the shipped model was trained without it)."""
    if split not in ("train", "test", "orchard"):
        raise ValueError(f"split must be train, test or orchard, got {split!r}")
    rng = np.random.default_rng([seed, 0 if split == "train" else 1])
    look = np.random.default_rng([seed, 2]) if split == "orchard" or (split == "train" and orchard_look_train) else None
    scenes: Split = "test" if split == "orchard" else split  # the orchard split: the held-out scenes, another look
    for k in range(n_scenes):
        scene_seed = (TEST_SEED_BASE if scenes == "test" else 0) + seed * 10_000 + k
        if split == "train" and scene_seed >= TEST_SEED_BASE:
            raise ValueError(f"training seed {seed} reaches the held-out seeds")
        base = SceneConfig(
            seed=scene_seed,
            apples_per_tree=int(rng.integers(3, 9)),
            branches_per_tree=int(rng.integers(*_BRANCHES[scenes])),
            apple_radius=float(rng.uniform(0.032, 0.045)),
        )
        for _ in range(10):  # some distances put the arm's IK out of reach: draw another
            try:
                orchard = build_orchard(replace(base, approach_distance=float(rng.uniform(0.3, 0.6))), markers)
                break
            except ValueError:
                continue
        else:
            raise RuntimeError(f"scene seed {scene_seed}: no approach distance in 0.3-0.6 m the arms can reach")
        yield from _scene_views(orchard, scenes, rng, depth_noise, look)


def _scene_views(
    orchard: Orchard, split: Split, rng: np.random.Generator, depth_noise: float, look: np.random.Generator | None
) -> Iterator[Sample]:
    m = orchard.model
    data = orchard.make_data()
    light = _two_band(rng, _LIGHT[split])
    m.light_diffuse[:] *= light
    m.vis.headlight.diffuse[:] = np.asarray(m.vis.headlight.diffuse) * light
    mujoco.mj_forward(m, data)
    apple_geoms = {
        a.index: {g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(a.body).id} for a in orchard.apples
    }
    with Renderer(m) as renderer:
        for view in VIEWS:
            clean = renderer.render(data, view, depth=True, segmentation=True)
            exposure = _two_band(rng, _EXPOSURE[split])
            rgb = np.clip(clean.rgb.astype(np.float32) * exposure, 0, 255).astype(np.uint8)
            assert clean.seg is not None
            if look is not None:
                masks = [
                    (clean.seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(clean.seg[..., 0], list(g))
                    for g in apple_geoms.values()
                ]
                rgb = orchard_look(rgb, clean.depth, masks, look)
            frame = stereo_frame(
                RGBDFrame(rgb, clean.depth, clean.seg, 0.0, view), depth_noise, 0.01, float(rng.uniform(1, 4)), rng
            )
            intr = orchard.camera(view).model.intrinsics
            T_cam_w = inv_T(camera_pose_world(orchard, data, view))
            truths = []
            assert clean.seg is not None
            ids = clean.seg[..., 0]
            is_geom = clean.seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
            for a in orchard.apples:
                bid = m.body(a.body).id
                mid = data.xpos[bid] + data.xmat[bid].reshape(3, 3) @ a.shape.extent_centre()
                centre = T_cam_w[:3, :3] @ mid + T_cam_w[:3, 3]
                if centre[2] <= 0.05:
                    continue
                mask = is_geom & np.isin(ids, list(apple_geoms[a.index]))
                n = int(mask.sum())
                if n == 0:
                    continue
                ys, xs = np.nonzero(mask)
                box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
                r_px = 0.5 * (intr.fu + intr.fv) * a.shape.radius / centre[2]
                full = np.pi * r_px**2 * a.shape.height_ratio
                cut = box[0] <= 0 or box[1] <= 0 or box[2] >= intr.width or box[3] >= intr.height
                occ = float(np.clip(1 - n / full, 0, 1))
                truths.append(Truth(box, centre, occ, ignore=n < MIN_VISIBLE_PX or cut, radius=a.shape.radius))
            yield Sample(frame, truths, intr, orchard.config.layout_seed)


LOOK = {"bicolour": 0.45, "green": 0.2, "wet": 0.4, "blur": 0.6, "backlight": 0.3, "shade": 0.4}
"""Probabilities of each part of :func:`orchard_look`: per apple (bicolour or green skin, a specular highlight), per
view (a blurred background, backlight, patches of shade)."""


def orchard_look(rgb: np.ndarray, depth: np.ndarray, apples: list[np.ndarray], rng: np.random.Generator) -> np.ndarray:
    """The rendered view ``rgb`` (H, W, 3) made to look like a real row, given each apple's pixel mask ``apples``:

    - **skin** (per apple): bicolour, a red blush fading into yellow-green across the apple along a random direction
      (``LOOK["bicolour"]``), or a mostly green skin (``"green"``), else the render's red;
    - **wet** (per apple): a specular highlight, a white Gaussian spot 0.1-0.2 of the apple's radius in its upper half;
    - **blur** (per view): the background farther than 0.5 m behind the nearest apple (or without depth) blurred by a
      7-15 px box, as a lens focused on the fruit;
    - **backlight** (per view): the background brightened 1.3-1.7x and the foreground darkened to 0.5-0.7x;
    - **shade** (per view): 1-3 dark soft ellipses (0.4-0.7x) across the image.
    """
    from scipy.ndimage import uniform_filter

    out = rgb.astype(np.float32)
    h, w = depth.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    fg = np.zeros((h, w), bool)
    for mask in apples:
        if not mask.any():
            continue
        fg |= mask
        ys, xs = np.nonzero(mask)
        cy, cx = float(ys.mean()), float(xs.mean())
        r = max(0.5 * max(np.ptp(xs) + 1, np.ptp(ys) + 1), 2.0)
        lum = out[mask].max(axis=1, keepdims=True) / 255.0  # the render's shading
        kind = rng.random()
        if kind < LOOK["bicolour"]:
            th = rng.uniform(0, 2 * np.pi)
            s = ((xs - cx) * np.cos(th) + (ys - cy) * np.sin(th)) / r  # -1..1 across the apple
            blush = np.clip(0.5 + 0.5 * s + rng.uniform(-0.3, 0.3), 0, 1)[:, None]
            red, yellow = np.array([210.0, 35.0, 30.0]), np.array([190.0, 185.0, 60.0])
            out[mask] = lum * (blush * red + (1 - blush) * yellow)
        elif kind < LOOK["bicolour"] + LOOK["green"]:
            green = np.array([rng.uniform(110, 160), rng.uniform(170, 200), rng.uniform(40, 70)])
            out[mask] = lum * green
        if rng.random() < LOOK["wet"]:
            sx, sy = cx + rng.uniform(-0.4, 0.4) * r, cy - rng.uniform(0.2, 0.6) * r
            sig = rng.uniform(0.1, 0.2) * r
            spot = np.exp(-((xs - sx) ** 2 + (ys - sy) ** 2) / (2 * sig**2))[:, None]
            out[mask] = out[mask] * (1 - spot) + 255.0 * spot
    z_near = float(np.percentile(depth[fg & (depth > 0)], 5)) if np.any(fg & (depth > 0)) else 1.0
    far = ~fg & ((depth <= 0) | (depth > z_near + 0.5))
    if rng.random() < LOOK["blur"]:
        k = int(rng.integers(7, 16))
        blurred = np.stack([uniform_filter(out[..., c], size=k, mode="nearest") for c in range(3)], axis=-1)
        out[far] = blurred[far]
    if rng.random() < LOOK["backlight"]:
        out[far] *= rng.uniform(1.3, 1.7)
        out[~far] *= rng.uniform(0.5, 0.7)
    if rng.random() < LOOK["shade"]:
        for _ in range(int(rng.integers(1, 4))):
            cx, cy = rng.uniform(0, w), rng.uniform(0, h)
            ax, ay = rng.uniform(0.1, 0.4) * w, rng.uniform(0.1, 0.4) * h
            e = np.exp(-(((uu - cx) / ax) ** 2 + ((vv - cy) / ay) ** 2))
            out *= (1 - (1 - rng.uniform(0.4, 0.7)) * e)[..., None]
    return np.clip(out, 0, 255).astype(np.uint8)
