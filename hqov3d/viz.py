"""Pictures of frames: bird's-eye view and camera overlays (``hqov3d show``)."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from hqov3d.data import records
from hqov3d.data.frame import Frame
from hqov3d.errors import DataError
from hqov3d.files import safe_name
from hqov3d.geometry.boxes import BOX_EDGES, bev_corners, box_corners
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.projection import NEAR_PLANE, clip_segments_to_near_plane, transform_points

CLASS_COLORS = {
    "car": (255, 158, 0), "truck": (255, 99, 71), "bus": (255, 69, 0), "trailer": (233, 150, 70),
    "construction_vehicle": (233, 150, 150), "pedestrian": (0, 0, 230), "motorcycle": (255, 61, 99),
    "bicycle": (220, 20, 60), "traffic_cone": (47, 79, 79), "barrier": (112, 128, 144),
}


def class_color(name: str) -> tuple[int, int, int]:
    """A stable colour per class name (nuScenes' palette for its classes)."""
    if name in CLASS_COLORS:
        return CLASS_COLORS[name]
    h = hashlib.md5(name.encode()).digest()
    return (h[0] // 2 + 64, h[1] // 2 + 64, h[2] // 2 + 64)


def render_bev(frame: Frame, path: str | Path, pred_boxes: np.ndarray | None = None,
               pred_names: tuple[str, ...] | None = None, extent: float = 60.0) -> Path:
    """Bird's-eye view PNG: points coloured by height, GT boxes (solid) and predictions (dashed) by class.

    Args:
        frame: the frame to draw.
        path: output PNG.
        pred_boxes: (K, 7) optional predicted boxes in the LiDAR frame.
        pred_names: K class names of the predictions.
        extent: half-width of the square view in metres.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 10), dpi=110)
    pts = frame.xyz
    near = (np.abs(pts[:, 0]) < extent) & (np.abs(pts[:, 1]) < extent)
    ax.scatter(pts[near, 0], pts[near, 1], s=0.3, c=pts[near, 2], cmap="viridis", vmin=-2.5, vmax=2.0,
               linewidths=0)
    seen: dict[str, bool] = {}

    def draw(boxes, names, style):
        if boxes is None or len(boxes) == 0:
            return
        for corners, box, name in zip(bev_corners(boxes), boxes, names):
            color = np.array(class_color(name)) / 255
            poly = np.vstack([corners, corners[:1]])
            label = None if name in seen else name
            seen[name] = True
            ax.plot(poly[:, 0], poly[:, 1], style, color=color, lw=1.2, label=label)
            front = (corners[0] + corners[3]) / 2
            ax.plot([box[0], front[0]], [box[1], front[1]], style, color=color, lw=1.0)

    draw(frame.gt_boxes, frame.gt_names, "-")
    if pred_boxes is not None:
        draw(np.asarray(pred_boxes), pred_names or ("prediction",) * len(pred_boxes), "--")
    ax.plot(0, 0, "k^", ms=8)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, LiDAR frame)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{frame.dataset} frame {frame.frame_id}: {len(frame.points)} points, {len(frame.gt_boxes)} boxes"
                 + ("" if pred_boxes is None else f", {len(pred_boxes)} predictions (dashed)"))
    if seen:
        ax.legend(loc="upper right", fontsize=8, markerscale=2)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def _box_edges_2d(camera: Camera, boxes: np.ndarray) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """Per box, its edges clipped at the near plane and projected to pixels."""
    if len(boxes) == 0:
        return []
    corners = transform_points(box_corners(boxes).reshape(-1, 3), camera.lidar2cam).reshape(-1, 8, 3)
    start, end, keep = clip_segments_to_near_plane(corners[:, BOX_EDGES[:, 0]].reshape(-1, 3),
                                                   corners[:, BOX_EDGES[:, 1]].reshape(-1, 3), NEAR_PLANE)
    pa, pb = start @ camera.intrinsics.T, end @ camera.intrinsics.T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv_a, uv_b = pa[:, :2] / pa[:, 2:3], pb[:, :2] / pb[:, 2:3]
    n_edges = len(BOX_EDGES)
    out = []
    for k in range(len(boxes)):
        rows = range(k * n_edges, (k + 1) * n_edges)
        out.append([(uv_a[r], uv_b[r]) for r in rows if keep[r]])
    return out


def render_camera(frame: Frame, camera_name: str, path: str | Path, pred_boxes: np.ndarray | None = None,
                  pred_names: tuple[str, ...] | None = None, max_depth: float = 60.0) -> Path:
    """Camera PNG: the image (grey if missing), LiDAR points coloured by depth, GT (and predicted) boxes."""
    import matplotlib

    camera = frame.camera(camera_name)
    try:
        image = Image.fromarray(camera.load_image())
    except ValueError:
        image = Image.new("RGB", camera.image_size, (60, 60, 60))
    proj = camera.project_points(frame.xyz)
    idx = np.flatnonzero(proj.in_image)
    idx = idx[np.argsort(-proj.depth[idx])]  # near points drawn last, on top
    colors = (matplotlib.colormaps["jet"](np.clip(proj.depth[idx] / max_depth, 0, 1))[:, :3] * 255).astype(np.uint8)
    pixels = np.array(image)
    u, v = proj.uv[idx, 0].astype(int), proj.uv[idx, 1].astype(int)
    for du in (-1, 0, 1):
        for dv in (-1, 0, 1):
            pixels[np.clip(v + dv, 0, pixels.shape[0] - 1), np.clip(u + du, 0, pixels.shape[1] - 1)] = colors
    image = Image.fromarray(pixels)
    draw = ImageDraw.Draw(image)
    for boxes, names, width in ((frame.gt_boxes, frame.gt_names, 3), (pred_boxes, pred_names, 2)):
        if boxes is None or len(boxes) == 0:
            continue
        names = names or ("prediction",) * len(boxes)
        for edges, name in zip(_box_edges_2d(camera, np.asarray(boxes)), names):
            for a, b in edges:
                draw.line([tuple(a), tuple(b)], fill=class_color(name) if width == 3 else (255, 255, 255),
                          width=width)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path)
    return path


def load_predictions(source: str | Path, frame_id: str, dataset=None) -> tuple[np.ndarray, tuple[str, ...]]:
    """(K, 7) LiDAR-frame boxes and K names of one frame from a ``propose``/``refine`` output folder, or from a
    nuScenes results JSON (converted through ``dataset``'s pose of the frame)."""
    if Path(source).is_file() and dataset is None:
        raise DataError("a results JSON needs a dataset with poses to be drawn", source)
    rec = records.load_predictions(source, dataset, [frame_id]).get(frame_id)
    return (rec.boxes, rec.names) if rec is not None else (np.zeros((0, 7)), ())


def render_frame(frame: Frame, out_dir: str | Path, pred_boxes: np.ndarray | None = None,
                 pred_names: tuple[str, ...] | None = None) -> list[Path]:
    """BEV plus one picture per camera, into ``out_dir``; returns the written paths."""
    out_dir = Path(out_dir)
    safe = safe_name(frame.frame_id)
    paths = [render_bev(frame, out_dir / f"{safe}_bev.png", pred_boxes, pred_names)]
    for name in frame.cameras:
        paths.append(render_camera(frame, name, out_dir / f"{safe}_{name}.png", pred_boxes, pred_names))
    return paths
