"""Scene-graph post-processing of raw model outputs (``maskformer`` and ``psgtr`` layouts), pure numpy.

Everything here runs at mask resolution (model input size / ``mask_stride``); callers upsample the
final masks to the camera image with :func:`upsample_mask`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import msgspec
import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]
Bool = NDArray[np.bool_]
PostprocessKind = Literal["maskformer", "psgtr"]


class Thresholds(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Post-processing thresholds; :meth:`for_kind` gives the defaults of each scene-graph layout.

    ``min_area_px`` counts pixels at mask resolution (the camera image's for yolo-seg and maskrcnn).
    """

    entity_score: float = 0.5  # class probability an entity (psgtr: subject and object) must exceed
    mask_threshold: float = 0.5  # sigmoid probability of a mask pixel
    overlap: float = 0.8  # maskformer: share of a mask that must survive the pixel assignment
    min_area_px: int = 4  # segments smaller than this are dropped
    relation_score: float = 0.3  # predicate probability a relation must exceed
    max_relations: int = 100  # top-K triplets over slots x predicates
    merge_iou: float = 0.5  # psgtr: same-class masks (and duplicate triplets) above this IoU merge
    nms_iou: float = 0.7  # yolo-seg: a box overlapping a better one of its class above this IoU is suppressed
    max_detections: int = 300  # yolo-seg and maskrcnn: instances kept per frame, best first

    def __post_init__(self) -> None:
        for name in ("entity_score", "mask_threshold", "overlap", "relation_score", "merge_iou", "nms_iou"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"threshold {name}={value} is outside [0, 1]")
        if self.min_area_px < 0 or self.max_relations < 0 or self.max_detections < 0:
            raise ValueError("min_area_px, max_relations and max_detections must be >= 0")

    @classmethod
    def for_kind(cls, kind: PostprocessKind, overrides: dict[str, float | int] | None = None) -> Thresholds:
        """Defaults of a layout (psgtr follows OpenPSG: masks at 0.85), then ``overrides`` (e.g. model metadata)."""
        base: dict[str, float | int] = {"mask_threshold": 0.85} if kind == "psgtr" else {}
        base.update(overrides or {})
        return msgspec.convert(base, cls)


@dataclass(frozen=True, slots=True)
class RawOutputs:
    """One frame's model outputs without the batch axis.

    ``image_height``/``image_width`` are the size of the image given to ``infer`` (pixels), before resizing.
    """

    entity_logits: F32  # (E, C+1), no-entity last
    mask_logits: F32  # (E, H/s, W/s)
    rel_pairs: NDArray[np.int64]  # (R, 2) subject, object entity indices
    rel_logits: F32  # (R, P+1), no-relation at 0
    image_height: int
    image_width: int


@dataclass(frozen=True, slots=True)
class SGEntity:
    """One panoptic segment; ``mask`` is (H/s, W/s) at mask resolution of the model input."""

    label: str
    class_id: int
    score: float
    mask: Bool
    isthing: bool


@dataclass(frozen=True, slots=True)
class SGRelation:
    """``entities[subject_idx] predicate entities[object_idx]`` with its score in [0, 1]."""

    subject_idx: int
    predicate: str
    object_idx: int
    score: float


@dataclass(frozen=True, slots=True)
class SceneGraph:
    entities: list[SGEntity] = field(default_factory=list)
    relations: list[SGRelation] = field(default_factory=list)


@dataclass(frozen=True, slots=True)
class Vocabulary:
    """The label spaces of a model: class names (no-entity excluded), thing ids, predicates (no-relation excluded)."""

    class_names: list[str]
    thing_class_ids: frozenset[int]
    predicate_names: list[str]


def softmax(logits: NDArray[np.floating], axis: int = -1) -> F32:
    x = np.asarray(logits, dtype=np.float32)
    x = x - x.max(axis=axis, keepdims=True)
    e = np.exp(x)
    out: F32 = e / e.sum(axis=axis, keepdims=True)
    return out


def sigmoid(logits: NDArray[np.floating]) -> F32:
    x = np.clip(np.asarray(logits, dtype=np.float32), -60.0, 60.0)
    out: F32 = np.reciprocal(1.0 + np.exp(-x))
    return out


def mask_iou_matrix(a: Bool, b: Bool) -> F32:
    """IoU between (N, h, w) and (M, h, w) boolean masks, as (N, M)."""
    n_px = int(np.prod(a.shape[1:]))
    fa = a.reshape(a.shape[0], n_px).astype(np.float32)
    fb = b.reshape(b.shape[0], n_px).astype(np.float32)
    inter = fa @ fb.T
    union = fa.sum(1)[:, None] + fb.sum(1)[None, :] - inter
    out: F32 = np.where(union > 0, inter / np.maximum(union, 1.0), 0.0).astype(np.float32)
    return out


def upsample_mask(mask: Bool, height: int, width: int) -> Bool:
    """Nearest-neighbour resize of an (h, w) mask to (height, width) pixels."""
    out = cv2.resize(mask.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST)
    return out.astype(bool)


def _top_relations(
    rel_probs: F32, subj: NDArray[np.int64], obj: NDArray[np.int64], weight: F32, thresholds: Thresholds
) -> list[tuple[int, int, int, float]]:
    """Top-K (slot, predicate) pairs ranked by ``rel_prob * weight``; returns (subject, object, predicate, score).

    ``rel_probs`` is (R, P) without the no-relation column, ``weight`` (R,) the subject x object entity score.
    Slots whose subject or object is -1 (dropped) or that relate an entity to itself are excluded.
    """
    valid = (subj >= 0) & (obj >= 0) & (subj != obj)
    if not valid.any() or thresholds.max_relations == 0:
        return []
    ranked = np.where(valid[:, None] & (rel_probs > thresholds.relation_score), rel_probs * weight[:, None], -1.0)
    flat = ranked.reshape(-1)
    k = min(thresholds.max_relations, int((flat >= 0).sum()))
    if k == 0:
        return []
    top = np.argpartition(-flat, k - 1)[:k]
    top = top[np.argsort(-flat[top], kind="stable")]
    slots, preds = np.divmod(top, rel_probs.shape[1])
    seen: set[tuple[int, int, int]] = set()
    out = []
    for r, p in zip(slots.tolist(), preds.tolist(), strict=True):
        key = (int(subj[r]), int(obj[r]), p)
        if key in seen:
            continue
        seen.add(key)
        out.append((key[0], key[1], p, float(rel_probs[r, p])))
    return out


def maskformer(raw: RawOutputs, vocab: Vocabulary, thresholds: Thresholds) -> SceneGraph:
    """MaskFormer panoptic inference plus pairwise relations.

    Entities whose best class is not no-entity and whose probability exceeds ``entity_score`` are kept;
    every pixel goes to the kept mask with the highest score x mask probability; a segment survives when
    it keeps ``overlap`` of its own thresholded mask and at least ``min_area_px`` pixels. Stuff segments of
    one class merge into one entity. A relation slot's score is its predicate probability; slots rank by that
    times the subject and object entity scores.
    """
    num_classes = len(vocab.class_names)
    probs = softmax(raw.entity_logits)
    labels = probs.argmax(axis=1)
    scores = probs[np.arange(probs.shape[0]), labels]
    keep = np.flatnonzero((labels < num_classes) & (scores > thresholds.entity_score))
    entity_of_query = np.full(probs.shape[0], -1, dtype=np.int64)
    if keep.size == 0:
        return SceneGraph()
    mask_probs = sigmoid(raw.mask_logits[keep])
    owner = (scores[keep, None, None] * mask_probs).argmax(axis=0)
    own = (owner[None] == np.arange(keep.size)[:, None, None]) & (mask_probs >= thresholds.mask_threshold)
    own_area = own.reshape(keep.size, -1).sum(1)
    orig_area = (mask_probs >= thresholds.mask_threshold).reshape(keep.size, -1).sum(1)
    survives = (
        (orig_area > 0)
        & (own_area >= max(thresholds.min_area_px, 1))
        & (own_area >= thresholds.overlap * np.maximum(orig_area, 1))
    )

    entities: list[SGEntity] = []
    stuff_entity: dict[int, int] = {}
    for k in np.flatnonzero(survives).tolist():
        q, c = int(keep[k]), int(labels[keep[k]])
        isthing = c in vocab.thing_class_ids
        if not isthing and c in stuff_entity:
            e = stuff_entity[c]
            prev = entities[e]
            merged = SGEntity(prev.label, c, max(prev.score, float(scores[q])), prev.mask | own[k], False)
            entities[e] = merged
            entity_of_query[q] = e
            continue
        entity_of_query[q] = len(entities)
        if not isthing:
            stuff_entity[c] = len(entities)
        entities.append(SGEntity(vocab.class_names[c], c, float(scores[q]), own[k], isthing))
    if not entities:  # confident queries whose masks are all empty: an empty view
        return SceneGraph()

    subj = entity_of_query[raw.rel_pairs[:, 0]]
    obj = entity_of_query[raw.rel_pairs[:, 1]]
    ent_scores = np.array([e.score for e in entities], dtype=np.float32)
    weight = np.where((subj >= 0) & (obj >= 0), ent_scores[np.maximum(subj, 0)] * ent_scores[np.maximum(obj, 0)], 0.0)
    rel_probs = softmax(raw.rel_logits)[:, 1:]
    triplets = _top_relations(rel_probs, subj, obj, weight.astype(np.float32), thresholds)
    relations = [SGRelation(s, vocab.predicate_names[p], o, score) for s, o, p, score in triplets]
    return SceneGraph(entities, relations)


def psgtr(raw: RawOutputs, vocab: Vocabulary, thresholds: Thresholds) -> SceneGraph:
    """OpenPSG PSGTR post-processing: E = 2N (subjects then objects), slot r pairs (r, N + r).

    1. Top ``max_relations`` over slot x predicate by predicate probability (no-relation excluded).
    2. Keep triplets with subject and object class probability > ``entity_score`` and predicate > ``relation_score``.
    3. Masks binarised at sigmoid > ``mask_threshold`` (0.85); duplicate triplets (same labels and predicate,
       both mask IoUs > ``merge_iou``) dropped.
    4. Subject/object masks of one class with IoU > ``merge_iou`` (any IoU for stuff) become one entity.
    5. Pixels go to the highest-scoring entity covering them (uncovered pixels stay void, unlike OpenPSG's
       no-void argmax); entities left under ``min_area_px`` and their relations are dropped.
    """
    num_classes = len(vocab.class_names)
    cls_probs = softmax(raw.entity_logits)[:, :num_classes]
    labels = cls_probs.argmax(axis=1)
    scores = cls_probs[np.arange(cls_probs.shape[0]), labels]
    rel_probs = softmax(raw.rel_logits)[:, 1:]
    subj_q, obj_q = raw.rel_pairs[:, 0], raw.rel_pairs[:, 1]

    flat = rel_probs.reshape(-1)
    k = min(thresholds.max_relations, flat.size)
    if k == 0:
        return SceneGraph()
    top = np.argpartition(-flat, k - 1)[:k]
    top = top[np.argsort(-flat[top], kind="stable")]
    slots, preds = np.divmod(top, rel_probs.shape[1])
    r_scores = flat[top]
    ok = (
        (scores[subj_q[slots]] > thresholds.entity_score)
        & (scores[obj_q[slots]] > thresholds.entity_score)
        & (r_scores > thresholds.relation_score)
    )
    slots, preds, r_scores = slots[ok], preds[ok], r_scores[ok]
    if slots.size == 0:
        return SceneGraph()

    bin_masks = sigmoid(raw.mask_logits) > thresholds.mask_threshold
    s_masks, o_masks = bin_masks[subj_q[slots]], bin_masks[obj_q[slots]]
    s_lab, o_lab = labels[subj_q[slots]], labels[obj_q[slots]]
    same = (s_lab[:, None] == s_lab[None]) & (o_lab[:, None] == o_lab[None]) & (preds[:, None] == preds[None])
    dup = same & (mask_iou_matrix(s_masks, s_masks) > thresholds.merge_iou)
    dup &= mask_iou_matrix(o_masks, o_masks) > thresholds.merge_iou
    keep = ~np.triu(dup, k=1).any(axis=0)  # drop a triplet that duplicates a higher-ranked one
    slots, preds, r_scores = slots[keep], preds[keep], r_scores[keep]

    # Candidate entities: each kept triplet's subject and object query, merged by class and IoU.
    queries = np.unique(np.concatenate([subj_q[slots], obj_q[slots]]))
    queries = queries[np.argsort(-scores[queries], kind="stable")]
    cand_masks = bin_masks[queries]
    iou = mask_iou_matrix(cand_masks, cand_masks)
    group_of = np.full(queries.size, -1, dtype=np.int64)
    groups: list[list[int]] = []
    for i in range(queries.size):
        c = int(labels[queries[i]])
        isthing = c in vocab.thing_class_ids
        for g, members in enumerate(groups):
            lead = members[0]
            if int(labels[queries[lead]]) == c and (not isthing or iou[i, lead] > thresholds.merge_iou):
                members.append(i)
                group_of[i] = g
                break
        else:
            group_of[i] = len(groups)
            groups.append([i])

    group_masks = np.stack([cand_masks[m].any(axis=0) for m in groups])
    group_scores = np.array([scores[queries[m[0]]] for m in groups], dtype=np.float32)
    # Highest-scoring group wins a contested pixel; uncovered pixels are void.
    owner = np.where(group_masks, group_scores[:, None, None], -1.0).argmax(axis=0)
    final = group_masks & (owner[None] == np.arange(len(groups))[:, None, None])
    area = final.reshape(len(groups), -1).sum(1)

    entity_of_group = np.full(len(groups), -1, dtype=np.int64)
    entities: list[SGEntity] = []
    for g in np.flatnonzero(area >= max(thresholds.min_area_px, 1)).tolist():
        c = int(labels[queries[groups[g][0]]])
        entity_of_group[g] = len(entities)
        entities.append(SGEntity(vocab.class_names[c], c, float(group_scores[g]), final[g], c in vocab.thing_class_ids))
    entity_of_query = np.full(raw.entity_logits.shape[0], -1, dtype=np.int64)
    entity_of_query[queries] = entity_of_group[group_of]

    relations: list[SGRelation] = []
    seen: set[tuple[int, int, int]] = set()
    for r, p, sc in zip(slots.tolist(), preds.tolist(), r_scores.tolist(), strict=True):
        s, o = int(entity_of_query[subj_q[r]]), int(entity_of_query[obj_q[r]])
        if s < 0 or o < 0 or s == o or (s, o, p) in seen:
            continue
        seen.add((s, o, p))
        relations.append(SGRelation(s, vocab.predicate_names[p], o, float(sc)))
    return SceneGraph(entities, relations)


POSTPROCESSORS = {"maskformer": maskformer, "psgtr": psgtr}
