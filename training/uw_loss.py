"""The improved network's box loss: CIoU (and DFL) weighted per class.

`WeightedBboxLoss` scales each positive anchor's box-loss weight by the weight of the class it
was assigned (read from the task-aligned targets), so that rare or important classes (the ROV
and bio classes of Trash-ICRA19 have a third of plastic's boxes) pull harder on localisation.

The paper's occlusion coefficient is not applied: ultralytics' dataloader carries no
per-object flag, and its geometric augmentation re-orders and drops boxes, so an occlusion flag
from the VOC files cannot be matched to the loss's targets without forking the dataloader.
Our own augmentation (`cargo xtask augment`) does write the flag, for a trainer that can read it.

`use_class_weighted_loss(trainer_class, weights)` returns a DetectionTrainer subclass whose
models build this loss.
"""

import torch
from ultralytics.nn.tasks import DetectionModel
from ultralytics.utils.loss import BboxLoss, v8DetectionLoss


class WeightedBboxLoss(BboxLoss):
    def __init__(self, reg_max: int, class_weights: torch.Tensor):
        super().__init__(reg_max)
        self.register_buffer("class_weights", class_weights.float())

    def forward(self, pred_dist, pred_bboxes, anchor_points, target_bboxes, target_scores, target_scores_sum, fg_mask, imgsz, stride):
        w = self.class_weights.to(target_scores)
        total = target_scores.sum(-1, keepdim=True)
        scale = (target_scores * w).sum(-1, keepdim=True) / total.clamp_min(1e-9)
        scale = torch.where(total > 0, scale, torch.ones_like(scale))
        return super().forward(
            pred_dist, pred_bboxes, anchor_points, target_bboxes, target_scores * scale, target_scores_sum, fg_mask, imgsz, stride
        )


class UWDetectionModel(DetectionModel):
    """A DetectionModel whose criterion is the class-weighted box loss (weights picklable)."""

    box_class_weights = (1.0, 1.0, 1.0)

    def init_criterion(self):
        loss = v8DetectionLoss(self)
        weights = torch.tensor(self.box_class_weights)
        loss.bbox_loss = WeightedBboxLoss(loss.reg_max, weights).to(loss.device)
        return loss


def use_class_weighted_loss(trainer_class, class_weights):
    class UWTrainer(trainer_class):
        def get_model(self, cfg=None, weights=None, verbose=True):
            model = super().get_model(cfg, weights, verbose)
            model.__class__ = UWDetectionModel
            model.box_class_weights = tuple(class_weights)
            return model

    return UWTrainer
