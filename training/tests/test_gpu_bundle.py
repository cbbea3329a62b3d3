"""The GPU bundle (`training/gpu/bundle.py`) on the sample images: resized to the network's input,
labels beside them, paths under the placeholder `training/gpu/train.sh` replaces."""

import json
import sys
from pathlib import Path

import cv2
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "training" / "gpu"))

import bundle  # noqa: E402

SAMPLES = ROOT / "fixtures/trash_icra19_sample/dataset/test"


def run(monkeypatch, *args):
    monkeypatch.setattr(sys, "argv", ["bundle.py", *map(str, args)])
    bundle.main()


def test_bundle_resizes_keeps_labels_and_rewrites_paths(tmp_path, monkeypatch):
    images = sorted(SAMPLES.glob("*.jpg"))[:4]
    listing = tmp_path / "list.txt"
    listing.write_text("".join(f"{p}\n" for p in images))
    boxes = {str(images[0]): [{"class": 1, "occluded": True, "xywh": [0.5, 0.5, 0.2, 0.2]}]}
    (tmp_path / "boxes.json").write_text(json.dumps(boxes))
    out = tmp_path / "bundle"
    run(monkeypatch, "--images", listing, "--boxes", tmp_path / "boxes.json", "--out", out, "--no-wheels")
    listed = (out / "list.txt").read_text().split()
    assert listed == [f"@BUNDLE@/data/dataset/train/{p.name}" for p in images]
    for p in images:
        copy = out / "data/dataset/train" / p.name
        assert max(cv2.imread(str(copy)).shape[:2]) == 320
        assert copy.with_suffix(".txt").read_text() == p.with_suffix(".txt").read_text()
    assert json.loads((out / "boxes.json").read_text()) == {listed[0]: boxes[str(images[0])]}
    # A second run replaces its own bundle; a folder of something else is refused.
    run(monkeypatch, "--images", listing, "--boxes", tmp_path / "boxes.json", "--out", out, "--no-wheels")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("mine")
    with pytest.raises(SystemExit):
        run(monkeypatch, "--images", listing, "--boxes", tmp_path / "boxes.json", "--out", tmp_path / "other", "--no-wheels")
    assert (tmp_path / "other" / "keep.txt").is_file()
