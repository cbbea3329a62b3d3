"""The improved network's modules, both architectures' sizes, and their ONNX export running
through uw-detect's Rust detector. Run by `cargo xtask test` with the training venv."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "training"))
os.environ.setdefault("YOLO_OFFLINE", "1")

from uw_modules import DSSPPF, ECA, GELANECA, UWAttention, eca_kernel  # noqa: E402


def build(arch: str):
    from ultralytics import YOLO

    cfg = "yolov8n.yaml" if arch == "yolov8n" else str(ROOT / "training" / "uw-yolov8n.yaml")
    model = YOLO(cfg).model
    if arch == "yolov8n":
        from ultralytics.nn.tasks import DetectionModel

        model = DetectionModel("yolov8n.yaml", nc=3, verbose=False)
    return model


def test_eca_kernel_follows_channel_count():
    assert [eca_kernel(c) for c in (16, 32, 64, 128, 256, 512)] == [3, 3, 3, 5, 5, 5]  # as the ECA reference code


@pytest.mark.parametrize("module", [ECA(64), GELANECA(64, 2), UWAttention(64), DSSPPF(64)])
def test_modules_keep_shape(module):
    x = torch.randn(2, 64, 20, 24)
    assert module(x).shape == x.shape


def test_eca_weights_are_registered_for_the_optimizer():
    block = GELANECA(64)
    names = [n for n, _ in block.named_parameters()]
    assert "eca.conv.weight" in names


def test_parameter_counts():
    baseline = sum(p.numel() for p in build("yolov8n").parameters())
    improved = sum(p.numel() for p in build("uw-yolov8n").parameters())
    # The paper: about 3 M for YOLOv8n, about 2 M for the improved network.
    assert baseline == 3_011_433
    assert improved == 2_179_055
    assert improved < 0.75 * baseline


def test_uw_yolov8n_exports_and_runs_through_uw_detect(tmp_path, monkeypatch):
    from ultralytics import YOLO

    monkeypatch.chdir(tmp_path)  # the export lands in the working directory

    model = YOLO(str(ROOT / "training" / "uw-yolov8n.yaml"))
    model.model.names = {0: "plastic", 1: "bio", 2: "rov"}
    onnx = Path(model.export(format="onnx", imgsz=320, simplify=True)).resolve()
    if not os.environ.get("ORT_DYLIB_PATH"):
        pytest.skip("ORT_DYLIB_PATH not set: run through `cargo xtask test`")
    out = tmp_path / "eval"
    subprocess.run(
        ["cargo", "run", "--quiet", "-p", "uw-cli", "--bin", "uwnav-eval", "--",
         "eval", "detect", "--model", str(onnx), "--data", str(ROOT / "fixtures" / "trash_icra19_sample"),
         "--limit", "3", "--out", str(out)],
        check=True, cwd=ROOT,
    )
    report = json.loads((out / "detect.json").read_text())
    assert report["images"] == 3
    assert report["imgsz"] == [320, 320]
    assert report["class_names"] == ["plastic", "bio", "rov"]
    # Fused export: fewer parameters than the PyTorch model (batch norms fold into convs),
    # plus the head's anchor and stride constants.
    assert 2_000_000 < report["params"] < 2_200_000


def box_loss_args(classes):
    """BboxLoss arguments for six foreground anchors, anchor i assigned to classes[i]."""
    torch.manual_seed(0)
    b, a, nc = 1, len(classes), 3
    pred_bboxes = torch.rand(b, a, 4) * 10
    pred_bboxes[..., 2:] += pred_bboxes[..., :2] + 1
    target = pred_bboxes + torch.rand(b, a, 4)
    scores = torch.zeros(b, a, nc)
    for i, c in enumerate(classes):
        scores[0, i, c] = 0.5
    fg = torch.ones(b, a, dtype=torch.bool)
    return (torch.zeros(b, a, 64), pred_bboxes, torch.rand(a, 2), target, scores, scores.sum(), fg, torch.tensor([32.0, 32.0]), torch.ones(a, 1))


def test_class_weighted_box_loss_scales_by_assigned_class():
    from uw_loss import WeightedBboxLoss
    from ultralytics.utils.loss import BboxLoss

    args = box_loss_args([0, 0, 0, 2, 2, 2])
    plain = BboxLoss(16)(*args)[0]
    same = WeightedBboxLoss(16, torch.tensor([1.0, 1.0, 1.0]))(*args)[0]
    heavier = WeightedBboxLoss(16, torch.tensor([1.0, 1.0, 3.0]))(*args)[0]
    assert torch.allclose(plain, same)
    assert heavier > plain


def test_occlusion_weight_scales_only_occluded_anchors():
    from uw_loss import WeightedBboxLoss

    args = box_loss_args([0] * 6)
    loss = WeightedBboxLoss(16, torch.ones(3), occlusion_weight=2.0)
    plain = loss(*args)[0]
    loss.anchor_occlusion = torch.ones(1, 6)
    assert torch.allclose(loss(*args)[0], 2 * plain)  # every anchor occluded: twice the loss
    loss.anchor_occlusion = torch.tensor([[1.0, 0, 0, 0, 0, 0]])
    partly = loss(*args)[0]
    assert plain < partly < 2 * plain


def test_occlusion_flags_ride_in_the_class_column():
    import numpy as np
    from uw_loss import split_occlusion, tag_occluded

    labels = [
        {
            "im_file": "/data/a.jpg",
            "cls": np.array([[2.0], [0.0], [0.0]], dtype=np.float32),
            "bboxes": np.array([[0.5, 0.5, 0.2, 0.2], [0.1, 0.1, 0.05, 0.05], [0.9, 0.9, 0.1, 0.1]], dtype=np.float32),
        }
    ]
    boxes = {
        "/data/a.jpg": [
            {"class": 0, "xywh": [0.9, 0.9, 0.1, 0.1], "occluded": True},  # listed in another order
            {"class": 0, "xywh": [0.1, 0.1, 0.05, 0.05], "occluded": False},
            {"class": 2, "xywh": [0.5, 0.5, 0.2, 0.2], "occluded": True},
        ]
    }
    assert tag_occluded(labels, boxes) == (2, 0)
    cls, occ = split_occlusion(torch.from_numpy(labels[0]["cls"]))
    assert cls.flatten().tolist() == [2.0, 0.0, 0.0]
    assert occ.flatten().tolist() == [1.0, 0.0, 1.0]


def weighted_loss_inputs(arch: str):
    """A network of `arch` with the weighted loss, its training outputs on two random images,
    and a batch of one box in each (their classes to be added)."""
    from uw_loss import UWDetectionModel
    from ultralytics.cfg import get_cfg

    torch.manual_seed(0)
    model = build(arch)
    model.__class__ = UWDetectionModel
    model.args = get_cfg()
    model.train()
    preds = model(torch.rand(2, 3, 128, 128))
    batch = {
        "batch_idx": torch.tensor([0.0, 1.0]),
        "bboxes": torch.tensor([[0.5, 0.5, 0.4, 0.4], [0.3, 0.6, 0.3, 0.5]]),
    }
    return model, preds, batch


def test_uw_loss_reads_occlusion_through_the_assigner():
    model, preds, batch = weighted_loss_inputs("uw-yolov8n")
    model.box_class_weights, model.occlusion_weight = (1.0, 1.0, 1.0), 3.0
    criterion = model.init_criterion()
    box_plain = criterion(preds, {**batch, "cls": torch.tensor([[1.0], [2.0]])})[1]["box_loss"]
    box_occluded = criterion(preds, {**batch, "cls": torch.tensor([[1.5], [2.5]])})[1]["box_loss"]
    assert box_plain > 0
    assert torch.allclose(box_occluded, 3 * box_plain, rtol=1e-4)  # same assignment, three times the box loss


def test_a_class_positive_weight_raises_only_that_class_s_classification_loss():
    model, preds, batch = weighted_loss_inputs("yolov8n")
    plain = model.init_criterion()
    model.cls_positive_weights = (1.0, 3.0, 1.0)
    weighted = model.init_criterion()
    for cls, raised in ((torch.tensor([[1.0], [1.0]]), True), (torch.tensor([[2.0], [0.0]]), False)):
        before = plain(preds, {**batch, "cls": cls})[1]
        after = weighted(preds, {**batch, "cls": cls})[1]
        for key in ("box_loss", "dfl_loss"):
            assert torch.allclose(after[key], before[key])
        if raised:
            assert after["cls_loss"] > 1.05 * before["cls_loss"]  # bio's positives count three times
        else:
            assert torch.allclose(after["cls_loss"], before["cls_loss"])  # no bio box: as before
