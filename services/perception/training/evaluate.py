"""Scene-graph metrics (numpy): panoptic quality, per-class IoU, PSG sgdet relation recall, 3D centroid error.

Definitions follow COCO panoptic (match = same class and IoU > 0.5; void-dominated false positives ignored)
and OpenPSG sgdet (a ground-truth triplet is recalled by a top-K predicted triplet with the same subject
label, object label and predicate whose subject and object masks both have IoU >= 0.5; R@K averages over
images, mR@K averages the per-predicate recall over predicates). ``rel_pairs_detected`` is the ceiling any
relation head could reach on these entities: the share of ground-truth triplets whose subject and object are
both matched so by some predicted entity (averaged over images like R@K).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from services.perception.postprocess import SceneGraph, mask_iou_matrix, upsample_mask
from services.perception.training.dataset import Frame
from shared.geometry import backproject, transform_points
from shared.messages import CameraInfo
from shared.vocabulary import OBJECT_CLASSES

Bool = NDArray[np.bool_]


def surface_centroid(mask: Bool, depth_m: NDArray[np.float32], camera: CameraInfo, T_map_camera: Any) -> Any:
    """Mean map-frame point of the masked pixels with a depth reading (metres), or None without any."""
    ys, xs = np.nonzero(mask & np.isfinite(depth_m))
    if ys.size == 0:
        return None
    sx, sy = camera.width / mask.shape[1], camera.height / mask.shape[0]
    p_cam = backproject(camera, (xs + 0.5) * sx - 0.5, (ys + 0.5) * sy - 0.5, depth_m[ys, xs])
    return transform_points(np.asarray(T_map_camera), p_cam).mean(axis=0)


@dataclass
class SceneGraphEvaluator:
    """Accumulates metrics over frames; call :meth:`add` per frame, then :meth:`summary`."""

    class_names: list[str]
    predicate_names: list[str]
    thing_class_ids: set[int]
    camera: CameraInfo
    ks: tuple[int, ...] = (20, 50)
    tp: NDArray[np.float64] = field(init=False)
    fp: NDArray[np.float64] = field(init=False)
    fn: NDArray[np.float64] = field(init=False)
    iou_sum: NDArray[np.float64] = field(init=False)
    inter: NDArray[np.float64] = field(init=False)
    union: NDArray[np.float64] = field(init=False)
    recall: dict[int, list[float]] = field(init=False)
    pairs_detected: list[float] = field(init=False)
    pred_recall: dict[int, dict[int, list[float]]] = field(init=False)
    centroid_errors: list[float] = field(init=False)
    object_labels: dict[str, dict[str, int]] = field(init=False)
    frames: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        n = len(self.class_names)
        self.tp, self.fp, self.fn = np.zeros(n), np.zeros(n), np.zeros(n)
        self.iou_sum, self.inter, self.union = np.zeros(n), np.zeros(n), np.zeros(n)
        self.recall = {k: [] for k in self.ks}
        self.pairs_detected = []
        self.pred_recall = {k: defaultdict(list) for k in self.ks}
        self.centroid_errors = []
        self.object_labels = {}

    def add(self, frame: Frame, sg: SceneGraph) -> None:
        """Score one frame; predicted masks are upsampled to the frame's resolution."""
        self.frames += 1
        h, w = frame.rgb.shape[:2]
        gt_masks = np.stack([s.mask for s in frame.segments]) if frame.segments else np.zeros((0, h, w), bool)
        gt_cls = np.array([s.class_id for s in frame.segments], dtype=np.int64)
        pr_masks = (
            np.stack([upsample_mask(e.mask, h, w) for e in sg.entities]) if sg.entities else np.zeros((0, h, w), bool)
        )
        pr_cls = np.array([e.class_id for e in sg.entities], dtype=np.int64)
        void: Bool = np.logical_not(gt_masks.any(axis=0))
        iou = mask_iou_matrix(gt_masks, pr_masks) if pr_masks.shape[0] else np.zeros((gt_masks.shape[0], 0))
        self._panoptic(gt_masks, gt_cls, pr_masks, pr_cls, void, frame)
        self._semantic(gt_masks, gt_cls, pr_masks, pr_cls)
        self._relations(frame, sg, gt_cls, pr_cls, iou)
        self._labels(frame, sg, iou)

    def _labels(self, frame: Frame, sg: SceneGraph, iou: NDArray[np.floating[Any]]) -> None:
        """Each ground-truth object segment (``OBJECT_CLASSES``): the label of the prediction overlapping it best
        at a mask IoU of at least 0.5, whatever its class, or ``"missed"``: what the model calls the objects a
        planner asks for, and which classes it confuses (a mug read as a cup)."""
        for g, seg in enumerate(frame.segments):
            if seg.label not in OBJECT_CLASSES:
                continue
            p = int(np.argmax(iou[g])) if iou.shape[1] else -1
            label = sg.entities[p].label if p >= 0 and iou[g, p] >= 0.5 else "missed"
            row = self.object_labels.setdefault(seg.label, {})
            row[label] = row.get(label, 0) + 1

    def _panoptic(
        self, gt: Bool, gt_cls: NDArray[np.int64], pr: Bool, pr_cls: NDArray[np.int64], void: Bool, frame: Frame
    ) -> None:
        n_px = void.size
        gf = gt.reshape(gt.shape[0], n_px).astype(np.float32)
        pf = pr.reshape(pr.shape[0], n_px).astype(np.float32)
        inter = pf @ gf.T
        pr_void = pf @ void.reshape(-1).astype(np.float32)
        union = pf.sum(1)[:, None] + gf.sum(1)[None] - inter - pr_void[:, None]
        iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
        iou = np.where(pr_cls[:, None] == gt_cls[None], iou, 0.0)
        matched_pr, matched_gt = set(), set()
        for p, g in zip(*np.nonzero(iou > 0.5), strict=True):  # IoU > 0.5 matches are unique
            matched_pr.add(int(p))
            matched_gt.add(int(g))
            c = int(gt_cls[g])
            self.tp[c] += 1
            self.iou_sum[c] += iou[p, g]
            if c in self.thing_class_ids:
                a = surface_centroid(pr[p], frame.depth_m, self.camera, frame.T_map_camera)
                b = surface_centroid(gt[g], frame.depth_m, self.camera, frame.T_map_camera)
                if a is not None and b is not None:
                    self.centroid_errors.append(float(np.linalg.norm(a - b)))
        for g in set(range(gt.shape[0])) - matched_gt:
            self.fn[int(gt_cls[g])] += 1
        areas = pf.sum(1)
        for p in set(range(pr.shape[0])) - matched_pr:
            if areas[p] > 0 and pr_void[p] / areas[p] > 0.5:
                continue
            self.fp[int(pr_cls[p])] += 1

    def _semantic(self, gt: Bool, gt_cls: NDArray[np.int64], pr: Bool, pr_cls: NDArray[np.int64]) -> None:
        for c in np.union1d(gt_cls, pr_cls).tolist():
            g = gt[gt_cls == c].any(axis=0)
            p = pr[pr_cls == c].any(axis=0)
            self.inter[c] += np.count_nonzero(g & p)
            self.union[c] += np.count_nonzero(g | p)

    def _relations(
        self,
        frame: Frame,
        sg: SceneGraph,
        gt_cls: NDArray[np.int64],
        pr_cls: NDArray[np.int64],
        iou: NDArray[np.floating[Any]],
    ) -> None:
        if not frame.relations:
            return
        gt_trip = np.array(frame.relations, dtype=np.int64)  # (G, 3) subject, predicate, object
        found = (gt_cls[:, None] == pr_cls[None]) & (iou >= 0.5)  # (gt segment, predicted entity): a match
        detected = found.any(axis=1)
        self.pairs_detected.append(float((detected[gt_trip[:, 0]] & detected[gt_trip[:, 2]]).mean()))
        rels = sorted(sg.relations, key=lambda r: -r.score)
        pred_idx = {n: i for i, n in enumerate(self.predicate_names)}
        for k in self.ks:
            hit = np.zeros(len(gt_trip), bool)
            for r in rels[:k]:
                p = pred_idx[r.predicate]
                s, o = r.subject_idx, r.object_idx
                hit |= (gt_trip[:, 1] == p) & found[gt_trip[:, 0], s] & found[gt_trip[:, 2], o]
            self.recall[k].append(float(hit.mean()))
            for p in np.unique(gt_trip[:, 1]).tolist():
                sel = gt_trip[:, 1] == p
                self.pred_recall[k][p].append(float(hit[sel].mean()))

    def summary(self) -> dict[str, Any]:
        """Dataset-level figures: pq/sq/rq (all, things, stuff), per-class iou and pq, R@K, mR@K, the share of
        ground-truth relations whose two entities were detected, centroid error."""
        seen = (self.tp + self.fp + self.fn) > 0
        denom = self.tp + 0.5 * self.fp + 0.5 * self.fn
        pq_c = np.where(denom > 0, self.iou_sum / np.maximum(denom, 1e-9), 0.0)
        sq_c = np.where(self.tp > 0, self.iou_sum / np.maximum(self.tp, 1e-9), 0.0)
        rq_c = np.where(denom > 0, self.tp / np.maximum(denom, 1e-9), 0.0)
        things = np.array([i in self.thing_class_ids for i in range(len(self.class_names))])

        def mean(values: NDArray[np.float64], sel: NDArray[np.bool_]) -> float:
            return float(values[sel].mean()) if sel.any() else 0.0

        out: dict[str, Any] = {
            "frames": self.frames,
            "pq": mean(pq_c, seen),
            "sq": mean(sq_c, seen),
            "rq": mean(rq_c, seen),
            "pq_things": mean(pq_c, seen & things),
            "pq_stuff": mean(pq_c, seen & ~things),
            "per_class_pq": {self.class_names[i]: float(pq_c[i]) for i in np.flatnonzero(seen)},
            "per_class_iou": {
                self.class_names[i]: float(self.inter[i] / self.union[i]) for i in np.flatnonzero(self.union > 0)
            },
        }
        ious = [self.inter[i] / self.union[i] for i in np.flatnonzero(self.union > 0)]
        out["miou"] = float(np.mean(ious)) if ious else 0.0
        for k in self.ks:
            out[f"rel_recall_at_{k}"] = float(np.mean(self.recall[k])) if self.recall[k] else 0.0
            per_pred = {self.predicate_names[p]: float(np.mean(v)) for p, v in sorted(self.pred_recall[k].items())}
            out[f"rel_mean_recall_at_{k}"] = float(np.mean(list(per_pred.values()))) if per_pred else 0.0
            out[f"rel_recall_at_{k}_per_predicate"] = per_pred
        out["rel_pairs_detected"] = float(np.mean(self.pairs_detected)) if self.pairs_detected else 0.0
        errs = np.array(self.centroid_errors)
        out["centroid_error_m_mean"] = float(errs.mean()) if errs.size else None
        out["centroid_error_m_median"] = float(np.median(errs)) if errs.size else None
        out["centroid_matches"] = int(errs.size)
        out["object_labels"] = {
            gt: dict(sorted(row.items(), key=lambda kv: -kv[1])) for gt, row in sorted(self.object_labels.items())
        }
        return out
