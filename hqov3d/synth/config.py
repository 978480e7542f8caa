"""Synthetic world settings (``hqov3d synth``; the ``[synth]`` table)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

from hqov3d.config import Settings, fingerprint, setting
from hqov3d.synth.rig import LidarSpec


@dataclass
class SynthConfig(Settings):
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

    scenes: int = setting(4, ge=1)
    samples_per_scene: int = setting(5, ge=1)
    sweeps_per_sample: int = setting(2, ge=0)
    seed: int = setting(0, ge=0)
    version: str = "v1.0-synth"
    val_fraction: float = setting(0.25, ge=0.0, le=1.0)
    density: float = setting(1.0, gt=0.0, le=20.0)
    annotation_range: float = setting(70.0, gt=0.0)
    keyframe_interval: float = setting(0.5, gt=0.0)
    jpeg_quality: int = setting(90, ge=1, le=95)
    write_masks: bool = True
    workers: int = setting(1, ge=1)
    lidar: LidarSpec = field(default_factory=LidarSpec)

    def fingerprint(self) -> str:
        d = asdict(self)
        d.pop("workers")  # how many processes wrote a scene does not change it
        return fingerprint(d)
