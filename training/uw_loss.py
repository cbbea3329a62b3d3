"""The improved network's box loss: CIoU (and DFL) weighted per class and per occlusion; and,
for any network, the classification loss's positive term weighted per class (`--cls-weight`).

Each positive anchor's box-loss weight is multiplied by
  w_class(c) * (1 + (w_occ - 1) * occluded)
where c is the class the task-aligned assigner gave the anchor and `occluded` is the flag of the
ground-truth box it was assigned to. Rare or important classes (ROV and bio have a third of
plastic's boxes) and partly hidden objects pull harder on localisation.

The occlusion flag comes from the Rust dataset reader (`uwnav-eval list --boxes`): the VOC
`truncated` flag, or an occlusion block of `cargo xtask augment`. ultralytics' dataloader has no
per-box field, and its mosaic and affine augmentation re-order and drop boxes, so the flag rides
in the class column, which every transform keeps aligned with its box: an occluded box's class
is tagged with +OCCLUDED_TAG (`tag_occluded`) and the loss splits it off again before
assignment. Classes stay integral everywhere else: `get_class_counts` floors them.

`use_uw_loss(trainer_class, class_weights, occlusion_weight, boxes, cls_positive_weights)` returns a DetectionTrainer
subclass that tags its training labels and whose models build this loss.
"""

import json
import os

import torch
from torch import nn
from ultralytics.nn.tasks import DetectionModel
from ultralytics.utils.loss import BboxLoss, v8DetectionLoss

OCCLUDED_TAG = 0.5


def split_occlusion(cls: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(integral classes, 0/1 occlusion flags) from tagged classes."""
    base = cls.floor()
    return base, (cls - base > OCCLUDED_TAG / 2).to(cls.dtype)


def tag_occluded(labels: list[dict], boxes: dict[str, list[dict]]) -> tuple[int, int]:
    """Adds OCCLUDED_TAG to the class of each label box that `boxes` (per real image path: class,
    normalised xywh, occluded) marks occluded, matching by class and box. Returns (occluded boxes
    tagged, label boxes without a match)."""
    by_path = {os.path.realpath(p): rows for p, rows in boxes.items()}
    tagged = unmatched = 0
    for lb in labels:
        rows = by_path.get(os.path.realpath(lb["im_file"]), [])
        cls, xywh = lb["cls"], lb["bboxes"]
        for j in range(len(cls)):
            c = int(cls[j, 0])
            dist = [sum(abs(float(a) - b) for a, b in zip(xywh[j], r["xywh"])) for r in rows if r["class"] == c]
            flags = [r["occluded"] for r in rows if r["class"] == c]
            if not dist or min(dist) > 1e-3:  # labels are written to 6 decimals
                unmatched += 1
                continue
            if flags[dist.index(min(dist))]:
                cls[j, 0] = c + OCCLUDED_TAG
                tagged += 1
    return tagged, unmatched


class WeightedBboxLoss(BboxLoss):
    def __init__(self, reg_max: int, class_weights: torch.Tensor, occlusion_weight: float = 1.0):
        super().__init__(reg_max)
        self.register_buffer("class_weights", class_weights.float())
        self.occlusion_weight = occlusion_weight
        # (batch, anchors) 0/1: whether each anchor's assigned box is occluded; set per batch.
        self.anchor_occlusion: torch.Tensor | None = None

    def forward(self, pred_dist, pred_bboxes, anchor_points, target_bboxes, target_scores, target_scores_sum, fg_mask, imgsz, stride):
        w = self.class_weights.to(target_scores)
        total = target_scores.sum(-1, keepdim=True)
        scale = (target_scores * w).sum(-1, keepdim=True) / total.clamp_min(1e-9)
        scale = torch.where(total > 0, scale, torch.ones_like(scale))
        if self.anchor_occlusion is not None:
            scale = scale * (1 + (self.occlusion_weight - 1) * self.anchor_occlusion.to(scale).unsqueeze(-1))
        return super().forward(
            pred_dist, pred_bboxes, anchor_points, target_bboxes, target_scores * scale, target_scores_sum, fg_mask, imgsz, stride
        )


class _OcclusionAwareAssigner(nn.Module):
    """The task-aligned assigner, also reading each anchor's assigned box's occlusion flag."""

    def __init__(self, inner: nn.Module, bbox_loss: WeightedBboxLoss):
        super().__init__()
        self.inner = inner
        self.bbox_loss = bbox_loss
        self.gt_occlusion: torch.Tensor | None = None  # (batch, max boxes), padded like the targets

    def forward(self, *args, **kwargs):
        out = self.inner(*args, **kwargs)
        target_gt_idx = out[4]
        occ = self.gt_occlusion
        if occ is None or occ.shape[1] == 0:
            self.bbox_loss.anchor_occlusion = None
        else:
            self.bbox_loss.anchor_occlusion = occ.gather(1, target_gt_idx.long())
        return out


class UWDetectionLoss(v8DetectionLoss):
    def __init__(self, model, class_weights, occlusion_weight: float, cls_positive_weights=(1.0, 1.0, 1.0)):
        super().__init__(model)
        self.bbox_loss = WeightedBboxLoss(self.reg_max, torch.tensor(class_weights), occlusion_weight).to(self.device)
        self.assigner = _OcclusionAwareAssigner(self.assigner, self.bbox_loss)
        if any(w != 1.0 for w in cls_positive_weights):
            # The classification BCE with each class's positive term weighted (its last axis is
            # the class): an anchor of a rare class scored low costs more, which aims at its
            # recall; its negatives, and other classes' images, cost what they did.
            pos_weight = torch.tensor(cls_positive_weights, dtype=torch.float32, device=self.device)
            self.bce = nn.BCEWithLogitsLoss(reduction="none", pos_weight=pos_weight)

    def get_assigned_targets_and_loss(self, preds, batch, **assign_kwargs):
        cls, occluded = split_occlusion(batch["cls"].view(-1, 1))
        batch_size = preds["boxes"].shape[0]
        rows = torch.cat((batch["batch_idx"].view(-1, 1), occluded, batch["bboxes"]), 1).to(self.device)
        self.assigner.gt_occlusion = self.preprocess(rows, batch_size, scale_tensor=torch.ones(4, device=self.device))[..., 0]
        return super().get_assigned_targets_and_loss(preds, {**batch, "cls": cls}, **assign_kwargs)


class UWDetectionModel(DetectionModel):
    """A DetectionModel whose criterion is the class- and occlusion-weighted box loss. The
    weights are plain class attributes, so the model pickles; loading a checkpoint needs this
    module importable (train.py puts it on the path)."""

    box_class_weights = (1.0, 1.0, 1.0)
    occlusion_weight = 1.0
    cls_positive_weights = (1.0, 1.0, 1.0)

    def init_criterion(self):
        return UWDetectionLoss(self, self.box_class_weights, self.occlusion_weight, self.cls_positive_weights)


def use_uw_loss(trainer_class, class_weights, occlusion_weight: float = 1.0, boxes: str | None = None, cls_positive_weights=(1.0, 1.0, 1.0)):
    class UWTrainer(trainer_class):
        def get_model(self, cfg=None, weights=None, verbose=True):
            model = super().get_model(cfg, weights, verbose)
            model.__class__ = UWDetectionModel
            model.box_class_weights = tuple(class_weights)
            model.occlusion_weight = occlusion_weight
            model.cls_positive_weights = tuple(cls_positive_weights)
            return model

        def build_dataset(self, img_path, mode="train", batch=None):
            dataset = super().build_dataset(img_path, mode, batch)
            if mode == "train" and boxes and occlusion_weight != 1.0:
                with open(boxes, encoding="utf-8") as f:
                    tagged, unmatched = tag_occluded(dataset.labels, json.load(f))
                total = sum(len(lb["cls"]) for lb in dataset.labels)
                print(f"occlusion: {tagged} of {total} training boxes occluded, {unmatched} without a VOC match")
            return dataset

    return UWTrainer
