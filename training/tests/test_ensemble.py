"""`ensemble.py`: the merged graph's output is its members' outputs side by side."""

import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "training"))

from ensemble import ensemble  # noqa: E402

MODEL = ROOT / "fixtures/models/tiny-yolov8-3c.onnx"


def run(model: onnx.ModelProto, image: np.ndarray) -> np.ndarray:
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return session.run(None, {session.get_inputs()[0].name: image})[0]


def test_the_ensemble_concatenates_its_members_outputs_on_the_anchor_axis():
    member = onnx.load(str(MODEL))
    shape = [d.dim_value for d in member.graph.input[0].type.tensor_type.shape.dim]
    image = np.random.default_rng(0).random(shape, dtype=np.float32)
    alone = run(member, image)
    merged = ensemble([member, member])
    both = run(merged, image)
    assert both.shape == (alone.shape[0], alone.shape[1], 2 * alone.shape[2])
    np.testing.assert_allclose(both[:, :, : alone.shape[2]], alone, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(both[:, :, alone.shape[2] :], alone, rtol=1e-5, atol=1e-5)
    assert {p.key: p.value for p in merged.metadata_props} == {
        p.key: p.value for p in member.metadata_props
    }


def test_one_model_is_no_ensemble():
    with pytest.raises(ValueError, match="at least two"):
        ensemble([onnx.load(str(MODEL))])
