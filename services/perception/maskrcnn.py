"""torchvision Mask R-CNN exports (``torch.onnx.export`` of ``maskrcnn_resnet50_fpn`` and kin) run with onnxruntime.

The graph holds torchvision's own pre- and post-processing (normalisation, resize, box decoding, NMS, mask
paste); this adapter feeds it a 0..1 RGB image, keeps the instances above the score threshold and
binarises their pasted mask probabilities, as a torchvision user does with the model in eval mode.
"""

from __future__ import annotations

import json
import logging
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
DEFAULT_THRESHOLDS = Thresholds(entity_score=0.5, mask_threshold=0.5, max_detections=100)

# torchvision's COCO category names, indexed by the label ids its detection models output.
COCO_CATEGORIES: tuple[str, ...] = (
    "__background__", "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat",
    "traffic light", "fire hydrant", "N/A", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse",
    "sheep", "cow", "elephant", "bear", "zebra", "giraffe", "N/A", "backpack", "umbrella", "N/A", "N/A", "handbag",
    "tie", "suitcase", "frisbee", "skis", "snowboard", "sports ball", "kite", "baseball bat", "baseball glove",
    "skateboard", "surfboard", "tennis racket", "bottle", "N/A", "wine glass", "cup", "fork", "knife", "spoon",
    "bowl", "banana", "apple", "sandwich", "orange", "broccoli", "carrot", "hot dog", "pizza", "donut", "cake",
    "chair", "couch", "potted plant", "bed", "N/A", "dining table", "N/A", "N/A", "toilet", "N/A", "tv", "laptop",
    "mouse", "remote", "keyboard", "cell phone", "microwave", "oven", "toaster", "sink", "refrigerator", "N/A",
    "book", "clock", "vase", "scissors", "teddy bear", "hair drier", "toothbrush",
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class MaskRCNNRaw:
    """One frame's outputs; boxes and masks are at the network input's resolution ``input_hw``."""

    boxes: F32  # (N, 4) xyxy
    labels: NDArray[np.int64]  # (N,)
    scores: F32  # (N,)
    masks: F32  # (N, 1, h, w) mask probabilities pasted into the input image
    image_hw: tuple[int, int]
    input_hw: tuple[int, int]


def _class_names(meta: dict[str, str]) -> list[str]:
    """The label names: metadata ``names`` (a JSON list, index = label id) when the export carries it, else COCO."""
    if "names" not in meta:
        return list(COCO_CATEGORIES)
    try:
        names = json.loads(meta["names"])
    except json.JSONDecodeError as e:
        raise ModelContractError(f"metadata names is not a JSON list of class names: {e}") from e
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise ModelContractError(f"metadata names must be a JSON list of strings, got {meta['names'][:80]!r}")
    return names


class MaskRCNNDetector:
    """A torchvision Mask R-CNN export; build it with :meth:`from_session`."""

    kind: Literal["maskrcnn"] = "maskrcnn"

    def __init__(
        self, session: ort.InferenceSession, name: str, class_names: list[str], input_hw: tuple[int, int] | None
    ) -> None:
        self._session = session
        self._input_name = session.get_inputs()[0].name
        self._output_names = [o.name for o in session.get_outputs()]
        self.name = name
        self.class_names = class_names
        self._input_hw = input_hw
        self.default_thresholds = DEFAULT_THRESHOLDS

    @property
    def input_hw(self) -> tuple[int, int] | None:
        return self._input_hw

    @classmethod
    def from_session(
        cls, session: ort.InferenceSession, path: Path, input_hw: tuple[int, int] | None = None
    ) -> MaskRCNNDetector:
        """Check the input is one [3, H, W] image and the size fits it; no probe run (one costs seconds).

        Raises ModelContractError naming what does not fit.
        """
        inputs = session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 3 or inputs[0].shape[0] != 3:
            shapes = [i.shape for i in inputs]
            raise ModelContractError(f"a Mask R-CNN export takes one [3, H, W] image, this one takes {shapes}")
        fixed = inputs[0].shape[1:]
        if all(isinstance(d, int) for d in fixed):
            if input_hw is not None and tuple(fixed) != input_hw:
                raise ModelContractError(
                    f"input_size {list(input_hw)} differs from the export's fixed input {fixed}: export with "
                    "dynamic_axes on the image or leave input_size empty"
                )
            input_hw = (int(fixed[0]), int(fixed[1]))
        meta = dict(session.get_modelmeta().custom_metadata_map)
        detector = cls(session, path.stem, _class_names(meta), input_hw)
        log.info("loaded Mask R-CNN export %s (input %s)", path.name, input_hw or "camera size")
        return detector

    def infer(self, image_rgb: NDArray[np.uint8]) -> MaskRCNNRaw:
        """Run the network on one RGB image (resized to ``input_hw`` when set; blocks for the inference time)."""
        if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
            raise ValueError(f"image must be (H, W, 3) RGB, got shape {image_rgb.shape}")
        h, w = image_rgb.shape[:2]
        ih, iw = self._input_hw or (h, w)
        image = image_rgb if (ih, iw) == (h, w) else cv2.resize(image_rgb, (iw, ih), interpolation=cv2.INTER_LINEAR)
        tensor = np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32)
        tensor *= np.float32(1 / 255)
        boxes, labels, scores, masks = self._session.run(self._output_names, {self._input_name: tensor})
        return MaskRCNNRaw(
            np.asarray(boxes, np.float32), np.asarray(labels, np.int64), np.asarray(scores, np.float32),
            np.asarray(masks, np.float32), (h, w), (ih, iw),
        )  # fmt: skip

    def detect(self, raw: MaskRCNNRaw, thresholds: Thresholds | None = None) -> Instances:
        """Instances above ``entity_score``, best first, masks binarised at ``mask_threshold`` (pure numpy)."""
        t = thresholds or self.default_thresholds
        order = np.argsort(-raw.scores, kind="stable")
        keep = order[raw.scores[order] > t.entity_score][: t.max_detections]
        boxes, probs = raw.boxes[keep], raw.masks[keep, 0]
        (h, w), (ih, iw) = raw.image_hw, raw.input_hw
        if (ih, iw) != (h, w):
            boxes = boxes * np.array([w / iw, h / ih, w / iw, h / ih], dtype=np.float32)
            probs = (
                np.stack([cv2.resize(p, (w, h), interpolation=cv2.INTER_LINEAR) for p in probs])
                if len(probs)
                else np.zeros((0, h, w), np.float32)
            )
        return Instances(boxes.astype(np.float32), raw.labels[keep], raw.scores[keep], probs > t.mask_threshold)

    def postprocess(self, raw: MaskRCNNRaw, thresholds: Thresholds | None = None) -> SceneGraph:
        t = thresholds or self.default_thresholds
        return instances_to_graph(self.detect(raw, t), self.class_names, t.min_area_px)
