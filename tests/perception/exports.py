"""Real detector exports built offline from random weights: Ultralytics YOLO-seg and torchvision Mask R-CNN.

Random weights give degenerate outputs (YOLO's activations fade to zero through untrained batch norms,
so every anchor scores the same), so each builder first sets the batch-norm statistics on the images it
will be tested on; the weights themselves stay random and the export is the framework's own.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tests.perception.scenes import camera_pose, render_boxes

CLASS_PRIOR_SHIFT = 6.0
T_MAP_CAMERA = camera_pose((0.0, 0.0, 1.2), yaw=0.0, pitch=0.5)


def test_image(seed: int = 0) -> NDArray[np.uint8]:
    """A 480x640 RGB view of a few coloured boxes with sensor-like noise."""
    boxes = [
        ((1.5, 0.2, 0.85), (0.08, 0.08, 0.25), (30, 60, 200)),
        ((1.4, -0.3, 0.8), (0.3, 0.3, 0.12), (200, 30, 30)),
        ((2.2, 0.6, 0.5), (0.6, 0.5, 1.0), (40, 160, 60)),
    ]
    frame = render_boxes(T_MAP_CAMERA, boxes)
    rgb = np.frombuffer(frame.rgb, np.uint8).reshape(480, 640, 3).astype(np.int64)
    rng = np.random.default_rng(seed)
    return np.clip(rgb + rng.integers(-40, 41, rgb.shape), 0, 255).astype(np.uint8)


def offline_ultralytics(config_dir: Path) -> None:
    """Ultralytics never reaches for the network and keeps its settings file under ``config_dir``."""
    os.environ["YOLO_OFFLINE"] = "True"
    os.environ["YOLO_CONFIG_DIR"] = str(config_dir)
    os.environ["YOLO_VERBOSE"] = "False"


def export_yolo_seg(folder: Path, yaml: str = "yolo11n-seg.yaml", imgsz: int = 640, seed: int = 0) -> Path:
    """``YOLO(yaml)`` with random weights, batch norms set on noisy test images, exported to ONNX."""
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
    images = np.stack([test_image(s) for s in range(2)])
    batch = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255
    net.train()
    with torch.no_grad():
        net(torch.nn.functional.interpolate(batch, size=(imgsz, imgsz)))
    net.eval()
    with torch.no_grad():  # Ultralytics' prior makes every class score ~1e-4: raise it so a few hundred pass 0.25
        for branch in net.model[-1].cv3:
            branch[-1].bias += CLASS_PRIOR_SHIFT
    path = Path(model.export(format="onnx", imgsz=imgsz, verbose=False))
    target = folder / f"{Path(yaml).stem}-{imgsz}.onnx"
    path.replace(target)
    return target
