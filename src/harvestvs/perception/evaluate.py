"""Detector metrics against ground-truth boxes, COCO-style: AP at IoU 0.5 and 0.5:0.95, precision, recall,
IoU, 3-D centre error; per distance band and occlusion level.

Matching (per image, per IoU threshold): detections in descending score take the unmatched ground
truth of highest IoU at or above the threshold; a detection left over (a duplicate, or nothing there)
is a false positive unless it overlaps an *ignored* truth (too small or cut off to label) by the threshold. AP is the area under the
precision envelope sampled at 101 recall points (COCO's definition).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from harvestvs.perception.detection import Detection, box_iou
from harvestvs.transforms import Array

IOU_THRESHOLDS = np.round(np.arange(0.5, 0.96, 0.05), 2)
SCORE_THRESHOLD = 0.5
"""Operating point of ``precision``, ``recall``, ``iou_mean`` and ``centre_error_mm_median``."""


@dataclass(frozen=True)
class Truth:
    """One labelled apple: ``box`` (x0, y0, x1, y1) [px] of its visible pixels, ``centre`` (3,) [m] in the
    camera's optical frame, ``occlusion`` in [0, 1] (hidden fraction of its silhouette), ``ignore``: too
    small or cut off to count either way."""

    box: tuple[float, float, float, float]
    centre: Array
    occlusion: float
    ignore: bool = False
    radius: float = float("nan")
    """The apple's equatorial radius [m] (NaN where not known)."""

    @property
    def distance(self) -> float:
        """Depth [m] of the apple's centre."""
        return float(self.centre[2])


@dataclass
class ImageResult:
    """The detections and truths of one image."""

    detections: list[Detection]
    truths: list[Truth]
    camera: str = ""


def _match(
    img: ImageResult, thr: float, keep: Callable[[Truth], bool]
) -> tuple[list[tuple[float, bool]], int, list[tuple[Detection, Truth, float]]]:
    """(score, is_tp) per counted detection, the number of counted truths, and the TP pairs with IoU."""
    dets = sorted(img.detections, key=lambda d: -d.score)
    gts = img.truths
    counted = [not g.ignore and keep(g) for g in gts]
    iou = box_iou(np.array([d.box for d in dets]).reshape(-1, 4), np.array([g.box for g in gts]).reshape(-1, 4))
    taken = np.zeros(len(gts), bool)
    out: list[tuple[float, bool]] = []
    pairs: list[tuple[Detection, Truth, float]] = []
    for i, d in enumerate(dets):
        j_best, best = -1, thr
        for j in range(len(gts)):
            if not taken[j] and iou[i, j] >= best:
                j_best, best = j, iou[i, j]
        if j_best >= 0:
            taken[j_best] = True
            if counted[j_best]:
                out.append((d.score, True))
                pairs.append((d, gts[j_best], float(iou[i, j_best])))
            continue  # matched an ignored or not-counted truth: neither TP nor FP
        # unmatched (a duplicate, or nothing there): a false positive unless it overlaps a truth that does not
        # count (ignored, or outside the subset), and only in the subset its own depth puts it in
        shadowed = any(iou[i, j] >= thr and not counted[j] for j in range(len(gts)))
        if not shadowed and _det_in_subset(d, keep):
            out.append((d.score, False))
    return out, int(sum(counted)), pairs


UNKNOWN_DEPTH_M = 0.8
"""Depth [m] a false positive without valid depth is counted at (the fixed-camera band)."""


def _det_in_subset(d: Detection, keep: Callable[[Truth], bool]) -> bool:
    """Whether an unmatched detection counts in the subset ``keep`` selects, placed at its own depth."""
    z = d.depth if np.isfinite(d.depth) else UNKNOWN_DEPTH_M
    probe = Truth(d.box, np.array([0.0, 0.0, z]), 0.0)
    return keep(probe)


def average_precision(scored: list[tuple[float, bool]], n_truth: int) -> tuple[float, Array, Array]:
    """COCO AP (101-point) from (score, is_tp) pairs; also the precision and recall curves."""
    if n_truth == 0:
        return float("nan"), np.zeros(0), np.zeros(0)
    if not scored:
        return 0.0, np.zeros(0), np.zeros(0)
    s = sorted(scored, key=lambda x: -x[0])
    tp = np.cumsum([x[1] for x in s])
    fp = np.cumsum([not x[1] for x in s])
    recall = tp / n_truth
    precision = tp / np.maximum(tp + fp, 1)
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    pts = np.linspace(0, 1, 101)
    idx = np.searchsorted(recall, pts, side="left")
    ap = float(np.mean(np.where(idx < len(envelope), envelope[np.minimum(idx, len(envelope) - 1)], 0.0)))
    return ap, precision, recall


@dataclass
class DetectorMetrics:
    """The headline metrics (``metrics.json``); see :func:`evaluate`."""

    map50: float
    map50_95: float
    precision: float
    recall: float
    iou_mean: float
    centre_error_mm_median: float
    n_images: int
    n_truths: int
    pr_curve: dict[str, list[float]] = field(default_factory=dict)


def evaluate(images: Sequence[ImageResult], keep: Callable[[Truth], bool] = lambda g: True) -> DetectorMetrics:
    """Metrics over ``images`` for the truths ``keep`` selects (a distance band, an occlusion level)."""
    aps = []
    for thr in IOU_THRESHOLDS:
        scored: list[tuple[float, bool]] = []
        n = 0
        for img in images:
            s, k, _ = _match(img, float(thr), keep)
            scored += s
            n += k
        ap, prec, rec = average_precision(scored, n)
        aps.append(ap)
        if thr == 0.5:
            curve = {"precision": prec.tolist(), "recall": rec.tolist()}
            at = [x for x in scored if x[0] >= SCORE_THRESHOLD]
            n_tp = sum(x[1] for x in at)
            precision = n_tp / len(at) if at else float("nan")
            recall = n_tp / n if n else float("nan")
            pairs = [p for img in images for p in _match(img, 0.5, keep)[2] if p[0].score >= SCORE_THRESHOLD]
            ious = [p[2] for p in pairs]
            errs = [1000 * float(np.linalg.norm(d.centre - g.centre)) for d, g, _ in pairs if d.centre is not None]
            n50 = n
    return DetectorMetrics(
        map50=aps[0],
        map50_95=float(np.mean(aps)),
        precision=float(precision),
        recall=float(recall),
        iou_mean=float(np.mean(ious)) if ious else float("nan"),
        centre_error_mm_median=float(np.median(errs)) if errs else float("nan"),
        n_images=len(images),
        n_truths=n50,
        pr_curve=curve,
    )


DISTANCE_BANDS = {"eye_in_hand_0.3-0.6m": (0.3, 0.6), "fixed_0.6-1.2m": (0.6, 1.2)}
OCCLUSION_LEVELS = {"visible_<25%": (0.0, 0.25), "partly_25-50%": (0.25, 0.5), "heavily_>=50%": (0.5, 1.01)}


def _within(attr: str, lo: float, hi: float) -> Callable[[Truth], bool]:
    return lambda g: lo <= getattr(g, attr) < hi


def by_band(images: Sequence[ImageResult]) -> dict[str, DetectorMetrics]:
    """:func:`evaluate` per distance band of the apple's centre."""
    return {k: evaluate(images, _within("distance", lo, hi)) for k, (lo, hi) in DISTANCE_BANDS.items()}


def by_occlusion(images: Sequence[ImageResult]) -> dict[str, DetectorMetrics]:
    """:func:`evaluate` per occlusion level (a false positive has no occlusion level: precision is overall)."""
    return {k: evaluate(images, _within("occlusion", lo, hi)) for k, (lo, hi) in OCCLUSION_LEVELS.items()}
