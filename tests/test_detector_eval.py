"""The dataset and eval-detector commands end to end on one rendered scene (three views)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harvestvs import cli
from harvestvs.sim.dataset import TEST_SEED_BASE, samples

pytestmark = pytest.mark.slow  # renders whole scenes with shadows; `pytest -m "not slow"` skips them


def test_dataset_writes_yolo_labels_that_match_the_truth(tmp_path):
    out = tmp_path / "data"
    assert cli.main(["dataset", "--scenes", "1", "--seed", "3", "--out", str(out), "--quiet"]) == 0
    names = sorted(p.stem for p in (out / "images" / "train").glob("*.png"))
    assert len(names) == 3
    for name in names:
        truth = json.loads((out / "truth" / "train" / f"{name}.json").read_text())
        w, h = truth["intrinsics"]["width"], truth["intrinsics"]["height"]
        rows = [
            list(map(float, r.split())) for r in (out / "labels" / "train" / f"{name}.txt").read_text().split("\n") if r
        ]
        kept = [a for a in truth["apples"] if not a["ignore"]]
        assert len(rows) == len(kept)
        for r, a in zip(rows, kept, strict=True):
            x0, y0, x1, y1 = a["box"]
            assert r == pytest.approx([0, (x0 + x1) / 2 / w, (y0 + y1) / 2 / h, (x1 - x0) / w, (y1 - y0) / h], abs=1e-5)
        depth = np.load(out / "depth" / "train" / f"{name}.npz")["depth_mm"]
        assert depth.shape == (h, w) and depth.dtype == np.uint16
    assert "val: images/val" in (out / "dataset.yaml").read_text()


def test_held_out_scenes_never_share_a_seed_with_training():
    train = {s.scene_seed for s in samples("train", 1, seed=0)}
    test = {s.scene_seed for s in samples("test", 1, seed=0)}
    assert max(train) < TEST_SEED_BASE <= min(test)
    with pytest.raises(ValueError, match="split"):
        next(samples("val", 1))  # type: ignore[arg-type]


def test_eval_detector_writes_the_metrics(tmp_path, capsys):
    out = tmp_path / "eval"
    assert cli.main(["eval-detector", "--detector", "classical", "--scenes", "1", "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("map50", "map50_95", "precision", "recall", "iou_mean", "centre_error_mm_median", "fps"):
        assert np.isfinite(m[key]), key
    assert 0 <= m["map50_95"] <= m["map50"] <= 1
    assert m["recall"] > 0.5 and m["iou_mean"] > 0.7  # the target apple in each eye-in-hand view at least
    assert set(m["by_distance"]) == {"eye_in_hand_0.3-0.6m", "fixed_0.6-1.2m"}
    assert (out / "pr_curve.png").stat().st_size > 0 and (out / "examples.png").stat().st_size > 0
    assert '"map50"' in capsys.readouterr().out


def test_eval_detector_rejects_an_unknown_detector(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["eval-detector", "--detector", "sift", "--out", str(tmp_path)])
    assert exit_.value.code == 2
    assert "invalid choice" in capsys.readouterr().err
