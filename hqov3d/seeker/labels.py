"""Matching free-text detector labels to the requested classes."""
from __future__ import annotations

from hqov3d.classes import to_nuscenes_name


def normalise(label: str) -> str:
    return label.strip().lower().replace("_", " ").replace("-", " ")


def resolve_label(label: str, classes: dict[str, str]) -> str | None:
    """The class a label belongs to: an exact key of ``classes`` (label -> class), the same words
    (``traffic cone`` = ``traffic_cone``), or the same nuScenes name (``Car`` = ``car``); None if none."""
    if label in classes:
        return classes[label]
    norm = normalise(label)
    for key, cls in classes.items():
        if normalise(key) == norm:
            return cls
    nus = to_nuscenes_name(label)
    if nus is not None:
        for key, cls in classes.items():
            if to_nuscenes_name(key) == nus:
                return cls
    return None
