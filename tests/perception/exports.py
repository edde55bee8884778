"""Real detector exports built offline from random weights: Ultralytics YOLO-seg and torchvision Mask R-CNN.

Random weights give degenerate outputs: YOLO's activations fade to zero through untrained batch norms (so
every anchor scores the same) and its class prior keeps every score near 1e-4; Mask R-CNN's random box
regressions squash boxes to slivers a pixel wide. So the YOLO builder sets the batch-norm statistics on the
test images and raises the class prior, and the Mask R-CNN builder zeroes the box regressions (boxes are
the anchors); every other weight stays random and the export is the framework's own.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from services.perception.instances import Instances
from services.perception.postprocess import mask_iou_matrix
from shared.messages import RGBDFrame
from tests.perception.scenes import camera_pose, render_boxes

CLASS_PRIOR_SHIFT = 4.5
T_MAP_CAMERA = camera_pose((0.0, 0.0, 1.2), yaw=0.0, pitch=0.5)


def noisy_frame(seed: int = 0) -> RGBDFrame:
    """A 480x640 RGB-D frame of a few coloured boxes before a wall 3.5 m away, colour with sensor-like noise."""
    boxes = [
        ((1.5, 0.2, 0.85), (0.08, 0.08, 0.25), (30, 60, 200)),
        ((1.4, -0.3, 0.8), (0.3, 0.3, 0.12), (200, 30, 30)),
        ((2.2, 0.6, 0.5), (0.6, 0.5, 1.0), (40, 160, 60)),
    ]
    frame = render_boxes(T_MAP_CAMERA, boxes, seq=seed, background_m=3.5)
    rgb = np.frombuffer(frame.rgb, np.uint8).reshape(480, 640, 3).astype(np.int64)
    rng = np.random.default_rng(seed)
    noisy = np.clip(rgb + rng.integers(-40, 41, rgb.shape), 0, 255).astype(np.uint8)
    return msgspec.structs.replace(frame, rgb=noisy.tobytes())


def noisy_view(seed: int = 0) -> NDArray[np.uint8]:
    """The (480, 640, 3) RGB image of :func:`noisy_frame`."""
    return np.frombuffer(noisy_frame(seed).rgb, np.uint8).reshape(480, 640, 3)


def offline_ultralytics(config_dir: Path) -> None:
    """Ultralytics never reaches for the network and keeps its settings file under ``config_dir``."""
    os.environ["YOLO_OFFLINE"] = "True"
    os.environ["YOLO_CONFIG_DIR"] = str(config_dir)
    os.environ["YOLO_VERBOSE"] = "False"


def export_yolo_seg(
    folder: Path,
    yaml: str = "yolo11n-seg.yaml",
    imgsz: int = 640,
    nms: bool | None = None,
    seed: int = 0,
    images: list[NDArray[np.uint8]] | None = None,
) -> Path:
    """``YOLO(yaml)`` with random weights, batch norms set on noisy test images, exported to ONNX.

    ``nms``: Ultralytics' export option: None = the head that needs NMS after the graph, False = the
    NMS-free one-to-one head (YOLO26's ``end2end``), True = NMS inside the graph. ``images``: the RGB
    images the batch norms are set on (default: two noisy views); parity needs scores that do not
    saturate to 1.0 on the images compared, or NMS between tied boxes has no defined order.
    """
    import torch
    from ultralytics import YOLO

    offline_ultralytics(folder / "ultralytics")
    torch.manual_seed(seed)
    model = YOLO(yaml)
    net = model.model
    for module in net.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.reset_running_stats()
            module.momentum = None  # a plain average over the calibration batch
    calibration = np.stack(images if images is not None else [noisy_view(s) for s in range(2)])
    batch = torch.from_numpy(calibration).permute(0, 3, 1, 2).float() / 255
    net.train()
    with torch.no_grad():
        net(torch.nn.functional.interpolate(batch, size=(imgsz, imgsz)))
    net.eval()
    with torch.no_grad():  # Ultralytics' prior makes every class score ~1e-4: raise it so a few hundred pass 0.25
        head = net.model[-1]
        for branch in [*head.cv3, *getattr(head, "one2one_cv3", [])]:
            branch[-1].bias += CLASS_PRIOR_SHIFT
    with warnings.catch_warnings():  # the tracer warns about shape-dependent branches
        warnings.simplefilter("ignore")
        path = Path(model.export(format="onnx", imgsz=imgsz, nms=nms, verbose=False))
    suffix = {None: "", False: "-end2end", True: "-nms"}[nms]
    target = folder / f"{Path(yaml).stem}-{imgsz}{suffix}.onnx"
    path.replace(target)
    return target


def build_maskrcnn(height: int = 240, width: int = 320, detections: int = 20, seed: int = 0) -> object:
    """torchvision's ``maskrcnn_resnet50_fpn`` with random weights in eval mode, resizing to ``height`` x ``width``
    (the size it is fed, so its internal resize is the identity) and keeping at most ``detections``."""
    import torch
    import torchvision

    torch.manual_seed(seed)
    model = torchvision.models.detection.maskrcnn_resnet50_fpn(
        weights=None, weights_backbone=None, min_size=height, max_size=width, box_detections_per_img=detections
    )
    with torch.no_grad():  # random box regressions squash boxes to slivers: keep the anchors' sizes instead
        for layer in (model.rpn.head.bbox_pred, model.roi_heads.box_predictor.bbox_pred):
            layer.weight.zero_()
            layer.bias.zero_()
    return model.eval()


def export_maskrcnn(model: object, path: Path, height: int = 240, width: int = 320) -> Path:
    """``torch.onnx.export`` of a torchvision Mask R-CNN as torchvision's own ONNX tests do: one [3, H, W] image
    in (free size), boxes / labels / scores / masks out."""
    import torch

    image = torch.rand(3, height, width)
    with warnings.catch_warnings():  # the tracer warns about torchvision's data-dependent shapes
        warnings.simplefilter("ignore")
        torch.onnx.export(
            model, ([image],), str(path), opset_version=17, dynamo=False,
            input_names=["images"], output_names=["boxes", "labels", "scores", "masks"],
            dynamic_axes={"images": [1, 2], "boxes": [0], "labels": [0], "scores": [0], "masks": [0, 2, 3]},
        )  # fmt: skip
    return path


def match(
    adapter: Instances, masks: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32]]:
    """Hungarian matching on mask IoU: adapter rows, reference rows, their IoUs."""
    iou = mask_iou_matrix(adapter.masks, masks)
    rows, cols = linear_sum_assignment(-iou)
    return rows, cols, iou[rows, cols]


def ultralytics_predict(path: Path, rgb: NDArray[np.uint8], imgsz: int, conf: float, iou: float) -> Any:
    from ultralytics import YOLO

    offline_ultralytics(path.parent / "ultralytics")
    model = YOLO(str(path), task="segment")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # the predictor takes BGR; retina_masks: masks at the original image's size, as the adapter gives them
        return model.predict(rgb[..., ::-1].copy(), imgsz=imgsz, conf=conf, iou=iou, retina_masks=True)[0]


def score_gap_threshold(scores: NDArray[np.float32], below: int) -> float:
    """A threshold in the widest gap among the ``below`` best scores, so tiny numeric differences between
    torch and onnxruntime cannot move an instance across it."""
    s = np.sort(scores)[::-1][:below]
    gaps = s[:-1] - s[1:]
    k = int(np.argmax(gaps[3:])) + 3  # keep at least 4
    if gaps[k] <= 1e-3:
        raise ValueError(f"scores too close to split: {s}")
    return float((s[k] + s[k + 1]) / 2)
