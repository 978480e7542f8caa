"""Camera images and instance masks of the synthetic world: flat-shaded silhouettes by the painter's algorithm.

Primitives become quads (boxes: 6, cones: 8 sides + a 3-quad cap, spheroids: 8 x 4), back faces are culled,
faces crossing the near plane are clipped, and the rest are filled far to near with PIL, once into the RGB
image (colour x Lambert shading + haze) and once into a 16-bit instance mask (object index + 1, 0 for
background). Low background geometry (kerbs, lane marks) is drawn first as the ground layer so objects
standing on it are never painted over by it.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw

from hqov3d.geometry.boxes import BOX_FACES, box_corners
from hqov3d.geometry.projection import NEAR_PLANE
from hqov3d.synth.shapes import BOX, CONE, SPHEROID, Primitives

SKY_TOP, SKY_HORIZON = np.array([110, 150, 200]), np.array([200, 215, 230])
GROUND_RGB = np.array([88, 88, 92])
LIGHT = np.array([0.35, 0.25, 0.9]) / np.linalg.norm([0.35, 0.25, 0.9])
_SEG = 8


def primitive_faces(prims: Primitives) -> tuple[np.ndarray, np.ndarray]:
    """Quads of all primitives.

    Returns:
        faces (F, 4, 3) world-frame vertices and the primitive index of each face (F,).
    """
    faces, owners = [], []
    box_idx = np.flatnonzero(prims.kind == BOX)
    if len(box_idx):
        boxes = np.concatenate([prims.center[box_idx], prims.size[box_idx], prims.yaw[box_idx, None]], axis=1)
        faces.append(box_corners(boxes)[:, BOX_FACES].reshape(-1, 4, 3))
        owners.append(np.repeat(box_idx, 6))
    ang = np.linspace(0, 2 * np.pi, _SEG + 1)[:-1]
    ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (S, 2)
    cone_idx = np.flatnonzero(prims.kind == CONE)
    if len(cone_idx):
        c, s = prims.center[cone_idx], prims.size[cone_idx]
        bottom = np.concatenate([c[:, None, :2] + s[:, None, 0:1] * ring, np.repeat(c[:, None, 2:3], _SEG, 1)], 2)
        top = np.concatenate([c[:, None, :2] + s[:, None, 1:2] * ring,
                              np.repeat((c[:, 2] + s[:, 2])[:, None, None], _SEG, 1)], 2)
        nxt = np.roll(np.arange(_SEG), -1)
        sides = np.stack([bottom, bottom[:, nxt], top[:, nxt], top], axis=2)  # (C, S, 4, 3)
        cap = np.stack([top[:, [0, 0, 0]], top[:, [1, 3, 5]], top[:, [2, 4, 6]], top[:, [3, 5, 7]]], axis=2)
        faces.append(np.concatenate([sides, cap], axis=1).reshape(-1, 4, 3))
        owners.append(np.repeat(cone_idx, _SEG + 3))
    sph_idx = np.flatnonzero(prims.kind == SPHEROID)
    if len(sph_idx):
        lat = np.linspace(-np.pi / 2, np.pi / 2, 5)
        lon = np.linspace(0, 2 * np.pi, _SEG + 1)
        grid = np.stack([np.cos(lat)[:, None] * np.cos(lon)[None], np.cos(lat)[:, None] * np.sin(lon)[None],
                         np.repeat(np.sin(lat)[:, None], _SEG + 1, 1)], axis=-1)  # (5, S+1, 3)
        quads = np.stack([grid[:-1, :-1], grid[:-1, 1:], grid[1:, 1:], grid[1:, :-1]], axis=2).reshape(-1, 4, 3)
        c, s = prims.center[sph_idx], prims.size[sph_idx]
        faces.append((c[:, None, None, :] + quads[None] * s[:, None, None, :]).reshape(-1, 4, 3))
        owners.append(np.repeat(sph_idx, len(quads)))
    if not faces:
        return np.zeros((0, 4, 3)), np.zeros(0, int)
    return np.concatenate(faces), np.concatenate(owners)


def _outward_normals(faces: np.ndarray, centers: np.ndarray) -> np.ndarray:
    # Newell's method copes with the degenerate (triangle) quads at spheroid poles and cone caps.
    nxt = np.roll(faces, -1, axis=1)
    n = np.stack([((faces[..., 1] - nxt[..., 1]) * (faces[..., 2] + nxt[..., 2])).sum(1),
                  ((faces[..., 2] - nxt[..., 2]) * (faces[..., 0] + nxt[..., 0])).sum(1),
                  ((faces[..., 0] - nxt[..., 0]) * (faces[..., 1] + nxt[..., 1])).sum(1)], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    flip = ((faces.mean(1) - centers) * n).sum(1) < 0
    n[flip] *= -1
    return n


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of one camera-frame polygon (V, 3) against z >= near."""
    out = []
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


class SceneMesh:
    """Faces of one moment of the world, ready to be drawn by several cameras."""

    def __init__(self, prims: Primitives, markings: list[np.ndarray]):
        faces, prim_of_face = primitive_faces(prims)
        centers = prims.center[prim_of_face].copy()
        # Cone centres are base centres; use the middle of the solid for the outward test.
        lo, hi = prims.z_range()
        centers[:, 2] = ((lo + hi) / 2)[prim_of_face]
        normals = _outward_normals(faces, centers)
        shade = 0.35 + 0.65 * np.clip(normals @ LIGHT, 0, 1)
        color = prims.color[prim_of_face].astype(np.float64) * shade[:, None]
        owner = prims.owner[prim_of_face]
        ground_layer = (owner < 0) & (faces[..., 2].max(1) <= 0.2)
        if markings:
            mk = np.array(markings)
            faces = np.concatenate([faces, mk])
            normals = np.concatenate([normals, np.tile([0.0, 0.0, 1.0], (len(mk), 1))])
            color = np.concatenate([color, np.full((len(mk), 3), 230.0)])
            owner = np.concatenate([owner, np.full(len(mk), -1)])
            ground_layer = np.concatenate([ground_layer, np.ones(len(mk), bool)])
        self.faces, self.normals, self.color, self.owner, self.ground_layer = faces, normals, color, owner, ground_layer

    def render(self, intrinsics: np.ndarray, world2cam: np.ndarray, image_size: tuple[int, int],
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, dict[int, int]]:
        """Draw the mesh from one camera.

        Returns:
            image (H, W, 3) uint8, mask (H, W) uint16 (object index + 1, 0 = background), and the number of
            pixels each object would cover if nothing occluded it (object index -> pixels).
        """
        width, height = image_size
        cam_pos = np.linalg.inv(world2cam)[:3, 3]
        rot, trans = world2cam[:3, :3], world2cam[:3, 3]
        image = Image.fromarray(_sky(width, height))
        mask = Image.new("I", (width, height), 0)
        draw, mdraw = ImageDraw.Draw(image), ImageDraw.Draw(mask)

        # The ground plane around the camera, clipped at the near plane.
        g = np.array([[-200.0, -200.0, 0.0], [200.0, -200.0, 0.0], [200.0, 200.0, 0.0], [-200.0, 200.0, 0.0]])
        g[:, :2] += cam_pos[:2]
        gpoly = _clip_near(g @ rot.T + trans, NEAR_PLANE)
        if len(gpoly) >= 3:
            uv = gpoly @ intrinsics.T
            draw.polygon([tuple(p) for p in uv[:, :2] / uv[:, 2:3]], fill=tuple(GROUND_RGB.tolist()))

        centroid = self.faces.mean(1)
        facing = ((centroid - cam_pos) * self.normals).sum(1) < 0
        cam = self.faces @ rot.T + trans  # (F, 4, 3)
        z = cam[..., 2]
        keep = facing & (z.max(1) > NEAR_PLANE)
        dist = np.linalg.norm(centroid - cam_pos, axis=1)
        order = np.flatnonzero(keep)
        # ground layer first, then everything else far to near
        order = order[np.lexsort((-dist[order], ~self.ground_layer[order]))]
        haze = 1 - np.exp(-dist / 350.0)
        colors = self.color * (1 - haze[:, None]) + SKY_HORIZON * haze[:, None]
        full_area: dict[int, int] = {}
        crossing = z.min(1) < NEAR_PLANE
        with np.errstate(divide="ignore", invalid="ignore"):
            uv_all = (cam @ intrinsics.T)
            uv_all = uv_all[..., :2] / uv_all[..., 2:3]
        object_polys: dict[int, list] = {}
        for f in order:
            if crossing[f]:
                poly = _clip_near(cam[f], NEAR_PLANE)
                if len(poly) < 3:
                    continue
                uvp = poly @ intrinsics.T
                uv = uvp[:, :2] / uvp[:, 2:3]
            else:
                uv = uv_all[f]
            if uv[:, 0].max() < 0 or uv[:, 0].min() > width or uv[:, 1].max() < 0 or uv[:, 1].min() > height:
                continue
            pts = [tuple(p) for p in uv]
            draw.polygon(pts, fill=tuple(int(v) for v in colors[f]))
            o = int(self.owner[f])
            mdraw.polygon(pts, fill=o + 1 if o >= 0 else 0)
            if o >= 0:
                object_polys.setdefault(o, []).append(uv)
        for o, polys in object_polys.items():
            full_area[o] = _silhouette_pixels(polys, width, height)
        return _add_sensor_noise(np.asarray(image), rng), np.asarray(mask).astype(np.uint16), full_area


@lru_cache(maxsize=4)
def _sky(width: int, height: int) -> np.ndarray:
    t = np.linspace(0, 1, height)[:, None] ** 0.6
    rows = (SKY_TOP * (1 - t) + SKY_HORIZON * t).astype(np.uint8)
    out = np.repeat(rows[:, None, :], width, axis=1)
    out.setflags(write=False)
    return out


def _add_sensor_noise(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Grain: a block of Gaussian noise tiled over the image at a random offset (cheaper than per pixel)."""
    import cv2  # saturating uint8 arithmetic; installed with nuscenes-devkit

    block = rng.normal(0, 3, (128, 128, 1))
    h, w = image.shape[:2]
    reps = (h // 128 + 2, w // 128 + 2, 3)
    dy, dx = rng.integers(0, 128, 2)
    up = np.tile(np.clip(block, 0, 255).astype(np.uint8), reps)[dy:dy + h, dx:dx + w]
    down = np.tile(np.clip(-block, 0, 255).astype(np.uint8), reps)[dy:dy + h, dx:dx + w]
    return cv2.subtract(cv2.add(np.ascontiguousarray(image), np.ascontiguousarray(up)), np.ascontiguousarray(down))


def _silhouette_pixels(polys: list[np.ndarray], width: int, height: int) -> int:
    """Pixels one object covers inside the image when drawn alone."""
    allp = np.concatenate(polys)
    x0, y0 = np.floor(np.clip(allp.min(0), 0, [width, height])).astype(int)
    x1, y1 = np.ceil(np.clip(allp.max(0), 0, [width, height])).astype(int)
    if x1 <= x0 or y1 <= y0:
        return 0
    crop = Image.new("L", (x1 - x0, y1 - y0), 0)
    d = ImageDraw.Draw(crop)
    for uv in polys:
        d.polygon([(float(u - x0), float(v - y0)) for u, v in uv], fill=1)
    return int(np.asarray(crop).sum())
