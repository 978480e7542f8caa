"""Ray casting of a spinning LiDAR against the synthetic world.

All rays of a sweep leave one origin, so each primitive is only tested against the azimuth columns its
footprint covers: the (primitive, column) pairs are expanded into flat arrays and intersected in one
vectorised pass per primitive kind; the nearest hit per ray wins (occlusion), the ground plane ``z = 0``
catches the rest. Porous materials (foliage, glass) let a share of rays through, returns fade with
range and reflectivity, and ranges get Gaussian noise.
"""
from __future__ import annotations

import numpy as np

from hqov3d.synth.rig import LidarSpec
from hqov3d.synth.shapes import BOX, CONE, POROSITY, SPECULARITY, SPHEROID, Primitives, reflectivity

GROUND_REFLECTIVITY = 0.10
GROUND_SPECULARITY = 0.5


def _intersect_boxes(o, d, center, size, yaw):
    """Ray/box slab test. o, d: (K, 3); box params per pair. Returns t (K,) (inf = miss), normal (K, 3)."""
    c, s = np.cos(yaw), np.sin(yaw)
    rel = o - center
    lo = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1)
    ld = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    half = size / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(ld) < 1e-12, 1e-12, ld)
        t1, t2 = (-half - lo) * inv, (half - lo) * inv
    tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
    axis = np.argmax(tmin, axis=1)
    t_near = tmin[np.arange(len(o)), axis]
    t_far = tmax.min(axis=1)
    hit = (t_near <= t_far) & (t_near > 0)
    local_n = np.zeros_like(lo)
    local_n[np.arange(len(o)), axis] = -np.sign(ld[np.arange(len(o)), axis])
    normal = np.stack([c * local_n[:, 0] - s * local_n[:, 1], s * local_n[:, 0] + c * local_n[:, 1],
                       local_n[:, 2]], axis=1)
    return np.where(hit, t_near, np.inf), normal


def _intersect_cones(o, d, base, size):
    """Ray / truncated vertical cone (side and both caps). Returns t (K,), normal (K, 3)."""
    r0, r1, height = size[:, 0], size[:, 1], size[:, 2]
    k = (r1 - r0) / height
    p = o - base
    a = d[:, 0] ** 2 + d[:, 1] ** 2 - (k * d[:, 2]) ** 2
    rz = r0 + k * p[:, 2]
    b = 2 * (p[:, 0] * d[:, 0] + p[:, 1] * d[:, 1] - k * rz * d[:, 2])
    c = p[:, 0] ** 2 + p[:, 1] ** 2 - rz ** 2
    disc = b * b - 4 * a * c
    t_best = np.full(len(o), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.where(disc >= 0, disc, 0.0))
        safe_a = np.where(np.abs(a) < 1e-12, 1e-12, a)
        for t in ((-b - sq) / (2 * safe_a), (-b + sq) / (2 * safe_a)):
            z = p[:, 2] + t * d[:, 2]
            ok = (disc >= 0) & (t > 0) & (z >= 0) & (z <= height) & (r0 + k * z >= 0)
            t_best = np.where(ok & (t < t_best), t, t_best)
        side_hit = np.isfinite(t_best)
        for cap_z, cap_r in ((height, r1), (np.zeros_like(height), r0)):
            t = (cap_z - p[:, 2]) / np.where(np.abs(d[:, 2]) < 1e-12, 1e-12, d[:, 2])
            q = p + t[:, None] * d
            ok = (t > 0) & (q[:, 0] ** 2 + q[:, 1] ** 2 <= cap_r ** 2)
            t_best = np.where(ok & (t < t_best), t, t_best)
    q = p + np.where(np.isfinite(t_best), t_best, 0.0)[:, None] * d
    normal = np.stack([q[:, 0], q[:, 1], -k * (r0 + k * q[:, 2])], axis=1)
    cap = ~side_hit | (np.abs(q[:, 2] - height) < 1e-6) | (np.abs(q[:, 2]) < 1e-6)
    normal[cap] = [0.0, 0.0, 1.0]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
    return t_best, normal


def _intersect_spheroids(o, d, center, size):
    """Ray / vertical spheroid. Returns t (K,), normal (K, 3)."""
    scale = np.stack([1 / size[:, 0], 1 / size[:, 1], 1 / size[:, 2]], axis=1)
    p, q = (o - center) * scale, d * scale
    a = (q * q).sum(1)
    b = 2 * (p * q).sum(1)
    c = (p * p).sum(1) - 1
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(np.where(disc >= 0, disc, 0.0))) / (2 * a)
    t = np.where((disc >= 0) & (t > 0), t, np.inf)
    hit = o - center + np.where(np.isfinite(t), t, 0.0)[:, None] * d
    normal = hit * scale ** 2
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
    return t, normal


def _ray_pairs(prims: Primitives, origin: np.ndarray, lidar_yaw: float,
               spec: LidarSpec) -> tuple[np.ndarray, np.ndarray]:
    """(primitive, ray) pairs worth testing: the azimuth columns a primitive's footprint covers times the
    beams its height range covers, seen from ``origin`` (azimuths in the LiDAR's frame)."""
    steps = spec.azimuth_steps
    beams_el = np.deg2rad(np.asarray(spec.elevations_deg))
    rel = prims.center[:, :2] - origin[:2]
    dist = np.hypot(rel[:, 0], rel[:, 1])
    radius = prims.bounding_radius() + 0.05
    az = np.arctan2(rel[:, 1], rel[:, 0]) - lidar_yaw
    inside = dist <= radius
    half = np.where(inside, np.pi, np.arcsin(np.clip(radius / np.maximum(dist, 1e-9), 0, 1)))
    step = 2 * np.pi / steps
    col_lo = np.floor((az - half) / step).astype(int) - 1
    n_col = np.minimum(np.ceil(2 * half / step).astype(int) + 3, steps)
    # Elevation span from the nearest and farthest horizontal distance of the footprint.
    z_lo, z_hi = prims.z_range()
    d_near = np.maximum(dist - radius, 0.05)
    d_far = dist + radius
    el_a = np.arctan2(np.stack([z_lo, z_lo, z_hi, z_hi]) - origin[2], np.stack([d_near, d_far, d_near, d_far]))
    el_lo = np.where(inside, -np.pi / 2, el_a.min(0)) - 0.003
    el_hi = np.where(inside, np.pi / 2, el_a.max(0)) + 0.003
    b_lo = np.searchsorted(beams_el, el_lo)
    n_beam = np.searchsorted(beams_el, el_hi, side="right") - b_lo
    n_pairs = n_col * np.maximum(n_beam, 0)
    prim_idx = np.repeat(np.arange(len(prims)), n_pairs)
    j = np.arange(n_pairs.sum()) - np.repeat(np.cumsum(n_pairs) - n_pairs, n_pairs)
    nb = np.repeat(np.maximum(n_beam, 1), n_pairs)
    cols = (np.repeat(col_lo, n_pairs) + j // nb) % steps
    beam = np.repeat(b_lo, n_pairs) + j % nb
    return prim_idx, cols * len(beams_el) + beam


def scan(prims: Primitives, lidar2world: np.ndarray, spec: LidarSpec, rng: np.random.Generator
         ) -> tuple[np.ndarray, np.ndarray]:
    """Simulate one LiDAR sweep.

    Args:
        prims: the world's primitives (world frame, ground is ``z = 0``).
        lidar2world: (4, 4) LiDAR pose at the sweep's time.
        spec: sensor model.
        rng: random source (noise, dropout, firing jitter).

    Returns:
        points (N, 5) float32 ``[x, y, z, intensity, ring]`` in the LiDAR frame (intensity 0-255, as nuScenes),
        owner (N,) index of the object each point hit (-1 background / ground).
    """
    dirs_l, _, beam_of_ray = spec.directions(rng)
    rot, origin = lidar2world[:3, :3], lidar2world[:3, 3]
    dirs = dirs_l @ rot.T
    n_rays = len(dirs)
    lidar_yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))

    pair_prim, pair_ray = _ray_pairs(prims, origin, lidar_yaw, spec)
    # Porous surfaces let some rays through to whatever lies behind.
    porosity = POROSITY[prims.material[pair_prim]]
    porous = np.flatnonzero(porosity > 0)
    keep = np.ones(len(pair_prim), bool)
    keep[porous] = rng.random(len(porous)) >= porosity[porous]
    pair_prim, pair_ray = pair_prim[keep], pair_ray[keep]

    t_all = np.full(len(pair_prim), np.inf)
    n_all = np.zeros((len(pair_prim), 3))
    o = np.broadcast_to(origin, (len(pair_prim), 3))
    d = dirs[pair_ray]
    kinds = prims.kind[pair_prim]
    for kind in (BOX, CONE, SPHEROID):
        m = kinds == kind
        if not m.any():
            continue
        p = pair_prim[m]
        if kind == BOX:
            t, n = _intersect_boxes(o[m], d[m], prims.center[p], prims.size[p], prims.yaw[p])
        elif kind == CONE:
            t, n = _intersect_cones(o[m], d[m], prims.center[p], prims.size[p])
        else:
            t, n = _intersect_spheroids(o[m], d[m], prims.center[p], prims.size[p])
        t_all[m], n_all[m] = t, n

    best_t = np.full(n_rays, np.inf)
    best_prim = np.full(n_rays, -1)
    best_n = np.zeros((n_rays, 3))
    hit = np.isfinite(t_all)
    if hit.any():
        order = np.lexsort((t_all[hit], pair_ray[hit]))
        rays_sorted = pair_ray[hit][order]
        first = np.concatenate([[True], rays_sorted[1:] != rays_sorted[:-1]])
        sel = np.flatnonzero(hit)[order[first]]
        best_t[pair_ray[sel]] = t_all[sel]
        best_prim[pair_ray[sel]] = pair_prim[sel]
        best_n[pair_ray[sel]] = n_all[sel]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = np.where(dirs[:, 2] < -1e-6, -origin[2] / dirs[:, 2], np.inf)
    ground = t_ground < best_t
    best_t = np.where(ground, t_ground, best_t)
    best_prim = np.where(ground, -1, best_prim)
    best_n[ground] = [0.0, 0.0, 1.0]

    hit_prim = np.maximum(best_prim, 0)
    refl = np.where(best_prim >= 0, reflectivity(prims.material[hit_prim], prims.color[hit_prim]), GROUND_REFLECTIVITY)
    refl = refl * rng.uniform(0.8, 1.2, n_rays)
    cos_inc = np.abs((best_n * dirs).sum(1))
    gloss = np.where(best_prim >= 0, SPECULARITY[prims.material[hit_prim]], GROUND_SPECULARITY)
    strength = refl * cos_inc ** gloss * (spec.reference_range / np.maximum(best_t, 1e-3)) ** 2
    returned = (np.isfinite(best_t) & (best_t >= spec.min_range) & (best_t <= spec.max_range)
                & (strength > rng.random(n_rays) * 0.5) & (rng.random(n_rays) >= spec.dropout))
    r = best_t[returned] + rng.normal(0, spec.range_noise, int(returned.sum()))
    xyz_l = dirs_l[returned] * r[:, None]
    intensity = np.clip(255 * refl[returned] * (0.2 + 0.8 * cos_inc[returned]) + rng.normal(0, 2, len(r)), 0, 255)
    points = np.concatenate([xyz_l, intensity[:, None], beam_of_ray[returned, None].astype(np.float64)], axis=1)
    owner = np.where(best_prim[returned] >= 0, prims.owner[np.maximum(best_prim[returned], 0)], -1)
    return points.astype(np.float32), owner
