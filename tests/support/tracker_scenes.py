"""Hand-built sequences for the tracker's tests: one object (static or moving) seen by a LiDAR and one forward camera
on an ego that drives along global +x, with noisy per-frame proposals (centre, size, yaw and half-turn flips)."""
from __future__ import annotations

import numpy as np

from hqov3d.data.evidence import Evidence, View
from hqov3d.data.records import Proposal
from hqov3d.geometry.boxes import box_corners, points_in_boxes, transform_boxes
from hqov3d.geometry.camera import Camera
from hqov3d.localizer import GroundConfig, GroundModel
from hqov3d.tracker import SequenceFrame

LIDAR_HEIGHT = 1.8
CAMERA = "CAM_FRONT"


def forward_camera() -> Camera:
    lidar2cam = np.eye(4)
    lidar2cam[:3, :3] = [[0, -1, 0], [0, 0, -1], [1, 0, 0]]  # x right, y down, z forward
    return Camera(CAMERA, np.array([[800.0, 0, 800], [0, 800, 450], [0, 0, 1]]), lidar2cam, (1600, 900))


def surface_points(box: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """(M, 3) points on the faces of a (7,) LiDAR-frame box that face the sensor at the origin."""
    local = rng.uniform(-0.5, 0.5, (n * 6, 3))
    face = rng.integers(0, 3, len(local))
    local[np.arange(len(local)), face] = np.sign(local[np.arange(len(local)), face]) * 0.5
    local *= box[3:6]
    c, s = np.cos(box[6]), np.sin(box[6])
    world = np.column_stack([local[:, 0] * c - local[:, 1] * s, local[:, 0] * s + local[:, 1] * c, local[:, 2]])
    world += box[:3]
    # keep the returns the sensor sees: a point whose outward face normal points to the sensor
    normal = np.zeros_like(local)
    normal[np.arange(len(local)), face] = np.sign(local[np.arange(len(local)), face])
    normal = np.column_stack([normal[:, 0] * c - normal[:, 1] * s, normal[:, 0] * s + normal[:, 1] * c, normal[:, 2]])
    seen = (normal * -world).sum(1) > 0
    return world[seen][:n]


def ground_points() -> np.ndarray:
    g = np.stack(np.meshgrid(np.arange(-10, 60, 0.5), np.arange(-30, 30, 0.5)), -1).reshape(-1, 2)
    return np.column_stack([g, np.full(len(g), -LIDAR_HEIGHT)])


def sequence(global_box, velocity, times, rng, ego_speed=4.0, points=40, flip_every=2, noise=0.25, seen=None):
    """(frames, proposals per frame, true global boxes) of one car-like object.

    Args:
        global_box: (7,) the object at time 0 (global frame, z centre); velocity: (2,) m/s.
        seen: frames in which a proposal exists (default all).
    """
    cam = forward_camera()
    frames, props, truth = [], [], []
    for k, t in enumerate(times):
        pose = np.eye(4)
        pose[:3, 3] = [ego_speed * t, 0.0, LIDAR_HEIGHT]
        box_g = np.asarray(global_box, dtype=float).copy()
        box_g[:2] += np.asarray(velocity) * t
        box_l = transform_boxes(box_g[None], np.linalg.inv(pose))[0]
        obj = surface_points(box_l, rng, points)
        cloud = np.concatenate([ground_points(), obj])
        ground = GroundModel.fit(cloud, GroundConfig())
        nonground = cloud[~ground.is_ground(cloud)]
        frames.append(SequenceFrame(f"f{k}", float(t), pose, nonground, ground, {CAMERA: cam}))
        truth.append(box_g)
        if seen is not None and k not in seen:
            props.append([])
            continue
        noisy = box_l.copy()
        noisy[:2] += rng.normal(0, noise, 2)
        noisy[3:6] *= rng.uniform(0.9, 1.1, 3)
        noisy[6] += rng.normal(0, 0.05) + (np.pi if flip_every and k % flip_every == 1 else 0.0)
        uv, _ = cam.project_boxes(box_l[None])
        corners = box_corners(box_l[None])[0]
        assert corners[:, 0].min() > 0.5, "the test object must be in front of the camera"
        n_in = int(points_in_boxes(nonground, box_l[None]).sum())
        props.append([Proposal(noisy, "car", 0.8, View(camera=CAMERA, box2d=uv[0].tolist()),
                               Evidence(points_in_box=n_in))])
    return frames, props, np.array(truth)
