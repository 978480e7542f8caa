"""Class vocabulary: nuScenes detection classes, the paper's size priors, super categories and class split.

Defaults come from the HQ-OV3D paper: Appendix table "Dimension priors" (GPT-4 priors, length/width/height in
metres), Experiments "Open-vocabulary Settings" (base/novel split) and "Training Setup" (super categories).
"""
from __future__ import annotations

#: The ten nuScenes detection classes, in the devkit's order.
NUSCENES_CLASSES: tuple[str, ...] = (
    "car", "truck", "bus", "trailer", "construction_vehicle",
    "pedestrian", "motorcycle", "bicycle", "traffic_cone", "barrier",
)

#: Paper Appendix: dimension priors (l, w, h) in metres.
SIZE_PRIORS: dict[str, tuple[float, float, float]] = {
    "car": (4.63, 1.97, 1.74),
    "truck": (6.93, 2.51, 2.84),
    "construction_vehicle": (6.37, 2.85, 3.19),
    "bus": (10.50, 2.94, 3.47),
    "trailer": (12.29, 2.90, 3.87),
    "barrier": (0.50, 2.53, 0.98),
    "motorcycle": (2.11, 0.77, 1.47),
    "bicycle": (1.70, 0.60, 1.28),
    "pedestrian": (0.73, 0.67, 1.77),
    "traffic_cone": (0.41, 0.41, 1.07),
}

#: Paper, Training Setup: super categories grouping classes of similar geometry.
SUPER_CATEGORIES: dict[str, int] = {
    "car": 0, "truck": 0, "construction_vehicle": 0,
    "bus": 1, "trailer": 1,
    "barrier": 2,
    "motorcycle": 3, "bicycle": 3,
    "pedestrian": 4, "traffic_cone": 4,
}

#: Paper, Open-vocabulary Settings.
BASE_CLASSES: tuple[str, ...] = ("car", "construction_vehicle", "trailer", "barrier", "bicycle", "pedestrian")
NOVEL_CLASSES: tuple[str, ...] = ("truck", "bus", "motorcycle", "traffic_cone")

#: KITTI object / tracking label types (``DontCare`` regions are not objects).
KITTI_CLASSES: tuple[str, ...] = ("Car", "Van", "Truck", "Pedestrian", "Person_sitting", "Cyclist", "Tram", "Misc")

#: Argoverse 1 (3D tracking) ``label_class`` values.
ARGOVERSE_CLASSES: tuple[str, ...] = (
    "VEHICLE", "LARGE_VEHICLE", "BUS", "SCHOOL_BUS", "ARTICULATED_BUS", "TRAILER", "EMERGENCY_VEHICLE",
    "PEDESTRIAN", "STROLLER", "WHEELCHAIR", "BICYCLE", "BICYCLIST", "MOTORCYCLE", "MOTORCYCLIST", "MOPED",
    "ON_ROAD_OBSTACLE", "OTHER_MOVER", "ANIMAL",
)

#: How other vocabularies map onto nuScenes detection names (KITTI's, and common open-vocabulary prompts).
#: Names not listed map to themselves if they are nuScenes names, else to nothing.
CLASS_ALIASES: dict[str, str] = {
    "Car": "car", "Van": "car", "Truck": "truck", "Pedestrian": "pedestrian", "Person_sitting": "pedestrian",
    "Cyclist": "bicycle", "Tram": "bus",
    "VEHICLE": "car", "EMERGENCY_VEHICLE": "car", "LARGE_VEHICLE": "truck", "BUS": "bus", "SCHOOL_BUS": "bus",
    "ARTICULATED_BUS": "bus", "TRAILER": "trailer", "PEDESTRIAN": "pedestrian", "BICYCLE": "bicycle",
    "BICYCLIST": "bicycle", "MOTORCYCLE": "motorcycle", "MOTORCYCLIST": "motorcycle", "MOPED": "motorcycle",
    "ON_ROAD_OBSTACLE": "traffic_cone",
    "construction vehicle": "construction_vehicle", "traffic cone": "traffic_cone", "person": "pedestrian",
    "motorbike": "motorcycle", "bike": "bicycle",
}


def to_nuscenes_name(name: str) -> str | None:
    """The nuScenes detection name for a class name of any vocabulary, or None if it has none."""
    if name in NUSCENES_CLASSES:
        return name
    alias = CLASS_ALIASES.get(name)
    if alias is None:
        alias = CLASS_ALIASES.get(name.lower()) or CLASS_ALIASES.get(name.replace("_", " ").lower())
    if alias is None and name.lower().replace(" ", "_") in NUSCENES_CLASSES:
        alias = name.lower().replace(" ", "_")
    return alias
