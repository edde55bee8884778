"""A contract-v1 ONNX model that segments by colour: blue pixels are a bottle, red pixels a cup.

It stands in for a trained network in the perception service's tests: built with onnx.helper, it
runs through the real loader, onnxruntime, maskformer post-processing and node construction, and
its output depends on the image, so a test can place objects and check where they are found.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from shared.vocabulary import CLASSES, PREDICATES, THING_CLASSES

H, W, STRIDE = 256, 320, 4
RULES = (("bottle", 2), ("cup", 0))  # label, dominant channel (RGB index)


def write_colour_model(path: Path) -> Path:
    nodes = [helper.make_node("Split", ["image", "split"], ["r", "g", "b"], axis=1)]
    inits = [numpy_helper.from_array(np.array([1, 1, 1], np.int64), "split")]
    channels = ["r", "g", "b"]
    mask_outputs = []
    for k, (_label, ch) in enumerate(RULES):
        others = [c for i, c in enumerate(channels) if i != ch]
        nodes += [
            helper.make_node("Max", others, [f"max{k}"]),
            helper.make_node("Sub", [channels[ch], f"max{k}"], [f"diff{k}"]),
            helper.make_node("Sub", [f"diff{k}", "threshold"], [f"shift{k}"]),
            helper.make_node("Mul", [f"shift{k}", "gain"], [f"logit{k}"]),
            helper.make_node(
                "AveragePool", [f"logit{k}"], [f"mask{k}"], kernel_shape=[STRIDE, STRIDE], strides=[STRIDE, STRIDE]
            ),
        ]
        mask_outputs.append(f"mask{k}")
    inits += [numpy_helper.from_array(np.array(40.0, np.float32), "threshold")]
    inits += [numpy_helper.from_array(np.array(0.5, np.float32), "gain")]
    nodes.append(helper.make_node("Concat", mask_outputs, ["mask_logits"], axis=1))

    ent = np.full((1, len(RULES), len(CLASSES) + 1), -10.0, np.float32)
    for k, (label, _) in enumerate(RULES):
        ent[0, k, CLASSES.index(label)] = 10.0
    pairs = np.array([[0, 1], [1, 0]], np.int64)
    rel = np.full((1, 2, len(PREDICATES) + 1), -10.0, np.float32)
    rel[0, :, 1 + PREDICATES.index("next to")] = 10.0
    for name, value in (("entity_logits", ent), ("rel_pairs", pairs), ("rel_logits", rel)):
        inits.append(numpy_helper.from_array(value, name + "_c"))
        nodes.append(helper.make_node("Identity", [name + "_c"], [name]))
    outputs = [
        helper.make_tensor_value_info("entity_logits", TensorProto.FLOAT, list(ent.shape)),
        helper.make_tensor_value_info("mask_logits", TensorProto.FLOAT, [1, len(RULES), H // STRIDE, W // STRIDE]),
        helper.make_tensor_value_info("rel_pairs", TensorProto.INT64, list(pairs.shape)),
        helper.make_tensor_value_info("rel_logits", TensorProto.FLOAT, list(rel.shape)),
    ]
    graph = helper.make_graph(
        nodes, "colour", [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, H, W])], outputs, inits
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    helper.set_model_props(
        model,
        {
            "sg.contract": "1",
            "sg.name": "colour-test",
            "sg.class_names": json.dumps(list(CLASSES)),
            "sg.thing_class_ids": json.dumps([CLASSES.index(c) for c in THING_CLASSES]),
            "sg.predicate_names": json.dumps(list(PREDICATES)),
            "sg.input_height": str(H),
            "sg.input_width": str(W),
            "sg.mask_stride": str(STRIDE),
            "sg.postprocess": "maskformer",
        },
    )
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path
