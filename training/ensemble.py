"""Several YOLOv8 ONNX exports of one input size as one ONNX graph (issue #27, measured and
not kept: docs/results.md "Test-time augmentation").

Each member's nodes and weights are copied under a prefix of their own (`m0_`, `m1_`, ...),
all read the one `images` input, and their `[1, 4 + classes, N]` outputs are concatenated on
the anchor axis: uw-detect then runs its one class-aware NMS over every member's candidates,
ultralytics' `Ensemble` merge, with the model loaded unchanged. The first member's metadata
(class names, input size) is the ensemble's.

    ~/.cache/uwnav/train-venv-*/bin/python training/ensemble.py OUT.onnx A.onnx B.onnx [...]
"""

import sys

import onnx
from onnx import compose, helper

INPUT = "images"
OUTPUT = "output0"


def ensemble(models: list[onnx.ModelProto]) -> onnx.ModelProto:
    """One graph running every member on the same input, outputs concatenated on anchors."""
    if len(models) < 2:
        raise ValueError("an ensemble needs at least two models")
    shapes = [[d.dim_value for d in m.graph.output[0].type.tensor_type.shape.dim] for m in models]
    inputs = [[d.dim_value for d in m.graph.input[0].type.tensor_type.shape.dim] for m in models]
    if any(s[:2] != shapes[0][:2] for s in shapes) or any(i != inputs[0] for i in inputs):
        raise ValueError(f"members differ in input {inputs} or output {shapes}")
    nodes, weights, outputs = [], [], []
    for k, model in enumerate(models):
        graph = compose.add_prefix(model, prefix=f"m{k}_").graph
        own_input = graph.input[0].name
        for node in graph.node:
            node.input[:] = [INPUT if name == own_input else name for name in node.input]
            nodes.append(node)
        weights.extend(graph.initializer)
        outputs.append(graph.output[0].name)
    nodes.append(helper.make_node("Concat", outputs, [OUTPUT], axis=2, name="ensemble_concat"))
    anchors = sum(s[2] for s in shapes)
    output = helper.make_tensor_value_info(
        OUTPUT, onnx.TensorProto.FLOAT, [shapes[0][0], shapes[0][1], anchors]
    )
    first = models[0]
    model_input = onnx.ValueInfoProto()
    model_input.CopyFrom(first.graph.input[0])
    model_input.name = INPUT
    graph = helper.make_graph(nodes, "ensemble", [model_input], [output], initializer=weights)
    merged = helper.make_model(graph, opset_imports=first.opset_import)
    merged.ir_version = first.ir_version
    merged.metadata_props.extend(first.metadata_props)
    onnx.checker.check_model(merged)
    return merged


def main(argv: list[str]) -> None:
    if len(argv) < 3:
        raise SystemExit(__doc__)
    out, members = argv[0], argv[1:]
    merged = ensemble([onnx.load(path) for path in members])
    onnx.save(merged, out)
    print(f"wrote {out}: {len(members)} members")


if __name__ == "__main__":
    main(sys.argv[1:])
