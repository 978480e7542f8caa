"""One synthetic scene (``hqov3d synth``): its LiDAR sweeps, camera renders and masks written to disk, and its
nuScenes table records; a pure function of ``(seed, scene index)``."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
from PIL import Image

from hqov3d.files import write_atomic
from hqov3d.geometry.boxes import count_points_in_boxes, transform_boxes
from hqov3d.geometry.transforms import invert_rigid, rotation_to_quaternion
from hqov3d.synth.config import SynthConfig
from hqov3d.synth.layout import CATEGORY, Scene, sample_scene
from hqov3d.synth.lidar import scan
from hqov3d.synth.render import SceneMesh
from hqov3d.synth.rig import LIDAR_ROTATION, LIDAR_TRANSLATION, camera_specs, lidar2ego
from hqov3d.synth.shapes import Primitives, object_shape, place
from hqov3d.synth.stats import load_stats

TABLES = ("attribute", "calibrated_sensor", "category", "ego_pose", "instance", "log", "map", "sample",
          "sample_annotation", "sample_data", "scene", "sensor", "visibility")
BASE_TIMESTAMP = 1_532_402_900_000_000  # microseconds, 2018-07-24 like scene-0061
SWEEP_INTERVAL = 0.05


def token(*parts) -> str:
    """Deterministic 32-hex-digit token."""
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def _quat_yaw(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _pose_record(tok: str, ts: int, pose: np.ndarray) -> dict:
    return {"token": tok, "timestamp": ts, "rotation": rotation_to_quaternion(pose[:3, :3]),
            "translation": pose[:3, 3].tolist()}


def _object_prims(scene: Scene, builders: list, t: float) -> Primitives:
    parts = [place(b, obj.box_at(t), i, obj.color) for i, (obj, b) in enumerate(zip(scene.objects, builders))]
    return Primitives.concat([scene.background] + parts)


def _visibility_token(fraction: float) -> str:
    return "1" if fraction < 0.4 else "2" if fraction < 0.6 else "3" if fraction < 0.8 else "4"


def generate_scene(cfg: SynthConfig, index: int, out: Path) -> dict[str, list]:
    """Generate scene ``index``: write its sensor files and return its table records."""
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(index,)))
    stats = load_stats()
    duration = (cfg.samples_per_scene - 1) * cfg.keyframe_interval
    scene = sample_scene(rng, stats, duration, cfg.density)
    builders = [object_shape(o.name, o.box[3:6], np.random.default_rng(o.shape_seed), o.with_rider)
                for o in scene.objects]
    name = f"synth-{cfg.seed:04d}-{index:03d}"
    logfile = f"s{cfg.seed:04d}-{index:03d}-2018-07-24-11-22-45+0800"
    t0 = BASE_TIMESTAMP + index * 600_000_000
    us = lambda t: int(round(t0 + t * 1e6))  # noqa: E731
    rec: dict[str, list] = {k: [] for k in TABLES}
    log_tok, scene_tok = token(cfg.seed, index, "log"), token(cfg.seed, index, "scene")
    rec["log"].append({"token": log_tok, "logfile": logfile, "vehicle": "n015", "date_captured": "2018-07-24",
                       "location": "singapore-onenorth"})
    cams = camera_specs()
    l2e = lidar2ego()
    cs_tok = {c.name: token(cfg.seed, index, "cs", c.name) for c in cams}
    cs_tok["LIDAR_TOP"] = token(cfg.seed, index, "cs", "LIDAR_TOP")
    rec["calibrated_sensor"].append({"token": cs_tok["LIDAR_TOP"], "sensor_token": token("sensor", "LIDAR_TOP"),
                                     "translation": list(LIDAR_TRANSLATION), "rotation": list(LIDAR_ROTATION),
                                     "camera_intrinsic": []})
    for c in cams:
        rec["calibrated_sensor"].append({"token": cs_tok[c.name], "sensor_token": token("sensor", c.name),
                                         "translation": list(c.translation), "rotation": list(c.rotation_wxyz),
                                         "camera_intrinsic": c.intrinsics.tolist()})
    sample_toks = [token(cfg.seed, index, "sample", k) for k in range(cfg.samples_per_scene)]
    chains: dict[str, list[dict]] = {}
    inst_anns: dict[int, list[dict]] = {}
    stats_out = {"points": [], "frames": 0}

    def add_sd(channel: str, tok: str, sample_tok: str, ts: int, pose: np.ndarray, filename: str, key: bool,
               size: tuple[int, int] = (0, 0)) -> None:
        ep_tok = token(tok, "ego")
        rec["ego_pose"].append(_pose_record(ep_tok, ts, pose))
        chains.setdefault(channel, []).append({
            "token": tok, "sample_token": sample_tok, "ego_pose_token": ep_tok,
            "calibrated_sensor_token": cs_tok[channel], "timestamp": ts,
            "fileformat": "pcd" if channel == "LIDAR_TOP" else "jpg", "is_key_frame": key,
            "height": size[1], "width": size[0], "filename": filename, "prev": "", "next": ""})

    for k, sample_tok in enumerate(sample_toks):
        t_key = k * cfg.keyframe_interval
        for s in range(cfg.sweeps_per_sample, 0, -1):
            t = t_key - s * SWEEP_INTERVAL
            pose = scene.ego_pose(t)
            pts, _ = scan(_object_prims(scene, builders, t), pose @ l2e, cfg.lidar, rng)
            fname = f"sweeps/LIDAR_TOP/{logfile}__LIDAR_TOP__{us(t)}.pcd.bin"
            write_atomic(out / fname, pts.tobytes())
            add_sd("LIDAR_TOP", token(cfg.seed, index, "sweep", k, s), sample_tok, us(t), pose, fname, False)
        pose_key = scene.ego_pose(t_key)
        lidar2world = pose_key @ l2e
        pts, _ = scan(_object_prims(scene, builders, t_key), lidar2world, cfg.lidar, rng)
        fname = f"samples/LIDAR_TOP/{logfile}__LIDAR_TOP__{us(t_key)}.pcd.bin"
        write_atomic(out / fname, pts.tobytes())
        lidar_tok = token(cfg.seed, index, "lidar", k)
        add_sd("LIDAR_TOP", lidar_tok, sample_tok, us(t_key), pose_key, fname, True)
        stats_out["points"].append(len(pts))

        ego_xy = pose_key[:2, 3]
        annotated = [i for i, o in enumerate(scene.objects)
                     if np.hypot(*(o.box_at(t_key)[:2] - ego_xy)) <= cfg.annotation_range]
        ann_toks = {i: token(cfg.seed, index, "ann", k, i) for i in annotated}
        visible_px = np.zeros(len(scene.objects))
        full_px = np.zeros(len(scene.objects))
        for cam in cams:
            t_cam = t_key + cam.time_offset
            cam2world = scene.ego_pose(t_cam) @ cam.cam2ego
            mesh = SceneMesh(_object_prims(scene, builders, t_cam), scene.markings)
            image, mask, full = mesh.render(cam.intrinsics, invert_rigid(cam2world), cam.image_size, rng)
            cam_tok = token(cfg.seed, index, "cam", k, cam.name)
            fname = f"samples/{cam.name}/{logfile}__{cam.name}__{us(t_cam)}.jpg"
            (out / fname).parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(image).save(out / fname, quality=cfg.jpeg_quality)
            add_sd(cam.name, cam_tok, sample_tok, us(t_cam), scene.ego_pose(t_cam), fname, True, cam.image_size)
            counts = np.bincount(mask.reshape(-1), minlength=len(scene.objects) + 1)[1:]
            visible_px += counts
            for o, px in full.items():
                full_px[o] += px
            if cfg.write_masks:
                mdir = out / "masks" / cam.name
                mdir.mkdir(parents=True, exist_ok=True)
                Image.fromarray(mask).save(mdir / f"{cam_tok}.png", compress_level=1)
                present = [int(o) for o in np.flatnonzero(counts) if int(o) in ann_toks]
                write_atomic(mdir / f"{cam_tok}.json", json.dumps({str(o + 1): ann_toks[o] for o in present}))

        world_boxes = np.array([scene.objects[i].box_at(t_key) for i in annotated]).reshape(-1, 7)
        lidar_boxes = transform_boxes(world_boxes, invert_rigid(lidar2world)) if len(annotated) else world_boxes
        num_pts = count_points_in_boxes(pts, lidar_boxes) if len(annotated) else np.zeros(0, int)
        rec["sample"].append({"token": sample_tok, "timestamp": us(t_key), "scene_token": scene_tok,
                              "prev": sample_toks[k - 1] if k else "",
                              "next": sample_toks[k + 1] if k + 1 < len(sample_toks) else ""})
        for j, i in enumerate(annotated):
            obj, box = scene.objects[i], world_boxes[j]
            if num_pts[j] == 0 and visible_px[i] == 0:
                continue  # seen by no sensor: annotators would not have labelled it
            frac = visible_px[i] / full_px[i] if full_px[i] > 0 else 0.0
            ann = {"token": ann_toks[i], "sample_token": sample_tok,
                   "instance_token": token(cfg.seed, index, "instance", i),
                   "visibility_token": _visibility_token(frac),
                   "attribute_tokens": [token("attribute", obj.attribute)] if obj.attribute else [],
                   "translation": box[:3].tolist(), "size": [box[4], box[3], box[5]],
                   "rotation": _quat_yaw(box[6]), "prev": "", "next": "",
                   "num_lidar_pts": int(num_pts[j]), "num_radar_pts": 0}
            inst_anns.setdefault(i, []).append(ann)
        stats_out["frames"] += 1

    for channel, chain in chains.items():
        chain.sort(key=lambda r: r["timestamp"])
        for a, b in zip(chain[:-1], chain[1:]):
            a["next"], b["prev"] = b["token"], a["token"]
        rec["sample_data"].extend(chain)
    for i, anns in sorted(inst_anns.items()):
        for a, b in zip(anns[:-1], anns[1:]):
            a["next"], b["prev"] = b["token"], a["token"]
        rec["sample_annotation"].extend(anns)
        rec["instance"].append({"token": token(cfg.seed, index, "instance", i),
                                "category_token": token("category", CATEGORY[scene.objects[i].name]),
                                "nbr_annotations": len(anns), "first_annotation_token": anns[0]["token"],
                                "last_annotation_token": anns[-1]["token"]})
    rec["scene"].append({"token": scene_tok, "log_token": log_tok, "nbr_samples": len(sample_toks),
                         "first_sample_token": sample_toks[0], "last_sample_token": sample_toks[-1],
                         "name": name, "description": f"synthetic scene {index} (seed {cfg.seed}), "
                                                      f"{len(scene.objects)} objects"})
    rec["_stats"] = [stats_out]
    return rec
