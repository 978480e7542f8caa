"""Size statistics of a dataset's annotations, from its labels alone (no sensor file is read): what the built-in
native size priors of :data:`hqov3d.classes.NATIVE_PRIORS` marked ``measured`` come from."""
from __future__ import annotations

from collections import defaultdict

import numpy as np

from hqov3d.data.dataset import Dataset


def object_sizes(datasets: list[Dataset]) -> dict[str, np.ndarray]:
    """Class -> (K, 3) l, w, h of its K distinct objects (the median over each track's boxes; a box without a track
    id is an object of its own)."""
    per_object: dict[tuple, list] = defaultdict(list)
    for ds in datasets:
        for fid in ds.frame_ids():
            ann = ds.annotations(fid)
            for i, (name, box) in enumerate(zip(ann.names, ann.boxes)):
                key = (ds.root, name, ann.track_ids[i]) if ann.track_ids else (ds.root, name, fid, i)
                per_object[key].append(box[3:6])
    sizes: dict[str, list] = defaultdict(list)
    for key, boxes in per_object.items():
        sizes[key[1]].append(np.median(np.asarray(boxes), axis=0))
    return {name: np.asarray(v) for name, v in sizes.items()}


def size_statistics(datasets: list[Dataset]) -> dict[str, dict]:
    """Class -> ``{"objects": K, "boxes": ..., "median_lwh": [l, w, h]}`` over the datasets (one vocabulary)."""
    boxes: dict[str, int] = defaultdict(int)
    for ds in datasets:
        for fid in ds.frame_ids():
            for name in ds.annotations(fid).names:
                boxes[name] += 1
    return {name: {"objects": int(len(v)), "boxes": boxes[name],
                   "median_lwh": [round(float(x), 2) for x in np.median(v, axis=0)]}
            for name, v in sorted(object_sizes(datasets).items())}
