"""Points from every frame of a track, and the selector once more on them.

Each frame's returns inside its track box (or its own proposal's box), grown by ``margin_m``, are moved into the
object's own frame by the track's pose at that frame: for a static object this is ego-motion compensation, for a
moving one the alignment by its track. The dense cloud is placed in the best-observed frame, and the selector
(lattice + continuous fit, :func:`hqov3d.selector.select`) runs on it against the 2D boxes of the best-observed
frames, each camera moved into that frame. The result, as an offset in the object frame and one size, is every
frame's box.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from hqov3d.data.evidence import TrackInfo, View
from hqov3d.geometry.boxes import half_turn, points_in_boxes, transform_boxes, wrap_angle
from hqov3d.geometry.camera import Camera
from hqov3d.geometry.transforms import invert_rigid
from hqov3d.localizer import GroundModel
from hqov3d.selector import SelectorConfig, rate_boxes, select
from hqov3d.selector.continuous import fit_continuous
from hqov3d.tracker.association import Track
from hqov3d.tracker.config import TrackConfig
from hqov3d.tracker.consensus import TrackModel


@dataclass
class SequenceFrame:
    """What tracking needs of one frame: ``time`` s, ``lidar2global`` (4, 4), non-ground ``points`` (N, 3) in the
    LiDAR frame, its ``ground`` model and ``cameras``; ``point_lags`` (N,) seconds each point is older than the
    frame, where earlier sweeps were merged in (their ego motion is compensated, an object's own motion is not)."""

    frame_id: str
    time: float
    lidar2global: np.ndarray
    points: np.ndarray
    ground: GroundModel
    cameras: dict[str, Camera]
    point_lags: np.ndarray | None = None


def object_pose(pose: np.ndarray, lidar2global: np.ndarray) -> np.ndarray:
    """(4, 4) object -> LiDAR transform of a global (4,) x, y, z, yaw pose in a frame with that ``lidar2global``."""
    c, s = np.cos(pose[3]), np.sin(pose[3])
    obj2global = np.eye(4)
    obj2global[:2, :2] = [[c, -s], [s, c]]
    obj2global[:3, 3] = pose[:3]
    return invert_rigid(lidar2global) @ obj2global


def frame_view(view: View | None, frame: SequenceFrame) -> tuple[np.ndarray, Camera] | None:
    """The (2D box (4,), camera) a proposal was detected in (its :class:`~hqov3d.data.evidence.View`), where its
    frame has that camera."""
    if view is None or view.camera not in frame.cameras or view.box2d is None:
        return None
    return np.asarray(view.box2d, dtype=np.float64), frame.cameras[view.camera]


def near(points: np.ndarray, centre: np.ndarray, reach: float) -> np.ndarray:
    """(N,) which of (N, 3) points lie within ``reach`` metres (BEV) of a (>= 2,) centre: the cheap test before a
    box test on a whole frame (tens of thousands of returns)."""
    return np.hypot(points[:, 0] - centre[0], points[:, 1] - centre[1]) < reach


def gather_points(track: Track, model: TrackModel, poses: list[np.ndarray], frames: list[SequenceFrame],
                  own_boxes: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) points of every frame of the track in the object frame, and (T,) how many came from each frame.

    A moving track takes no points of merged earlier sweeps: they smear it along its path (placing them by the
    track's pose at their sweep's time measured no better than leaving them out, on the synthetic scenes with
    three sweeps merged); its other keyframes give it points.

    Args:
        poses: per observation, the (4, 4) object -> LiDAR transform of its frame.
        own_boxes: (T, 7) each observation's own box in its LiDAR frame.
    """
    clouds, counts = [], []
    track_box = np.concatenate([[0.0, 0.0, 0.0], model.size, [0.0]])[None]
    for obs, pose, own in zip(track.observations, poses, own_boxes):
        frame = frames[obs.frame]
        reach = 0.5 * np.hypot(max(model.size[0], own[3]), max(model.size[1], own[4])) + margin + 0.5
        close = near(frame.points, pose[:2, 3], reach) | near(frame.points, own, reach)
        if model.moving and frame.point_lags is not None:
            close &= frame.point_lags <= 0
        to_object = invert_rigid(pose)
        local = frame.points[close] @ to_object[:3, :3].T + to_object[:3, 3]
        boxes = np.concatenate([track_box, transform_boxes(own[None], to_object)])
        keep = points_in_boxes(local, boxes, margin).any(axis=1)
        clouds.append(local[keep])
        counts.append(int(keep.sum()))
    return (np.concatenate(clouds) if clouds else np.zeros((0, 3))), np.array(counts)


def moved_camera(camera: Camera, transform: np.ndarray) -> Camera:
    """``camera`` seeing points given in another frame, ``transform`` (4, 4) taking them into the camera's LiDAR
    frame."""
    return Camera(camera.name, camera.intrinsics, camera.lidar2cam @ transform, camera.image_size, camera.image_path)


def reselect(track: Track, model: TrackModel, poses: list[np.ndarray], frames: list[SequenceFrame],
             views_seen: list[View | None], prior: np.ndarray, selector: SelectorConfig, cfg: TrackConfig
             ) -> tuple[np.ndarray, TrackInfo]:
    """The track's box in its object frame, (7,) ``[dx, dy, dz, l, w, h, dyaw]``, and what the reselection saw
    (points gathered, and its scores where it reselected).

    Args:
        poses: per observation, the (4, 4) object -> LiDAR transform of its frame (:func:`object_pose`).
        views_seen: per observation, its proposal's 2D view.
    """
    consensus = np.concatenate([[0.0, 0.0, 0.0], model.size, [0.0]])
    # each observation's box back from the global frame (on a tilted pose this differs a little from the
    # proposal's own box: see the closing note of issue 14)
    own = np.array([transform_boxes(np.asarray(o.box)[None], invert_rigid(frames[o.frame].lidar2global))[0]
                    for o in track.observations])
    local, counts = gather_points(track, model, poses, frames, own, cfg.margin_m)
    info = TrackInfo(points_accumulated=int(len(local)), frames_with_points=int((counts > 0).sum()),
                     reselected=False)
    order = np.argsort(-model.weights, kind="stable")
    ref = int(order[0])
    views = []
    for i in order:
        view = frame_view(views_seen[i], frames[track.observations[i].frame])
        if len(views) < cfg.max_views and view is not None:
            views.append((view[0], moved_camera(view[1], poses[i] @ invert_rigid(poses[ref]))))
    if len(local) == 0 or not views:
        return consensus, info
    pose = poses[ref]
    points = local @ pose[:3, :3].T + pose[:3, 3]
    start = transform_boxes(consensus[None], pose)[0]
    ground = frames[track.observations[ref].frame].ground
    if model.moving:  # the motion's heading: the lattice and the fit search the box at that heading only
        selector = dataclasses.replace(selector, num_yaws=0, include_fitted_yaw=True,
                                       fit=dataclasses.replace(selector.fit, sigma_yaw=1e-6))
    sel = select(points, start, views, prior, ground, selector)
    _, _, start_total = rate_boxes(points, start[None], views, selector)
    if sel.s_total < start_total[0]:
        return consensus, info
    box = transform_boxes(sel.box[None], invert_rigid(pose))[0]
    dyaw = float(half_turn(box[6]))
    if abs(dyaw) > np.pi / 4:  # the same solid turned by a right angle: length and width swap
        box[[3, 4]] = box[[4, 3]]
        dyaw = float(half_turn(dyaw - np.pi / 2))
    box[6] = 0.0 if model.moving else wrap_angle(dyaw)
    return box, dataclasses.replace(info, reselected=True, s_pts=sel.s_pts, s_iou=sel.s_iou, s_total=sel.s_total,
                                    views=len(views))


def place_in_frames(boxes: np.ndarray, track: Track, frames: list[SequenceFrame], views_seen: list[View | None],
                    selector: SelectorConfig, shift: float) -> np.ndarray:
    """(T, 7) the track's boxes, each moved (size and heading kept) within ``shift`` metres to fit its own frame's
    returns and 2D box: the track knows the object's size and heading, each frame where it is.

    Args:
        boxes: (T, 7) the track's box in each observation's LiDAR frame.
        views_seen: per observation, its proposal's 2D view (the frame's).
    """
    fit = dataclasses.replace(selector.fit, starts=1, size_range=(1.0, 1.0), sigma_yaw=1e-9, sigma_size=1e-9,
                              max_shift=shift)
    out = boxes.copy()
    for k, (obs, seen, box) in enumerate(zip(track.observations, views_seen, boxes)):
        frame = frames[obs.frame]
        view = frame_view(seen, frame)
        if view is None:
            continue
        close = frame.points[near(frame.points, box, 0.5 * np.hypot(box[3], box[4]) + shift + selector.points_margin)]
        grown = box.copy()
        grown[3:5] += 2 * shift
        pts = close[points_in_boxes(close, grown[None], selector.points_margin)[:, 0]]
        if not len(pts):
            continue
        res = fit_continuous(pts, box[None], [view], box[3:6].copy(), frame.ground, selector.alpha_pts,
                             selector.points_margin, fit)
        out[k, :3] = res.box[:3]
    return out
