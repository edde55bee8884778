"""Hungarian matching of entity queries to ground-truth segments (MaskFormer costs: class, mask BCE, dice)."""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment
from torch import Tensor
from torch.nn import functional as F


def dice_cost(pred_logits: Tensor, gt: Tensor) -> Tensor:
    """(Q, N) pixels x (G, N) {0,1} -> (Q, G) dice cost 1 - 2|a.b| / (|a| + |b|)."""
    p = pred_logits.sigmoid()
    num = 2 * p @ gt.T
    den = p.sum(-1)[:, None] + gt.sum(-1)[None, :]
    return 1 - (num + 1) / (den + 1)


def bce_cost(pred_logits: Tensor, gt: Tensor) -> Tensor:
    """(Q, N) x (G, N) -> (Q, G) mean binary cross-entropy of each query's mask against each gt mask."""
    n = pred_logits.shape[1]
    pos = F.binary_cross_entropy_with_logits(pred_logits, torch.ones_like(pred_logits), reduction="none")
    neg = F.binary_cross_entropy_with_logits(pred_logits, torch.zeros_like(pred_logits), reduction="none")
    return (pos @ gt.T + neg @ (1 - gt).T) / n


@torch.no_grad()
def hungarian_match(
    class_logits: Tensor,
    mask_logits: Tensor,
    gt_classes: Tensor,
    gt_masks: Tensor,
    weights: tuple[float, float, float] = (2.0, 5.0, 5.0),
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """One image: class_logits (Q, C+1), mask_logits (Q, h, w), gt_classes (G,), gt_masks (G, h, w) in {0, 1}.

    Returns (query indices, gt indices) of the minimum-cost assignment (min(Q, G) pairs).
    """
    if gt_classes.numel() == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    w_cls, w_bce, w_dice = weights
    prob = class_logits.float().softmax(-1)
    cost_cls = -prob[:, gt_classes]
    pred = mask_logits.flatten(1).float()
    gt = gt_masks.flatten(1).float()
    cost = w_cls * cost_cls + w_bce * bce_cost(pred, gt) + w_dice * dice_cost(pred, gt)
    rows, cols = linear_sum_assignment(cost.cpu().numpy())
    return rows.astype(np.int64), cols.astype(np.int64)
