"""The Detector protocol, and recognising which kind of detector an ONNX file holds."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Literal, Protocol, get_args

import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray

from services.perception.maskrcnn import MaskRCNNDetector
from services.perception.model import SceneGraphModel
from services.perception.postprocess import SceneGraph, Thresholds
from services.perception.session import ModelContractError, open_session
from services.perception.yolo import YoloSegDetector

log = logging.getLogger(__name__)

DetectorKind = Literal["scene-graph", "yolo-seg", "maskrcnn"]
DETECTOR_KINDS: tuple[str, ...] = get_args(DetectorKind)
EXPECTED = (
    "expected a timesight scene-graph model (metadata sg.contract, docs/DETECTORS.md), an Ultralytics "
    "segmentation export (metadata task=segment and names; outputs [1, 4+nc+32, N] and [1, 32, H/4, W/4]) or a "
    "torchvision Mask R-CNN export (input [3, H, W]; outputs boxes [N, 4], labels [N] int64, scores [N], "
    "masks [N, 1, H, W])"
)


class Detector(Protocol):
    """A segmentation network behind one ONNX file; ``infer`` blocks (onnxruntime releases the GIL),
    ``postprocess`` is pure numpy, so a service runs them in different threads, one call at a time each."""

    name: str
    default_thresholds: Thresholds

    @property
    def kind(self) -> DetectorKind: ...

    @property
    def input_hw(self) -> tuple[int, int] | None:
        """(height, width) in pixels the network runs at; None: the camera image's own size."""
        ...

    def infer(self, image_rgb: NDArray[np.uint8]) -> Any:
        """Raw outputs of one (H, W, 3) uint8 RGB image of any size."""
        ...

    def postprocess(self, raw: Any, thresholds: Thresholds | None = None) -> SceneGraph:
        """Entities (and, for scene-graph models, relations) of one frame's raw outputs."""
        ...


def _describe(args: list[ort.NodeArg]) -> str:
    return ", ".join(f"{a.name} {a.type} {a.shape}" for a in args)


def recognise(session: ort.InferenceSession) -> DetectorKind:
    """The detector kind of an open session, from its metadata, inputs and outputs.

    Raises ModelContractError naming the three kinds it expects and what the graph holds instead.
    """
    meta = dict(session.get_modelmeta().custom_metadata_map)
    outputs = session.get_outputs()
    if "sg.contract" in meta:
        return "scene-graph"
    if "task" in meta and "names" in meta:
        if meta["task"] != "segment":
            raise ModelContractError(
                f"this is an Ultralytics {meta['task']!r} export; perception needs instance masks: export a "
                "segmentation model (task=segment, e.g. yolo11n-seg.pt, yoloe-11s-seg.pt)"
            )
        return "yolo-seg"
    ranks = [len(o.shape) for o in outputs]
    types = [o.type for o in outputs]
    if ranks == [2, 1, 1, 4] and types == ["tensor(float)", "tensor(int64)", "tensor(float)", "tensor(float)"]:
        return "maskrcnn"
    raise ModelContractError(
        f"not a detector perception knows: {EXPECTED}; this graph has inputs [{_describe(session.get_inputs())}], "
        f"outputs [{_describe(outputs)}] and metadata keys {sorted(meta)}"
    )


def load_detector(
    path: Path,
    kind: DetectorKind | Literal["auto"] = "auto",
    providers: list[str] | None = None,
    intra_op_threads: int = 2,
    spinning: bool = False,
    input_hw: tuple[int, int] | None = None,
) -> Detector:
    """Open ``path``, recognise its kind (or check it is ``kind``) and build its detector (blocks).

    ``input_hw``: the (height, width) to run a graph with a free input size at (yolo-seg, maskrcnn);
    None: the size the file states, or for Mask R-CNN the camera image's own. Raises ModelContractError.
    """
    path = Path(path)
    session = open_session(path, providers, intra_op_threads, spinning)
    found = recognise(session)
    if kind not in ("auto", found):
        raise ModelContractError(f"perception is configured for a {kind} detector, but {path} holds a {found} one")
    detector: Detector
    if found == "scene-graph":
        if input_hw is not None:
            raise ModelContractError("input_size applies to yolo-seg and maskrcnn; a scene-graph model states its own")
        detector = SceneGraphModel.from_session(session, path)
    elif found == "yolo-seg":
        detector = YoloSegDetector.from_session(session, path, input_hw)
    else:
        detector = MaskRCNNDetector.from_session(session, path, input_hw)
    log.info("detector %s: %s from %s, input %s", detector.name, found, path, detector.input_hw or "camera size")
    return detector
