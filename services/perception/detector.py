"""The Detector protocol, its instance results, and recognising which kind of detector an ONNX file holds."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, get_args

import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray

from services.perception.postprocess import SceneGraph, SGEntity, Thresholds
from services.perception.session import ModelContractError, open_session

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


@dataclass(frozen=True, slots=True)
class Instances:
    """Instance segmentation of one image in its own pixels, best score first."""

    boxes_xyxy: NDArray[np.float32]  # (N, 4) x0, y0, x1, y1, pixels of the camera image
    class_ids: NDArray[np.int64]  # (N,) indices into the detector's class names
    scores: NDArray[np.float32]  # (N,) in [0, 1]
    masks: NDArray[np.bool_]  # (N, H, W) at the camera image's resolution


def instances_to_graph(instances: Instances, class_names: list[str], min_area_px: int) -> SceneGraph:
    """Every instance with at least ``min_area_px`` mask pixels becomes a thing entity named by its class;
    a class id outside ``class_names`` is named ``class <id>`` (so a label map sees it as unmapped)."""
    entities = []
    areas = instances.masks.sum(axis=(1, 2))
    for i in np.flatnonzero(areas >= max(min_area_px, 1)).tolist():
        c = int(instances.class_ids[i])
        label = class_names[c] if 0 <= c < len(class_names) else f"class {c}"
        entities.append(SGEntity(label, c, float(instances.scores[i]), instances.masks[i], True))
    return SceneGraph(entities, [])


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
    from services.perception.maskrcnn import MaskRCNNDetector
    from services.perception.model import SceneGraphModel
    from services.perception.yolo import YoloSegDetector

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
