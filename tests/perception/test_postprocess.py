"""maskformer and psgtr post-processing on hand-built raw outputs."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.postprocess import (
    RawOutputs,
    Thresholds,
    Vocabulary,
    mask_iou_matrix,
    maskformer,
    psgtr,
    upsample_mask,
)

VOCAB = Vocabulary(["cup", "table", "floor"], frozenset({0, 1}), ["on", "next to"])
H, W = 12, 16
BIG = 12.0


def one_hot_logits(labels: list[int], num_classes: int = 3) -> np.ndarray:
    """Entity logits whose softmax puts ~1 on ``labels`` (index num_classes = no-entity)."""
    out = np.full((len(labels), num_classes + 1), -BIG, dtype=np.float32)
    out[np.arange(len(labels)), labels] = BIG
    return out


def box_logits(boxes: list[tuple[int, int, int, int]]) -> np.ndarray:
    out = np.full((len(boxes), H, W), -BIG, dtype=np.float32)
    for i, (y0, x0, y1, x1) in enumerate(boxes):
        out[i, y0:y1, x0:x1] = BIG
    return out


def all_pairs(n: int) -> np.ndarray:
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    keep = i != j
    return np.stack([i[keep], j[keep]], axis=1).astype(np.int64)


def maskformer_raw() -> RawOutputs:
    # q0 cup on q1 table; q2 floor; q3 floor (second stuff query); q4 no-entity
    labels = [0, 1, 2, 2, 3]
    boxes = [(2, 2, 5, 5), (5, 0, 9, 10), (9, 0, 12, 8), (9, 8, 12, 16), (0, 0, 12, 16)]
    pairs = all_pairs(5)
    rel = np.full((len(pairs), 3), -BIG, dtype=np.float32)
    rel[:, 0] = BIG
    on = np.flatnonzero((pairs[:, 0] == 0) & (pairs[:, 1] == 1))[0]
    rel[on] = [-BIG, BIG, -BIG]
    ghost = np.flatnonzero((pairs[:, 0] == 4) & (pairs[:, 1] == 1))[0]
    rel[ghost] = [-BIG, -BIG, BIG]  # relation of a no-entity query: must vanish
    return RawOutputs(one_hot_logits(labels), box_logits(boxes), pairs, rel, 240, 320)


def test_maskformer_keeps_entities_merges_stuff_and_maps_relations() -> None:
    sg = maskformer(maskformer_raw(), VOCAB, Thresholds())
    assert [e.label for e in sg.entities] == ["cup", "table", "floor"]
    assert [e.isthing for e in sg.entities] == [True, True, False]
    floor = sg.entities[2]
    assert floor.mask.shape == (H, W)
    assert floor.mask[9:12].all()  # both floor queries merged into one stuff segment
    assert sg.entities[0].mask.sum() == 9
    assert len(sg.relations) == 1
    rel = sg.relations[0]
    assert (rel.subject_idx, rel.predicate, rel.object_idx) == (0, "on", 1)
    assert rel.score == pytest.approx(1.0, abs=1e-4)


def test_maskformer_pixels_are_exclusive_and_thresholds_apply() -> None:
    raw = maskformer_raw()
    sg = maskformer(raw, VOCAB, Thresholds())
    stack = np.stack([e.mask for e in sg.entities])
    assert stack.sum(axis=0).max() == 1
    # min_area larger than the cup drops it, and with it the cup's relation
    sg2 = maskformer(raw, VOCAB, Thresholds(min_area_px=10))
    assert "cup" not in [e.label for e in sg2.entities]
    assert sg2.relations == []
    # a low-confidence query is dropped by entity_score
    soft = raw.entity_logits.copy()
    soft[1] = [0.0, 0.5, 0.0, 0.0]
    sg3 = maskformer(RawOutputs(soft, raw.mask_logits, raw.rel_pairs, raw.rel_logits, 240, 320), VOCAB, Thresholds())
    assert "table" not in [e.label for e in sg3.entities]


def test_maskformer_occluded_query_fails_overlap() -> None:
    # q1 hides under q0 everywhere but one pixel: it keeps 1/9 of its mask < overlap 0.8
    labels = [1, 0]
    boxes = [(0, 0, 6, 6), (1, 1, 4, 4)]
    logits = one_hot_logits(labels)
    logits[1, 0] = BIG - 2.0  # lower score so q0 wins the shared pixels
    masks = box_logits(boxes)
    pairs = all_pairs(2)
    rel = np.zeros((2, 3), dtype=np.float32)
    sg = maskformer(RawOutputs(logits, masks, pairs, rel, 48, 64), VOCAB, Thresholds())
    assert [e.label for e in sg.entities] == ["table"]


def test_maskformer_empty_when_nothing_scores() -> None:
    raw = maskformer_raw()
    logits = one_hot_logits([3, 3, 3, 3, 3])
    sg = maskformer(RawOutputs(logits, raw.mask_logits, raw.rel_pairs, raw.rel_logits, 240, 320), VOCAB, Thresholds())
    assert sg.entities == [] and sg.relations == []


def psgtr_raw() -> RawOutputs:
    """N=4 triplet slots; entities 0..3 subjects, 4..7 objects, pairs (r, 4 + r)."""
    n = 4
    cup = (2, 2, 5, 5)
    table = (5, 0, 9, 10)
    floor_a, floor_b = (9, 0, 12, 8), (9, 8, 12, 16)
    # slot 0: cup on table; slot 1: duplicate of slot 0 (same labels, same masks, lower score);
    # slot 2: table on floor (floor part a); slot 3: cup next to table but subject score too low
    subj_labels = [0, 0, 1, 0]
    obj_labels = [1, 1, 2, 1]
    ent = one_hot_logits(subj_labels + obj_labels)
    ent[3] = [0.3, 0.0, 0.0, 0.2]  # low-confidence subject in slot 3
    masks = box_logits([cup, cup, table, cup, table, table, floor_a, table])
    rel = np.full((n, 3), -BIG, dtype=np.float32)
    rel[0] = [-BIG, BIG, -BIG]
    rel[1] = [-BIG, BIG - 1.0, -BIG]
    rel[2] = [-BIG, BIG, -BIG]
    rel[3] = [-BIG, -BIG, BIG]
    pairs = np.stack([np.arange(n), n + np.arange(n)], axis=1).astype(np.int64)
    del floor_b
    return RawOutputs(ent, masks, pairs, rel, 480, 640)


def test_psgtr_dedups_merges_and_thresholds() -> None:
    sg = psgtr(psgtr_raw(), VOCAB, Thresholds.for_kind("psgtr"))
    labels = sorted(e.label for e in sg.entities)
    assert labels == ["cup", "floor", "table"]  # subject table (slot 2) and object tables merged
    triplets = {(sg.entities[r.subject_idx].label, r.predicate, sg.entities[r.object_idx].label) for r in sg.relations}
    assert triplets == {("cup", "on", "table"), ("table", "on", "floor")}
    assert len(sg.relations) == 2  # the duplicate slot 1 is gone
    stack = np.stack([e.mask for e in sg.entities])
    assert stack.sum(axis=0).max() == 1


def test_psgtr_mask_threshold_is_085() -> None:
    raw = psgtr_raw()
    masks = raw.mask_logits.copy()
    masks[masks > 0] = 1.0  # sigmoid(1) = 0.73 < 0.85: every mask empties
    sg = psgtr(
        RawOutputs(raw.entity_logits, masks, raw.rel_pairs, raw.rel_logits, 480, 640),
        VOCAB,
        Thresholds.for_kind("psgtr"),
    )
    assert sg.entities == [] and sg.relations == []
    assert Thresholds.for_kind("psgtr").mask_threshold == 0.85


def test_psgtr_relation_threshold() -> None:
    raw = psgtr_raw()
    rel = np.zeros_like(raw.rel_logits)  # uniform: predicate probability 1/3 > 0.3 passes, 0.4 fails
    sg = psgtr(
        RawOutputs(raw.entity_logits, raw.mask_logits, raw.rel_pairs, rel, 480, 640),
        VOCAB,
        Thresholds(relation_score=0.4, mask_threshold=0.85),
    )
    assert sg.relations == []


def test_thresholds_refuse_out_of_range() -> None:
    with pytest.raises(ValueError, match="entity_score"):
        Thresholds(entity_score=1.5)
    assert Thresholds.for_kind("maskformer", {"entity_score": 0.7}).entity_score == 0.7


def test_iou_and_upsample() -> None:
    a = np.zeros((2, 4, 4), bool)
    a[0, :2] = True
    a[1, :, :2] = True
    iou = mask_iou_matrix(a, a)
    np.testing.assert_allclose(iou, [[1.0, 1 / 3], [1 / 3, 1.0]], rtol=1e-6)
    up = upsample_mask(a[0], 16, 16)
    assert up.shape == (16, 16) and up[:8].all() and not up[8:].any()
