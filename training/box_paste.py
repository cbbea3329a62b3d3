"""Box copy-paste: crops of one class's boxes pasted onto other training images.

Trash-ICRA19 labels boxes only, so ultralytics' own copy-paste (which cuts along segment
polygons) does nothing on it. This pastes the whole box, with a margin of its own background
recoloured to the new background's colour statistics and blended in by a feathered edge, so
that an animal seen in one sequence is also seen over
another sequence's seabed, lighting and colour cast: the aim is bio on unseen sequences
(issue #27), where the network must not learn the background an animal happened to sit on.

`use_box_paste(trainer_class, train_list, cls, p)` returns a DetectionTrainer subclass whose
training dataset pastes, with probability `p` per image, one crop of class `cls` taken from
the training list's own images (never the held-out sequences). The paste runs after mosaic and
the affine transform, before mixup, colour and flips, so the pasted object is coloured and
flipped with its new background; like mixup, it stops with mosaic for the last epochs.
"""

import random
from pathlib import Path

import numpy as np

# Margin of background kept around a box, as a share of its size; it is blended into the new
# image over FEATHER of the crop's smaller side, so no hard rectangle edge is learnt.
MARGIN = 0.15
FEATHER = 0.12
# The pasted box's longer side, as a share of the image's (Trash-ICRA19 animals span about
# 5-40 % of a 480x270 frame).
SIZE_RANGE = (0.08, 0.35)
# Boxes smaller than this (pixels, either side) are not worth a crop.
MIN_BOX_PX = 8
# Placements tried before a paste is given up; the most a pasted box may overlap (IoA) a box
# already in the image.
PLACEMENT_TRIES = 10
MAX_OVERLAP = 0.1
# The most a pasted crop's colour spread is stretched or shrunk to match its new background
# (shrunk less, so that an animal pasted onto dull water stays visible).
SPREAD_RATIO_RANGE = (0.75, 2.0)
# A region whose colour spread is below this (grey levels) is mosaic or letterbox padding, not
# water: nothing is pasted there.
FLAT_SPREAD = 4.0
# At most this many crops are kept in memory (each a few kB).
MAX_CROPS = 4000


def collect_crops(train_list: Path, cls: int, seed: int = 0) -> list[np.ndarray]:
    """Crops (BGR, with MARGIN) of every `cls` box in the listed images (darknet labels beside
    them), at most MAX_CROPS, in a seeded order."""
    import cv2

    crops = []
    for image in sorted(set(train_list.read_text().split())):
        label = Path(image).with_suffix(".txt")
        if not label.is_file():
            continue
        rows = [r.split() for r in label.read_text().splitlines() if r.strip()]
        boxes = [tuple(map(float, r[1:5])) for r in rows if len(r) >= 5 and int(float(r[0])) == cls]
        if not boxes:
            continue
        img = cv2.imread(image)
        if img is None:
            continue
        h, w = img.shape[:2]
        for cx, cy, bw, bh in boxes:
            x1, x2 = (cx - bw / 2 * (1 + 2 * MARGIN)) * w, (cx + bw / 2 * (1 + 2 * MARGIN)) * w
            y1, y2 = (cy - bh / 2 * (1 + 2 * MARGIN)) * h, (cy + bh / 2 * (1 + 2 * MARGIN)) * h
            x1, y1, x2, y2 = max(int(x1), 0), max(int(y1), 0), min(int(x2), w), min(int(y2), h)
            if x2 - x1 >= MIN_BOX_PX and y2 - y1 >= MIN_BOX_PX:
                crops.append(img[y1:y2, x1:x2].copy())
    random.Random(seed).shuffle(crops)
    return crops[:MAX_CROPS]


def feathered_alpha(h: int, w: int) -> np.ndarray:
    """(h, w, 1) weights: 1 inside, falling linearly to 0 over FEATHER of the smaller side."""
    ramp = max(1.0, FEATHER * min(h, w))
    ys = np.minimum(np.arange(h), np.arange(h)[::-1]) + 0.5
    xs = np.minimum(np.arange(w), np.arange(w)[::-1]) + 0.5
    return np.clip(np.minimum.outer(ys, xs) / ramp, 0.0, 1.0)[..., None].astype(np.float32)


def matched_to(patch: np.ndarray, region: np.ndarray, margin: float) -> np.ndarray:
    """`patch` recoloured so that its margin (its own old background, the outer `margin` share
    of each side) has the colour mean and spread of `region`, where it is pasted: the object
    keeps its contrast to the water around it and takes on the new water's cast and brightness,
    instead of arriving as a patch of another sequence's colour (spread ratios held to
    SPREAD_RATIO_RANGE)."""
    h, w = patch.shape[:2]
    my, mx = max(1, int(h * margin)), max(1, int(w * margin))
    ring = np.ones((h, w), bool)
    ring[my : h - my, mx : w - mx] = False
    src = patch[ring].reshape(-1, patch.shape[2])
    dst = region.reshape(-1, region.shape[2])
    ratio = np.clip(dst.std(0) / np.maximum(src.std(0), 1.0), *SPREAD_RATIO_RANGE)
    return np.clip((patch - src.mean(0)) * ratio + dst.mean(0), 0, 255)


def overlap(box: np.ndarray, boxes: np.ndarray) -> float:
    """The largest share of `box`'s area that any of `boxes` (xyxy) covers."""
    if len(boxes) == 0:
        return 0.0
    iw = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0, None)
    ih = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0, None)
    area = max((box[2] - box[0]) * (box[3] - box[1]), 1e-9)
    return float((iw * ih).max() / area)


class BoxPaste:
    """An ultralytics transform pasting one of `crops` as a box of class `cls` with
    probability `p`."""

    def __init__(self, crops: list[np.ndarray], cls: int, p: float):
        self.crops, self.cls, self.p = crops, cls, p
        # The global generator: ultralytics seeds it in each data-loader worker.
        self.rng = random

    def __call__(self, labels: dict) -> dict:
        if not self.crops or self.rng.random() >= self.p:
            return labels
        from ultralytics.utils.instance import Instances

        img = labels["img"]
        h, w = img.shape[:2]
        instances = labels["instances"]
        instances.convert_bbox(format="xyxy")
        if instances.normalized:
            instances.denormalize(w, h)
        crop = self.crops[self.rng.randrange(len(self.crops))]
        ch, cw = crop.shape[:2]
        scale = self.rng.uniform(*SIZE_RANGE) * max(h, w) / max(ch, cw)
        nh, nw = max(int(ch * scale), MIN_BOX_PX), max(int(cw * scale), MIN_BOX_PX)
        if nh >= h or nw >= w:
            return labels
        for _ in range(PLACEMENT_TRIES):
            x0, y0 = self.rng.randrange(w - nw), self.rng.randrange(h - nh)
            # The labelled box is the crop without its margin.
            mx, my = nw * MARGIN / (1 + 2 * MARGIN), nh * MARGIN / (1 + 2 * MARGIN)
            box = np.array([x0 + mx, y0 + my, x0 + nw - mx, y0 + nh - my], dtype=np.float32)
            flat = img[y0 : y0 + nh, x0 : x0 + nw].reshape(-1, img.shape[2]).std(0).mean() < FLAT_SPREAD
            if not flat and overlap(box, instances.bboxes) <= MAX_OVERLAP:
                break
        else:
            return labels
        import cv2

        patch = cv2.resize(crop, (nw, nh), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        alpha = feathered_alpha(nh, nw)
        region = img[y0 : y0 + nh, x0 : x0 + nw].astype(np.float32)
        patch = matched_to(patch, region, MARGIN / (1 + 2 * MARGIN))
        img[y0 : y0 + nh, x0 : x0 + nw] = (alpha * patch + (1 - alpha) * region).round().astype(img.dtype)
        segments = np.zeros((0, instances.segments.shape[1], 2), dtype=np.float32)
        keypoints = None
        if instances.keypoints is not None:
            keypoints = np.zeros((1, *instances.keypoints.shape[1:]), dtype=np.float32)
        added = Instances(box[None], segments, keypoints, bbox_format="xyxy", normalized=False)
        labels["instances"] = Instances.concatenate([instances, added])
        labels["cls"] = np.concatenate([labels["cls"], np.array([[self.cls]], dtype=labels["cls"].dtype)])
        return labels


def use_box_paste(trainer_class, train_list: Path, cls: int, p: float, seed: int = 0):
    """A subclass of `trainer_class` whose training dataset pastes `cls` crops (see the module
    docs)."""

    class PasteTrainer(trainer_class):
        def build_dataset(self, img_path, mode="train", batch=None):
            dataset = super().build_dataset(img_path, mode, batch)
            if mode == "train":
                crops = collect_crops(train_list, cls, seed)
                print(f"box paste: {len(crops)} crops of class {cls}, p = {p}")
                paste = BoxPaste(crops, cls, p)
                base = dataset.build_transforms

                def build_transforms(hyp):
                    transforms = base(hyp)
                    if dataset.augment and hyp.mosaic > 0:
                        transforms.insert(1, paste)
                    return transforms

                # close_mosaic rebuilds the transforms through the same method.
                dataset.build_transforms = build_transforms
                from copy import copy

                dataset.transforms = build_transforms(copy(self.args))
            return dataset

    return PasteTrainer
