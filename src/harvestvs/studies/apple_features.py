"""The apple's own features against the true geometry on rendered frames (docs/features.md, issue 30).

    python -m harvestvs.studies.apple_features [--scenes 20] [--detector yolo] [--out docs/features.md]

Held-out dataset scenes (:func:`harvestvs.sim.dataset.samples`, ``split="test"``: seeds, light, exposure and branch
density the detector never saw), plain apples, RealSense-class stereo noise. In every view, each labelled apple
that a detection matches (IoU >= 0.5) is measured by :class:`~harvestvs.perception.apple.AppleExtractor` with the
view's other detections, against its true centre (projected) and ``rho = f r / Z``. Reported per camera (the
eye-in-hand views, 0.3-0.6 m; the fixed camera, 0.6-1.2 m) and occlusion level (the hidden fraction of its
silhouette): the error of the centre [px], of ``rho`` [px], of the centre's depth [mm], and of the worst of the
three feature points [px] (the base axes as a camera looking along the row sees them), median and 95th
percentile, and how many of the matched apples were lost (no measurement).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from harvestvs.perception.apple import AppleExtractor, apple_points
from harvestvs.perception.detection import box_iou
from harvestvs.perception.evaluate import OCCLUSION_LEVELS
from harvestvs.perception.registry import make_detector

R_VIEW = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""Base axes in a camera looking along base +y (base z is image up): the eye-in-hand camera's at its approach."""
MARKER = "<!-- apple feature errors -->"


def measure(n_scenes: int, detector: str = "yolo", seed: int = 0) -> list[dict[str, Any]]:
    """One row per matched labelled apple: camera, occlusion, the errors (module docstring) or lost."""
    from harvestvs.sim.dataset import samples

    rows: list[dict[str, Any]] = []
    detectors: dict[Any, Any] = {}
    for s in samples("test", n_scenes, seed, markers=False):
        det = detectors.get(s.intrinsics) or detectors.setdefault(s.intrinsics, make_detector(detector, s.intrinsics))
        found = det.detect(s.frame)
        K = s.intrinsics.K
        f = 0.5 * (K[0, 0] + K[1, 1])
        camera = "fixed" if s.frame.camera == "fixed_cam" else "eye-in-hand"
        for t in s.truths:
            if t.ignore or not found or not np.isfinite(t.radius):
                continue
            iou = box_iou(np.array([d.box for d in found]), np.array([t.box]))[:, 0]
            if iou.max() < 0.5:
                continue
            target = found[int(np.argmax(iou))]
            x = t.centre
            uv = (K @ x)[:2] / x[2]
            rho = f * t.radius / x[2]
            row: dict[str, Any] = {"camera": camera, "occlusion": t.occlusion, "lost": True}
            m = AppleExtractor(K).measure(s.frame, target, found)  # one extractor per apple: it keeps its size
            if m is not None:
                true_pts = apple_points(np.array([uv[0], uv[1], x[2]]), rho, R_VIEW, K)
                got_pts = apple_points(m.centre, m.rho, R_VIEW, K)
                row.update(
                    lost=False,
                    centre_px=float(np.hypot(m.u - uv[0], m.v - uv[1])),
                    rho_px=float(abs(m.rho - rho)),
                    depth_mm=float(abs(m.d - x[2]) * 1000.0),
                    points_px=float(np.max(np.hypot(*(got_pts - true_pts)[:, :2].T))),
                )
            rows.append(row)
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    head = (
        "| camera | occlusion | apples | lost | centre [px] median / p95 | rho [px] median / p95 | "
        "depth [mm] median / p95 | worst point [px] median / p95 |\n|---|---|---|---|---|---|---|---|\n"
    )
    body = ""
    for camera in ("eye-in-hand", "fixed"):
        for level, (lo, hi) in OCCLUSION_LEVELS.items():
            sel = [r for r in rows if r["camera"] == camera and lo <= r["occlusion"] < hi]
            if not sel:
                continue
            seen = [r for r in sel if not r["lost"]]

            def q(key: str, seen: list[dict[str, Any]] = seen) -> str:
                if not seen:
                    return "–"
                v = np.array([r[key] for r in seen])
                return f"{np.median(v):.2f} / {np.percentile(v, 95):.2f}"

            body += (
                f"| {camera} | {level.replace('_', ' ')} | {len(sel)} | {len(sel) - len(seen)} | {q('centre_px')} | "
                f"{q('rho_px')} | {q('depth_mm')} | {q('points_px')} |\n"
            )
    return head + body


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--detector", default="yolo", choices=("yolo", "classical"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="docs/features.md")
    args = p.parse_args(argv)
    rows = measure(args.scenes, args.detector, args.seed)
    block = (
        f"{MARKER}\n{args.scenes} held-out scenes (x3 views), plain apples, the `{args.detector}` detector, seed "
        f"{args.seed}. Regenerate with `python -m harvestvs.studies.apple_features`.\n\n{table(rows)}{MARKER}"
    )
    page = Path(args.out)
    text = page.read_text() if page.exists() else ""
    if MARKER in text:
        a, b = text.index(MARKER), text.rindex(MARKER) + len(MARKER)
        text = text[:a] + block + text[b:]
    else:
        text = text + "\n## The features' error on rendered frames\n\n" + block + "\n"
    page.write_text(text)
    print(table(rows))
    print(f"wrote {page}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
