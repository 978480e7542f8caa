"""Training losses: L1 on the box residual (paper eq. 15) and varifocal loss for the IoU branch."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def residual_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean L1 between (B, 8) predicted and target residuals."""
    return (pred - target).abs().mean()


def varifocal(logits: torch.Tensor, target_iou: torch.Tensor, alpha: float = 0.75, gamma: float = 2.0) -> torch.Tensor:
    """Varifocal loss (Zhang et al., VarifocalNet): positives (IoU > 0) are weighted by their IoU, negatives by
    ``alpha * p^gamma``; the IoU itself is the soft target of a binary cross-entropy."""
    p = torch.sigmoid(logits)
    positive = (target_iou > 0).float()
    weight = alpha * p.detach().pow(gamma) * (1 - positive) + target_iou * positive
    bce = F.binary_cross_entropy_with_logits(logits, target_iou, reduction="none")
    return (bce * weight).sum() / positive.sum().clamp(min=1.0)
