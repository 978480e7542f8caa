"""Label files in each dataset's own format, written at the edge: nuScenes detection results (the devkit's
``DetectionBox``, whose serialised fields are written without importing the devkit), KITTI ``label_2`` lines and
Argoverse 1 per-sweep records."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from hqov3d.classes import to_nuscenes_name
from hqov3d.errors import DataError
from hqov3d.files import write_atomic
from hqov3d.geometry.box_conversions import boxes_to_global, boxes_to_kitti

log = logging.getLogger(__name__)
#: The nuScenes detection challenge's limit (the devkit refuses results with more boxes in a sample).
MAX_BOXES_PER_SAMPLE = 500
#: Attribute written with each class when nothing better is known (mmdetection3d's defaults).
DEFAULT_ATTRIBUTES = {
    "car": "vehicle.parked", "pedestrian": "pedestrian.moving", "trailer": "vehicle.parked",
    "truck": "vehicle.parked", "bus": "vehicle.moving", "motorcycle": "cycle.without_rider",
    "construction_vehicle": "vehicle.parked", "bicycle": "cycle.without_rider", "barrier": "", "traffic_cone": "",
}


#: The attribute of a class's box whose track moves at least MOVING_SPEED m/s, and of one that does not.
MOVING_ATTRIBUTES = {"car": ("vehicle.moving", "vehicle.parked"), "truck": ("vehicle.moving", "vehicle.parked"),
                     "bus": ("vehicle.moving", "vehicle.stopped"), "trailer": ("vehicle.moving", "vehicle.parked"),
                     "construction_vehicle": ("vehicle.moving", "vehicle.parked"),
                     "pedestrian": ("pedestrian.moving", "pedestrian.standing"),
                     "motorcycle": ("cycle.with_rider", "cycle.without_rider"),
                     "bicycle": ("cycle.with_rider", "cycle.without_rider")}
MOVING_SPEED = 0.5


def _attribute(name: str, velocity: np.ndarray | None) -> str:
    if velocity is None or name not in MOVING_ATTRIBUTES:
        return DEFAULT_ATTRIBUTES.get(name, "")
    return MOVING_ATTRIBUTES[name][0 if np.hypot(*velocity[:2]) >= MOVING_SPEED else 1]


def detection_boxes(sample_token: str, boxes: np.ndarray, names: list[str | None], scores: np.ndarray | None,
                    lidar2global: np.ndarray | None, num_pts: np.ndarray | None = None,
                    velocities: np.ndarray | None = None) -> list:
    """The devkit's ``DetectionBox`` of each (N, 7) LiDAR-frame box whose name (a nuScenes detection name, or a
    devkit slot) is not None: global frame where there is a pose (else the LiDAR frame, ego at its origin), the
    class's default attribute. ``velocities``: (N, 2) global vx, vy where known (a tracked box; NaN rows: unknown),
    else zero, and then the attribute follows them. ``scores`` None: ground truth (score -1, no attribute)."""
    from nuscenes.eval.detection.data_classes import DetectionBox

    return [DetectionBox(**fields) for fields in _detection_fields(sample_token, boxes, names, scores, lidar2global,
                                                                   num_pts, velocities)]


def _detection_fields(sample_token: str, boxes: np.ndarray, names: list[str | None], scores: np.ndarray | None,
                      lidar2global: np.ndarray | None, num_pts: np.ndarray | None = None,
                      velocities: np.ndarray | None = None) -> list[dict]:
    """The keywords of :func:`detection_boxes`' ``DetectionBox`` of each box, which its ``serialize()`` returns as
    they are: so a results file is written without importing the devkit."""
    keep = [i for i, n in enumerate(names) if n is not None]
    if not keep:
        return []
    pose = np.eye(4) if lidar2global is None else np.asarray(lidar2global)
    centres, wlh, quats = boxes_to_global(np.asarray(boxes)[keep], pose)
    out = []
    for i, centre, size, rotation in zip(keep, centres, wlh, quats):
        ego = centre - pose[:3, 3]
        vel = None if velocities is None or not np.all(np.isfinite(velocities[i])) else np.asarray(velocities[i])
        out.append(dict(
            sample_token=sample_token, translation=tuple(float(v) for v in centre),
            size=tuple(float(v) for v in size), rotation=tuple(float(v) for v in rotation),
            velocity=(0.0, 0.0) if vel is None else (float(vel[0]), float(vel[1])),
            ego_translation=tuple(float(v) for v in ego),
            num_pts=int(num_pts[i]) if num_pts is not None else -1, detection_name=names[i],
            detection_score=float(scores[i]) if scores is not None else -1.0,
            attribute_name=_attribute(names[i], vel) if scores is not None else ""))
    return out


def nuscenes_result_boxes(sample_token: str, boxes: np.ndarray, names: list[str], scores: np.ndarray,
                          lidar2global: np.ndarray, velocities: np.ndarray | None = None) -> list[dict]:
    """Entries of a nuScenes results file for one sample (LiDAR-frame boxes -> global, wlh, quaternion;
    ``velocities`` (N, 2) global, NaN where unknown, see :func:`detection_boxes`).

    Names without a nuScenes detection name are left out (the devkit would reject them); beyond
    :data:`MAX_BOXES_PER_SAMPLE` boxes only the best-scoring are kept (ties in input order), with a warning.
    """
    names = [to_nuscenes_name(n) for n in names]
    keep = [i for i, n in enumerate(names) if n is not None]
    if len(keep) > MAX_BOXES_PER_SAMPLE:
        order = np.argsort(-np.asarray(scores, dtype=np.float64)[keep], kind="stable")[:MAX_BOXES_PER_SAMPLE]
        log.warning("sample %s: %d boxes, more than the nuScenes limit of %d; keeping the %d best-scoring",
                    sample_token, len(keep), MAX_BOXES_PER_SAMPLE, MAX_BOXES_PER_SAMPLE)
        dropped = set(keep) - {keep[i] for i in order}
        names = [None if i in dropped else n for i, n in enumerate(names)]
    entries = _detection_fields(sample_token, boxes, names, scores, lidar2global, velocities=velocities)
    for entry in entries:  # what DetectionBox's constructor asserts of a prediction
        if not all(np.isfinite(entry[key]).all() for key in ("translation", "size", "rotation", "ego_translation")
                   ) or not np.isfinite(entry["detection_score"]):
            raise ValueError(f"sample {sample_token}: a {entry['detection_name']} box with a NaN or infinite value")
    return entries


def write_nuscenes_results(path: str | Path, results: dict[str, list[dict]], meta: dict | None = None) -> None:
    """Write ``{"meta": ..., "results": {sample_token: [box, ...]}}``; every sample token should be present."""
    meta = {"use_camera": True, "use_lidar": True, "use_radar": False, "use_map": False, "use_external": False,
            **(meta or {})}
    write_atomic(path, json.dumps({"meta": meta, "results": results}))


def read_nuscenes_results(path: str | Path) -> dict[str, list[dict]]:
    """The ``results`` of a nuScenes detection results file: sample token -> its entries.

    Raises:
        DataError: unreadable, or not a results file.
    """
    from hqov3d.data.io import read_json

    data = read_json(path, "a results JSON")
    if not isinstance(data, dict) or not isinstance(data.get("results"), dict):
        raise DataError("not a nuScenes results file (no 'results')", path)
    return data["results"]


def nuscenes_results_in_lidar(entries: list[dict], lidar2global: np.ndarray
                              ) -> tuple[np.ndarray, list[str], list[float]]:
    """One sample's results entries in its LiDAR frame: (N, 7) boxes, N detection names, N scores."""
    from nuscenes.utils.data_classes import Box
    from pyquaternion import Quaternion

    from hqov3d.geometry.box_conversions import boxes_from_nuscenes
    from hqov3d.geometry.transforms import invert_rigid

    boxes = boxes_from_nuscenes([Box(e["translation"], e["size"], Quaternion(e["rotation"])) for e in entries],
                                invert_rigid(lidar2global)).reshape(-1, 7)
    return boxes, [e["detection_name"] for e in entries], [float(e["detection_score"]) for e in entries]


def kitti_label_lines(boxes: np.ndarray, names: list[str], scores: np.ndarray | None, rect_from_lidar: np.ndarray,
                      boxes2d: np.ndarray) -> list[str]:
    """KITTI ``label_2`` lines, with a 16th score column unless ``scores`` is None (truncation and occlusion
    unknown: 0). A type is one word in KITTI files: spaces in a class name become underscores."""
    if len(boxes) == 0:
        return []
    kitti = boxes_to_kitti(boxes, rect_from_lidar)
    lines = []
    for i, (name, k, b2) in enumerate(zip(names, kitti, boxes2d)):
        h, w, length, x, y, z, ry, alpha = k
        line = (f"{'_'.join(str(name).split())} 0.00 0 {alpha:.2f} {b2[0]:.2f} {b2[1]:.2f} {b2[2]:.2f} {b2[3]:.2f} "
                f"{h:.2f} {w:.2f} {length:.2f} {x:.2f} {y:.2f} {z:.2f} {ry:.2f}")
        lines.append(line if scores is None else f"{line} {float(scores[i]):.4f}")
    return lines


def frame_kitti_lines(frame, boxes: np.ndarray, names: list[str], scores: np.ndarray | None) -> list[str]:
    """KITTI ``label_2`` lines of a frame's (N, 7) LiDAR-frame boxes: camera coordinates through the frame's
    ``rect_from_lidar`` (KITTI) or its first camera's extrinsics (other data exported as KITTI), 2D boxes projected
    into that camera."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    if not len(boxes):
        return []
    cam = next(iter(frame.cameras.values()))
    rect = frame.meta.get("rect_from_lidar", cam.lidar2cam)
    return kitti_label_lines(boxes, list(names), scores, rect, cam.project_boxes(boxes)[0])


def argoverse_label_records(boxes: np.ndarray, names: list[str], scores: np.ndarray, timestamp_ns: int,
                            track_ids: list[str] | None = None) -> list[dict]:
    """Boxes of one sweep as Argoverse 1 ``per_sweep_annotations_amodal`` records (egovehicle frame, box centre,
    quaternion about +z, l/w/h), with a ``score``: the layout argoverse-api's tracking evaluation reads.

    Args:
        boxes: (N, 7) boxes in the egovehicle (= LiDAR) frame.
        names, scores: N class names (as requested) and confidences.
        timestamp_ns: the sweep's timestamp.
        track_ids: N track ids (default: one fresh id per box, deterministic in the sweep and index).
    """
    import uuid

    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    out = []
    for i, (b, name) in enumerate(zip(boxes, names)):
        tid = track_ids[i] if track_ids else str(uuid.uuid5(uuid.NAMESPACE_OID, f"hqov3d/{timestamp_ns}/{i}"))
        out.append({"center": {"x": float(b[0]), "y": float(b[1]), "z": float(b[2])},
                    "rotation": {"x": 0.0, "y": 0.0, "z": float(np.sin(b[6] / 2)), "w": float(np.cos(b[6] / 2))},
                    "length": float(b[3]), "width": float(b[4]), "height": float(b[5]),
                    "track_label_uuid": tid, "timestamp": int(timestamp_ns), "label_class": str(name),
                    "occlusion": 0, "score": float(scores[i])})
    return out
