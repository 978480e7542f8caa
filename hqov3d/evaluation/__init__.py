"""Evaluation: pseudo-label box quality (matched IoU, recall/precision at IoU thresholds, errors)."""
from hqov3d.evaluation.quality import QualityAccumulator, match_boxes

__all__ = ["QualityAccumulator", "match_boxes"]
