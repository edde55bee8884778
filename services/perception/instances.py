"""Instance segmentation results of a detector without a scene-graph head (YOLO-seg, Mask R-CNN), and their
scene graph."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from services.perception.postprocess import SceneGraph, SGEntity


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
