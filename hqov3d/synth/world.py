"""``hqov3d synth``: write a synthetic dataset in the nuScenes v1.0 layout.

Output (``DIR``)::

    v1.0-synth/*.json          the 13 nuScenes tables + splits.json (custom splits synth_train / synth_val)
    samples/LIDAR_TOP/*.pcd.bin keyframe sweeps, float32 (N, 5) x y z intensity ring, LiDAR frame
    sweeps/LIDAR_TOP/*.pcd.bin  the non-key sweeps before each keyframe (for sweep aggregation)
    samples/CAM_*/*.jpg         1600x900 renders, cameras at nuScenes positions and capture-time offsets
    masks/CAM_*/<token>.png     16-bit instance masks (value k = k-th entry of <token>.json, 0 = background)
    maps/synth.png              placeholder map mask (the devkit's map table needs a file)

Every scene is a pure function of ``(seed, scene index)``, so outputs do not depend on the worker count, and a
scene whose records are already in ``DIR/.synth_parts`` (same config) is not generated again: an interrupted
run resumes where it stopped.
"""
from __future__ import annotations

import json
import logging
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from hqov3d.config import fingerprint
from hqov3d.files import write_atomic
from hqov3d.synth.layout import CATEGORY
from hqov3d.synth.rig import LidarSpec, camera_specs
from hqov3d.synth.scene_writer import TABLES, generate_scene, token

log = logging.getLogger(__name__)

ATTRIBUTES = ("vehicle.moving", "vehicle.stopped", "vehicle.parked", "cycle.with_rider", "cycle.without_rider",
              "pedestrian.sitting_lying_down", "pedestrian.standing", "pedestrian.moving")
VISIBILITY = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))


@dataclass
class SynthConfig:
    """Synthetic world settings.

    Attributes:
        scenes: number of scenes; the last ``ceil(val_fraction * scenes)`` (at least one when there are two or
            more scenes) form the ``synth_val`` split, the rest ``synth_train``.
        samples_per_scene: keyframes per scene, ``keyframe_interval`` seconds apart (nuScenes: 2 Hz).
        sweeps_per_sample: non-key LiDAR sweeps (20 Hz) written before each keyframe.
        seed: master seed.
        density: multiplier on the real objects-per-frame distribution.
        annotation_range: objects within this distance (m) of the ego are annotated.
        workers: processes generating scenes in parallel.
    """

    scenes: int = 4
    samples_per_scene: int = 5
    sweeps_per_sample: int = 2
    seed: int = 0
    version: str = "v1.0-synth"
    val_fraction: float = 0.25
    density: float = 1.0
    annotation_range: float = 70.0
    keyframe_interval: float = 0.5
    jpeg_quality: int = 90
    write_masks: bool = True
    workers: int = 1
    lidar: LidarSpec = field(default_factory=LidarSpec)

    def fingerprint(self) -> str:
        d = asdict(self)
        d.pop("workers")  # how many processes wrote a scene does not change it
        return fingerprint(d)


def _static_tables(cfg: SynthConfig) -> dict[str, list]:
    sensors = [{"token": token("sensor", "LIDAR_TOP"), "channel": "LIDAR_TOP", "modality": "lidar"}]
    sensors += [{"token": token("sensor", c.name), "channel": c.name, "modality": "camera"} for c in camera_specs()]
    cats = [{"token": token("category", name), "name": name, "description": f"synthetic {name}", "index": i}
            for i, name in enumerate(sorted(set(CATEGORY.values())))]
    attrs = [{"token": token("attribute", a), "name": a, "description": a} for a in ATTRIBUTES]
    vis = [{"token": t, "level": lvl, "description": f"visibility of whole object is between {lvl[1:]} %"}
           for t, lvl in VISIBILITY]
    return {"sensor": sensors, "category": cats, "attribute": attrs, "visibility": vis}


def _split_names(cfg: SynthConfig) -> dict[str, list[str]]:
    names = [f"synth-{cfg.seed:04d}-{i:03d}" for i in range(cfg.scenes)]
    n_val = 0 if cfg.scenes < 2 else max(1, int(np.ceil(cfg.val_fraction * cfg.scenes)))
    return {"synth_train": names[: cfg.scenes - n_val], "synth_val": names[cfg.scenes - n_val:]}


def _run_scene(args: tuple[SynthConfig, int, str]) -> tuple[int, float]:
    cfg, index, out = args
    start = time.perf_counter()
    out_path = Path(out)
    rec = generate_scene(cfg, index, out_path)
    write_atomic(out_path / ".synth_parts" / f"scene_{index:04d}.json",
                 json.dumps({"fingerprint": cfg.fingerprint(), "records": rec}))
    return index, time.perf_counter() - start


def generate_world(out: str | Path, cfg: SynthConfig, progress: bool = True) -> dict:
    """Write the dataset (see module docstring) and return a summary.

    Returns:
        dict with ``frames``, ``scenes``, ``points_per_frame`` (mean, min, max), ``seconds`` (wall),
        ``frames_per_second`` and ``scene_seconds`` (CPU-side time per generated scene).
    """
    from tqdm import tqdm

    out = Path(out)
    if cfg.scenes < 1 or cfg.samples_per_scene < 1:
        raise ValueError("scenes and samples_per_scene must be >= 1")
    parts = out / ".synth_parts"
    parts.mkdir(parents=True, exist_ok=True)
    fp = cfg.fingerprint()
    todo = []
    for i in range(cfg.scenes):
        part = parts / f"scene_{i:04d}.json"
        try:
            if json.loads(part.read_text())["fingerprint"] == fp:
                continue
        except (OSError, ValueError, KeyError):
            pass
        todo.append(i)
    if len(todo) < cfg.scenes:
        log.info("resuming: %d of %d scenes already generated", cfg.scenes - len(todo), cfg.scenes)
    start = time.perf_counter()
    scene_seconds = []
    bar = tqdm(total=len(todo), desc="synth scenes", unit="scene", disable=not progress)
    if cfg.workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(cfg.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            for _, sec in pool.map(_run_scene, [(cfg, i, str(out)) for i in todo]):
                scene_seconds.append(sec)
                bar.update()
    else:
        for i in todo:
            scene_seconds.append(_run_scene((cfg, i, str(out)))[1])
            bar.update()
    bar.close()
    wall = time.perf_counter() - start

    tables = _static_tables(cfg)
    for k in TABLES:
        tables.setdefault(k, [])
    points = []
    for i in range(cfg.scenes):
        rec = json.loads((parts / f"scene_{i:04d}.json").read_text())["records"]
        for k in TABLES:
            tables[k].extend(rec.get(k, []))
        points += rec["_stats"][0]["points"]
    tables["map"] = [{"token": token(cfg.seed, "map"), "log_tokens": [r["token"] for r in tables["log"]],
                      "category": "semantic_prior", "filename": "maps/synth.png"}]
    (out / "maps").mkdir(exist_ok=True)
    Image.fromarray(np.zeros((8, 8), np.uint8)).save(out / "maps" / "synth.png")
    vdir = out / cfg.version
    for k in TABLES:
        write_atomic(vdir / f"{k}.json", json.dumps(tables[k], separators=(",", ":")))
    write_atomic(vdir / "splits.json", json.dumps(_split_names(cfg), indent=1))
    frames = len(points)
    generated = len(todo) * cfg.samples_per_scene
    return {"out": str(out), "version": cfg.version, "scenes": cfg.scenes, "frames": frames,
            "generated_frames": generated, "splits": _split_names(cfg),
            "points_per_frame": {"mean": float(np.mean(points)), "min": int(np.min(points)),
                                 "max": int(np.max(points))},
            "seconds": wall, "frames_per_second": generated / wall if generated else None,
            "scene_seconds": scene_seconds, "workers": cfg.workers}
