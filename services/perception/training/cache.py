"""Training arrays decoded once from exports: images at the input size, segment-index maps at mask resolution.

Decoding PNGs on 2 cores costs more than a training step, so ``build_cache`` writes flat memory-mapped
files under the run directory and training reads batches from them.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from services.perception.training.dataset import PSGExport

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainArrays:
    """N frames: images (N, H, W, 3) uint8; seg (N, h, w) int16 merged-segment index, -1 void;
    segment classes flat with offsets (N + 1); relations (M, 3) int16 (subject, predicate, object) with offsets."""

    images: NDArray[np.uint8]
    seg: NDArray[np.int16]
    seg_classes: NDArray[np.int16]
    seg_offsets: NDArray[np.int64]
    relations: NDArray[np.int16]
    rel_offsets: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def classes_of(self, i: int) -> NDArray[np.int16]:
        return self.seg_classes[self.seg_offsets[i] : self.seg_offsets[i + 1]]

    def relations_of(self, i: int) -> NDArray[np.int16]:
        return self.relations[self.rel_offsets[i] : self.rel_offsets[i + 1]]


def cache_key(roots: list[Path], height: int, width: int, stride: int, classes: list[str], preds: list[str]) -> str:
    parts = [str(Path(r).resolve()) for r in roots] + [f"{height}x{width}/{stride}", *classes, "|", *preds]
    for r in roots:
        meta = Path(r) / "meta.json"
        parts.append(str(meta.stat().st_mtime_ns) if meta.exists() else "-")
    return hashlib.sha1("\n".join(parts).encode()).hexdigest()[:12]


def build_cache(
    roots: list[Path],
    height: int,
    width: int,
    stride: int,
    class_names: list[str],
    predicate_names: list[str],
    cache_dir: Path,
    progress: bool = True,
) -> TrainArrays:
    """Decode every frame of ``roots`` into ``cache_dir/<key>/`` (reused when present; blocks for minutes)."""
    key = cache_key(roots, height, width, stride, class_names, predicate_names)
    out = cache_dir / key
    exports = [PSGExport(r, class_names, predicate_names) for r in roots]
    n = sum(len(e) for e in exports)
    hm, wm = height // stride, width // stride
    if not (out / "index.npz").exists():
        out.mkdir(parents=True, exist_ok=True)
        images = np.lib.format.open_memmap(out / "images.npy", "w+", np.uint8, (n, height, width, 3))
        seg = np.lib.format.open_memmap(out / "seg.npy", "w+", np.int16, (n, hm, wm))
        seg_classes: list[int] = []
        seg_offsets = [0]
        relations: list[tuple[int, int, int]] = []
        rel_offsets = [0]
        bar = tqdm(total=n, desc="decode exports", disable=not progress, unit="frame")
        i = 0
        for ds in exports:
            for j in range(len(ds)):
                rgb = ds.rgb(j)
                images[i] = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)
                seg_map, merged, rels = ds.labelled_segments(ds.annotation(j), ds.panoptic(j))
                small = cv2.resize(seg_map.astype(np.int16), (wm, hm), interpolation=cv2.INTER_NEAREST)
                seg[i] = small
                seg_classes.extend(cid for cid, _, _ in merged)
                seg_offsets.append(len(seg_classes))
                relations.extend(rels)
                rel_offsets.append(len(relations))
                i += 1
                bar.update()
        bar.close()
        images.flush()
        seg.flush()
        np.savez(
            out / "index.npz",
            seg_classes=np.asarray(seg_classes, np.int16),
            seg_offsets=np.asarray(seg_offsets, np.int64),
            relations=np.asarray(relations, np.int16).reshape(-1, 3),
            rel_offsets=np.asarray(rel_offsets, np.int64),
        )
        (out / "source.json").write_text(json.dumps({"roots": [str(r) for r in roots], "frames": n}))
        log.info("cached %d frames at %dx%d in %s", n, height, width, out)
    index = np.load(out / "index.npz")
    return TrainArrays(
        images=np.load(out / "images.npy", mmap_mode="r"),
        seg=np.load(out / "seg.npy", mmap_mode="r"),
        seg_classes=index["seg_classes"],
        seg_offsets=index["seg_offsets"],
        relations=index["relations"],
        rel_offsets=index["rel_offsets"],
    )
