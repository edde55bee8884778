"""Reader of ``timesight-psg`` exports (``timesight sim export``): frames, panoptic segments, relations, depth, pose.

Layout of an export DIR: ``meta.json`` and per frame ``frames/NNNNNN.{rgb.png,depth.png,panoptic.png,json}``.
Stuff segments of one class are merged into one segment per frame (COCO panoptic convention), and
relations follow the merge.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from shared.messages import CameraInfo

log = logging.getLogger(__name__)

FORMAT = "timesight-psg"
VERSION = 1


class DatasetError(ValueError):
    """An export directory that does not follow the timesight-psg format; the message names the file."""


@dataclass(frozen=True, slots=True)
class Segment:
    """One ground-truth panoptic segment; ``class_id`` indexes the model's class list."""

    label: str
    class_id: int
    isthing: bool
    mask: NDArray[np.bool_]  # (H, W) at export resolution
    object_id: str | None
    colour: str | None


@dataclass(frozen=True, slots=True)
class Frame:
    """One exported frame. ``depth_m`` is float32 metres with NaN = no reading; ``T_map_camera`` (4, 4)."""

    index: int
    world: str
    rgb: NDArray[np.uint8]  # (H, W, 3)
    depth_m: NDArray[np.float32]  # (H, W)
    T_map_camera: NDArray[np.float64]
    segments: list[Segment]
    relations: list[tuple[int, int, int]]  # (subject segment index, predicate id, object segment index)


@dataclass(frozen=True, slots=True)
class ExportMeta:
    classes: list[str]
    thing_classes: list[str]
    predicates: list[str]
    camera: CameraInfo
    depth_scale: float
    frames: int
    worlds: list[str]
    seed: int | None


def read_meta(root: Path) -> ExportMeta:
    path = Path(root) / "meta.json"
    try:
        meta: dict[str, Any] = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise DatasetError(f"{path} does not exist (not a timesight-psg export)") from e
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise DatasetError(f"{path} is format {meta.get('format')!r} v{meta.get('version')}, expected {FORMAT} v1")
    for key in ("classes", "thing_classes", "predicates", "camera", "frames"):
        if key not in meta:
            raise DatasetError(f"{path} lacks {key!r}")
    cam = meta["camera"]
    try:
        camera = CameraInfo(
            width=int(cam["width"]),
            height=int(cam["height"]),
            fx=float(cam["fx"]),
            fy=float(cam["fy"]),
            cx=float(cam["cx"]),
            cy=float(cam["cy"]),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise DatasetError(f"{path} camera is not width/height/fx/fy/cx/cy: {e}") from e
    return ExportMeta(
        classes=list(meta["classes"]),
        thing_classes=list(meta["thing_classes"]),
        predicates=list(meta["predicates"]),
        camera=camera,
        depth_scale=float(meta.get("depth_scale", 0.001)),
        frames=int(meta["frames"]),
        worlds=list(meta.get("worlds", [])),
        seed=meta.get("seed"),
    )


class PSGExport:
    """Random access to an export's frames, with labels mapped onto a model's class and predicate lists.

    Segments whose label the model does not know are left out (void); so are relations touching them.
    """

    def __init__(self, root: Path, class_names: list[str], predicate_names: list[str]) -> None:
        self.root = Path(root)
        self.meta = read_meta(self.root)
        self.class_names = list(class_names)
        self.predicate_names = list(predicate_names)
        self._class_index = {n: i for i, n in enumerate(class_names)}
        self._pred_index = {n: i for i, n in enumerate(predicate_names)}
        self._things = set(self.meta.thing_classes)
        unknown = sorted(set(self.meta.classes) - set(class_names))
        if unknown:
            log.warning("export %s has classes the model lacks (treated as void): %s", root, unknown)
        self.indices = self._frame_indices()

    def _frame_indices(self) -> list[int]:
        frames = self.root / "frames"
        found = sorted(int(p.name.split(".")[0]) for p in frames.glob("*.json"))
        if not found:
            raise DatasetError(f"{frames} holds no frame json files")
        if len(found) != self.meta.frames:
            log.warning("%s says %d frames, found %d", self.root / "meta.json", self.meta.frames, len(found))
        return found

    def __len__(self) -> int:
        return len(self.indices)

    def _path(self, index: int, suffix: str) -> Path:
        return self.root / "frames" / f"{index:06d}.{suffix}"

    def _image(self, index: int, suffix: str, flags: int) -> NDArray[Any]:
        path = self._path(index, suffix)
        img = cv2.imread(str(path), flags)
        if img is None:
            raise DatasetError(f"{path} is missing or unreadable")
        return np.asarray(img)

    def rgb(self, i: int) -> NDArray[np.uint8]:
        bgr = self._image(self.indices[i], "rgb.png", cv2.IMREAD_COLOR)
        return np.ascontiguousarray(bgr[:, :, ::-1])

    def panoptic(self, i: int) -> NDArray[np.uint16]:
        pan = self._image(self.indices[i], "panoptic.png", cv2.IMREAD_UNCHANGED)
        if pan.dtype != np.uint16 or pan.ndim != 2:
            raise DatasetError(f"{self._path(self.indices[i], 'panoptic.png')} is not a 16-bit single-channel png")
        return pan

    def annotation(self, i: int) -> dict[str, Any]:
        path = self._path(self.indices[i], "json")
        try:
            data: dict[str, Any] = json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError) as e:
            raise DatasetError(f"{path} is missing or not JSON: {e}") from e
        return data

    def labelled_segments(
        self, ann: dict[str, Any], pan: NDArray[np.uint16]
    ) -> tuple[NDArray[np.int32], list[tuple[int, bool, dict[str, Any]]], list[tuple[int, int, int]]]:
        """Relabel a panoptic map to merged segment indices 0..K-1 (-1 = void) at its own resolution.

        Returns the index map, per merged segment (class id, isthing, first source segment), and relations
        (subject index, predicate id, object index) deduplicated.
        """
        lut_size = int(pan.max()) + 1
        lut = np.full(max(lut_size, 1), -1, dtype=np.int32)
        merged: list[tuple[int, bool, dict[str, Any]]] = []
        stuff_slot: dict[int, int] = {}
        seg_of_id: dict[int, int] = {}
        for seg in ann.get("segments", []):
            cid = self._class_index.get(seg["label"])
            if cid is None:
                continue
            isthing = bool(seg.get("isthing", seg["label"] in self._things))
            if not isthing and cid in stuff_slot:
                k = stuff_slot[cid]
            else:
                k = len(merged)
                merged.append((cid, isthing, seg))
                if not isthing:
                    stuff_slot[cid] = k
            seg_of_id[int(seg["id"])] = k
            if 0 < int(seg["id"]) < lut.size:
                lut[int(seg["id"])] = k
        relations: set[tuple[int, int, int]] = set()
        for rel in ann.get("relations", []):
            s, o = seg_of_id.get(int(rel["subject"])), seg_of_id.get(int(rel["object"]))
            p = self._pred_index.get(rel["predicate"])
            if s is not None and o is not None and p is not None and s != o:
                relations.add((s, p, o))
        return lut[pan.astype(np.int64)], merged, sorted(relations)

    def frame(self, i: int) -> Frame:
        """Decode frame ``i`` fully (blocks on disk reads)."""
        index = self.indices[i]
        ann = self.annotation(i)
        pan = self.panoptic(i)
        seg_map, merged, relations = self.labelled_segments(ann, pan)
        raw_depth = self._image(index, "depth.png", cv2.IMREAD_UNCHANGED)
        depth = raw_depth.astype(np.float32) * np.float32(self.meta.depth_scale)
        depth[raw_depth == 0] = np.nan
        segments: list[Segment] = []
        keep: dict[int, int] = {}
        for k, (cid, isthing, seg) in enumerate(merged):
            mask = seg_map == k
            if not mask.any():
                continue
            keep[k] = len(segments)
            segments.append(
                Segment(
                    label=self.class_names[cid],
                    class_id=cid,
                    isthing=isthing,
                    mask=mask,
                    object_id=seg.get("object_id"),
                    colour=(seg.get("attributes") or {}).get("colour"),
                )
            )
        rels = [(keep[s], p, keep[o]) for s, p, o in relations if s in keep and o in keep]
        pose = np.asarray(ann["T_map_camera"], dtype=np.float64).reshape(4, 4)
        return Frame(index, str(ann.get("world", "")), self.rgb(i), depth, pose, segments, rels)
