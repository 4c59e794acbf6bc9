"""`harvestvs train-detector` on a lab's own labelled photos (the YOLO layout): the folder is checked and a
dataset.yaml written before anything trains; training itself needs the `train` extra."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from harvestvs.cli import main
from harvestvs.io import write_png
from harvestvs.studies.train_detector import DatasetError, prepare_dataset, train_detector


def _lab_folder(root: Path, val: bool = True) -> Path:
    rng = np.random.default_rng(0)
    for part, n in (("train", 3), ("val", 1)) if val else (("train", 3),):
        for k in range(n):
            write_png(root / "images" / part / f"IMG_{k:04d}.png", rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
            if k < n - 1 or part == "val":  # the last training photo has no apples: no label file
                (root / "labels" / part).mkdir(parents=True, exist_ok=True)
                (root / "labels" / part / f"IMG_{k:04d}.txt").write_text("0 0.5 0.5 0.25 0.3\n0 0.2 0.3 0.1 0.1\n")
    return root


def test_a_lab_folder_in_the_yolo_layout_becomes_a_dataset_yaml(tmp_path: Path) -> None:
    data = _lab_folder(tmp_path / "photos")
    yaml = prepare_dataset(data, tmp_path / "out")
    text = yaml.read_text()
    assert yaml.parent == tmp_path / "out"  # the lab's folder is not written to
    assert f"path: {data.resolve()}" in text and "train: images/train" in text and "val: images/val" in text
    assert "0: apple" in text
    no_val = _lab_folder(tmp_path / "no_val", val=False)
    assert "val: images/train" in prepare_dataset(no_val, tmp_path / "out2").read_text()


@pytest.mark.parametrize(
    "line, message",
    [
        ("1 0.5 0.5 0.2 0.2", "class 1"),
        ("0 0.5 0.5 0.2", "5 numbers"),
        ("0 0.5 1.5 0.2 0.2", "normalized"),
        ("0 0.5 0.5 0 0.2", "normalized"),
        ("apple 0.5 0.5 0.2 0.2", "not numbers"),
    ],
)
def test_a_bad_label_line_is_named_with_its_file_and_line(tmp_path: Path, line: str, message: str) -> None:
    data = _lab_folder(tmp_path / "photos")
    bad = data / "labels" / "train" / "IMG_0001.txt"
    bad.write_text("0 0.5 0.5 0.2 0.2\n" + line + "\n")
    with pytest.raises(DatasetError, match=rf"IMG_0001.txt:2: .*{message}"):
        prepare_dataset(data, tmp_path / "out")


def test_a_folder_that_is_not_a_dataset_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no such folder"):
        prepare_dataset(tmp_path / "missing", tmp_path / "out")
    (tmp_path / "flat").mkdir()
    with pytest.raises(DatasetError, match="YOLO layout"):
        prepare_dataset(tmp_path / "flat", tmp_path / "out")
    orphan = _lab_folder(tmp_path / "orphan")
    (orphan / "labels" / "train" / "IMG_9999.txt").write_text("0 0.5 0.5 0.2 0.2\n")
    with pytest.raises(DatasetError, match="a label without an image"):
        prepare_dataset(orphan, tmp_path / "out")


def test_the_command_checks_the_folder_first_and_names_the_missing_extra(tmp_path: Path, capsys) -> None:
    data = _lab_folder(tmp_path / "photos")
    (data / "labels" / "train" / "IMG_0000.txt").write_text("2 0.5 0.5 0.2 0.2\n")
    assert main(["train-detector", "--data", str(data), "--out", str(tmp_path / "run")]) != 0
    assert "class 2" in capsys.readouterr().err
    (data / "labels" / "train" / "IMG_0000.txt").write_text("0 0.5 0.5 0.2 0.2\n")
    try:
        import ultralytics  # noqa: F401
    except ImportError:
        assert main(["train-detector", "--data", str(data), "--out", str(tmp_path / "run")]) != 0
        assert "train extra" in capsys.readouterr().err
        assert (tmp_path / "run" / "dataset.yaml").is_file()  # the folder was checked and prepared before that


@pytest.mark.slow
def test_training_on_a_lab_folder_exports_an_onnx_detector(tmp_path: Path) -> None:
    pytest.importorskip("ultralytics")
    onnx = train_detector(_lab_folder(tmp_path / "photos"), tmp_path / "run", epochs=1, imgsz=64, batch=2, workers=0)
    assert onnx.is_file() and onnx.stat().st_size > 1000
