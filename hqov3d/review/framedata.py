"""What the review page loads per frame: ``frames/<key>.js`` (one ``HQOV3D_REVIEW.frame({...})`` call: points,
proposals, ground truth, cameras) and the frame's downscaled camera images ``images/<key>/<camera>.jpg``.

Pages opened from disk cannot ``fetch()`` JSON in Chromium, so each frame is a script the page injects when it is
shown. Points are the bird's-eye view's: those within ``bev_range`` metres, at most ``max_points`` of them (an even
subsample), as centimetres in int16 (x, y, z interleaved, little-endian) in base64: 6 bytes a point.
"""
from __future__ import annotations

import base64
import hashlib
import json
from pathlib import Path

import numpy as np

from hqov3d.data.frame import Frame
from hqov3d.data.records import FrameRecord
from hqov3d.errors import DataError
from hqov3d.files import safe_name, write_atomic
from hqov3d.geometry.boxes import count_points_in_boxes
from hqov3d.review.decisions import ACTIONS, MAX_EXTENT, MAX_RANGE, SCHEMA, VERSION, YAW_OFFSETS, proposal_key, track_of


def frame_key(frame_id: str) -> str:
    """The file name stem of a frame's page data: a digest, so any frame id is a plain relative URL."""
    return hashlib.sha1(frame_id.encode()).hexdigest()[:20]


def encode_points(xyz: np.ndarray, bev_range: float, max_points: int) -> dict:
    """(N, 3) LiDAR-frame points -> ``{"n", "b64", "ground"}``: int16 centimetres of those within ``bev_range`` (x
    and y), and the ground's height (the 10th percentile of z within 20 m: the page colours height above it)."""
    near = np.flatnonzero((np.abs(xyz[:, 0]) < bev_range) & (np.abs(xyz[:, 1]) < bev_range)
                          & (np.abs(xyz[:, 2]) < 300))
    if len(near) > max_points:
        near = near[np.linspace(0, len(near) - 1, max_points).astype(np.int64)]
    cm = np.round(xyz[near] * 100).clip(-32767, 32767).astype("<i2")
    close = xyz[np.hypot(xyz[:, 0], xyz[:, 1]) < 20, 2]
    ground = float(np.percentile(close, 10)) if len(close) else 0.0
    return {"n": int(len(near)), "b64": base64.b64encode(cm.tobytes()).decode(), "ground": round(ground, 3)}


def _json_safe(value):
    """Provenance values as JSON (numpy scalars and arrays to plain numbers, floats to 4 decimals)."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return None if not np.isfinite(value) else round(float(value), 4)
    return value if value is None or isinstance(value, str) else str(value)


def _image(camera, path: Path, width: int, quality: int) -> tuple[float, tuple[int, int]] | None:
    """The camera's image downscaled to ``width`` pixels as a JPEG at ``path``; (scale, (w, h)) or None."""
    from PIL import Image

    try:
        pixels = camera.load_image()
    except DataError:
        return None
    w, h = camera.image_size
    scale = min(1.0, width / w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    img = Image.fromarray(pixels)
    if size != (w, h):
        img = img.resize(size, Image.BILINEAR)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    img.save(tmp, "JPEG", quality=quality)
    tmp.replace(path)
    return scale, size


def proposal_points(frame: Frame, record: FrameRecord) -> np.ndarray:
    """(N,) LiDAR points inside each proposal of ``record`` in ``frame``."""
    boxes = record.boxes
    return count_points_in_boxes(frame.xyz, boxes) if len(boxes) else np.zeros(0, np.int64)


def frame_payload(frame: Frame, record: FrameRecord, out: Path, bev_range: float, max_points: int,
                  image_width: int, jpeg_quality: int) -> dict:
    """The page data of one frame (see the module docstring); writes its camera images under ``out/images``."""
    key = frame_key(frame.frame_id)
    pts = proposal_points(frame, record)
    proposals = [{"key": proposal_key(i, p), "box": [round(float(v), 4) for v in p.box], "name": p.name,
                  "score": round(float(p.score), 5), "pts": int(n), "track": track_of(p),
                  "prov": _json_safe(p.provenance())}
                 for i, (p, n) in enumerate(zip(record.proposals, pts))]
    gt = [{"box": [round(float(v), 4) for v in b], "name": n} for b, n in zip(frame.gt_boxes, frame.gt_names)]
    cameras = []
    for name, cam in frame.cameras.items():
        rel = f"images/{key}/{safe_name(name)}.jpg"
        got = _image(cam, out / rel, image_width, jpeg_quality)
        scale, size = got if got else (min(1.0, image_width / cam.image_size[0]), None)
        if size is None:
            size = (round(cam.image_size[0] * scale), round(cam.image_size[1] * scale))
        k = np.diag([scale, scale, 1.0]) @ cam.intrinsics
        cameras.append({"name": name, "img": rel if got else None, "w": size[0], "h": size[1],
                        "K": np.round(k, 5).ravel().tolist(), "E": np.round(cam.lidar2cam[:3], 6).ravel().tolist()})
    return {"id": frame.frame_id, "points": encode_points(frame.xyz, bev_range, max_points), "proposals": proposals,
            "gt": gt, "cameras": cameras, "dataset": frame.dataset}


def write_frame_script(out: Path, payload: dict) -> Path:
    """``out/frames/<key>.js`` holding ``payload`` (atomic: a frame file exists only once its images do)."""
    path = out / "frames" / f"{frame_key(payload['id'])}.js"
    write_atomic(path, "HQOV3D_REVIEW.frame(" + json.dumps(payload, separators=(",", ":")) + ");\n")
    return path


def index_entry(frame_id: str, record: FrameRecord, gt_count: int, classes: list[str]) -> dict:
    """One frame's row of ``index.js``: its data file, counts, and per proposal [class index, score, points in box,
    predicted IoU, key, track id or null] for the filters and the track strip (points from the provenance: the box
    as proposed)."""
    rows = []
    for i, p in enumerate(record.proposals):
        iou = p.refinement.iou_pred if p.refinement is not None else None
        pts = p.evidence.points_in_box if p.evidence is not None else None
        rows.append([classes.index(p.name) if p.name in classes else -1, round(float(p.score), 4),
                     None if pts is None else int(pts), None if iou is None else round(float(iou), 4),
                     proposal_key(i, p), track_of(p)])
    return {"id": frame_id, "f": f"frames/{frame_key(frame_id)}.js", "gt": int(gt_count), "p": rows,
            "ok": record.ok, **({} if record.ok else {"error": record.error})}


STATIC = Path(__file__).parent / "static"
# the page's own code (no third-party files to license), in the order index.html loads it
ASSETS = ("views.js", "saving.js", "decide.js", "tracks.js", "panels.js", "boxviews.js", "editing.js", "review.js",
          "review.css")


def install_page(out: Path) -> None:
    """The page itself into ``out``: ``index.html`` and ``assets/`` (copied from the package)."""
    import shutil

    (out / "assets").mkdir(parents=True, exist_ok=True)
    for name in ASSETS:
        shutil.copyfile(STATIC / name, out / "assets" / name)
    shutil.copyfile(STATIC / "index.html", out / "index.html")


def _palette(names: list[str]) -> dict[str, str]:
    from hqov3d.viz import class_color

    return {n: "#%02x%02x%02x" % class_color(n) for n in names}


def write_index(out: Path, run: str, fingerprint: str | None, method: str, dataset: str, kind: str,
                classes: list[str], names: list[str], entries: list[dict]) -> Path:
    """``out/index.js``: the run, its classes and colours (every name in ``names``), the decision vocabulary and the
    frame list (:func:`index_entry` rows)."""
    index = {"schema": SCHEMA, "version": VERSION, "run": run, "fingerprint": fingerprint, "method": method,
             "dataset": dataset, "kind": kind, "classes": classes, "colors": _palette(names), "actions": list(ACTIONS),
             "yaw_offsets": list(YAW_OFFSETS), "max_extent": MAX_EXTENT, "max_range": MAX_RANGE,
             "tracked": any(r[5] is not None for e in entries for r in e["p"]), "frames": entries}
    path = out / "index.js"
    write_atomic(path, "window.HQOV3D_REVIEW_INDEX = " + json.dumps(index, separators=(",", ":")) + ";\n")
    return path
