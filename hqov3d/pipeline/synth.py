"""``hqov3d synth``: write a synthetic dataset in the nuScenes v1.0 layout (:mod:`hqov3d.synth.world`), scenes in
parallel, resumably.

Every scene is a pure function of ``(seed, scene index)``, so the files do not depend on the worker count; a scene
whose records are already in ``DIR/.synth_parts`` (same config) is not generated again, so an interrupted run resumes
where it stopped.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
from tqdm import tqdm

from hqov3d.pipeline.runner import parallel_map
from hqov3d.synth.config import SynthConfig
from hqov3d.synth.world import run_scene, scene_done, split_names, write_tables

log = logging.getLogger(__name__)


@dataclass
class SynthSummary:
    """What ``synth`` wrote (``DIR/synth_summary.json``): frames and scenes, frames generated now, the splits, LiDAR
    points per frame (mean, min, max), wall seconds, frames per second and seconds per generated scene."""

    out: str
    version: str
    scenes: int
    frames: int
    generated_frames: int
    splits: dict[str, list[str]]
    points_per_frame: dict[str, float]
    seconds: float
    frames_per_second: float | None
    scene_seconds: list[float] = field(default_factory=list)
    workers: int = 1

    def to_json(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


def generate_world(out: str | Path, cfg: SynthConfig, progress: bool = True) -> SynthSummary:
    """Write the dataset and return its summary."""
    out = Path(out)
    (out / ".synth_parts").mkdir(parents=True, exist_ok=True)
    todo = [i for i in range(cfg.scenes) if not scene_done(out, cfg, i)]
    if len(todo) < cfg.scenes:
        log.info("resuming: %d of %d scenes already generated", cfg.scenes - len(todo), cfg.scenes)
    start = time.perf_counter()
    scene_seconds = []
    with tqdm(total=len(todo), desc="synth scenes", unit="scene", disable=not progress) as bar:
        for _, seconds in parallel_map(partial(run_scene, cfg, str(out)), todo, cfg.workers):
            scene_seconds.append(seconds)
            bar.update()
    wall = time.perf_counter() - start
    points = write_tables(out, cfg)
    generated = len(todo) * cfg.samples_per_scene
    return SynthSummary(str(out), cfg.version, cfg.scenes, len(points), generated, split_names(cfg),
                        {"mean": float(np.mean(points)), "min": int(np.min(points)), "max": int(np.max(points))},
                        wall, generated / wall if generated else None, scene_seconds, cfg.workers)


__all__ = ["SynthConfig", "SynthSummary", "generate_world"]
