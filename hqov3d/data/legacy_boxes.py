"""Box conventions of legacy mmdetection3d info files (``{'infos', 'metadata'}``), and telling them apart.

Before mmdet3d 1.0 the boxes were ``[x, y, z_center, w, l, h, -yaw - pi/2]`` (convention ``mmdet3d-v0``); from 1.0
``[x, y, z, l, w, h, yaw]`` (``lwh``). The file does not say which: ``detect_legacy_convention`` compares each
convention's heading with the annotated velocities of moving objects.
"""
from __future__ import annotations

import logging

import numpy as np

from hqov3d.geometry.boxes import wrap_angle

log = logging.getLogger(__name__)

BOX_CONVENTIONS = ("auto", "mmdet3d-v0", "lwh")


def convert_legacy_boxes(raw: np.ndarray, convention: str) -> np.ndarray:
    """(N, >=7) info-file boxes -> (N, 7) hqov3d boxes for convention ``mmdet3d-v0`` or ``lwh``."""
    raw = np.asarray(raw, dtype=np.float64)
    if raw.size == 0:
        return np.zeros((0, 7))
    if raw.ndim != 2 or raw.shape[1] < 7:
        raise ValueError(f"gt_boxes must have shape (N, >=7), got {raw.shape}")
    boxes = raw[:, :7].copy()
    if convention == "mmdet3d-v0":
        boxes[:, 3], boxes[:, 4] = raw[:, 4], raw[:, 3]
        boxes[:, 6] = -raw[:, 6] - np.pi / 2
    elif convention != "lwh":
        raise ValueError(f"unknown box convention {convention!r}; choose from {BOX_CONVENTIONS[1:]}")
    boxes[:, 6] = wrap_angle(boxes[:, 6])
    return boxes


def detect_legacy_convention(infos: list[dict], min_moving: int = 10) -> str | None:
    """Pick the legacy box convention whose headings agree with the velocities of moving boxes.

    Returns None when fewer than ``min_moving`` boxes move faster than 1 m/s.
    """
    raws, vels = [], []
    for info in infos:
        if "gt_velocity" in info and len(info.get("gt_boxes", [])):
            raws.append(np.asarray(info["gt_boxes"])[:, :7])
            vels.append(np.asarray(info["gt_velocity"])[:, :2])
    if not raws:
        return None
    raw, vel = np.concatenate(raws), np.concatenate(vels)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    moving = np.isfinite(speed) & (speed > 1.0)
    if moving.sum() < min_moving:
        return None
    heading = np.arctan2(vel[moving, 1], vel[moving, 0])
    scores = {}
    for conv in ("mmdet3d-v0", "lwh"):
        yaw = convert_legacy_boxes(raw[moving], conv)[:, 6]
        scores[conv] = float(np.mean(np.cos(yaw - heading) > 0.9))
    best = max(scores, key=scores.get)
    log.info("legacy info box convention by velocity agreement: %s", scores)
    return best if scores[best] > 0.5 else None
