"""``hqov3d export --decisions FILE``: a reviewer's decisions (:mod:`hqov3d.review.decisions`) in the training set.

Rejected pseudo-labels are dropped, class and yaw edits applied, and every exported instance says whether a reviewer
looked at it: ``is_reviewed`` (True for pseudo-labels accepted or edited; False for unreviewed pseudo-labels and for
base-class ground truth) in mmdetection3d v2 ``instances`` and ``cam_instances`` and, as an (N,) bool array, in
OpenPCDet infos. A pseudo-label a reviewer accepted is exported whatever its score (a person vouched for it); an
unreviewed one still needs ``score_threshold``. KITTI ``label_2`` lines have no field for it (15 fields and the score):
drops and edits are applied there, and ``summary.json`` counts the reviewed labels. The key is written only with
``--decisions``, to every instance alike (mmdetection3d reads an info file's keys from its first instance).
"""
from __future__ import annotations

import numpy as np


def mark_instances(instances: list[dict], reviewed: np.ndarray) -> list[dict]:
    """Set ``is_reviewed`` on (N,) v2 ``instances`` in place (the labels' order); returns them."""
    for inst, flag in zip(instances, reviewed):
        inst["is_reviewed"] = bool(flag)
    return instances


def mark_cam_instances(cam_instances: dict[str, list[dict]], instances: list[dict], cameras: dict) -> None:
    """Set ``is_reviewed`` on each camera's items, in place: base items False; pseudo items take their instance's
    flag (the items of a camera follow ``instances``' order, so a walk matches each by its centre in that camera)."""
    pseudo = [i for i in instances if i.get("is_pseudo")]
    boxes = np.array([i["bbox_3d"] for i in pseudo], dtype=np.float64).reshape(-1, 7)
    for name, items in cam_instances.items():
        cam = cameras.get(name)
        centres = boxes[:, :3] @ cam.lidar2cam[:3, :3].T + cam.lidar2cam[:3, 3] if cam is not None else None
        j = 0
        for item in items:
            if not item.get("is_pseudo") or centres is None:
                item["is_reviewed"] = False
                continue
            while j < len(pseudo) and not np.allclose(centres[j], item["bbox_3d"][:3], atol=1e-6):
                j += 1
            item["is_reviewed"] = bool(j < len(pseudo) and pseudo[j].get("is_reviewed", False))
            j += 1


def mark_entry(entry: dict, reviewed: np.ndarray, cameras: dict) -> dict:
    """A v2 ``data_list`` entry with ``is_reviewed`` on its instances and camera items."""
    mark_instances(entry["instances"], reviewed)
    mark_cam_instances(entry.get("cam_instances") or {}, entry["instances"], cameras)
    return entry
