"""Small drawn-shape scenes written in the ``timesight-psg`` export format, for tests and smoke training.

Not a substitute for ``timesight sim export``: flat-coloured shapes on a wall/floor backdrop, with
``on`` and ``next to`` relations that follow from how they are drawn.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from shared.geometry import make_transform, pose_to_list
from shared.vocabulary import CLASSES, COLOURS, PREDICATES, THING_CLASSES

COLOUR_RGB = {"red": (200, 30, 30), "green": (30, 170, 60), "blue": (30, 60, 200), "yellow": (220, 200, 40)}
SMALL = ("cup", "book", "bottle", "bowl")


def _camera(height: int, width: int) -> dict[str, float]:
    f = 0.8 * width
    return {"width": width, "height": height, "fx": f, "fy": f, "cx": (width - 1) / 2, "cy": (height - 1) / 2}


def write_frame(root: Path, index: int, height: int, width: int, rng: np.random.Generator, world: str) -> None:
    """Draw one scene: wall, floor, a table with 1-3 small objects on it and maybe a chair beside it."""
    rgb = np.zeros((height, width, 3), np.uint8)
    pan = np.zeros((height, width), np.uint16)
    depth = np.zeros((height, width), np.float32)
    segments: list[dict[str, Any]] = []
    relations: list[dict[str, Any]] = []

    def add(label: str, mask: np.ndarray, colour: str, z_m: float) -> int:
        seg_id = len(segments) + 1
        pan[mask] = seg_id
        rgb[mask] = COLOUR_RGB.get(colour, (128, 128, 128))
        depth[mask] = z_m
        ys, xs = np.nonzero(mask)
        segments.append(
            {
                "id": seg_id,
                "label": label,
                "class_id": CLASSES.index(label),
                "isthing": label in THING_CLASSES,
                "object_id": f"{label}-{seg_id}",
                "bbox": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
                "area": int(mask.sum()),
                "attributes": {"colour": colour},
            }
        )
        return seg_id

    horizon = int(height * rng.uniform(0.35, 0.5))
    yy, xx = np.mgrid[0:height, 0:width]
    add("wall", yy < horizon, "yellow", 4.0)
    floor = add("floor", yy >= horizon, "grey", 3.0)
    tw, th = int(width * rng.uniform(0.3, 0.5)), int(height * rng.uniform(0.15, 0.25))
    tx = int(rng.integers(0, width - tw))
    ty = int(rng.integers(horizon, height - th))
    table = add("table", (yy >= ty) & (yy < ty + th) & (xx >= tx) & (xx < tx + tw), "brown", 2.5)
    relations.append({"subject": table, "predicate": "on", "object": floor})
    placed: list[int] = []
    n_small = int(rng.integers(1, 4))
    slot_w = tw // n_small
    for k in range(n_small):
        label = SMALL[int(rng.integers(len(SMALL)))]
        colour = ("red", "green", "blue")[int(rng.integers(3))]
        r = max(3, int(min(slot_w, th) * rng.uniform(0.2, 0.35)))
        cx = tx + slot_w * k + slot_w // 2
        cy = ty - r // 2
        canvas = np.zeros((height, width), np.uint8)
        if label in ("cup", "bowl"):
            cv2.circle(canvas, (cx, cy), r, 1, -1)
        else:
            cv2.rectangle(canvas, (cx - r // 2, cy - r), (cx + r // 2, cy + r // 2), 1, -1)
        seg = add(label, canvas.astype(bool), colour, 2.4)
        relations.append({"subject": seg, "predicate": "on", "object": table})
        if placed:
            relations.append({"subject": seg, "predicate": "next to", "object": placed[-1]})
            relations.append({"subject": placed[-1], "predicate": "next to", "object": seg})
        placed.append(seg)
    if rng.random() < 0.6 and tx + tw + width // 8 < width:
        cw = width // 8
        chair_mask = (yy >= ty) & (yy < ty + th) & (xx >= tx + tw + 2) & (xx < tx + tw + 2 + cw)
        chair = add("chair", chair_mask, "blue", 2.6)
        relations.append({"subject": chair, "predicate": "on", "object": floor})
        relations.append({"subject": chair, "predicate": "next to", "object": table})

    frames = root / "frames"
    name = f"{index:06d}"
    cv2.imwrite(str(frames / f"{name}.rgb.png"), rgb[:, :, ::-1])
    cv2.imwrite(str(frames / f"{name}.depth.png"), np.rint(depth * 1000.0).astype(np.uint16))
    cv2.imwrite(str(frames / f"{name}.panoptic.png"), pan)
    pose = make_transform(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), [0.0, 0.0, 1.2])
    ann = {"world": world, "T_map_camera": pose_to_list(pose), "segments": segments, "relations": relations}
    (frames / f"{name}.json").write_text(json.dumps(ann))


def write_synthetic_export(
    root: Path, frames: int, height: int, width: int, rng: np.random.Generator, world: str = "toy"
) -> Path:
    """Write ``frames`` drawn scenes of ``height`` x ``width`` pixels under ``root``; returns ``root``."""
    root = Path(root)
    (root / "frames").mkdir(parents=True, exist_ok=True)
    for i in range(frames):
        write_frame(root, i, height, width, rng, world)
    meta = {
        "format": "timesight-psg",
        "version": 1,
        "classes": list(CLASSES),
        "thing_classes": list(THING_CLASSES),
        "predicates": list(PREDICATES),
        "colours": list(COLOURS),
        "camera": _camera(height, width),
        "depth_scale": 0.001,
        "frames": frames,
        "worlds": [world],
        "seed": None,
    }
    (root / "meta.json").write_text(json.dumps(meta, indent=1))
    return root
