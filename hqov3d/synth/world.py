"""The synthetic dataset in the nuScenes v1.0 layout: its static tables, one scene at a time, and the tables of all
scenes (``hqov3d synth``, :mod:`hqov3d.pipeline.synth`, runs them).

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
import time
from pathlib import Path

import numpy as np
from PIL import Image

from hqov3d.files import write_atomic
from hqov3d.synth.config import SynthConfig
from hqov3d.synth.layout import CATEGORY
from hqov3d.synth.rig import camera_specs
from hqov3d.synth.scene_writer import TABLES, generate_scene, token

ATTRIBUTES = ("vehicle.moving", "vehicle.stopped", "vehicle.parked", "cycle.with_rider", "cycle.without_rider",
              "pedestrian.sitting_lying_down", "pedestrian.standing", "pedestrian.moving")
VISIBILITY = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))


def _static_tables(cfg: SynthConfig) -> dict[str, list]:
    sensors = [{"token": token("sensor", "LIDAR_TOP"), "channel": "LIDAR_TOP", "modality": "lidar"}]
    sensors += [{"token": token("sensor", c.name), "channel": c.name, "modality": "camera"} for c in camera_specs()]
    cats = [{"token": token("category", name), "name": name, "description": f"synthetic {name}", "index": i}
            for i, name in enumerate(sorted(set(CATEGORY.values())))]
    attrs = [{"token": token("attribute", a), "name": a, "description": a} for a in ATTRIBUTES]
    vis = [{"token": t, "level": lvl, "description": f"visibility of whole object is between {lvl[1:]} %"}
           for t, lvl in VISIBILITY]
    return {"sensor": sensors, "category": cats, "attribute": attrs, "visibility": vis}


def split_names(cfg: SynthConfig) -> dict[str, list[str]]:
    names = [f"synth-{cfg.seed:04d}-{i:03d}" for i in range(cfg.scenes)]
    n_val = 0 if cfg.scenes < 2 else max(1, int(np.ceil(cfg.val_fraction * cfg.scenes)))
    return {"synth_train": names[: cfg.scenes - n_val], "synth_val": names[cfg.scenes - n_val:]}


def run_scene(cfg: SynthConfig, out: str, index: int) -> float:
    """Generate scene ``index`` into ``out`` (its records to :func:`scene_part`); returns the seconds it took."""
    start = time.perf_counter()
    rec = generate_scene(cfg, index, Path(out))
    write_atomic(scene_part(Path(out), index), json.dumps({"fingerprint": cfg.fingerprint(), "records": rec}))
    return time.perf_counter() - start


def scene_part(out: Path, index: int) -> Path:
    """Where a generated scene's records wait until the tables are written (``OUT/.synth_parts``)."""
    return Path(out) / ".synth_parts" / f"scene_{index:04d}.json"


def scene_done(out: Path, cfg: SynthConfig, index: int) -> bool:
    """Whether scene ``index`` is already generated with this configuration."""
    try:
        return json.loads(scene_part(out, index).read_text())["fingerprint"] == cfg.fingerprint()
    except (OSError, ValueError, KeyError, TypeError):
        return False


def write_tables(out: Path, cfg: SynthConfig) -> list[int]:
    """The nuScenes tables of every generated scene, the splits and the map placeholder; returns the points of every
    keyframe (for the summary)."""
    tables = _static_tables(cfg)
    for k in TABLES:
        tables.setdefault(k, [])
    points: list[int] = []
    for i in range(cfg.scenes):
        rec = json.loads(scene_part(out, i).read_text())["records"]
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
    write_atomic(vdir / "splits.json", json.dumps(split_names(cfg), indent=1))
    return points
