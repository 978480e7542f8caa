"""Quality of a ``propose`` (or ``refine``) output folder against a dataset's ground truth."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hqov3d.classes import resolve_classes
from hqov3d.data.dataset import Dataset
from hqov3d.evaluation.groundtruth import frame_ground_truth
from hqov3d.evaluation.quality import QualityAccumulator
from hqov3d.data.io import record_path


def evaluate_output(dataset: Dataset, out: str | Path, classes: tuple[str, ...], min_points: int = 1,
                    frame_ids: list[str] | None = None, camera_view: bool = True,
                    subsets: dict[str, tuple[str, ...]] | None = None) -> dict:
    """Match an output folder's proposals to the ground truth of ``classes`` (user names, resolved against the
    dataset's own as :func:`hqov3d.classes.resolve_classes` does).

    Ground truth with fewer than ``min_points`` LiDAR points is left out (no LiDAR method can place it and the
    nuScenes evaluation ignores it). Frames without a record count as frames without proposals.

    Returns:
        :meth:`QualityAccumulator.summary` plus ``frames`` and, for each of ``subsets`` (name -> some of
        ``classes``), ``subsets[name]``: :meth:`QualityAccumulator.summary_of` those classes.
    """
    cmap = resolve_classes(classes, dataset.vocabulary, f"{dataset.kind} data")
    acc = QualityAccumulator()
    ids = frame_ids if frame_ids is not None else dataset.frame_ids()
    for fid in ids:
        gt, names, num = frame_ground_truth(dataset, fid, cmap, min_points, camera_view)
        try:
            rec = json.loads(record_path(Path(out), fid).read_text())
        except (OSError, ValueError):
            rec = {}
        props = rec.get("proposals", [])
        acc.add(np.array([p["box"] for p in props]).reshape(-1, 7), [p["name"] for p in props], gt, names, num, fid)
    return {**acc.summary(), "frames": len(ids),
            "subsets": {name: acc.summary_of(list(c)) for name, c in (subsets or {}).items() if c}}
