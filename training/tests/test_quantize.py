"""`quantize.py` on the fixture model: which nodes stay in float, and that the INT8 file keeps
the metadata uw-detect reads and scores as its float source does."""

import sys
from pathlib import Path

import cv2
import numpy as np
import onnx
import onnxruntime as ort

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "training"))

from quantize import float_nodes, letterbox, main  # noqa: E402

MODEL = ROOT / "fixtures/models/tiny-yolov8-3c.onnx"
SAMPLES = ROOT / "fixtures/trash_icra19_sample/dataset/test"


def test_the_float_tails_are_the_head_decoding_and_nothing_upstream():
    model = onnx.load(str(MODEL))
    ops = {n.name: n.op_type for n in model.graph.node}
    decode = float_nodes(model, "decode")
    head = float_nodes(model, "head")
    # The decoding holds the DFL softmax and the output concat; its one convolution is the
    # DFL's fixed expectation over the bins, which the head mode (every non-convolution of the
    # head) quantises. The head mode adds the head's SiLU (Sigmoid, Mul), nothing outside it.
    assert "Softmax" in {ops[n] for n in decode}
    assert [ops[n] for n in set(decode) - set(head)] == ["Conv"]
    output = model.graph.output[0].name
    assert any(output in n.output for n in model.graph.node if n.name in decode)
    prefix = decode[0].rsplit("/", 1)[0].rsplit("/", 1)[0] + "/"
    assert all(n.startswith(prefix) for n in head)
    assert {ops[n] for n in set(head) - set(decode)} <= {"Sigmoid", "Mul"}
    assert float_nodes(model, "none") == []


def test_int8_model_keeps_metadata_and_scores(tmp_path, monkeypatch):
    images = sorted(SAMPLES.glob("*.jpg"))
    listing = tmp_path / "list.txt"
    listing.write_text("".join(f"{p}\n" for p in images))
    out = tmp_path / "tiny-int8.onnx"
    argv = ["quantize.py", "--model", str(MODEL), "--images", str(listing), "--count", "8",
            "--calibration", "minmax", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    main()
    source, quantised = onnx.load(str(MODEL)), onnx.load(str(out))
    meta = {p.key: p.value for p in quantised.metadata_props}
    for p in source.metadata_props:
        assert meta[p.key] == p.value
    assert {n.op_type for n in quantised.graph.node} >= {"QuantizeLinear", "DequantizeLinear"}
    # The class scores (rows 4..) follow the float model's. The fixture network is barely
    # trained (a narrow range of scores), so the bound is loose; the committed model's test in
    # crates/uw-detect/tests/yolo_fixture.rs checks the detections themselves.
    shape = [d.dim_value for d in source.graph.input[0].type.tensor_type.shape.dim]
    x = letterbox(cv2.imread(str(images[0])), shape[3], shape[2])
    run = lambda m: ort.InferenceSession(str(m), providers=["CPUExecutionProvider"]).run(None, {"images": x})[0]
    reference, result = run(MODEL), run(out)
    assert result.shape == reference.shape
    scores, ref_scores = result[0, 4:].ravel(), reference[0, 4:].ravel()
    assert np.abs(scores - ref_scores).mean() < 0.05
    assert np.corrcoef(scores, ref_scores)[0, 1] > 0.7
    assert out.with_suffix(".json").is_file()
