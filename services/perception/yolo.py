"""Ultralytics YOLO segmentation exports (yolov8/yolo11 -seg, YOLOE, YOLO-World) run with onnxruntime and numpy.

The post-processing follows Ultralytics' own predictor with ``retina_masks=True``: letterbox to the
input size, class-aware NMS (or none for an ``end2end`` head), prototype x coefficient mask logits
cropped from the letterbox, resized bilinearly to the camera image, thresholded and cut to the box.
"""

from __future__ import annotations

import ast
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray

from services.perception.instances import Instances, instances_to_graph
from services.perception.postprocess import SceneGraph, Thresholds
from services.perception.session import ModelContractError

log = logging.getLogger(__name__)

F32 = NDArray[np.float32]
PAD_VALUE = 114  # Ultralytics' letterbox grey
MAX_WH = 7680  # class offset of class-aware NMS, as Ultralytics
MAX_NMS = 30000  # candidates entering NMS at most, best first
DEFAULT_THRESHOLDS = Thresholds(entity_score=0.25, nms_iou=0.7, mask_threshold=0.5, max_detections=300)


@dataclass(frozen=True, slots=True)
class Letterbox:
    """How an image was fitted into the network input: scaled by ``gain`` to ``new_hw``, padded at top/left."""

    image_hw: tuple[int, int]
    new_hw: tuple[int, int]
    top: int
    left: int


@dataclass(frozen=True, slots=True)
class YoloRaw:
    """One frame's outputs without the batch axis, and the letterbox that produced the input."""

    predictions: F32  # (4+nc+nm, N) xywh, class scores, mask coefficients; end2end or nms=True: (N, 6+nm)
    protos: F32  # (nm, H/4, W/4) mask prototypes
    letterbox: Letterbox


def _class_names(meta: dict[str, str]) -> list[str]:
    """Ultralytics writes ``names`` as a Python dict literal {0: 'person', ...}."""
    try:
        names = ast.literal_eval(meta["names"])
    except (ValueError, SyntaxError) as e:
        raise ModelContractError(f"metadata names is not a dict of class names: {meta['names'][:80]!r}") from e
    if isinstance(names, list):
        names = dict(enumerate(names))
    if not isinstance(names, dict) or sorted(names) != list(range(len(names))) or not names:
        raise ModelContractError(f"metadata names must map 0..nc-1 to class names, got {meta['names'][:80]!r}")
    return [str(names[i]) for i in range(len(names))]


def _embedded_nms(meta: dict[str, str]) -> bool:
    """Exported with ``nms=True``: NMS inside the graph gives the end2end layout, best rows first."""
    try:
        args = ast.literal_eval(meta.get("args", "{}"))
    except (ValueError, SyntaxError):
        return False
    return isinstance(args, dict) and args.get("nms") is True


def _input_hw(session: ort.InferenceSession, meta: dict[str, str], wanted: tuple[int, int] | None) -> tuple[int, int]:
    """The input size: fixed in the graph, else ``wanted``, else the metadata's ``imgsz``."""
    shape = session.get_inputs()[0].shape
    if len(shape) != 4 or shape[1] != 3:
        raise ModelContractError(f"a YOLO-seg input must be [1, 3, H, W], this one is {shape}")
    fixed = tuple(shape[2:]) if all(isinstance(d, int) for d in shape[2:]) else None
    if fixed is not None:
        if wanted is not None and wanted != fixed:
            raise ModelContractError(
                f"input_size {list(wanted)} differs from the export's fixed input {list(fixed)}: "
                "export again at that size (imgsz=...) or leave input_size empty"
            )
        return int(fixed[0]), int(fixed[1])
    if wanted is not None:
        hw = wanted
    else:
        try:
            imgsz = ast.literal_eval(meta.get("imgsz", "[640, 640]"))
            hw = (int(imgsz[0]), int(imgsz[1]))
        except (ValueError, SyntaxError, TypeError, IndexError) as e:
            raise ModelContractError(f"metadata imgsz is not [h, w]: {meta.get('imgsz')!r}") from e
    stride = int(meta.get("stride", "32"))
    if hw[0] % stride or hw[1] % stride:
        raise ModelContractError(f"input size {list(hw)} must be a multiple of the model's stride {stride}")
    return hw


class YoloSegDetector:
    """An Ultralytics segmentation export; build it with :meth:`from_session`."""

    kind: Literal["yolo-seg"] = "yolo-seg"

    def __init__(
        self,
        session: ort.InferenceSession,
        name: str,
        class_names: list[str],
        input_hw: tuple[int, int],
        end2end: bool,
        num_masks: int,
    ) -> None:
        self._session = session
        self._input_name = session.get_inputs()[0].name
        self._output_names = [o.name for o in session.get_outputs()]
        self.name = name
        self.class_names = class_names
        self._input_hw = input_hw
        self.end2end = end2end
        self.num_masks = num_masks
        self.default_thresholds = DEFAULT_THRESHOLDS

    @property
    def input_hw(self) -> tuple[int, int]:
        return self._input_hw

    @classmethod
    def from_session(
        cls, session: ort.InferenceSession, path: Path, input_hw: tuple[int, int] | None = None
    ) -> YoloSegDetector:
        """Validate the export's metadata and output layout with one probe inference (blocks).

        Raises ModelContractError naming what does not fit.
        """
        meta = dict(session.get_modelmeta().custom_metadata_map)
        names = _class_names(meta)
        hw = _input_hw(session, meta, input_hw)
        end2end = meta.get("end2end", "False") == "True" or _embedded_nms(meta)
        outputs = session.get_outputs()
        if len(outputs) != 2:
            raise ModelContractError(
                f"a YOLO-seg export has 2 outputs (predictions, prototypes), this one has {[o.name for o in outputs]}"
            )
        probe = np.full((1, 3, *hw), PAD_VALUE / 255, dtype=np.float32)
        try:
            pred, protos = session.run(None, {session.get_inputs()[0].name: probe})
        except Exception as e:  # onnxruntime's errors are not typed
            raise ModelContractError(f"model failed its probe inference at {list(probe.shape)}: {e}") from e
        if protos.ndim != 4 or protos.shape[2:] != (hw[0] // 4, hw[1] // 4):
            raise ModelContractError(
                f"output {outputs[1].name} has shape {list(protos.shape)}, expected prototypes [1, nm, {hw[0] // 4}, "
                f"{hw[1] // 4}]"
            )
        nm, nc = protos.shape[1], len(names)
        if end2end:
            if pred.ndim != 3 or pred.shape[2] != 6 + nm:
                raise ModelContractError(
                    f"end2end output {outputs[0].name} has shape {list(pred.shape)}, expected [1, N, {6 + nm}] "
                    "(x0, y0, x1, y1, score, class, mask coefficients)"
                )
        elif pred.ndim != 3 or pred.shape[1] != 4 + nc + nm:
            raise ModelContractError(
                f"output {outputs[0].name} has shape {list(pred.shape)}, expected [1, {4 + nc + nm}, N] "
                f"(4 box + {nc} classes from metadata names + {nm} mask coefficients)"
            )
        detector = cls(session, path.stem, names, hw, end2end, nm)
        log.info(
            "loaded YOLO-seg export %s (%dx%d, %d classes, %s)", path.name, hw[0], hw[1], nc,
            "end2end" if end2end else "NMS",
        )  # fmt: skip
        return detector

    def letterbox(self, image_rgb: NDArray[np.uint8]) -> tuple[F32, Letterbox]:
        """The (1, 3, h, w) float32 0..1 input: scaled to fit keeping the aspect ratio, centred, grey padding."""
        if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
            raise ValueError(f"image must be (H, W, 3) RGB, got shape {image_rgb.shape}")
        h, w = image_rgb.shape[:2]
        ih, iw = self._input_hw
        r = min(ih / h, iw / w)
        nw, nh = max(round(w * r), 1), max(round(h * r), 1)
        dw, dh = (iw - nw) / 2, (ih - nh) / 2
        top, left = round(dh - 0.1), round(dw - 0.1)
        image = image_rgb if (nh, nw) == (h, w) else cv2.resize(image_rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)
        canvas = np.full((ih, iw, 3), PAD_VALUE, dtype=np.uint8)
        canvas[top : top + nh, left : left + nw] = image
        tensor = np.ascontiguousarray(canvas.transpose(2, 0, 1)[None], dtype=np.float32)
        tensor *= np.float32(1 / 255)
        return tensor, Letterbox((h, w), (nh, nw), top, left)

    def infer(self, image_rgb: NDArray[np.uint8]) -> YoloRaw:
        """Letterbox and run the network on one RGB image of any size (blocks for the inference time)."""
        tensor, box = self.letterbox(image_rgb)
        pred, protos = self._session.run(self._output_names, {self._input_name: tensor})
        return YoloRaw(np.asarray(pred[0], np.float32), np.asarray(protos[0], np.float32), box)

    def detect(self, raw: YoloRaw, thresholds: Thresholds | None = None) -> Instances:
        """Boxes, classes, scores and masks in camera-image pixels, best first (pure numpy)."""
        t = thresholds or self.default_thresholds
        if self.end2end:
            rows = raw.predictions[raw.predictions[:, 4] > t.entity_score][: t.max_detections]
            boxes, scores, classes, coeffs = rows[:, :4], rows[:, 4], rows[:, 5].astype(np.int64), rows[:, 6:]
        else:
            boxes, scores, classes, coeffs = _nms(raw.predictions, len(self.class_names), t)
        boxes = _boxes_to_image(boxes, raw.letterbox)
        masks, nonempty = _masks(raw.protos, coeffs, boxes, raw.letterbox.image_hw, t.mask_threshold)
        if nonempty.all():
            return Instances(boxes, classes, scores, masks)
        # as Ultralytics: an instance whose mask is empty is dropped
        return Instances(boxes[nonempty], classes[nonempty], scores[nonempty], masks[nonempty])

    def postprocess(self, raw: YoloRaw, thresholds: Thresholds | None = None) -> SceneGraph:
        t = thresholds or self.default_thresholds
        return instances_to_graph(self.detect(raw, t), self.class_names, t.min_area_px)


def _nms(pred: F32, nc: int, t: Thresholds) -> tuple[F32, F32, NDArray[np.int64], F32]:
    """Best class per candidate above ``entity_score``, then greedy class-aware NMS at ``nms_iou``.

    Returns xyxy boxes at input resolution, scores, classes and mask coefficients, best first.
    """
    cls_scores = pred[4 : 4 + nc]
    best = cls_scores.max(0)
    cand = np.flatnonzero(best > t.entity_score)
    if cand.size == 0 or t.max_detections == 0:
        return np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64), pred[4 + nc :, :0].T
    x = pred[:, cand].T
    scores = best[cand]
    classes = cls_scores[:, cand].argmax(0).astype(np.int64)
    xy, wh = x[:, :2], x[:, 2:4] / 2
    boxes = np.concatenate([xy - wh, xy + wh], axis=1)
    order = np.argsort(-scores, kind="stable")[:MAX_NMS]
    shifted = boxes + (classes * MAX_WH)[:, None].astype(np.float32)
    area = (shifted[:, 2] - shifted[:, 0]) * (shifted[:, 3] - shifted[:, 1])
    kept: list[int] = []
    while order.size and len(kept) < t.max_detections:
        i, rest = int(order[0]), order[1:]
        kept.append(i)
        lt = np.maximum(shifted[i, :2], shifted[rest, :2])
        rb = np.minimum(shifted[i, 2:], shifted[rest, 2:])
        inter = np.prod(np.clip(rb - lt, 0, None), axis=1)
        iou = inter / (area[i] + area[rest] - inter)
        order = rest[iou <= t.nms_iou]
    k = np.asarray(kept, dtype=np.int64)
    return boxes[k], scores[k], classes[k], x[k, 4 + nc :]


def _boxes_to_image(boxes: F32, box: Letterbox) -> F32:
    """Input-resolution xyxy boxes to camera-image pixels, clipped to the image."""
    h, w = box.image_hw
    (nh, nw) = box.new_hw
    out = boxes.astype(np.float32).copy()
    out[:, [0, 2]] = (out[:, [0, 2]] - box.left) / (nw / w)
    out[:, [1, 3]] = (out[:, [1, 3]] - box.top) / (nh / h)
    out[:, [0, 2]] = out[:, [0, 2]].clip(0, w)
    out[:, [1, 3]] = out[:, [1, 3]].clip(0, h)
    return out


def _bilinear(n_out: int, n_in: int) -> F32:
    """(n_out, n_in) weights of a 1-D bilinear resize with half-pixel centres (OpenCV's and PyTorch's
    ``align_corners=False``): row i holds the two source weights of output pixel i."""
    src = np.maximum((np.arange(n_out, dtype=np.float64) + 0.5) * (n_in / n_out) - 0.5, 0.0)
    lo = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
    hi = np.minimum(lo + 1, n_in - 1)
    frac = src - lo
    weights = np.zeros((n_out, n_in), dtype=np.float64)
    np.add.at(weights, (np.arange(n_out), lo), 1.0 - frac)
    np.add.at(weights, (np.arange(n_out), hi), frac)
    return weights.astype(np.float32)


def _sparse(weights: F32) -> tuple[NDArray[np.int64], F32]:
    """A resize matrix with few non-zeros per row as (n_out, K) source indices and (n_out, K) weights."""
    k = max(int((weights != 0).sum(1).max()), 1)
    idx = np.argsort(-np.abs(weights), axis=1, kind="stable")[:, :k]
    return idx, np.take_along_axis(weights, idx, axis=1)


def _masks(
    protos: F32, coeffs: F32, boxes: F32, image_hw: tuple[int, int], threshold: float
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """(N, H, W) masks at image resolution, as Ultralytics' ``process_mask_native``, and which are non-empty.

    Ultralytics upsamples the mask logits by the smallest factor that makes the letterbox padding whole
    pixels, crops the image's content, resizes that bilinearly to the image, thresholds and cuts it to the
    box. Both resizes are linear, so here they are one (H, h) and one (W, w) matrix of a few non-zeros per
    row, applied to the rows and columns inside each box only: the same mask for a fraction of the work.
    """
    h, w = image_hw
    nm, mh, mw = protos.shape
    out = np.zeros((len(coeffs), h, w), dtype=bool)
    nonempty = np.zeros(len(coeffs), dtype=bool)
    if len(coeffs) == 0:
        return out, nonempty
    gain = min(4 * mh / h, 4 * mw / w)
    pad = (4 * mh - max(round(h * gain), 1)) | (4 * mw - max(round(w * gain), 1))
    f = 4 // math.gcd(4, pad | pad // 2)
    ih, iw = f * mh, f * mw
    g = min(ih / h, iw / w)
    ch, cw = max(round(h * g), 1), max(round(w * g), 1)
    top, left = round((ih - ch) / 2 - 0.1), round((iw - cw) / 2 - 0.1)
    row_idx, row_w = _sparse(_bilinear(h, ch) @ _bilinear(ih, mh)[top : top + ch])  # (h, K) over mh
    col_idx, col_w = _sparse(_bilinear(w, cw) @ _bilinear(iw, mw)[left : left + cw])  # (w, K) over mw
    if 0 < threshold < 1:
        logit_threshold = math.log(threshold / (1 - threshold))
    else:
        logit_threshold = -math.inf if threshold <= 0 else math.inf
    logits = (coeffs.astype(np.float32) @ protos.reshape(nm, -1)).reshape(-1, mh, mw)
    for i, (x0, y0, x1, y1) in enumerate(boxes.tolist()):
        # pixel centres inside [x0, x1) x [y0, y1), as Ultralytics' crop_mask compares indices with the box
        r0, r1 = min(max(math.ceil(y0), 0), h), min(max(math.ceil(y1), 0), h)
        c0, c1 = min(max(math.ceil(x0), 0), w), min(max(math.ceil(x1), 0), w)
        if r1 <= r0 or c1 <= c0:
            continue
        rows = (logits[i][row_idx[r0:r1]] * row_w[r0:r1, :, None]).sum(1)  # (r, mw)
        roi = (rows[:, col_idx[c0:c1]] * col_w[None, c0:c1]).sum(2) > logit_threshold  # (r, c)
        out[i, r0:r1, c0:c1] = roi
        nonempty[i] = roi.any()
    return out, nonempty
