"""ONNX export of a trained SceneGraphNet with the contract's metadata, and static INT8 QDQ quantisation.

``python -m services.perception.training.export --checkpoint CKPT --out MODEL.onnx [--int8 --calibration DIR]``
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

import cv2
import msgspec
import numpy as np
import onnx
import torch
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process

from services.perception.model import SceneGraphModel
from services.perception.postprocess import Thresholds
from services.perception.training.checkpoint import load_checkpoint
from services.perception.training.dataset import PSGExport
from services.perception.training.evaluate import SceneGraphEvaluator
from services.perception.training.network import SceneGraphNet
from shared.vocabulary import CLASSES, PREDICATES

log = logging.getLogger(__name__)

OPSET = 17


def contract_metadata(
    net: SceneGraphNet,
    class_names: list[str],
    thing_class_ids: list[int],
    predicate_names: list[str],
    height: int,
    width: int,
    name: str,
    thresholds: Thresholds | None = None,
) -> dict[str, str]:
    meta = {
        "sg.contract": "1",
        "sg.name": name,
        "sg.class_names": json.dumps(class_names),
        "sg.thing_class_ids": json.dumps(thing_class_ids),
        "sg.predicate_names": json.dumps(predicate_names),
        "sg.input_height": str(height),
        "sg.input_width": str(width),
        "sg.mask_stride": "4",
        "sg.postprocess": "maskformer",
        "sg.net_config": json.dumps(net.cfg.to_dict()),
    }
    if thresholds is not None:
        meta["sg.thresholds"] = msgspec.json.encode(thresholds).decode()
    return meta


def set_metadata(path: Path, meta: dict[str, str]) -> None:
    """Replace the ``sg.*`` metadata_props of the ONNX file at ``path`` in place."""
    model = onnx.load(str(path))
    kept = [p for p in model.metadata_props if not p.key.startswith("sg.")]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    for k, v in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(model, str(path))


def export_onnx(net: SceneGraphNet, path: Path, height: int, width: int, meta: dict[str, str]) -> Path:
    """Trace ``net`` at a fixed (1, 3, height, width) input into ``path`` (opset 17) and attach ``meta``."""
    net = net.eval()
    dummy = torch.zeros(1, 3, height, width)
    path.parent.mkdir(parents=True, exist_ok=True)
    # The fixed input size makes every shape-derived Python value a constant of the graph, which is what the
    # contract wants; the tracer warns about each, and the legacy (TorchScript) exporter is chosen on purpose
    # (opset 17, as measured in NOTES.md), so both warnings are expected here.
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # type: ignore[attr-defined]
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.onnx|typing_extensions")
        warnings.filterwarnings("ignore", message="You are using the legacy TorchScript-based ONNX export")
        torch.onnx.export(
            net,
            (dummy,),
            str(path),
            input_names=["image"],
            output_names=["entity_logits", "mask_logits", "rel_pairs", "rel_logits"],
            opset_version=OPSET,
            dynamo=False,
            do_constant_folding=True,
        )
    set_metadata(path, meta)
    return path


class FrameCalibration(CalibrationDataReader):  # type: ignore[misc]
    """Feeds rendered export frames, resized to the model input, to onnxruntime's calibrator."""

    def __init__(self, images: list[np.ndarray]) -> None:
        self._iter: Iterator[dict[str, np.ndarray]] = iter({"image": x} for x in images)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._iter, None)


def calibration_images(roots: list[Path], height: int, width: int, count: int, seed: int) -> list[np.ndarray]:
    """``count`` frames drawn evenly from the exports, as (1, 3, height, width) float32 0..255."""
    exports = [PSGExport(r, list(CLASSES), list(PREDICATES)) for r in roots]
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        ds = exports[i % len(exports)]
        small = cv2.resize(ds.rgb(int(rng.integers(len(ds)))), (width, height), interpolation=cv2.INTER_AREA)
        out.append(np.ascontiguousarray(small.transpose(2, 0, 1)[None], dtype=np.float32))
    return out


# How activation ranges are calibrated. MinMax (the default, and the shipped model's) spans each tensor's
# extremes over the calibration frames; percentile spans the central CALIBRATION_PERCENTILE % of its
# values. On the 384x480 model (256 calibration frames) percentile 99.99 raised held-out PQ
# from 0.441 to 0.468 and R@20 from 0.274 to 0.332 (fp32: 0.478 and 0.339), but the robot's benchmarks
# read worse: `bench/look.py` confirmed 48 of 67 objects against 52, `bench/e2e.py --targets-from` 25 of
# 30 tasks against 27. 99.9 and 99.95 % clip too much (held-out PQ 0.331 and 0.390), 99.999 % less (0.455).
CALIBRATION_METHODS = {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile}
CALIBRATION_PERCENTILE = 99.99


def activation_matmuls(model: onnx.ModelProto) -> list[str]:
    """The MatMul nodes with no weight among their inputs: attention's query-key products and its weighted
    sums of values. Quantising them to U8 costs the most accuracy (below), and they hold no weights to shrink."""
    weights = {t.name for t in model.graph.initializer}
    weights |= {o for n in model.graph.node if n.op_type == "Constant" for o in n.output}
    return [n.name for n in model.graph.node if n.op_type == "MatMul" and not weights.intersection(n.input)]


# Measured on the 384x480 model, held-out PQ / R@20 (100 frames): fp32 0.478 / 0.339; every Conv, MatMul and
# Gemm in INT8 0.441 / 0.274; with the six attention products of the decoder's cross-attention in fp32 0.472 /
# 0.322, with all eleven of both attentions (attention_fp32; the first layer's query-key product is not among
# them, its queries are the learned ones, folded into a constant) 0.477 / 0.330. Any other group alone in fp32
# -- the heads, the pixel decoder, the self-attention, the feed-forward layers, the cross-attention's
# projections -- stays at 0.44. A likely cause, not measured: the cross-attention spreads each query over 900
# memory tokens (4 heads), and a U8 softmax output with a step of about 1/255 of its largest weight rounds
# most of the small ones to zero. But the robot's benchmarks read worse with attention in fp32, as they did
# for percentile calibration: `bench/look.py` over seeds 5-8 confirmed 189 of 260 objects in sight against
# 196, `bench/e2e.py --targets-from` 23 of 30 tasks against 27 and 25 (two replays). So the shipped model
# quantises everything.
def quantize_int8(
    fp32_path: Path,
    out_path: Path,
    images: list[np.ndarray],
    method: str = "minmax",
    percentile: float = CALIBRATION_PERCENTILE,
    attention_fp32: bool = False,
) -> Path:
    """Static INT8: QDQ, per-channel S8 weights, U8 activations calibrated on ``images`` by ``method``;
    with ``attention_fp32``, attention's activation-by-activation MatMuls stay fp32."""
    meta = {p.key: p.value for p in onnx.load(str(fp32_path)).metadata_props}
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
        kept_fp32 = activation_matmuls(onnx.load(str(pre))) if attention_fp32 else []
        quantize_static(
            str(pre),
            str(out_path),
            FrameCalibration(images),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CALIBRATION_METHODS[method],
            op_types_to_quantize=["Conv", "MatMul", "Gemm"],
            reduce_range=True,
            nodes_to_exclude=kept_fp32,
            extra_options={
                "ActivationSymmetric": False,
                "WeightSymmetric": True,
                "CalibPercentile": percentile,
            },
        )
    set_metadata(out_path, meta)
    return out_path


ENTITY_SCORES = (0.3, 0.4, 0.5, 0.6, 0.7)
OVERLAPS = (0.5, 0.8)
RELATION_SCORES = (0.1, 0.3)


def tune_thresholds(model_path: Path, root: Path, frames: int) -> tuple[Thresholds, dict[str, float]]:
    """Grid-search entity_score x overlap x relation_score for PQ + R@20 on ``frames`` frames of an export of
    the training worlds (new seeds, never the held-out world); returns the best thresholds and their figures
    (blocks: one inference per frame, then post-processing per grid point)."""
    model = SceneGraphModel.load(model_path)
    ds = PSGExport(root, model.class_names, model.predicate_names)
    picked = np.linspace(0, len(ds) - 1, min(frames, len(ds))).astype(int)
    sample = [ds.frame(int(i)) for i in picked]
    raws = [model.infer(f.rgb) for f in sample]
    best: tuple[float, Thresholds, dict[str, float]] | None = None
    for score, overlap, rel_score in itertools.product(ENTITY_SCORES, OVERLAPS, RELATION_SCORES):
        th = msgspec.structs.replace(
            model.default_thresholds, entity_score=score, overlap=overlap, relation_score=rel_score
        )
        ev = SceneGraphEvaluator(model.class_names, model.predicate_names, set(model.thing_class_ids), ds.meta.camera)
        for frame, raw in zip(sample, raws, strict=True):
            ev.add(frame, model.postprocess(raw, th))
        summary = ev.summary()
        pq, r20 = summary["pq"], summary["rel_recall_at_20"]
        log.info(
            "entity_score %.1f overlap %.1f relation_score %.1f: pq %.3f R@20 %.3f", score, overlap, rel_score, pq, r20
        )
        if best is None or pq + r20 > best[0]:
            best = (pq + r20, th, {"pq": pq, "rel_recall_at_20": r20})
    if best is None:
        raise ValueError("empty threshold grid")
    return best[1], best[2]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True, help="fp32 ONNX path")
    parser.add_argument("--int8", type=Path, help="also write a static INT8 QDQ model here")
    parser.add_argument("--calibration", type=Path, action="append", default=[], help="export dir(s) to calibrate on")
    parser.add_argument("--calibration-frames", type=int, default=64)
    parser.add_argument("--calibration-method", choices=list(CALIBRATION_METHODS), default="minmax")
    parser.add_argument(
        "--calibration-percentile", type=float, default=CALIBRATION_PERCENTILE, help="%% of values a range spans"
    )
    parser.add_argument(
        "--attention-fp32",
        action="store_true",
        help="keep attention's activation-by-activation MatMuls in fp32 (better on full frames, worse on the robot's)",
    )
    parser.add_argument("--tune", type=Path, help="export of the training worlds (new seeds) to tune thresholds on")
    parser.add_argument("--tune-frames", type=int, default=100)
    parser.add_argument("--name", help="model name in the metadata (default timesight-sg-HxW)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    ckpt = load_checkpoint(args.checkpoint)
    net = SceneGraphNet(ckpt.net_config)
    net.load_state_dict(ckpt.model_state)
    h, w = ckpt.input_size
    name = args.name or f"timesight-sg-{h}x{w}"
    meta = contract_metadata(net, ckpt.class_names, ckpt.thing_class_ids, ckpt.predicate_names, h, w, name)
    meta["sg.training_step"] = str(ckpt.step)
    meta["sg.training_images_seen"] = str(ckpt.images_seen)
    export_onnx(net, args.out, h, w, meta)
    log.info("wrote %s (%.1f MB)", args.out, args.out.stat().st_size / 1e6)
    if args.tune:
        thresholds, figures = tune_thresholds(args.out, args.tune, args.tune_frames)
        meta["sg.thresholds"] = msgspec.json.encode(thresholds).decode()
        set_metadata(args.out, meta)
        log.info(
            "tuned thresholds %s (pq %.3f, R@20 %.3f on %s)",
            thresholds,
            figures["pq"],
            figures["rel_recall_at_20"],
            args.tune,
        )
    if args.int8:
        if not args.calibration:
            parser.error("--int8 needs --calibration DIR")
        images = calibration_images(args.calibration, h, w, args.calibration_frames, seed=0)
        quantize_int8(
            args.out,
            args.int8,
            images,
            args.calibration_method,
            args.calibration_percentile,
            args.attention_fp32,
        )
        log.info("wrote %s (%.1f MB)", args.int8, args.int8.stat().st_size / 1e6)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
