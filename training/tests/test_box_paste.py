"""Box copy-paste (`training/box_paste.py`): crops collected from darknet labels, pasted as a
labelled box that sits on the pasted pixels and avoids the boxes already there."""

import random
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "training"))

cv2 = pytest.importorskip("cv2")
pytest.importorskip("ultralytics")

from box_paste import MARGIN, BoxPaste, collect_crops, feathered_alpha  # noqa: E402


def test_crops_are_the_class_boxes_with_their_margin(tmp_path):
    img = np.zeros((100, 200, 3), np.uint8)
    img[40:60, 80:120] = 255  # the bio box: 40 x 20 px
    cv2.imwrite(str(tmp_path / "a.jpg"), img)
    (tmp_path / "a.txt").write_text("1 0.5 0.5 0.2 0.2\n0 0.1 0.1 0.1 0.1\n")
    cv2.imwrite(str(tmp_path / "b.jpg"), img)
    (tmp_path / "b.txt").write_text("0 0.5 0.5 0.2 0.2\n")
    listing = tmp_path / "list.txt"
    # An image listed twice (oversampling) gives its crops once.
    listing.write_text(f"{tmp_path / 'a.jpg'}\n{tmp_path / 'a.jpg'}\n{tmp_path / 'b.jpg'}\n")
    crops = collect_crops(listing, 1)
    assert len(crops) == 1
    h, w = crops[0].shape[:2]
    assert (w, h) == (round(40 * (1 + 2 * MARGIN)), round(20 * (1 + 2 * MARGIN)))
    assert crops[0][h // 2, w // 2].min() > 200 and crops[0][0, 0].max() < 50


def test_the_feather_is_opaque_inside_and_clear_at_the_edge():
    alpha = feathered_alpha(40, 60)
    assert alpha.shape == (40, 60, 1)
    assert alpha[20, 30, 0] == 1.0 and alpha[0, 0, 0] < 0.2 and alpha[20, 0, 0] < 0.2


def labels_with(boxes: np.ndarray, size=(320, 320)) -> dict:
    from ultralytics.utils.instance import Instances

    # Water with some texture: a flat region is padding, where nothing is pasted.
    water = np.random.default_rng(0).integers(20, 40, (*size, 3)).astype(np.uint8)
    return {
        "img": water,
        "cls": np.zeros((len(boxes), 1), np.float32),
        "instances": Instances(boxes.astype(np.float32), np.zeros((len(boxes), 0, 2), np.float32),
                               bbox_format="xyxy", normalized=False),
    }


def test_a_paste_adds_a_box_of_the_class_on_the_pasted_pixels_clear_of_the_others():
    random.seed(3)
    # A bright object on its own dark water (the crop's margin).
    crop = np.full((30, 50, 3), 60, np.uint8)
    crop[8:22, 12:38] = 220
    existing = np.array([[0, 0, 160, 160]])
    paste = BoxPaste([crop], 1, 1.0)
    for _ in range(20):
        out = paste(labels_with(existing))
        boxes, cls = out["instances"].bboxes, out["cls"][:, 0]
        assert len(boxes) == 2 and list(cls) == [0, 1]
        x1, y1, x2, y2 = boxes[1].round().astype(int)
        assert 0 <= x1 < x2 <= 320 and 0 <= y1 < y2 <= 320
        # The labelled box is the crop's object: bright, where the image was dark, and its
        # margin took the new water's level.
        assert out["img"][(y1 + y2) // 2, (x1 + x2) // 2].min() > 150
        assert out["img"][max(y1 - 1, 0), (x1 + x2) // 2].max() < 45
        inter = max(0, min(x2, 160) - max(x1, 0)) * max(0, min(y2, 160) - max(y1, 0))
        assert inter <= 0.1 * (x2 - x1) * (y2 - y1) + 1


def test_no_paste_at_probability_zero_or_without_crops():
    existing = np.array([[10, 10, 50, 50]])
    for paste in (BoxPaste([np.zeros((10, 10, 3), np.uint8)], 1, 0.0), BoxPaste([], 1, 1.0)):
        labels = labels_with(existing)
        before = labels["img"].copy()
        out = paste(labels)
        assert len(out["instances"].bboxes) == 1 and (out["img"] == before).all()


def test_nothing_is_pasted_on_flat_padding():
    random.seed(1)
    crop = np.full((30, 50, 3), 60, np.uint8)
    crop[8:22, 12:38] = 220
    labels = labels_with(np.array([[10, 10, 50, 50]]))
    labels["img"][:] = 114  # ultralytics' padding grey
    out = BoxPaste([crop], 1, 1.0)(labels)
    assert len(out["instances"].bboxes) == 1 and (out["img"] == 114).all()


def test_a_malformed_paste_names_itself():
    from train import parse_paste

    assert parse_paste(["bio=0.5", "2=1"]) == {1: 0.5, 2: 1.0}
    for bad in ["bio", "fish=0.5", "bio=0", "bio=1.5", "bio=x", "=0.5"]:
        with pytest.raises(SystemExit, match="--paste"):
            parse_paste([bad])
