"""Set-prediction losses: class CE with a down-weighted no-entity, mask BCE + dice, and pairwise relation CE."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from torch.nn import functional as F

from services.perception.training.matcher import hungarian_match


@dataclass(frozen=True)
class Target:
    """One image's ground truth at mask resolution: classes (G,), masks (G, h, w) float {0,1}, relations (K, 3)
    as (subject segment, predicate id, object segment)."""

    classes: Tensor
    masks: Tensor
    relations: Tensor


@dataclass(frozen=True)
class LossWeights:
    cls: float = 2.0
    mask_bce: float = 5.0
    mask_dice: float = 5.0
    rel: float = 2.0
    no_entity: float = 0.1  # CE weight of the no-entity class
    unmatched_rel: float = 0.05  # weight of slots touching an unmatched query (all no-relation)


def dice_loss(pred_logits: Tensor, gt: Tensor) -> Tensor:
    p = pred_logits.sigmoid().flatten(1)
    g = gt.flatten(1)
    return (1 - (2 * (p * g).sum(-1) + 1) / (p.sum(-1) + g.sum(-1) + 1)).mean()


def relation_targets(
    num_queries: int, num_predicates: int, rel_pairs: Tensor, q_of_gt: Tensor, relations: Tensor
) -> tuple[Tensor, Tensor]:
    """Soft targets (R, P+1) for the pair slots and a mask (R,) of slots whose two queries are both matched.

    A slot whose matched segments carry several predicates gets a uniform distribution over them;
    every other slot targets no-relation (index 0).
    """
    grid = torch.zeros(num_queries, num_queries, num_predicates + 1)
    if relations.numel():
        qs, qo = q_of_gt[relations[:, 0]], q_of_gt[relations[:, 2]]
        ok = (qs >= 0) & (qo >= 0)
        grid[qs[ok], qo[ok], relations[ok, 1] + 1] = 1.0
    target = grid[rel_pairs[:, 0], rel_pairs[:, 1]]
    positive = target.sum(-1) > 0
    target[~positive, 0] = 1.0
    target = target / target.sum(-1, keepdim=True)
    matched = torch.zeros(num_queries, dtype=torch.bool)
    matched[q_of_gt[q_of_gt >= 0]] = True
    both = matched[rel_pairs[:, 0]] & matched[rel_pairs[:, 1]]
    return target, both


def set_loss(
    cls_logits: Tensor,
    mask_logits: Tensor,
    rel_pairs: Tensor,
    rel_logits: Tensor,
    targets: list[Target],
    w: LossWeights,
) -> tuple[Tensor, dict[str, float]]:
    """Batch loss (scalar) and its parts; cls (B,Q,C+1), masks (B,Q,h,w), rel (B,R,P+1)."""
    b, q, c1 = cls_logits.shape
    p1 = rel_logits.shape[-1]
    cls_target = torch.full((b, q), c1 - 1, dtype=torch.long)
    mask_pred, mask_gt = [], []
    rel_t, rel_w = [], []
    for i, t in enumerate(targets):
        rows, cols = hungarian_match(
            cls_logits[i], mask_logits[i], t.classes, t.masks, (w.cls, w.mask_bce, w.mask_dice)
        )
        rows_t, cols_t = torch.from_numpy(rows), torch.from_numpy(cols)
        cls_target[i, rows_t] = t.classes[cols_t]
        mask_pred.append(mask_logits[i, rows_t])
        mask_gt.append(t.masks[cols_t])
        q_of_gt = torch.full((t.classes.numel(),), -1, dtype=torch.long)
        q_of_gt[cols_t] = rows_t
        target, both = relation_targets(q, p1 - 1, rel_pairs, q_of_gt, t.relations)
        rel_t.append(target)
        rel_w.append(torch.where(both, 1.0, w.unmatched_rel))
    class_weight = torch.ones(c1)
    class_weight[-1] = w.no_entity
    loss_cls = F.cross_entropy(cls_logits.transpose(1, 2), cls_target, weight=class_weight)
    preds, gts = torch.cat(mask_pred), torch.cat(mask_gt)
    if preds.numel():
        loss_bce = F.binary_cross_entropy_with_logits(preds, gts)
        loss_dice = dice_loss(preds, gts)
    else:
        loss_bce = loss_dice = mask_logits.sum() * 0.0
    targets_rel, weights_rel = torch.stack(rel_t), torch.stack(rel_w)
    ce = -(targets_rel * F.log_softmax(rel_logits, -1)).sum(-1)
    loss_rel = (ce * weights_rel).sum() / weights_rel.sum().clamp_min(1.0)
    total = w.cls * loss_cls + w.mask_bce * loss_bce + w.mask_dice * loss_dice + w.rel * loss_rel
    parts = {
        "cls": float(loss_cls.detach()),
        "bce": float(loss_bce.detach()),
        "dice": float(loss_dice.detach()),
        "rel": float(loss_rel.detach()),
    }
    return total, parts
