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


def test_the_orchard_look_changes_the_skins_and_the_background_not_the_labels(monkeypatch):
    from harvestvs.sim import dataset

    rng = np.random.default_rng(0)
    h, w = 60, 80
    rgb = np.full((h, w, 3), (140, 180, 230), np.uint8)
    vv, uu = np.mgrid[0:h, 0:w]
    apple = (uu - 40) ** 2 + (vv - 30) ** 2 <= 15**2
    rgb[apple] = (200, 40, 30)
    depth = np.where(apple, 0.5, 3.0).astype(np.float32)
    for key in dataset.LOOK:
        monkeypatch.setitem(dataset.LOOK, key, 0.0)
    monkeypatch.setitem(dataset.LOOK, "bicolour", 1.0)
    monkeypatch.setitem(dataset.LOOK, "wet", 1.0)
    out = dataset.orchard_look(rgb, depth, [apple], rng)
    assert np.array_equal(out[~apple], rgb[~apple])  # no blur, backlight or shade asked: the background is as rendered
    g_over_r = out[apple][:, 1].astype(float) / np.maximum(out[apple][:, 0], 1)
    assert g_over_r.min() < 0.45 and g_over_r.max() > 0.8  # a red blush fading into yellow-green
    assert (out[apple].min(axis=1) > 230).any()  # a wet highlight
    for key in ("bicolour", "wet"):
        monkeypatch.setitem(dataset.LOOK, key, 0.0)
    monkeypatch.setitem(dataset.LOOK, "blur", 1.0)
    rgb[~apple & ((uu // 4 + vv // 4) % 2 == 0)] = (60, 120, 40)  # a sharp background: leaves and sky
    blurred = dataset.orchard_look(rgb, depth, [apple], np.random.default_rng(0))
    assert np.array_equal(blurred[apple], rgb[apple])  # the fruit stays sharp
    edges = lambda im: np.abs(np.diff(im[..., 1].astype(float), axis=1))[~apple[:, 1:] & ~apple[:, :-1]].mean()  # noqa: E731
    assert edges(blurred) < 0.5 * edges(rgb)  # the background lost its sharp edges


def test_the_orchard_split_is_the_held_out_scenes_with_another_look():
    test = next(iter(samples("test", 1, 0)))
    orchard = next(iter(samples("orchard", 1, 0)))
    assert test.scene_seed == orchard.scene_seed >= TEST_SEED_BASE
    assert [t.box for t in test.truths] == [t.box for t in orchard.truths]  # the same apples, the same labels
    assert not np.array_equal(test.frame.rgb, orchard.frame.rgb)
