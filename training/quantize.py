"""INT8 static quantisation of a YOLOv8 ONNX export for uw-detect (issue #27).

Run through `cargo xtask quantize`, which lists the calibration split's images. ONNX Runtime's
`quantize_static` writes QDQ (QuantizeLinear/DequantizeLinear pairs around each quantised
node), which ONNX Runtime fuses into integer kernels on load, so uw-detect loads the result
unchanged. Weights are signed INT8 per output channel, activations unsigned INT8 per tensor,
calibrated on `--count` letterboxed images spread evenly over the list.

What stays in float (`--keep-float`), measured on `yolov8n-trash-320-seq-mix-e60` (issue #27,
docs/results.md "INT8"):
- `head` (default): every node of the Detect head that is not a convolution: the SiLU
  activations of the head's convolutions and its decoding (reshape, concat, DFL softmax, the
  anchor arithmetic, the class sigmoid, the output concat). The output packs box corners in
  pixels (0-320) with class scores (0-1): one INT8 scale for both leaves no score above zero,
  which is why quantising every node scores mAP 0. Measured the fastest of the three below
  that keep the scores: ONNX Runtime's integer sigmoid and multiply on the head's small
  tensors cost more than the float ones with a dequantise and a quantise around them.
- `decode`: only the decoding after the head's last convolutions.
- `activations`: only convolutions (and pooling, resize, concat) quantised; every SiLU stays
  in float: slower, each convolution then dequantises its output.
- `none`: everything quantised (mAP 0, for the record).

Weights (`--weight-bits`): 7 by default (ONNX Runtime's `reduce_range`). On an x86 CPU without
VNNI (AVX2 only, as on the AMD EPYC machines here), ONNX Runtime's u8 x s8 kernels add pairs of
products in 16 bits, which 8-bit weights overflow: the 8-bit model found no object at all on
such a machine while it ran correctly on one with AVX-512 VNNI. 7-bit weights cannot overflow.

Calibration (`--calibration`): `percentile` (default; the 99.999th percentile of each
activation's magnitudes sets its range, so a few outliers do not coarsen the rest) scored
0.5-0.6 points of `seq-holdout` mAP@0.5 above `minmax` at the same speed.
"""

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import onnx
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process

PAD_GREY = 114  # ultralytics' letterbox padding, as uw-detect's preprocessing uses


def letterbox(bgr: np.ndarray, width: int, height: int) -> np.ndarray:
    """ultralytics' LetterBox (centred, `cv2.INTER_LINEAR`), then RGB, /255, NCHW float32:
    the tensor uw-detect feeds the network."""
    h, w = bgr.shape[:2]
    r = min(width / w, height / h)
    new_w, new_h = int(round(w * r)), int(round(h * r))
    dw, dh = (width - new_w) / 2, (height - new_h) / 2
    if (new_w, new_h) != (w, h):
        bgr = cv2.resize(bgr, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    bgr = cv2.copyMakeBorder(bgr, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(PAD_GREY,) * 3)
    rgb = bgr[:, :, ::-1].astype(np.float32) / 255.0
    return np.ascontiguousarray(rgb.transpose(2, 0, 1)[None])


class Images(CalibrationDataReader):
    """The calibration images, one letterboxed tensor at a time."""

    def __init__(self, paths: list[Path], input_name: str, width: int, height: int):
        self.paths = iter(paths)
        self.input_name, self.width, self.height = input_name, width, height

    def get_next(self):
        for path in self.paths:
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if bgr is None:
                print(f"quantize.py: skipping unreadable {path}", file=sys.stderr)
                continue
            return {self.input_name: letterbox(bgr, self.width, self.height)}
        return None


def evenly_spaced(paths: list[Path], count: int) -> list[Path]:
    """`count` paths spread over the list, so every sequence of the split is represented."""
    if count >= len(paths):
        return paths
    step = len(paths) / count
    return [paths[int(i * step)] for i in range(count)]


def head_prefix(model: onnx.ModelProto) -> str:
    """The node-name prefix of the Detect head: the module of the `Concat` that makes the
    output (`/model.22/` for YOLOv8n, another index for a deeper network)."""
    output = model.graph.output[0].name
    for node in model.graph.node:
        if output in node.output:
            return node.name.rsplit("/", 1)[0] + "/"
    raise SystemExit(f"quantize.py: no node makes the output {output}")


def float_nodes(model: onnx.ModelProto, keep: str) -> list[str]:
    """The names of the nodes left in float for `--keep-float`."""
    if keep == "none":
        return []
    prefix = head_prefix(model)
    head = [n for n in model.graph.node if n.name.startswith(prefix)]
    if keep == "activations":
        silu = [n.name for n in model.graph.node if n.op_type in ("Sigmoid", "Mul")]
        return sorted(set(silu) | set(float_nodes(model, "decode")))
    if keep == "head":
        return [n.name for n in head if n.op_type != "Conv"]
    # decode: everything downstream of the head's last convolutions, found as the nodes whose
    # inputs come (transitively) from a Reshape of a head convolution's output.
    conv_outputs = {o for n in head if n.op_type == "Conv" for o in n.output}
    tail: set[str] = set()
    tail_tensors: set[str] = set()
    for node in head:  # graph order is topological
        starts = node.op_type == "Reshape" and node.input[0] in conv_outputs
        if starts or any(i in tail_tensors for i in node.input):
            tail.add(node.name)
            tail_tensors.update(node.output)
    return [n.name for n in head if n.name in tail]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, required=True, help="float ONNX export")
    p.add_argument("--images", type=Path, required=True, help="calibration image paths, one per line")
    p.add_argument("--count", type=int, default=300, help="calibration images (default 300)")
    p.add_argument("--keep-float", choices=["head", "decode", "activations", "none"], default="head")
    p.add_argument("--calibration", choices=["percentile", "minmax", "entropy"], default="percentile")
    p.add_argument(
        "--weight-bits", type=int, choices=[7, 8], default=7,
        help="7 (default): weights in [-64, 63], which every x86 CPU runs exactly; 8: the full "
        "range, which CPUs without VNNI (AVX2 only) saturate")
    p.add_argument("--out", type=Path, required=True, help="INT8 ONNX to write")
    p.add_argument("--command", help="the command to record (cargo xtask quantize passes its own)")
    a = p.parse_args()

    paths = [Path(line) for line in a.images.read_text().splitlines() if line.strip()]
    if not paths:
        raise SystemExit(f"quantize.py: {a.images} lists no images")
    calibration = evenly_spaced(paths, a.count)

    model = onnx.load(str(a.model))
    shape = [d.dim_value for d in model.graph.input[0].type.tensor_type.shape.dim]
    if len(shape) != 4 or shape[2] <= 0 or shape[3] <= 0:
        raise SystemExit(f"quantize.py: {a.model} input shape {shape} is not a fixed NCHW image")

    a.out.parent.mkdir(parents=True, exist_ok=True)
    prepared = a.out.with_suffix(".prep.onnx")
    # Shape inference and graph optimisation first, as ONNX Runtime's docs advise for static
    # quantisation; the float nodes are chosen in the graph that is quantised.
    quant_pre_process(str(a.model), str(prepared), skip_symbolic_shape=True)
    excluded = float_nodes(onnx.load(str(prepared)), a.keep_float)
    started = time.monotonic()
    quantize_static(
        str(prepared),
        str(a.out),
        Images(calibration, model.graph.input[0].name, shape[3], shape[2]),
        quant_format=QuantFormat.QDQ,
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
        per_channel=True,
        nodes_to_exclude=excluded,
        reduce_range=a.weight_bits == 7,
        calibrate_method={
            "minmax": CalibrationMethod.MinMax,
            "entropy": CalibrationMethod.Entropy,
            "percentile": CalibrationMethod.Percentile,
        }[a.calibration],
    )
    prepared.unlink()
    seconds = time.monotonic() - started

    # ultralytics' metadata (class names, imgsz, stride) is what uw-detect reads: carry it over.
    quantized = onnx.load(str(a.out))
    del quantized.metadata_props[:]
    quantized.metadata_props.extend(model.metadata_props)
    quantized.metadata_props.add(key="quantization", value=f"int8 qdq, {a.weight_bits}-bit weights, float: {a.keep_float}")
    onnx.save(quantized, str(a.out))

    record = {
        "source": str(a.model),
        "format": f"QDQ, weights int8 per channel ({a.weight_bits} bits used), activations uint8 per tensor",
        "keep_float": a.keep_float,
        "float_nodes": len(excluded),
        "calibration": a.calibration,
        "calibration_images": len(calibration),
        "calibration_list": os.path.relpath(a.images),
        "seconds": round(seconds, 1),
        "command": a.command or " ".join(sys.argv),
    }
    a.out.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
    print(f"quantize.py: wrote {a.out} ({len(excluded)} nodes in float, {len(calibration)} images, {seconds:.0f} s)")


if __name__ == "__main__":
    main()
