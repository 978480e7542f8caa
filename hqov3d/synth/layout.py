"""Scene layouts: a road with kerbs, buildings, poles and trees, and objects placed by real nuScenes statistics.

Each class's count, size (log-normal with the real covariance), range from the ego vehicle, lateral offset,
side, heading relative to the ego and spacing come from the shipped statistics table (:mod:`.stats`);
structure comes from the road: vehicles inside the carriageway follow its lanes (and some move), barriers and
cones stand in rows, bicycles and pedestrians in small groups, nothing overlaps another object or a building.
Coordinates are global: the ego drives along the road's +x axis rotated by ``road_heading``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hqov3d.classes import NUSCENES_CLASSES
from hqov3d.geometry.boxes import bev_corners, wrap_angle
from hqov3d.synth.shapes import BOX, CONE, MATERIAL_IDS, MATERIALS, SPHEROID, Primitives

CATEGORY = {
    "car": "vehicle.car", "truck": "vehicle.truck", "bus": "vehicle.bus.rigid", "trailer": "vehicle.trailer",
    "construction_vehicle": "vehicle.construction", "pedestrian": "human.pedestrian.adult",
    "motorcycle": "vehicle.motorcycle", "bicycle": "vehicle.bicycle", "traffic_cone": "movable_object.trafficcone",
    "barrier": "movable_object.barrier",
}
VEHICLES = ("car", "truck", "bus", "trailer", "construction_vehicle")
GROUPED = {"barrier": (3, 10), "traffic_cone": (2, 6), "bicycle": (1, 4), "pedestrian": (1, 3)}
PALETTE = np.array([[180, 30, 30], [30, 60, 160], [220, 220, 220], [30, 30, 30], [120, 120, 130],
                    [200, 170, 40], [40, 120, 60], [150, 80, 30], [90, 40, 120], [200, 100, 140]])


@dataclass
class SceneObject:
    """An annotated object: class, box at time 0 (world frame), velocity and nuScenes attribute."""

    name: str
    box: np.ndarray
    velocity: np.ndarray
    attribute: str
    color: np.ndarray
    shape_seed: int
    with_rider: bool = False

    def box_at(self, t: float) -> np.ndarray:
        out = self.box.copy()
        out[:2] += self.velocity * t
        return out


@dataclass
class Scene:
    """One scene: road frame, ego motion, objects and static background."""

    road_origin: np.ndarray
    road_heading: float
    ego_speed: float
    ego_lateral: float
    objects: list[SceneObject]
    background: Primitives
    markings: list[np.ndarray] = field(default_factory=list)  # (4, 3) ground quads (world)

    def to_world(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.road_heading), np.sin(self.road_heading)
        return np.stack([self.road_origin[0] + c * x - s * y, self.road_origin[1] + s * x + c * y], axis=-1)

    def ego_pose(self, t: float) -> np.ndarray:
        """(4, 4) ego -> global at time ``t`` (seconds from the scene's reference time)."""
        xy = self.to_world(np.array(self.ego_speed * t), np.array(self.ego_lateral))
        c, s = np.cos(self.road_heading), np.sin(self.road_heading)
        pose = np.eye(4)
        pose[:2, :2] = [[c, -s], [s, c]]
        pose[:2, 3] = xy
        return pose


def _from_hist(rng, counts, edges, n=1):
    counts = np.asarray(counts, dtype=np.float64) + 1e-9
    i = rng.choice(len(counts), size=n, p=counts / counts.sum())
    edges = np.asarray(edges, dtype=np.float64)
    return rng.uniform(edges[i], edges[i + 1])


def _background(rng, half_road: float, x_lo: float, x_hi: float, scene_to_world, heading: float
                ) -> tuple[Primitives, list]:
    rows = []  # (kind, x, y, z, size, yaw_rel, material, color)
    kerb_w = rng.uniform(2.5, 4.5)
    tile = 6.0
    for side in (1, -1):
        # Raised sidewalk slabs, tiled so the painter's renderer orders them correctly.
        for x in np.arange(x_lo, x_hi, tile):
            rows.append((BOX, x + tile / 2, side * (half_road + kerb_w / 2), 0.075, (tile, kerb_w, 0.15), 0.0,
                         "kerb", None))
        x = x_lo + rng.uniform(0, 10)
        while x < x_hi:
            length = rng.uniform(10, 40)
            depth, height = rng.uniform(8, 20), rng.uniform(4, 18)
            setback = rng.uniform(0.5, 8)
            y = side * (half_road + kerb_w + setback + depth / 2)
            color = tuple(int(v) for v in rng.integers(90, 200, 3))
            for xs in np.arange(x, x + length, tile):
                seg = min(tile, x + length - xs)
                rows.append((BOX, xs + seg / 2, y, height / 2, (seg, depth, height), 0.0, "building", color))
            x += length + (rng.uniform(3, 25) if rng.random() < 0.5 else rng.uniform(0.5, 2))
        x = x_lo + rng.uniform(0, 15)
        while x < x_hi:
            y = side * (half_road + rng.uniform(0.4, 1.0))
            if rng.random() < 0.45:
                h = rng.uniform(4, 9)
                rows.append((CONE, x, y, 0.15, (0.1, 0.08, h), 0.0, "pole", None))
            else:
                trunk = rng.uniform(1.8, 3.0)
                rows.append((CONE, x, y, 0.15, (0.16, 0.12, trunk), 0.0, "bark", None))
                rxy, rz = rng.uniform(1.2, 2.8), rng.uniform(1.2, 2.4)
                rows.append((SPHEROID, x, y, 0.15 + trunk + rz * 0.8, (rxy, rxy, rz), 0.0, "foliage", None))
            x += rng.uniform(8, 25)
    kind = np.array([r[0] for r in rows])
    local = np.array([[r[1], r[2]] for r in rows])
    xy = scene_to_world(local[:, 0], local[:, 1])
    center = np.concatenate([xy, np.array([[r[3]] for r in rows])], axis=1)
    size = np.array([r[4] for r in rows], dtype=np.float64)
    material = np.array([MATERIAL_IDS[r[6]] for r in rows])
    color = np.array([r[7] or MATERIALS[r[6]][2] or (150, 150, 150) for r in rows], dtype=np.uint8)
    yaw = wrap_angle(np.array([r[5] for r in rows]) + heading)
    prims = Primitives(kind, center, size, yaw, np.full(len(rows), -1), material, color)
    footprints = [r for r in rows if r[6] == "building"]
    return prims, footprints


def _overlaps(box: np.ndarray, placed: list[np.ndarray], margin: float = 0.3) -> bool:
    if not placed:
        return False
    others = np.array(placed)
    reach = (np.hypot(box[3], box[4]) + np.hypot(others[:, 3], others[:, 4])) / 2 + margin
    near = np.hypot(others[:, 0] - box[0], others[:, 1] - box[1]) < reach
    if not near.any():
        return False
    import shapely

    grow = np.array([0, 0, 0, margin, margin, 0, 0])
    mine = shapely.polygons(bev_corners((box + grow)[None]))[0]
    theirs = shapely.polygons(bev_corners(others[near] + grow))
    return bool(np.any(shapely.intersects(mine, theirs)))


def sample_scene(rng: np.random.Generator, stats: dict, duration: float, density: float = 1.0,
                 max_objects: int = 120) -> Scene:
    """Draw one scene.

    Args:
        rng: random source (the scene is a pure function of it).
        stats: table from :func:`hqov3d.synth.stats.load_stats`.
        duration: seconds the ego drives (to extend the road and object area ahead).
        density: multiplier on the real objects-per-frame distribution.
        max_objects: cap on annotated objects.
    """
    lanes = int(rng.integers(1, 3))
    half_road = lanes * 3.5
    ego_speed = float(rng.choice([0.0, rng.uniform(2, 6), rng.uniform(6, 12)], p=[0.2, 0.4, 0.4]))
    ego_lateral = -1.75 if lanes == 1 else -rng.choice([1.75, 5.25])
    travel = ego_speed * duration
    road_origin = rng.uniform(300, 1800, 2)
    road_heading = float(rng.uniform(-np.pi, np.pi))
    scene = Scene(road_origin, road_heading, ego_speed, float(ego_lateral), [], Primitives.empty())

    x_lo, x_hi = -90.0, 90.0 + travel
    scene.background, buildings = _background(rng, half_road, x_lo, x_hi, scene.to_world, road_heading)
    for x in np.arange(x_lo, x_hi, 9.0):  # dashed centre line
        pts = np.array([[x, -0.08], [x + 3, -0.08], [x + 3, 0.08], [x, 0.08]])
        xy = scene.to_world(pts[:, 0], pts[:, 1])
        scene.markings.append(np.concatenate([xy, np.full((4, 1), 0.01)], axis=1))

    opf = stats["objects_per_frame"]
    total = int(np.clip(rng.normal(opf["mean"], opf["std"]) * density, 8, max_objects))
    classes = [c for c in NUSCENES_CLASSES if c in stats["classes"]]
    freq = np.array([stats["classes"][c]["frequency"] for c in classes])
    counts = rng.multinomial(total, freq / freq.sum())
    placed_local: list[np.ndarray] = [np.array([ego_speed * duration / 2, ego_lateral, 1.0,
                                                travel + 6.0, 2.6, 2.0, 0.0])]  # the ego's swept path
    blocked = [np.array([r[1], r[2], r[3], r[4][0], r[4][1], r[4][2], 0.0]) for r in buildings]
    objects: list[SceneObject] = []
    for cls, n_cls in zip(classes, counts):
        st = stats["classes"][cls]
        left = 0
        while left < n_cls:
            group = int(rng.integers(GROUPED[cls][0], GROUPED[cls][1] + 1)) if cls in GROUPED else 1
            group = min(group, n_cls - left)
            left += group
            for _attempt in range(20):
                made = _place_group(rng, cls, st, stats, group, half_road, ego_speed, placed_local + blocked,
                                    duration)
                if made:
                    for box, vel, attr in made:
                        placed_local.append(box)
                        objects.append(_make_object(rng, cls, box, vel, attr, scene))
                    break
    scene.objects = objects
    return scene


def _place_group(rng, cls, st, stats, group, half_road, ego_speed, placed, duration):
    size_mean, size_cov = np.array(st["log_size_mean"]), np.array(st["log_size_cov"])
    lat = float(_from_hist(rng, st["lateral_hist"], stats["lateral_bins"])[0])
    rng_dist = float(_from_hist(rng, st["range_hist"], stats["range_bins"])[0])
    if rng_dist < lat:
        rng_dist, lat = lat, rng_dist
    y = lat if rng.random() < st["left_fraction"] else -lat
    x = np.sqrt(max(rng_dist ** 2 - lat ** 2, 0.0)) * (1 if rng.random() < st["front_fraction"] else -1)
    x += ego_speed * duration / 2  # statistics are relative to the ego; centre them on its path
    yaw = float(_from_hist(rng, st["yaw_hist"], np.linspace(-np.pi, np.pi, stats["yaw_bins"] + 1))[0])
    on_road = abs(y) < half_road
    if cls in VEHICLES + ("motorcycle",) and on_road:
        yaw = (0.0 if y < 0 else np.pi) + rng.normal(0, 0.05)
    size = np.exp(rng.multivariate_normal(size_mean, size_cov))
    if cls in GROUPED and group > 1:
        spacing = max(stats["classes"][cls]["nn_distance_quantiles_10_50_90"][1], float(max(size[:2])) + 0.1)
        if cls == "barrier":
            spacing = size[1] + rng.uniform(0.0, 0.3)
            row_dir = yaw + np.pi / 2
        else:
            row_dir = float(rng.uniform(-np.pi, np.pi)) if cls == "pedestrian" else 0.0
    out = []
    for k in range(group):
        s = size if k == 0 else np.exp(rng.multivariate_normal(size_mean, size_cov * 0.3))
        if cls == "barrier":
            s = size * rng.uniform(0.97, 1.03, 3)
        px, py = x, y
        if k:
            px += np.cos(row_dir) * spacing * k
            py += np.sin(row_dir) * spacing * k
        z0 = 0.15 if abs(py) > half_road else 0.0
        box = np.array([px, py, z0 + s[2] / 2, s[0], s[1], s[2],
                        wrap_angle(yaw + (rng.normal(0, 0.3) if cls == "pedestrian" else rng.normal(0, 0.03)))])
        # Group mates (barrier rows, cone lines) may touch; anything else keeps a margin.
        if _overlaps(box, placed) or _overlaps(box, [o[0] for o in out], margin=-0.02):
            return None
        vel, attr = _motion(rng, cls, box, half_road)
        out.append((box, vel, attr))
    return out


def _motion(rng, cls, box, half_road):
    """Velocity (road frame) and nuScenes attribute."""
    heading = np.array([np.cos(box[6]), np.sin(box[6])])
    on_road = abs(box[1]) < half_road
    if cls in VEHICLES or cls == "motorcycle":
        if on_road and rng.random() < 0.6:
            speed = rng.uniform(2, 12)
            return heading * speed, "vehicle.moving" if cls != "motorcycle" else "cycle.with_rider"
        if cls == "motorcycle":
            return np.zeros(2), "cycle.without_rider"
        return np.zeros(2), "vehicle.stopped" if on_road else "vehicle.parked"
    if cls == "pedestrian":
        if rng.random() < 0.5:
            return heading * rng.uniform(0.6, 1.6), "pedestrian.moving"
        return np.zeros(2), "pedestrian.standing"
    if cls == "bicycle":  # real bicycle boxes taller than ~1.55 m include their rider
        return np.zeros(2), "cycle.with_rider" if box[5] > 1.55 else "cycle.without_rider"
    return np.zeros(2), ""


def _make_object(rng, cls, box_road, vel_road, attr, scene: Scene) -> SceneObject:
    xy = scene.to_world(np.array(box_road[0]), np.array(box_road[1]))
    box = box_road.copy()
    box[0], box[1] = xy
    box[6] = wrap_angle(box_road[6] + scene.road_heading)
    c, s = np.cos(scene.road_heading), np.sin(scene.road_heading)
    vel = np.array([c * vel_road[0] - s * vel_road[1], s * vel_road[0] + c * vel_road[1]])
    color = PALETTE[rng.integers(len(PALETTE))] if cls in VEHICLES + ("motorcycle",) else \
        rng.integers(40, 220, 3)
    rider = attr == "cycle.with_rider"
    return SceneObject(cls, box, vel, attr, np.asarray(color, dtype=np.uint8), int(rng.integers(2**31)), rider)
